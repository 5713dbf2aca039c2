//! What a cell controller sets per request, through the running service: units (a millimetre
//! model and a millimetre scene give the metre answer in millimetres), a camera pose (poses in
//! the robot's base frame are `camera_pose x` the camera frame's), a region of interest (what
//! lies outside it is dropped first: the bin's rim and walls), and the pick order.

mod common;

use common::*;
use focusreg::cloud::{ReadOptions, read_cloud, read_mesh};
use focusreg::dataset::BenchSet;
use focusreg::geometry::transform::{Pose, pose_from_row_major, pose_to_row_major, rotation_error_deg};
use focusreg::service::proto;
use focusreg::service::scene_input::pack_xyz_f32;
use nalgebra::Point3;

fn with_options(model: &str, xyz: Vec<u8>, options: proto::RegisterOptions) -> proto::RegisterRequest {
    proto::RegisterRequest { options: Some(options), ..xyz_request(model, xyz) }
}

fn poses(r: &proto::RegisterResponse) -> Vec<Pose> {
    r.instances.iter().map(|i| pose_from_row_major(&i.pose).expect("a rigid pose")).collect()
}

fn center(i: &proto::Instance) -> Point3<f64> {
    let c = i.center.expect("center");
    Point3::new(c.x, c.y, c.z)
}

