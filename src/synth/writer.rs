//! Writes a simulated set in the bench layout: `manifest.json`, `models/models.json` and the
//! model STL, and per scene `scenes/<object>_<kkk>/scene.ply` + `gt.json` (+ `labels.bin`).
//!
//! Numbers are rounded like the bench tools (poses 8 decimals, K 6, visib_fract 4, camera height
//! 5) so the files read the same. Writing into an existing set replaces this object's models.json
//! entry, manifest object and scenes, and keeps every other object's: a multi-object set is made
//! by running the simulator once per object. Same config and seed give byte-identical files.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::{Map, Value, json};

use super::SynthConfig;
use super::bin::{BinSpec, bin_for};
use super::placement::{BodyKind, index};
use super::scene::{
    STREAM_COUNT, STREAM_DISTRACTORS, SceneParams, SensorParams, Setup, SimScene, simulate, stream,
};
use crate::cloud::write::{ply_cloud, stl};
use crate::cloud::{CloudError, Mesh, PlyEncoding, PointCloud, ReadOptions, StlEncoding, read_mesh};
use crate::dataset::{
    Camera, DatasetError, GtInstance, Manifest, ManifestObject, ManifestScene, ModelInfo, SceneGt,
    SceneStats, read_json, write_json,
};
use crate::geometry::sampling::ModelSize;
use crate::geometry::symmetry::{Symmetries, find_symmetries, is_watertight};
use crate::geometry::transform::pose_to_row_major;

/// Why a set could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Cloud(#[from] CloudError),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{0}")]
    Invalid(String),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SynthError + '_ {
    move |e| SynthError::Io { path: path.display().to_string(), source: e }
}

/// What was written, with timings (not written to any file: files stay deterministic).
#[derive(Debug, Clone)]
pub struct SetSummary {
    pub model: ModelInfo,
    pub bin_inner: [f64; 3],
    pub cam_height: f64,
    pub scenes: Vec<ManifestScene>,
    pub symmetry_seconds: f64,
    /// Simulation + writing, per scene.
    pub scene_seconds: Vec<f64>,
}

fn round(x: f64, decimals: i32) -> f64 {
    let s = 10f64.powi(decimals);
    let r = (x * s).round() / s;
    if r == 0.0 { 0.0 } else { r } // no "-0.0" in the files
}

fn rounded<const N: usize>(v: [f64; N], decimals: i32) -> [f64; N] {
    v.map(|x| round(x, decimals))
}

