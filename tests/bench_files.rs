//! Loads every bench scene and model with the `cloud` readers and checks the counts the bench
//! metadata records: `gt.json` `scene.num_points` per scene, `models.json` `num_faces` per STL.
//!
//! The bench root is `$FOCUSREG_BENCH` or `<crate>/../shared/bench`; it holds sets (`dev`,
//! `scale`, ...) or is a set itself. Without it the test says so and passes, unless
//! `FOCUSREG_REQUIRE_BENCH=1`.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use focusreg::cloud::{Format, ReadOptions, read_bytes, read_cloud, read_mesh};
use focusreg::dataset::BenchSet;

fn bench_root() -> PathBuf {
    match std::env::var_os("FOCUSREG_BENCH") {
        Some(p) => PathBuf::from(p),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/bench"),
    }
}

/// The set folders under the root: those with `models/models.json`.
fn sets(root: &Path) -> Vec<PathBuf> {
    if root.join("models/models.json").is_file() {
        return vec![root.to_path_buf()];
    }
    let mut sets: Vec<PathBuf> = std::fs::read_dir(root)
        .map(|rd| rd.filter_map(|e| e.ok()).map(|e| e.path()).collect())
        .unwrap_or_default();
    sets.retain(|p| p.join("models/models.json").is_file());
    sets.sort();
    sets
}

#[test]
fn every_bench_scene_and_model_loads_with_the_recorded_counts() {
    let root = bench_root();
    let sets = sets(&root);
    if sets.is_empty() {
        let msg = format!("no bench sets under {} (set FOCUSREG_BENCH)", root.display());
        if std::env::var("FOCUSREG_REQUIRE_BENCH").as_deref() == Ok("1") {
            panic!("{msg}, and FOCUSREG_REQUIRE_BENCH=1");
        }
        eprintln!("NOTICE: skipping the bench-file test: {msg}");
        return;
    }
    let opts = ReadOptions::default();
    let (mut scenes, mut models) = (0, 0);
    let mut slowest = (Duration::ZERO, String::new());
    for set_dir in &sets {
        let set = BenchSet::open(set_dir).unwrap_or_else(|e| panic!("{}: {e}", set_dir.display()));
        for scene in &set.scenes {
            let gt = scene.read_gt().unwrap();
            let expected = gt
                .scene
                .as_ref()
                .and_then(|s| s.get("num_points"))
                .and_then(|n| n.as_u64())
                .unwrap_or_else(|| panic!("{}: gt.json has no scene.num_points", scene.dir.display()));
            let t = Instant::now();
            let cloud = read_cloud(&scene.cloud_path(), &opts)
                .unwrap_or_else(|e| panic!("{}: {e}", scene.cloud_path().display()));
            let took = t.elapsed();
            if took > slowest.0 {
                slowest = (took, format!("{} ({} points)", scene.cloud_path().display(), cloud.len()));
            }
            assert_eq!(cloud.len() as u64, expected, "{}", scene.cloud_path().display());
            if scenes == 0 {
                // Parse time alone (file already in memory), best of a few runs.
                let bytes = std::fs::read(scene.cloud_path()).unwrap();
                let best = (0..5)
                    .map(|_| {
                        let t = Instant::now();
                        let n = read_bytes(&bytes, Some(Format::Ply), &opts).unwrap().num_points();
                        assert_eq!(n, cloud.len());
                        t.elapsed()
                    })
                    .min()
                    .unwrap_or_default();
                eprintln!("parsing {} ({} points) from memory: {best:?}", scene.name, cloud.len());
            }
            assert!(cloud.normals.is_none());
            assert!(cloud.points.iter().all(|p| p.z > 0.0), "{}: points behind the camera", scene.name);
            scenes += 1;
        }
        // Every STL in models/, and the face count of each one models.json lists.
        let mut stls: Vec<PathBuf> = std::fs::read_dir(set_dir.join("models"))
            .unwrap()
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("stl")))
            .collect();
        stls.sort();
        for path in &stls {
            let mesh = read_mesh(path, &opts).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(!mesh.faces.is_empty(), "{}", path.display());
            let name = path.file_name().unwrap().to_string_lossy();
            if let Some(info) = set.models.values().find(|m| m.file == name) {
                let faces = info.extra.get("num_faces").and_then(|n| n.as_u64());
                let faces =
                    faces.unwrap_or_else(|| panic!("{}: models.json has no num_faces", path.display()));
                assert_eq!(mesh.faces.len() as u64, faces, "{}", path.display());
                if let Some(v) = info.extra.get("num_vertices").and_then(|n| n.as_u64()) {
                    assert_eq!(mesh.vertices.len() as u64, v, "{}: merged vertices", path.display());
                }
            }
            models += 1;
        }
    }
    eprintln!(
        "bench files: {scenes} scenes and {models} models from {} set(s); slowest scene read {:?}: {}",
        sets.len(),
        slowest.0,
        slowest.1
    );
    assert!(scenes > 0 && models > 0);
}