#[test]
fn units_camera_pose_roi_and_pick_order() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 11);
    let scene_name = &set.scenes()[0];
    let bench = BenchSet::open(&set.root).unwrap();
    let gt = bench.scenes[0].read_gt().unwrap();
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    upload_ready(server.http, "nut", &set.model_bytes());

    // The same part exported in millimetres: refused as metres, naming the unit; served as mm.
    let mut mesh = read_mesh(&set.model_path(), &ReadOptions::default()).unwrap();
    for v in &mut mesh.vertices {
        v.coords *= 1000.0;
    }
    let mut mm_stl = Vec::new();
    focusreg::cloud::write::stl(&mut mm_stl, &mesh, focusreg::cloud::StlEncoding::Binary).unwrap();
    let refused = http_request(server.http, "PUT", "/v1/models/nut-mm", &[], &mm_stl).unwrap();
    assert_eq!(refused.status, 400, "{}", refused.text());
    assert!(refused.text().contains("units=mm"), "{}", refused.text());
    let r = http_request(server.http, "PUT", "/v1/models/nut-mm?units=mm", &[], &mm_stl).unwrap();
    assert_eq!(r.status, 202, "{}", r.text());
    let info = wait_model_ready(server.http, "nut-mm");
    assert_eq!(info["units"], "mm");
    let metre_info = wait_model_ready(server.http, "nut");
    let diameter = metre_info["diameter_m"].as_f64().unwrap();
    assert!((info["diameter_m"].as_f64().unwrap() - diameter).abs() < 1e-6, "{info} vs {metre_info}");

    let scan = read_cloud(&set.scene_path(scene_name), &ReadOptions::default()).unwrap();
    let xyz_m = pack_xyz_f32(&scan.points);
    let xyz_mm =
        pack_xyz_f32(&scan.points.iter().map(|p| Point3::from(p.coords * 1000.0)).collect::<Vec<_>>());
    // Camera -> bin frame (the bin's floor at z = 0, z up): the inverse of the scene's T_cam_world.
    let t_cam_world = gt.camera.as_ref().and_then(|c| c.t_cam_world.clone()).expect("T_cam_world");
    let camera_pose = pose_from_row_major(&t_cam_world).unwrap().inverse();
    let bin = gt.scene.as_ref().expect("the scene block");
    let inner: Vec<f64> =
        bin["bin_inner_xyz_m"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    // The bin's inside, 1 mm off its walls, up to well above its rim (parts pile higher).
    let roi = vec![
        -inner[0] / 2.0 + 1e-3,
        -inner[1] / 2.0 + 1e-3,
        -1e-3,
        inner[0] / 2.0 - 1e-3,
        inner[1] / 2.0 - 1e-3,
        inner[2] + 0.5,
    ];

    let rt = runtime();
    let c = rt.block_on(server.client());
    let register = |req| rt.block_on(c.clone().register(req)).expect("Register").into_inner();
    let plain = register(xyz_request("nut", xyz_m.clone()));
    assert!(plain.instances.len() >= 3, "{} instances", plain.instances.len());
    assert_eq!((plain.frame.as_str(), plain.units.as_str()), ("camera", "m"));
    assert!(plain.warnings.is_empty(), "{:?}", plain.warnings);

    // 1. Millimetres: the same instances, translations x1000. The stages run on f32 points,
    //    and a model and a scene scaled there and back differ in the last bits.
    let mm = register(with_options(
        "nut-mm",
        xyz_mm.clone(),
        proto::RegisterOptions { units: "mm".into(), ..Default::default() },
    ));
    assert_eq!(mm.units, "mm");
    assert_eq!(mm.instances.len(), plain.instances.len());
    // Poses are canonical among the nut's equivalent ones, so they compare directly. The two
    // inputs differ in their last bits (f32 x1000 and back), which moves ICP's path on a
    // half-hidden instance by a fraction of the model's voxel (0.8 mm).
    for (a, b) in poses(&plain).iter().zip(poses(&mm)) {
        let a_mm = Pose::from_parts((a.translation.vector * 1000.0).into(), a.rotation);
        let (dt, dr) =
            ((a_mm.translation.vector - b.translation.vector).norm(), rotation_error_deg(&a_mm, &b));
        eprintln!("mm vs m: {dt:.3} mm, {dr:.3} degrees");
        assert!(dt < 0.5 && dr < 2.0, "the mm instance is {dt} mm, {dr} degrees from the metre one");
    }
    // A millimetre scene declared as metres is refused (or warned about), naming the unit.
    let wrong = rt.block_on(c.clone().register(xyz_request("nut", xyz_mm.clone())));
    match wrong {
        Err(s) => assert!(s.message().contains("units=mm"), "{}", s.message()),
        Ok(r) => {
            assert!(r.get_ref().warnings.iter().any(|w| w.contains("units=mm")), "{:?}", r.get_ref().warnings)
        }
    }

    // 2. Robot frame: every pose and center is camera_pose x the camera frame's.
    let cam = pose_to_row_major(&camera_pose).to_vec();
    let base = register(with_options(
        "nut",
        xyz_m.clone(),
        proto::RegisterOptions { camera_pose: cam.clone(), ..Default::default() },
    ));
    assert_eq!(base.frame, "base");
    assert_eq!(base.instances.len(), plain.instances.len());
    for (p, b) in plain.instances.iter().zip(&base.instances) {
        let want = pose_to_row_major(&(camera_pose * pose_from_row_major(&p.pose).unwrap()));
        let got: [f64; 16] = b.pose.as_slice().try_into().unwrap();
        let diff = want.iter().zip(got).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(diff < 1e-9, "base pose differs by {diff}");
        assert!((camera_pose * center(p) - center(b)).norm() < 1e-9);
    }

    // 3. Region of interest in the base frame: the rim and the walls go, the parts stay.
    let outside = scan
        .points
        .iter()
        .filter(|p| {
            let q = camera_pose * p.cast::<f64>();
            !(0..3).all(|k| q[k] >= roi[k] && q[k] <= roi[k + 3])
        })
        .count();
    assert!(outside > scan.len() / 20, "the ROI drops only {outside} of {} points", scan.len());
    let in_roi = register(with_options(
        "nut",
        xyz_m.clone(),
        proto::RegisterOptions { camera_pose: cam.clone(), roi: roi.clone(), ..Default::default() },
    ));
    assert_eq!(in_roi.outside_roi_points, outside as u64);
    assert!(
        in_roi.instances.len() + 1 >= base.instances.len(),
        "{} of {}",
        in_roi.instances.len(),
        base.instances.len()
    );
    for i in &in_roi.instances {
        let q = center(i);
        assert!(
            (0..3).all(|k| q[k] >= roi[k] - diameter && q[k] <= roi[k + 3] + diameter),
            "{q:?} outside the ROI"
        );
        let same = base.instances.iter().any(|b| (center(b) - q).norm() < 1e-3);
        assert!(same, "an instance at {q:?} that the full scene does not have");
    }

    // 4. Pick order: the part on top first (base +z), or nearest the camera without a pose.
    let by_height = |camera_pose: Vec<f64>| {
        let options = proto::RegisterOptions { camera_pose, sort: "height".into(), ..Default::default() };
        register(with_options("nut", xyz_m.clone(), options))
    };
    let top_first = by_height(cam);
    let z: Vec<f64> = top_first.instances.iter().map(|i| center(i).z).collect();
    assert!(z.windows(2).all(|w| w[0] >= w[1]), "base z not descending: {z:?}");
    let nearest_first = by_height(Vec::new());
    let depth: Vec<f64> = nearest_first.instances.iter().map(|i| center(i).z).collect();
    assert!(depth.windows(2).all(|w| w[0] <= w[1]), "camera z not ascending: {depth:?}");
    assert_eq!(top_first.instances.len(), plain.instances.len());
    // What a picker reads per instance: how much of the part is seen and how much of it the
    // others cover (both shares; a part seen from one side shows at most about half of itself).
    for i in &top_first.instances {
        assert!(i.visibility > 0.02 && i.visibility < 0.7, "visibility {}", i.visibility);
        assert!((0.0..=1.0).contains(&i.occlusion), "occlusion {}", i.occlusion);
    }

    // The same options on HTTP; bad ones are 400 with the JSON error body.
    let cam_text: Vec<String> = pose_to_row_major(&camera_pose).iter().map(|v| format!("{v:.17e}")).collect();
    let path = format!("/v1/models/nut/register?encoding=xyz-f32&camera_pose={}", cam_text.join(","));
    let r = http_request(server.http, "POST", &path, &[], &xyz_m).unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    let j = r.json();
    assert_eq!(j["frame"], "base");
    let http_poses: Vec<Vec<f64>> = j["instances"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["pose"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect())
        .collect();
    for (h, g) in http_poses.iter().zip(&base.instances) {
        assert!(h.iter().zip(&g.pose).all(|(a, b)| (a - b).abs() < 1e-9));
    }
    for bad in ["roi=1,2,3", "roi=0,0,0,1,1,x", "camera_pose=1,0,0", "units=furlong", "sort=size"] {
        let r = http_request(server.http, "POST", &format!("/v1/models/nut/register?{bad}"), &[], &xyz_m)
            .unwrap();
        assert_eq!((r.status, r.error_kind()), (400, "invalid_argument".to_string()), "{bad}: {}", r.text());
    }
    let r = http_request(
        server.http,
        "POST",
        "/v1/models/nut/register?encoding=xyz-f32&roi=5,5,5,6,6,6",
        &[],
        &xyz_m,
    )
    .unwrap();
    assert_eq!(r.status, 400, "an ROI holding nothing: {}", r.text());
    assert!(r.text().contains("roi"), "{}", r.text());
}

/// The scene's points as the camera that took them saw them: a depth image of 0.1 mm counts
/// through the scene's intrinsics (each point lands on its pixel; the nearest wins).
fn render_depth(points: &[Point3<f32>], k: &[f64; 9], width: u32, height: u32, scale_m: f64) -> Vec<u16> {
    let mut counts = vec![0u16; (width * height) as usize];
    for p in points {
        let (x, y, z) = (p.x as f64, p.y as f64, p.z as f64);
        let (u, v) = ((k[0] * x / z + k[2]).round(), (k[4] * y / z + k[5]).round());
        if z <= 0.0 || u < 0.0 || v < 0.0 || u >= width as f64 || v >= height as f64 {
            continue;
        }
        let c = (z / scale_m).round().min(u16::MAX as f64) as u16;
        let px = &mut counts[v as usize * width as usize + u as usize];
        if *px == 0 || c < *px {
            *px = c;
        }
    }
    counts
}

#[test]
fn a_depth_image_of_a_scene_gives_the_instances_of_its_cloud() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 12);
    let scene_name = &set.scenes()[0];
    let gt = BenchSet::open(&set.root).unwrap().scenes[0].read_gt().unwrap();
    let camera = gt.camera.expect("a camera block");
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    upload_ready(server.http, "nut", &set.model_bytes());
    let scan = read_cloud(&set.scene_path(scene_name), &ReadOptions::default()).unwrap();
    let scale = 1e-4;
    let counts = render_depth(&scan.points, &camera.k, camera.width, camera.height, scale);
    let filled = counts.iter().filter(|c| **c > 0).count();
    assert!(filled + 10 >= scan.len() && filled <= scan.len(), "{filled} pixels for {} points", scan.len());
    let png = focusreg::cloud::encode_png16(camera.width, camera.height, &counts);
    let k = &camera.k;
    let intrinsics = vec![k[0], k[4], k[2], k[5]];

    let rt = runtime();
    let c = rt.block_on(server.client());
    let register = |req| rt.block_on(c.clone().register(req)).expect("Register").into_inner();
    let cloud = register(xyz_request("nut", pack_xyz_f32(&scan.points)));
    let depth = proto::DepthImage { intrinsics: intrinsics.clone(), depth_scale: scale, width: 0, height: 0 };
    let from_png = register(proto::RegisterRequest {
        model_id: "nut".into(),
        scene: Some(proto::register_request::Scene::DepthPng(png.clone().into())),
        options: Some(proto::RegisterOptions { depth: Some(depth), ..Default::default() }),
        ..Default::default()
    });
    assert!(cloud.instances.len() >= 3, "{} instances in the cloud", cloud.instances.len());
    assert!(
        from_png.instances.len().abs_diff(cloud.instances.len()) <= 1,
        "{} instances from the PNG, {} from the cloud",
        from_png.instances.len(),
        cloud.instances.len()
    );
    let found = cloud
        .instances
        .iter()
        .filter(|a| from_png.instances.iter().any(|b| (center(a) - center(b)).norm() < 1e-3))
        .count();
    assert!(found + 1 >= cloud.instances.len(), "{found} of {} instances found again", cloud.instances.len());

    // The same image as raw float32 metres on HTTP, and in millimetres with units=mm.
    let raw: Vec<u8> = counts.iter().flat_map(|c| ((*c as f64 * scale) as f32).to_le_bytes()).collect();
    let q = format!(
        "encoding=depth-f32&width={}&height={}&depth_scale=1&intrinsics={}",
        camera.width,
        camera.height,
        intrinsics.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(",")
    );
    let r = http_request(server.http, "POST", &format!("/v1/models/nut/register?{q}"), &[], &raw).unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    let n = r.json()["instances"].as_array().unwrap().len();
    assert!(n.abs_diff(cloud.instances.len()) <= 1, "{n} instances from the float image");
    // No intrinsics, a colour PNG, a lying size: 400 naming the problem.
    for (q, body, want) in [
        ("encoding=depth-png", png.clone(), "intrinsics"),
        ("encoding=depth-png&intrinsics=1,1,0,0", b"\x89PNG junk".to_vec(), "PNG"),
        ("encoding=depth-f32&intrinsics=1,1,0,0&width=3&height=3", raw.clone(), "bytes"),
    ] {
        let r =
            http_request(server.http, "POST", &format!("/v1/models/nut/register?{q}"), &[], &body).unwrap();
        assert_eq!(r.status, 400, "{q}: {}", r.text());
        assert!(r.text().contains(want), "{q}: {}", r.text());
    }
}