/// Writes a whole set for `mesh` (metres; its frame is the frame of the GT poses) into `dir`.
pub fn write_set(dir: &Path, mesh: &Mesh, cfg: &SynthConfig) -> Result<SetSummary, SynthError> {
    cfg.validate().map_err(SynthError::Invalid)?;
    if mesh.faces.is_empty() || mesh.surface_area() <= 0.0 {
        return Err(SynthError::Invalid("the model has no faces with area".into()));
    }
    let d = crate::geometry::sampling::diameter(&mesh.vertices);
    if !(d > 1e-4 && d < 5.0) {
        return Err(SynthError::Invalid(format!(
            "model diameter {d:.4}: expected metres (a part of 0.1 mm to 5 m)"
        )));
    }
    let models_dir = dir.join("models");
    let scenes_dir = dir.join("scenes");
    for d in [dir, &models_dir, &scenes_dir] {
        std::fs::create_dir_all(d).map_err(io_err(d))?;
    }

    // The model as consumers will load it: write the STL, read it back, simulate with that.
    let stl_name = format!("{}.stl", cfg.object);
    let stl_path = models_dir.join(&stl_name);
    write_file(&stl_path, |w| stl(w, mesh, StlEncoding::Binary))?;
    let model = read_mesh(&stl_path, &ReadOptions::default())?;
    let size = ModelSize::of_mesh(&model);
    let t = Instant::now();
    let sym = find_symmetries(&model, &cfg.symmetry);
    let symmetry_seconds = t.elapsed().as_secs_f64();
    let info = model_info(&model, &size, &sym, &stl_name, cfg);
    tracing::info!(
        "{}: {} faces, diameter {:.1} mm, {} symmetries{} ({symmetry_seconds:.2}s)",
        cfg.object,
        model.faces.len(),
        size.diameter * 1e3,
        sym.transforms.len(),
        if sym.continuous.is_some() { " (continuous)" } else { "" }
    );
    let models_json = models_dir.join("models.json");
    let mut models: std::collections::BTreeMap<String, ModelInfo> =
        if models_json.is_file() { read_json(&models_json)? } else { Default::default() };
    models.insert(cfg.object.clone(), info.clone());
    write_json(&models_json, &models)?;

    let e = size.extents;
    // Room for the most copies and distractors a scene can get (the target's size stands for
    // the distractors', which are parts of the same scale).
    let room = (cfg.n_range.1 + cfg.n_distractors.1).max(1);
    let bin = BinSpec { inner: bin_for([e.x, e.y, e.z], room), wall: cfg.wall };
    let setup = Setup::new(bin, cfg.res, cfg.fov_vertical_deg, cfg.fill);
    let mut entries = Vec::with_capacity(cfg.scenes);
    let mut scene_seconds = Vec::with_capacity(cfg.scenes);
    for k in 0..cfg.scenes {
        let t = Instant::now();
        let seed = cfg.seed + k as u64;
        let (lo, hi) = cfg.n_range;
        let n = lo + index(&mut stream(seed, STREAM_COUNT), hi - lo + 1);
        let picked = scene_distractors(cfg, seed);
        let params = SceneParams {
            noise_sigma: cfg.noise_sigma,
            clutter: cfg.clutter,
            distractors: picked.iter().map(|&i| cfg.distractors[i].1.clone()).collect(),
            sensor: cfg.sensor,
            placement: cfg.placement.clone(),
        };
        let sim = simulate(&model, n, seed, &setup, &params);
        let name = format!("{}_{k:03}", cfg.object);
        let sdir = scenes_dir.join(&name);
        std::fs::create_dir_all(&sdir).map_err(io_err(&sdir))?;
        let names: Vec<&str> = picked.iter().map(|&i| cfg.distractors[i].0.as_str()).collect();
        write_scene(&sdir, &sim, &setup, &info, cfg, &names)?;
        let entry = ManifestScene {
            name: name.clone(),
            path: format!("scenes/{name}"),
            object: cfg.object.clone(),
            num_instances: sim.instances.len() as u64,
            num_dropped: Some(n as u64),
            num_fell_out: Some(0),
            seed: Some(seed),
            num_points: Some(sim.scan.points.len() as u64),
            resolution: Some([cfg.res.0, cfg.res.1]),
            num_visib_gt_half: Some(sim.instances.iter().filter(|i| i.visib_fract() > 0.5).count() as u64),
            extra: Map::new(),
        };
        let dt = t.elapsed().as_secs_f64();
        tracing::info!("{name}: {n} copies, {} points, {dt:.2}s", sim.scan.points.len());
        entries.push(entry);
        scene_seconds.push(dt);
    }
    write_manifest(dir, cfg, &setup, &entries)?;
    Ok(SetSummary {
        model: info,
        bin_inner: bin.inner,
        cam_height: setup.cam_height,
        scenes: entries,
        symmetry_seconds,
        scene_seconds,
    })
}

/// The distractor parts of the scene of `seed`, as indices into `cfg.distractors`: a count in
/// `n_distractors`, each part drawn uniformly (from their own stream: sets without distractors
/// are the same as before distractors existed).
fn scene_distractors(cfg: &SynthConfig, seed: u64) -> Vec<usize> {
    let (lo, hi) = cfg.n_distractors;
    if hi == 0 || cfg.distractors.is_empty() {
        return Vec::new();
    }
    let rng = &mut stream(seed, STREAM_DISTRACTORS);
    let d = lo + index(rng, hi - lo + 1);
    (0..d).map(|_| index(rng, cfg.distractors.len())).collect()
}

