//! End to end: `focusreg synth` writes a set whose ground truth explains its clouds.
//!
//! For every instance with visib_fract > 0.5, model surface samples moved by the GT pose that the
//! camera sees (normal facing the camera, depth at their pixel within 2 mm of the scene's) must
//! lie on the scene surface. Also: counts agree between gt.json, manifest.json and scene.ply, and
//! the same seed gives byte-identical files.

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

use focusreg::cloud::{ReadOptions, read_cloud, read_mesh};
use focusreg::dataset::{BenchSet, Manifest, SceneStats, read_json};
use focusreg::geometry::KdIndex;
use focusreg::geometry::sampling::sample_surface;
use focusreg::geometry::transform::{pose_from_row_major, rotate_vectors, transform_points};

fn synth(out: &Path) {
    let status = Command::new(env!("CARGO_BIN_EXE_focusreg"))
        .args(["synth", "--mesh", "builtin:nut", "--scenes", "2", "--n-min", "8", "--n-max", "14"])
        .args(["--seed", "41", "--clutter", "2", "--labels", "--out"])
        .arg(out)
        .env("RUST_LOG", "warn")
        .status()
        .expect("run focusreg");
    assert!(status.success(), "focusreg synth failed: {status}");
}

/// Every file under `dir`, relative path -> bytes.
fn files(dir: &Path) -> HashMap<String, Vec<u8>> {
    let mut out = HashMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn synth_set_is_consistent_and_deterministic() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    synth(&a);
    synth(&b);
    let (fa, fb) = (files(&a), files(&b));
    assert!(
        fa.contains_key("manifest.json")
            && fa.contains_key("models/models.json")
            && fa.contains_key("models/nut.stl")
    );
    assert_eq!(fa.keys().filter(|k| k.ends_with("scene.ply")).count(), 2);
    assert_eq!(fa.len(), fb.len());
    for (k, v) in &fa {
        assert!(fb.get(k) == Some(v), "{k} differs between two runs with the same seed");
    }

    let set = BenchSet::open(&a).unwrap();
    let man: Manifest = read_json(&a.join("manifest.json")).unwrap();
    assert_eq!(set.scenes.len(), 2);
    let info = &set.models["nut"];
    assert_eq!(info.num_symmetries, Some(12));
    let model = read_mesh(&set.model_path(info), &ReadOptions::default()).unwrap();
    let samples = sample_surface(&model, 4000, 1);
    let dense_tree = KdIndex::new(&sample_surface(&model, 200_000, 2).points);
    let mut checked = 0;
    for scene in &set.scenes {
        let gt = scene.read_gt().unwrap();
        let cam = gt.camera.clone().unwrap();
        let cloud = read_cloud(&scene.cloud_path(), &ReadOptions::default()).unwrap();
        let stats: SceneStats = serde_json::from_value(gt.scene.clone().unwrap()).unwrap();
        assert_eq!(stats.num_points as usize, cloud.len(), "{}", scene.name);
        assert_eq!(gt.instances.iter().map(|i| i.visible_points).sum::<u64>(), stats.num_instance_points);
        let entry = man.scenes.iter().find(|m| m.name == scene.name).unwrap();
        assert_eq!(entry.num_instances as usize, gt.instances.len());
        assert_eq!(entry.num_points, Some(stats.num_points));
        assert_eq!(std::fs::metadata(scene.dir.join("labels.bin")).unwrap().len(), 2 * cloud.len() as u64);

        // The depth image back from the cloud: every point lands on its own integer pixel.
        let (w, h) = (cam.width as usize, cam.height as usize);
        let mut depth = vec![f64::NAN; w * h];
        for p in &cloud.points {
            let (x, y, z) = (p.x as f64, p.y as f64, p.z as f64);
            let (u, v) = (cam.fx() * x / z + cam.cx(), cam.fy() * y / z + cam.cy());
            assert!(
                (u - u.round()).abs() < 1e-2 && (v - v.round()).abs() < 1e-2,
                "({u}, {v}) off the pixel grid"
            );
            let i = v.round() as usize * w + u.round() as usize;
            assert!(depth[i].is_nan(), "two points on pixel {i}");
            depth[i] = z;
        }
        let tree = KdIndex::new(&cloud.points);
        // Labelled points of each copy (labels.bin) lie on its posed model surface, up to noise.
        let labels: Vec<i16> = std::fs::read(scene.dir.join("labels.bin"))
            .unwrap()
            .chunks(2)
            .map(|b| i16::from_le_bytes([b[0], b[1]]))
            .collect();
        for inst in gt.instances.iter().filter(|i| i.visib_fract > 0.5) {
            let inv = pose_from_row_major(&inst.pose).unwrap().inverse();
            let own: Vec<_> = cloud
                .points
                .iter()
                .zip(&labels)
                .filter(|(_, l)| **l as i64 == inst.id)
                .map(|(p, _)| *p)
                .collect();
            assert_eq!(own.len() as u64, inst.visible_points);
            let mut d: Vec<f64> = transform_points(&inv, &own)
                .iter()
                .map(|p| dense_tree.nearest(p).unwrap().distance as f64)
                .collect();
            d.sort_by(f64::total_cmp);
            let (med, p95) = (d[d.len() / 2], d[d.len() * 95 / 100]);
            eprintln!(
                "{} instance {}: labelled points off the model: median {:.3} mm, p95 {:.3} mm",
                scene.name,
                inst.id,
                med * 1e3,
                p95 * 1e3
            );
            assert!(
                med < 0.0004 && p95 < 0.001,
                "{} instance {}: median {:.3} mm, p95 {:.3} mm",
                scene.name,
                inst.id,
                med * 1e3,
                p95 * 1e3
            );
        }
        for inst in gt.instances.iter().filter(|i| i.visib_fract > 0.5) {
            let pose = pose_from_row_major(&inst.pose).unwrap();
            let pts = transform_points(&pose, &samples.points);
            let nrm = rotate_vectors(&pose, samples.normals.as_ref().unwrap());
            let mut d: Vec<f64> = Vec::new();
            for (p, n) in pts.iter().zip(&nrm) {
                if n.dot(&p.coords) >= 0.0 {
                    continue; // faces away from the camera
                }
                let (x, y, z) = (p.x as f64, p.y as f64, p.z as f64);
                let (u, v) = ((cam.fx() * x / z + cam.cx()).round(), (cam.fy() * y / z + cam.cy()).round());
                if u < 0.0 || v < 0.0 || u >= w as f64 || v >= h as f64 {
                    continue;
                }
                let sz = depth[v as usize * w + u as usize];
                if !sz.is_finite() || (sz - z).abs() > 0.002 {
                    continue; // hidden
                }
                d.push(tree.nearest(p).unwrap().distance as f64);
            }
            if d.len() < 30 {
                continue;
            }
            let within = d.iter().filter(|&&x| x < 0.002).count() as f64 / d.len() as f64;
            let med = median(&mut d);
            eprintln!(
                "{} instance {}: {} samples, median {:.3} mm, {:.1} % within 2 mm",
                scene.name,
                inst.id,
                d.len(),
                med * 1e3,
                within * 100.0
            );
            assert!(med < 0.001, "{} instance {}: median {:.3} mm", scene.name, inst.id, med * 1e3);
            assert!(within > 0.9, "{} instance {}: {:.1} % within 2 mm", scene.name, inst.id, within * 100.0);
            checked += 1;
        }
    }
    assert!(checked >= 6, "only {checked} instances checked");
}

#[test]
fn default_invocation_makes_a_bracket_set() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let status = Command::new(env!("CARGO_BIN_EXE_focusreg"))
        .args(["synth", "--out"])
        .arg(&out)
        .env("RUST_LOG", "warn")
        .status()
        .expect("run focusreg");
    assert!(status.success());
    let set = BenchSet::open(&out).unwrap();
    assert_eq!(set.scenes.len(), 5);
    assert_eq!(set.models["bracket"].num_symmetries, Some(1));
    for s in &set.scenes {
        let gt = s.read_gt().unwrap();
        assert!((8..=20).contains(&gt.instances.len()), "{}: {}", s.name, gt.instances.len());
        assert_eq!(gt.camera.unwrap().k, [659.394581, 0.0, 320.0, 0.0, 659.394581, 240.0, 0.0, 0.0, 1.0]);
    }
    // Bad arguments fail cleanly.
    let bad = Command::new(env!("CARGO_BIN_EXE_focusreg"))
        .args(["synth", "--mesh", "builtin:teapot", "--out"])
        .arg(tmp.path().join("x"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown built-in"));
}