/// The scan again, as the camera would take it a second time: every depth re-drawn with
/// `sigma` of Gaussian noise along its ray (a fixed-seed xorshift, Box-Muller).
fn rescan(points: &[Point3<f32>], sigma: f64, seed: u64) -> Vec<Point3<f32>> {
    let mut s = seed.max(1);
    let mut uniform = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    points
        .iter()
        .map(|p| {
            let g = (-2.0 * uniform().ln()).sqrt() * (2.0 * std::f64::consts::PI * uniform()).cos();
            let z = p.z as f64;
            Point3::from(p.coords * ((z + sigma * g) / z) as f32)
        })
        .collect()
}

#[test]
fn a_symmetric_part_gets_the_same_pose_in_every_rescan() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 13);
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    let info = upload_ready(server.http, "nut", &set.model_bytes());
    // The hexagonal nut: six turns about its axis, each with a flip (the identity not listed).
    let symmetries = info["symmetries"].as_array().expect("symmetries listed");
    assert_eq!(symmetries.len(), 11, "{info}");
    let syms: Vec<Pose> = symmetries
        .iter()
        .map(|m| {
            let m: Vec<f64> = m.as_array().expect("16 numbers").iter().map(|x| x.as_f64().unwrap()).collect();
            pose_from_row_major(&m).expect("a rigid transform")
        })
        .collect();
    let scan = read_cloud(&set.scene_path(&set.scenes()[0]), &ReadOptions::default()).unwrap();
    let rt = runtime();
    let c = rt.block_on(server.client());
    let register = |points: Vec<Point3<f32>>| {
        rt.block_on(c.clone().register(xyz_request("nut", pack_xyz_f32(&points))))
            .expect("Register")
            .into_inner()
    };
    let first = register(rescan(&scan.points, 3e-4, 1));
    assert!(first.instances.len() >= 3, "{} instances", first.instances.len());
    let (mut compared, mut at_tie) = (0, 0);
    for seed in [2, 3] {
        let again = register(rescan(&scan.points, 3e-4, seed));
        for a in &first.instances {
            let Some(b) = again.instances.iter().find(|b| (center(a) - center(b)).norm() < 2e-3) else {
                continue;
            };
            let (pa, pb) = (pose_from_row_major(&a.pose).unwrap(), pose_from_row_major(&b.pose).unwrap());
            // The plain rotation error, no symmetry allowed: the same grasp each time, except
            // where the part sits at the rule's tie (two equivalent poses whose x axes are as
            // close to +x), where a re-scan's few tenths of a degree may pick the other one:
            // then it must be the same placement, and the tie within the re-scans' spread.
            let dr = rotation_error_deg(&pa, &pb);
            if dr >= 3.0 {
                let same_placement = syms.iter().any(|s| rotation_error_deg(&pa, &(pb * s)) < 3.0);
                let margin = tie_margin_deg(&pa, &syms);
                assert!(
                    same_placement && margin < 3.0,
                    "re-scan {seed}: the instance at {:?} turned by {dr:.1} degrees, {margin:.1} degrees from a tie",
                    center(a)
                );
                at_tie += 1;
            }
            compared += 1;
        }
    }
    assert!(compared + 2 >= 2 * first.instances.len(), "only {compared} instances found again");
    assert!(at_tie * 2 <= compared, "{at_tie} of {compared} instances turned at a tie");
}