/// Creates `path` and runs a writer on it, buffered.
fn write_file(
    path: &Path,
    f: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<(), SynthError> {
    let file = File::create(path).map_err(io_err(path))?;
    let mut w = BufWriter::new(file);
    f(&mut w).and_then(|_| w.flush()).map_err(io_err(path))
}

fn model_info(model: &Mesh, size: &ModelSize, sym: &Symmetries, file: &str, cfg: &SynthConfig) -> ModelInfo {
    let builtin = cfg.source.starts_with("builtin:");
    let c = &sym.check;
    let mut extra = Map::new();
    extra.insert("extents_m".into(), json!(rounded([size.extents.x, size.extents.y, size.extents.z], 6)));
    extra.insert("num_vertices".into(), json!(model.vertices.len()));
    extra.insert("num_faces".into(), json!(model.faces.len()));
    extra.insert("watertight".into(), json!(is_watertight(model)));
    let source = if builtin {
        format!("focusreg synth procedural part {} (src/synth/shapes.rs), metres", cfg.source)
    } else {
        format!("mesh file {}, metres", cfg.source)
    };
    extra.insert("source".into(), json!(source));
    extra.insert("source_file".into(), json!(cfg.source));
    extra.insert("source_to_model".into(), json!("uniform scale 1 (no rotation, no translation)"));
    extra.insert(
        "license".into(),
        json!(if builtin { "Apache-2.0 (generated by focusreg)" } else { "see the source file" }),
    );
    extra.insert("attribution".into(), json!(if builtin { "focusreg" } else { "" }));
    extra.insert(
        "symmetry_check".into(),
        json!({
            "floor_chamfer": c.floor_chamfer, "floor_p99": c.floor_p99,
            "max_chamfer_kept": c.max_chamfer_kept, "max_p99_kept": c.max_p99_kept,
            "group_size": c.group_size, "rejected_in_verify": c.rejected_in_verify,
        }),
    );
    let symmetries: Vec<Vec<f64>> =
        sym.transforms.iter().map(|t| rounded(pose_to_row_major(t), 7).to_vec()).collect();
    ModelInfo {
        file: file.to_string(),
        diameter_m: round(size.diameter, 6),
        voxel_size: round(size.diameter / 40.0, 4),
        num_symmetries: Some(symmetries.len()),
        symmetries,
        continuous_axis: sym.continuous.as_ref().map(|a| rounded([a.axis.x, a.axis.y, a.axis.z], 7)),
        axis_point: sym.continuous.as_ref().map(|a| rounded([a.point.x, a.point.y, a.point.z], 7)),
        extra,
    }
}

/// The distractor parts of a pile, each `{part, pose}` with its camera-frame pose (row-major);
/// the random box / cylinder clutter, which has no part name, is left out. A pile's clutter
/// is its `n_clutter` random shapes followed by the named parts, in the order given.
fn distractor_poses(sim: &SimScene, setup: &Setup, n_clutter: usize, names: &[&str]) -> Vec<Value> {
    sim.pile
        .bodies
        .iter()
        .filter_map(|b| match b.kind {
            BodyKind::Clutter(k) if k >= n_clutter => names.get(k - n_clutter).map(|name| {
                json!({ "part": name, "pose": rounded(pose_to_row_major(&(setup.t_cam_world * b.pose)), 8).to_vec() })
            }),
            _ => None,
        })
        .collect()
}

fn write_scene(
    dir: &Path,
    sim: &SimScene,
    setup: &Setup,
    info: &ModelInfo,
    cfg: &SynthConfig,
    distractors: &[&str],
) -> Result<(), SynthError> {
    let cloud = PointCloud::new(sim.scan.points.clone());
    write_file(&dir.join("scene.ply"), |w| ply_cloud(w, &cloud, PlyEncoding::BinaryLittleEndian))?;
    let labels_path = dir.join("labels.bin");
    if cfg.labels {
        write_file(&labels_path, |w| {
            for &l in &sim.scan.labels {
                w.write_all(&(l.clamp(-1, i16::MAX as i32) as i16).to_le_bytes())?;
            }
            Ok(())
        })?;
    } else if labels_path.is_file() {
        // A stale file from an earlier run with labels would no longer match the scene.
        std::fs::remove_file(&labels_path).map_err(io_err(&labels_path))?;
    }
    let k = &setup.intrinsics;
    let camera = Camera {
        width: k.width,
        height: k.height,
        k: rounded(k.k(), 6),
        convention: Some(
            "OpenCV: x right, y down, z forward; u = fx*x/z + cx lands on integer pixel indices".into(),
        ),
        height_above_bin_floor_m: Some(round(setup.cam_height, 5)),
        t_cam_world: Some(rounded(pose_to_row_major(&setup.t_cam_world), 8).to_vec()),
        extra: Map::new(),
    };
    let instances = sim
        .instances
        .iter()
        .map(|i| GtInstance {
            id: i.id as i64,
            pose: rounded(pose_to_row_major(&i.pose), 8).to_vec(),
            visible_points: i.visible_points as u64,
            visib_fract: round(i.visib_fract(), 4),
            px_count_all: i.px_count_all as u64,
            extra: Map::new(),
        })
        .collect();
    let mut stats_extra = Map::new();
    stats_extra.insert("clutter".into(), json!(cfg.clutter));
    // Other parts in this bin: not in `instances`, a correct result has no pose on them.
    stats_extra.insert("distractors".into(), json!(distractors));
    // Where they lie (camera frame, their mesh frame): what a request naming those parts can be
    // scored against; the target's scorer never reads it.
    stats_extra
        .insert("distractor_poses".into(), json!(distractor_poses(sim, setup, cfg.clutter, distractors)));
    stats_extra.insert("sensor".into(), sensor_json(&cfg.sensor));
    stats_extra.insert("generator".into(), json!("focusreg synth (height-field drop, exact z-buffer)"));
    let stats = SceneStats {
        num_points: sim.scan.points.len() as u64,
        num_instance_points: sim.num_instance_points as u64,
        bin_inner_xyz_m: setup.bin.inner,
        bin_wall_m: setup.bin.wall,
        depth_noise_sigma_m: cfg.noise_sigma,
        fov_vertical_deg: setup.fov_vertical_deg,
        n_dropped: sim.instances.len() as u64,
        n_in_bin: sim.instances.len() as u64,
        n_fell_out: 0,
        extra: stats_extra,
    };
    let gt = SceneGt {
        model: format!("../../models/{}", info.file),
        units: "m".into(),
        voxel_size: Some(info.voxel_size),
        camera: Some(camera),
        instances,
        seed: Some(sim.seed),
        scene: Some(serde_json::to_value(&stats).map_err(|e| SynthError::Invalid(e.to_string()))?),
        extra: Map::new(),
    };
    write_json(&dir.join("gt.json"), &gt)?;
    Ok(())
}

fn sensor_json(s: &SensorParams) -> Value {
    json!({"quantization_m": s.quantization, "flying_pixels": s.flying_pixels, "grazing_deg": s.grazing_deg})
}

fn write_manifest(
    dir: &Path,
    cfg: &SynthConfig,
    setup: &Setup,
    entries: &[ManifestScene],
) -> Result<(), SynthError> {
    let path: PathBuf = dir.join("manifest.json");
    let mut man: Manifest = if path.is_file() { read_json(&path)? } else { Manifest::default() };
    // This object's scenes from an earlier, longer run would linger on disk (and be picked up
    // by readers that list scene folders): remove those the old manifest recorded.
    for old in man.scenes.iter().filter(|s| s.object == cfg.object) {
        let stale = dir.join(&old.path);
        let inside = stale.parent() == Some(dir.join("scenes").as_path());
        if inside && !entries.iter().any(|e| e.name == old.name) && stale.join("gt.json").is_file() {
            std::fs::remove_dir_all(&stale).map_err(io_err(&stale))?;
        }
    }
    man.scenes.retain(|s| s.object != cfg.object);
    man.scenes.extend(entries.iter().cloned());
    man.scenes.sort_by(|a, b| a.name.cmp(&b.name));
    man.set = Some(cfg.set_name.clone());
    let p = &cfg.placement;
    man.generator = Some(json!({
        "simulator": "focusreg synth",
        "version": env!("CARGO_PKG_VERSION"),
        "res": [cfg.res.0, cfg.res.1],
        "fov_deg": cfg.fov_vertical_deg,
        "fill": cfg.fill,
        "noise_sigma_m": cfg.noise_sigma,
        "wall_m": cfg.wall,
        "clutter": cfg.clutter,
        "distractor_parts": cfg.distractors.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(),
        "n_distractors": [cfg.n_distractors.0, cfg.n_distractors.1],
        "sensor": sensor_json(&cfg.sensor),
        "placement": {"method": "height-field drop", "clearance_m": p.clearance, "xy_tries": p.xy_tries,
                      "slide_steps": p.slide_steps, "orientation_tries": p.orientation_tries},
        "seed_base": cfg.seed,
        "scenes_per_object": cfg.scenes,
        "seed_rule": "seed = seed_base + scene_index",
        "n_rule": "n = n_min + floor(u * (n_max - n_min + 1)), u the first f64 of ChaCha8(seed) stream 0",
    }));
    let mut extra = Map::new();
    extra.insert("seed_base".into(), Value::from(cfg.seed));
    extra.insert("clutter".into(), Value::from(cfg.clutter));
    man.objects.insert(
        cfg.object.clone(),
        ManifestObject {
            model: format!("models/{}.stl", cfg.object),
            n_range: [cfg.n_range.0 as u64, cfg.n_range.1 as u64],
            bin_inner_xyz_m: Some(setup.bin.inner),
            extra,
        },
    );
    write_json(&path, &man)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::BenchSet;
    use crate::synth::SensorParams;
    use crate::synth::shapes::Part;

    fn small(object: &str, source: &str) -> SynthConfig {
        SynthConfig {
            object: object.into(),
            source: source.into(),
            scenes: 2,
            n_range: (3, 6),
            res: (320, 240),
            ..Default::default()
        }
    }

    #[test]
    fn writes_a_readable_bench_set() {
        let dir = tempfile::tempdir().unwrap();
        let nut = Part::builtin("nut").unwrap().mesh();
        let s = write_set(
            dir.path(),
            &nut,
            &SynthConfig { labels: true, clutter: 1, ..small("nut", "builtin:nut") },
        )
        .unwrap();
        assert_eq!(s.model.num_symmetries, Some(12));
        // A second object joins the set without disturbing the first.
        let bracket = Part::builtin("bracket").unwrap().mesh();
        write_set(dir.path(), &bracket, &small("bracket", "builtin:bracket")).unwrap();
        let set = BenchSet::open(dir.path()).unwrap();
        assert_eq!(set.models.len(), 2);
        assert_eq!(set.scenes.len(), 4);
        let man: Manifest = read_json(&dir.path().join("manifest.json")).unwrap();
        assert_eq!(man.scenes.len(), 4);
        assert_eq!(man.objects.len(), 2);
        for e in &set.scenes {
            let gt = e.read_gt().unwrap();
            let (name, info) = set.model_for(&e.name, &gt).unwrap();
            assert!(e.name.starts_with(name));
            let cloud = crate::cloud::read_cloud(&e.cloud_path(), &ReadOptions::default()).unwrap();
            let stats: SceneStats = serde_json::from_value(gt.scene.clone().unwrap()).unwrap();
            assert_eq!(stats.num_points as usize, cloud.len());
            assert_eq!(gt.instances.iter().map(|i| i.visible_points).sum::<u64>(), stats.num_instance_points);
            assert_eq!(gt.voxel_size, Some(info.voxel_size));
            let ms = man.scenes.iter().find(|m| m.name == e.name).unwrap();
            assert_eq!(ms.num_instances as usize, gt.instances.len());
            assert!((3..=6).contains(&gt.instances.len()));
            let labels = e.dir.join("labels.bin");
            if name == "nut" {
                let bytes = std::fs::read(&labels).unwrap();
                assert_eq!(bytes.len(), 2 * cloud.len());
                let ids: Vec<i16> = bytes.chunks(2).map(|b| i16::from_le_bytes([b[0], b[1]])).collect();
                assert_eq!(ids.iter().filter(|&&l| l >= 0).count() as u64, stats.num_instance_points);
                assert!(ids.iter().all(|&l| l >= -1 && (l as i64) < gt.instances.len() as i64));
            } else {
                assert!(!labels.exists());
            }
        }
    }

    /// Reads a scene's cloud, GT, stats and labels.
    fn scene_of(dir: &Path, name: &str) -> (PointCloud, SceneGt, SceneStats, Vec<i16>) {
        let sdir = dir.join("scenes").join(name);
        let cloud = crate::cloud::read_cloud(&sdir.join("scene.ply"), &ReadOptions::default()).unwrap();
        let gt: SceneGt = read_json(&sdir.join("gt.json")).unwrap();
        let stats: SceneStats = serde_json::from_value(gt.scene.clone().unwrap()).unwrap();
        let bytes = std::fs::read(sdir.join("labels.bin")).unwrap();
        let labels = bytes.chunks(2).map(|b| i16::from_le_bytes([b[0], b[1]])).collect();
        (cloud, gt, stats, labels)
    }

    #[test]
    fn distractors_are_in_the_cloud_and_not_in_the_ground_truth() {
        let dir = tempfile::tempdir().unwrap();
        let gear = Part::builtin("gear").unwrap().mesh();
        let others = ["gear_z12", "gear_small"].map(|n| (n.to_string(), Part::builtin(n).unwrap().mesh()));
        let cfg = SynthConfig {
            labels: true,
            n_range: (3, 3),
            distractors: others.to_vec(),
            n_distractors: (4, 4),
            ..small("gear", "builtin:gear")
        };
        write_set(dir.path(), &gear, &cfg).unwrap();
        let plain = SynthConfig { labels: true, n_range: (3, 3), ..small("plain", "builtin:gear") };
        write_set(dir.path(), &gear, &plain).unwrap();
        // Points off the targets standing on the floor inside the walls: the distractors'.
        let raised_off_target = |name: &str| {
            let (cloud, gt, stats, labels) = scene_of(dir.path(), name);
            let t = crate::geometry::transform::pose_from_row_major(
                gt.camera.as_ref().unwrap().t_cam_world.as_ref().unwrap(),
            )
            .unwrap()
            .inverse();
            let [hx, hy, _] = stats.bin_inner_xyz_m.map(|v| v / 2.0 - 0.003);
            let n = (0..cloud.len())
                .filter(|&i| {
                    let w = t * cloud.points[i].cast::<f64>();
                    labels[i] < 0 && w.z > 0.003 && w.x.abs() < hx && w.y.abs() < hy
                })
                .count();
            assert_eq!(labels.len(), cloud.len());
            assert_eq!(labels.iter().filter(|&&l| l >= 0).count() as u64, stats.num_instance_points);
            (n, gt, stats)
        };
        for k in 0..2 {
            let (n_mixed, gt, stats) = raised_off_target(&format!("gear_{k:03}"));
            let (n_plain, ..) = raised_off_target(&format!("plain_{k:03}"));
            assert_eq!(gt.instances.len(), 3);
            let names = stats.extra["distractors"].as_array().unwrap();
            assert_eq!(names.len(), 4);
            assert!(names.iter().all(|n| ["gear_z12", "gear_small"].contains(&n.as_str().unwrap())));
            // Each named part's pose, in the bin (camera frame written, checked in the world's).
            let placed = stats.extra["distractor_poses"].as_array().unwrap();
            let mut placed_parts: Vec<&str> = placed.iter().map(|p| p["part"].as_str().unwrap()).collect();
            let mut named: Vec<&str> = names.iter().map(|n| n.as_str().unwrap()).collect();
            placed_parts.sort_unstable();
            named.sort_unstable();
            assert_eq!(placed_parts, named);
            let world = crate::geometry::transform::pose_from_row_major(
                gt.camera.as_ref().unwrap().t_cam_world.as_ref().unwrap(),
            )
            .unwrap()
            .inverse();
            let [hx, hy, _] = stats.bin_inner_xyz_m.map(|v| v / 2.0);
            for p in placed {
                let m: Vec<f64> = p["pose"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
                let pose = crate::geometry::transform::pose_from_row_major(&m).unwrap();
                let at = world * pose * nalgebra::Point3::origin();
                assert!(at.x.abs() < hx && at.y.abs() < hy && at.z > 0.0, "{p}: not in the bin ({at:?})");
            }
            assert_eq!(n_plain, 0);
            assert!(n_mixed > 1000, "{n_mixed} distractor points");
        }
    }

    #[test]
    fn an_empty_bin_has_distractors_and_no_instances() {
        let dir = tempfile::tempdir().unwrap();
        let nut = Part::builtin("nut_m12").unwrap().mesh();
        let cfg = SynthConfig {
            labels: true,
            n_range: (0, 0),
            distractors: vec![("nut_m20".into(), Part::builtin("nut_m20").unwrap().mesh())],
            n_distractors: (3, 5),
            ..small("nut_m12", "builtin:nut_m12")
        };
        write_set(dir.path(), &nut, &cfg).unwrap();
        let (cloud, gt, stats, labels) = scene_of(dir.path(), "nut_m12_000");
        assert!(gt.instances.is_empty());
        assert_eq!(stats.num_instance_points, 0);
        assert!(labels.iter().all(|&l| l == -1));
        assert!(!cloud.is_empty());
        // Without distractors or clutter there is nothing to put in the bin.
        let none = SynthConfig { distractors: vec![], n_distractors: (0, 0), ..cfg };
        assert!(matches!(write_set(dir.path(), &nut, &none), Err(SynthError::Invalid(_))));
    }

    #[test]
    fn sensor_artefacts_quantise_drop_and_fly() {
        let dir = tempfile::tempdir().unwrap();
        let gear = Part::builtin("gear").unwrap().mesh();
        let clean = SynthConfig { labels: true, noise_sigma: 0.0, ..small("clean", "builtin:gear") };
        let step = 0.001;
        let holes = SensorParams { quantization: step, grazing_deg: 60.0, ..Default::default() };
        let fly = SensorParams { flying_pixels: 0.5, ..Default::default() };
        write_set(dir.path(), &gear, &clean).unwrap();
        write_set(dir.path(), &gear, &SynthConfig { sensor: holes, object: "holes".into(), ..clean.clone() })
            .unwrap();
        write_set(dir.path(), &gear, &SynthConfig { sensor: fly, object: "fly".into(), ..clean.clone() })
            .unwrap();
        let (c, _, cs, _) = scene_of(dir.path(), "clean_000");
        let (h, gt, hs, _) = scene_of(dir.path(), "holes_000");
        // Same pile (the artefacts draw from their own stream), fewer returns: grazing holes.
        assert!(h.len() < c.len(), "{} returns with grazing holes vs {} clean", h.len(), c.len());
        assert!(hs.num_instance_points < cs.num_instance_points);
        assert_eq!(gt.instances.iter().map(|i| i.visible_points).sum::<u64>(), hs.num_instance_points);
        assert_eq!(hs.extra["sensor"]["grazing_deg"], json!(60.0));
        // Depth is a multiple of the step (to f32 precision).
        for p in h.points.iter().step_by(97) {
            let q = p.z as f64 / step;
            assert!((q - q.round()).abs() < 2e-3, "z {} is not on the {step} m grid", p.z);
        }
        // Flying pixels: the same pixels, some moved off their surface towards the camera, and
        // those lie on no part (label -1).
        let (f, _, _, labels) = scene_of(dir.path(), "fly_000");
        assert_eq!(f.len(), c.len());
        let moved: Vec<usize> = (0..f.len()).filter(|&i| (f.points[i] - c.points[i]).norm() > 1e-4).collect();
        assert!(moved.len() > 50, "{} flying pixels", moved.len());
        assert!(moved.iter().all(|&i| labels[i] == -1 && f.points[i].z < c.points[i].z));
    }

    #[test]
    fn a_shorter_rerun_removes_stale_scenes() {
        let dir = tempfile::tempdir().unwrap();
        let m = Part::builtin("box").unwrap().mesh();
        write_set(dir.path(), &m, &SynthConfig { scenes: 3, ..small("box", "builtin:box") }).unwrap();
        write_set(dir.path(), &m, &SynthConfig { scenes: 1, ..small("box", "builtin:box") }).unwrap();
        let set = BenchSet::open(dir.path()).unwrap();
        assert_eq!(set.scenes.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(), ["box_000"]);
    }

    #[test]
    fn rejects_bad_settings() {
        let dir = tempfile::tempdir().unwrap();
        let m = Part::builtin("box").unwrap().mesh();
        for cfg in [
            SynthConfig { n_range: (5, 2), ..small("box", "builtin:box") },
            SynthConfig { object: "../x".into(), ..small("box", "builtin:box") },
            SynthConfig { fill: 0.0, ..small("box", "builtin:box") },
        ] {
            assert!(matches!(write_set(dir.path(), &m, &cfg), Err(SynthError::Invalid(_))), "{cfg:?}");
        }
        let mut mm = m.clone();
        for v in &mut mm.vertices {
            *v *= 1000.0; // millimetres
        }
        assert!(matches!(
            write_set(dir.path(), &mm, &small("box", "builtin:box")),
            Err(SynthError::Invalid(_))
        ));
    }
}