/// How far apart (degrees) the canonical rule's first and second choices are: the angles to
/// the frame's +x of the model x axes of the poses equivalent to `pose` that share its z axis
/// (`pose/canonical.rs`). Near zero, the part sits where the rule's choice flips.
fn tie_margin_deg(pose: &Pose, symmetries: &[Pose]) -> f64 {
    let z = pose.rotation * nalgebra::Vector3::z();
    let mut angles: Vec<f64> = std::iter::once(*pose)
        .chain(symmetries.iter().map(|s| pose * s))
        .filter(|p| (p.rotation * nalgebra::Vector3::z()).dot(&z) >= 0.996)
        .map(|p| (p.rotation * nalgebra::Vector3::x()).x.clamp(-1.0, 1.0).acos().to_degrees())
        .collect();
    angles.sort_by(f64::total_cmp);
    angles.get(1).map_or(f64::INFINITY, |second| second - angles[0])
}

/// `PUT /v1/cameras/{id}` stores a camera's calibration once; `camera=ID` on register stands
/// for its pose, region of interest, intrinsics, depth scale and units, on both protocols and
/// across a restart.
#[test]
fn a_named_camera_stands_for_its_calibration() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 13);
    let scene_name = &set.scenes()[0];
    let gt = BenchSet::open(&set.root).unwrap().scenes[0].read_gt().unwrap();
    let block = gt.camera.clone().expect("a camera block");
    let data = tmp.path().join("data");
    let mut server = Server::start_ready(&data, &[]);
    upload_ready(server.http, "nut", &set.model_bytes());
    let scan = read_cloud(&set.scene_path(scene_name), &ReadOptions::default()).unwrap();
    let xyz_mm =
        pack_xyz_f32(&scan.points.iter().map(|p| Point3::from(p.coords * 1000.0)).collect::<Vec<_>>());
    // The camera in millimetres, as a cell's calibration would give it: camera -> bin frame.
    let t_cam_world = block.t_cam_world.clone().expect("T_cam_world");
    let mut pose = pose_to_row_major(&pose_from_row_major(&t_cam_world).unwrap().inverse()).to_vec();
    for i in [3, 7, 11] {
        pose[i] *= 1000.0;
    }
    let inner: Vec<f64> = gt.scene.as_ref().unwrap()["bin_inner_xyz_m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() * 1000.0)
        .collect();
    let roi = vec![-inner[0] / 2.0, -inner[1] / 2.0, -1.0, inner[0] / 2.0, inner[1] / 2.0, inner[2] + 500.0];
    let k = &block.k;
    let intrinsics = vec![k[0], k[4], k[2], k[5]];
    let record = serde_json::json!({"pose": pose, "roi": roi, "intrinsics": intrinsics, "depth_scale": 1e-4, "units": "mm"});
    let put = |body: &[u8]| http_request(server.http, "PUT", "/v1/cameras/cell1", &[], body).unwrap();
    let r = put(record.to_string().as_bytes());
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["units"], "mm");
    let updated = r.json()["updated"].as_str().unwrap().to_string();

    // Stored calibration == the same calibration sent with the request.
    let rt = runtime();
    let c = rt.block_on(server.client());
    let register = |req| rt.block_on(c.clone().register(req)).expect("Register").into_inner();
    let sent = register(with_options(
        "nut",
        xyz_mm.clone(),
        proto::RegisterOptions {
            units: "mm".into(),
            camera_pose: pose.clone(),
            roi: roi.clone(),
            ..Default::default()
        },
    ));
    let named = register(with_options(
        "nut",
        xyz_mm.clone(),
        proto::RegisterOptions { camera: "cell1".into(), ..Default::default() },
    ));
    assert!(sent.instances.len() >= 2, "{} instances", sent.instances.len());
    assert_eq!((named.frame.as_str(), named.units.as_str()), ("base", "mm"));
    // The answer says which stored calibration it applied.
    let applied = named.camera.as_ref().expect("the applied camera");
    assert_eq!((applied.id.as_str(), applied.updated.as_str()), ("cell1", updated.as_str()));
    assert!(sent.camera.is_none());
    assert_eq!(named.outside_roi_points, sent.outside_roi_points);
    assert!(named.outside_roi_points > 0, "the stored ROI drops nothing");
    assert_eq!(named.instances.len(), sent.instances.len());
    for (a, b) in named.instances.iter().zip(&sent.instances) {
        assert!(
            a.pose.iter().zip(&b.pose).all(|(x, y)| (x - y).abs() < 1e-9),
            "{:?} vs {:?}",
            a.pose,
            b.pose
        );
    }
    let r = http_request(
        server.http,
        "POST",
        "/v1/models/nut/register?encoding=xyz-f32&camera=cell1",
        &[],
        &xyz_mm,
    )
    .unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["instances"].as_array().unwrap().len(), sent.instances.len());
    assert_eq!(r.json()["camera"]["id"], "cell1");
    // A depth image from that camera needs no intrinsics of its own: the camera's apply.
    let counts = render_depth(&scan.points, k, block.width, block.height, 1e-4);
    let png = focusreg::cloud::encode_png16(block.width, block.height, &counts);
    let r = http_request(
        server.http,
        "POST",
        "/v1/models/nut/register?encoding=depth-png&camera=cell1",
        &[],
        &png,
    )
    .unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    let n = r.json()["instances"].as_array().unwrap().len();
    assert!(n.abs_diff(sent.instances.len()) <= 1, "{n} instances from the PNG, {}", sent.instances.len());

    // What is refused, and refused without touching the stored camera.
    let path = |q: &str| format!("/v1/models/nut/register?encoding=xyz-f32&{q}");
    let r = http_request(server.http, "POST", &path("camera=nope"), &[], &xyz_mm).unwrap();
    assert_eq!(r.status, 404, "{}", r.text());
    assert!(r.text().contains("camera 'nope' not found"), "{}", r.text());
    let both = format!(
        "camera=cell1&camera_pose={}",
        pose.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(",")
    );
    let r = http_request(server.http, "POST", &path(&both), &[], &xyz_mm).unwrap();
    assert_eq!((r.status, r.error_kind()), (400, "invalid_argument".to_string()), "{}", r.text());
    for bad in [
        r#"{"pose": [1,0,0,0, 0,1,0,0, 0,0,3,0, 0,0,0,1]}"#.to_string(),
        r#"{"intrinsics": [600, 600, 320]}"#.to_string(),
        r#"{"roi": [1, 1, 1, 0, 0, 0]}"#.to_string(),
        r#"{"units": "furlong"}"#.to_string(),
        r#"{"intrinsic": [600, 600, 320, 240]}"#.to_string(),
        "not json".to_string(),
    ] {
        let r = put(bad.as_bytes());
        assert_eq!((r.status, r.error_kind()), (400, "invalid_argument".to_string()), "{bad}: {}", r.text());
    }
    let r = put(&vec![b' '; 100 << 10]);
    assert_eq!(r.status, 413, "{}", r.text());
    let r = http_get(server.http, "/v1/cameras/cell1").unwrap();
    assert_eq!(r.json()["updated"], updated.as_str(), "a refused PUT changed the camera");
    let r = http_get(server.http, "/v1/cameras").unwrap();
    assert_eq!(r.json()["cameras"][0]["id"], "cell1");
    let g = rt
        .block_on(c.clone().get_camera(proto::GetCameraRequest { id: "cell1".into() }))
        .unwrap()
        .into_inner();
    assert_eq!((g.pose, g.units.as_str()), (pose.clone(), "mm"));
    drop(c);

    // Killed and started again: the camera is still there and still applies.
    server.kill();
    let server = Server::start_ready(&data, &[]);
    wait_model_ready(server.http, "nut");
    let c = rt.block_on(server.client());
    let again = rt
        .block_on(c.clone().register(with_options(
            "nut",
            xyz_mm.clone(),
            proto::RegisterOptions { camera: "cell1".into(), ..Default::default() },
        )))
        .unwrap()
        .into_inner();
    assert_eq!(again.instances.len(), sent.instances.len());
    let r = http_request(server.http, "DELETE", "/v1/cameras/cell1", &[], b"").unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(http_get(server.http, "/v1/cameras/cell1").unwrap().status, 404);
    let e = rt
        .block_on(c.clone().register(with_options(
            "nut",
            xyz_mm,
            proto::RegisterOptions { camera: "cell1".into(), ..Default::default() },
        )))
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::NotFound, "{e:?}");
}
