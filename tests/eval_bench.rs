//! `focusreg::eval` on the dev bench set: ground truth scores perfectly, and on perturbed
//! predictions every per-scene number equals the reference scorer's (`evaluate.py`), bit for bit.
//!
//! The bench is `$FOCUSREG_BENCH` or `<crate>/../shared/bench`; without it the tests print a
//! notice and pass, unless `FOCUSREG_REQUIRE_BENCH=1`. The interpreter is `$FOCUSREG_PYTHON` or
//! `python3`; without one the comparison is skipped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use focusreg::dataset::BenchSet;
use focusreg::eval::{EvalOptions, EvalReport, Prediction, PredictionFile, Summation, evaluate_set};
use focusreg::geometry::transform::random_rotation;
use nalgebra::{Matrix3, Matrix4, Rotation3, Unit, Vector3};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;
use serde_json::json;

fn bench_root() -> Option<PathBuf> {
    let root = std::env::var_os("FOCUSREG_BENCH")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/bench"));
    if root.join("dev/models/models.json").is_file() {
        return Some(root);
    }
    assert!(
        std::env::var("FOCUSREG_REQUIRE_BENCH").as_deref() != Ok("1"),
        "FOCUSREG_REQUIRE_BENCH=1 but there is no bench set at {}",
        root.display()
    );
    eprintln!("notice: no bench set at {} (set FOCUSREG_BENCH); skipping", root.display());
    None
}

/// The Python interpreter and the summation its `sum()` uses, if there is one.
fn python() -> Option<(String, Summation)> {
    let exe = std::env::var("FOCUSREG_PYTHON").unwrap_or_else(|_| "python3".into());
    let out = Command::new(&exe).args(["-c", "import sys; print(*sys.version_info[:2])"]).output().ok()?;
    if !out.status.success() {
        return None;
    }
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let mut it = text.split_whitespace().map(|x| x.parse::<u32>().unwrap());
    let (major, minor) = (it.next()?, it.next()?);
    eprintln!("comparing with {exe} {major}.{minor}");
    Some((exe, Summation::for_python(major, minor)))
}

fn gt_predictions(set: &BenchSet, dir: &Path) {
    for entry in &set.scenes {
        let gt = entry.read_gt().unwrap();
        let instances = gt
            .instances
            .iter()
            .map(|g| Prediction {
                pose: g.pose.as_slice().try_into().unwrap(),
                confidence: g.visib_fract,
                center: Some([g.pose[3], g.pose[7], g.pose[11]]),
                inlier_ratio: None,
                extra: Default::default(),
            })
            .collect();
        PredictionFile { instances, ..Default::default() }
            .write(&PredictionFile::path_for(dir, &entry.name))
            .unwrap();
    }
}

#[test]
fn ground_truth_as_predictions_scores_one() {
    let Some(root) = bench_root() else { return };
    let set = BenchSet::open(&root.join("dev")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    gt_predictions(&set, dir.path());
    for summation in [Summation::Sequential, Summation::Compensated] {
        let rep = evaluate_set(&set, dir.path(), &EvalOptions { summation, ..Default::default() }).unwrap();
        assert_eq!(rep.scenes.len(), 40);
        assert_eq!((rep.overall.mr, rep.overall.mp, rep.overall.mf), (1.0, 1.0, 1.0));
        assert_eq!((rep.overall.failed, rep.overall.fp), (0, 0));
        assert_eq!(rep.overall.tp, rep.overall.targets);
        assert_eq!(rep.overall.tp + rep.overall.ignored, 442);
        // A pose against itself: RRE is not exactly 0 because 8-decimal rotations are not exactly
        // orthonormal and acos is steep at 1 (about 0.01 degrees).
        assert_eq!(rep.overall.mean_rte_m, Some(0.0));
        assert!(rep.overall.mean_rre_deg.unwrap() < 0.05, "{:?}", rep.overall.mean_rre_deg);
        assert_eq!(rep.per_object.len(), 8);
        assert!(rep.per_object.values().all(|s| s.mf == 1.0 && s.scenes == 5));
    }
    if let Some((py, summation)) = python() {
        let rep = evaluate_set(&set, dir.path(), &EvalOptions { summation, ..Default::default() }).unwrap();
        compare_with_python(&py, &root, dir.path(), &[], &rep);
    }
}

/// Row-major 16 numbers of a 4x4 matrix.
fn flat(m: &Matrix4<f64>) -> [f64; 16] {
    let mut o = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            o[r * 4 + c] = m[(r, c)];
        }
    }
    o
}

/// `pose` turned by up to `max_deg` about a random axis (camera frame) and moved by up to
/// `max_shift` metres.
fn perturb(rng: &mut ChaCha8Rng, pose: &Matrix4<f64>, max_deg: f64, max_shift: f64) -> Matrix4<f64> {
    let axis = Unit::new_normalize(Vector3::new(rng.random(), rng.random(), rng.random()).add_scalar(-0.5));
    let rot = Rotation3::from_axis_angle(&axis, rng.random_range(0.0..max_deg).to_radians());
    let dir = Unit::new_normalize(Vector3::new(rng.random(), rng.random(), rng.random()).add_scalar(-0.5));
    let mut out = *pose;
    let r: Matrix3<f64> = rot.matrix() * pose.fixed_view::<3, 3>(0, 0);
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    let t = pose.fixed_view::<3, 1>(0, 3) + dir.into_inner() * rng.random_range(0.0..max_shift);
    out.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
    out
}

/// Random predictions for every scene: dropped, noisy (around both thresholds), symmetric,
/// duplicated, false and shuffled; confidences with ties; some files in the other accepted
/// spellings (4x4 nested pose, string confidence, none). Returns the number of predictions.
fn perturbed_predictions(set: &BenchSet, dir: &Path, seed: u64, rte_voxels: f64, special: bool) -> usize {
    let mut total = 0;
    for (si, entry) in set.scenes.iter().enumerate() {
        let mut rng = ChaCha8Rng::seed_from_u64(seed * 1000 + si as u64);
        let gt = entry.read_gt().unwrap();
        let (_, model) = set.model_for(&entry.name, &gt).unwrap();
        let voxel = gt.voxel_size.unwrap_or(model.voxel_size);
        let rte_max = rte_voxels * voxel;
        let mut preds: Vec<([f64; 16], f64)> = Vec::new();
        let conf = |rng: &mut ChaCha8Rng| {
            if rng.random_bool(0.5) { f64::from(rng.random_range(1..=10u8)) / 10.0 } else { rng.random() }
        };
        for g in &gt.instances {
            if rng.random_bool(0.15) {
                continue;
            }
            let mut m = Matrix4::from_row_slice(&g.pose);
            if !model.symmetries.is_empty() && rng.random_bool(0.4) {
                let s = &model.symmetries[rng.random_range(0..model.symmetries.len())];
                m *= Matrix4::from_row_slice(s);
            }
            let u: f64 = rng.random();
            if u < 0.4 {
                m = perturb(&mut rng, &m, 22.0, 1.5 * rte_max);
            } else if u < 0.5 {
                // Exactly at the translation limit along an axis, or a hair beyond it.
                let k = rng.random_range(0..3);
                m[(k, 3)] += if rng.random_bool(0.5) { rte_max } else { rte_max * (1.0 + 1e-15) };
            }
            let c = conf(&mut rng);
            preds.push((flat(&m), c));
            if rng.random_bool(0.15) {
                let d = perturb(&mut rng, &m, 3.0, 0.5 * rte_max);
                let c2 = if rng.random_bool(0.5) { c } else { conf(&mut rng) };
                preds.push((flat(&d), c2));
            }
        }
        // False poses: random rotations near instances (sometimes close enough to hit, for the
        // symmetric objects) and anywhere.
        for _ in 0..rng.random_range(0..4) {
            let mut m = Matrix4::identity();
            m.fixed_view_mut::<3, 3>(0, 0).copy_from(random_rotation(&mut rng).to_rotation_matrix().matrix());
            let t = match gt.instances.get(rng.random_range(0..gt.instances.len().max(1))) {
                Some(g) if rng.random_bool(0.7) => Vector3::new(g.pose[3], g.pose[7], g.pose[11]),
                _ => Vector3::new(rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1), 0.5),
            };
            m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
            preds.push((flat(&perturb(&mut rng, &m, 5.0, rte_max)), conf(&mut rng)));
        }
        preds.shuffle(&mut rng);
        total += preds.len();

        let path = PredictionFile::path_for(dir, &entry.name);
        let style = si % 8;
        let mut items: Vec<serde_json::Value> = preds
            .iter()
            .map(|(p, c)| match style {
                // 4x4 nested pose.
                1 => json!({"pose": p.chunks(4).collect::<Vec<_>>(), "confidence": c}),
                // Confidence as a string, which Python's float() reads.
                2 => json!({"pose": p, "confidence": format!("{c:?}")}),
                // No confidence: all 0, file order decides.
                3 => json!({"pose": p, "extra": "x"}),
                _ => json!({"pose": p, "confidence": c, "inlier_ratio": 0.5}),
            })
            .collect();
        let mut text = None;
        if special {
            match si {
                // A NaN rotation entry makes Python's RRE 0 (min/max ignore NaN): a hit when the
                // translation is right. An infinite translation never hits. (As the strings
                // Python's float() reads: a NaN literal is not JSON, and focusreg fails the file.)
                4 | 12 if !gt.instances.is_empty() => {
                    let mut p: Vec<serde_json::Value> =
                        gt.instances[0].pose.iter().map(|&x| json!(x)).collect();
                    p[0] = json!("nan");
                    items.push(json!({"pose": p, "confidence": 0.99}));
                    let mut q = p.clone();
                    q[0] = json!(gt.instances[0].pose[0]);
                    q[7] = json!("inf");
                    items.push(json!({"pose": q, "confidence": 0.98}));
                }
                5 => text = Some("{\"instances\": [".to_string()),
                6 => continue, // no file at all
                7 => items
                    .push(json!({"pose": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0], "confidence": 1})),
                13 => items.push(
                    json!({"pose": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], "confidence": null}),
                ),
                14 => text = Some(r#"{"instances": [], "note": "empty"}"#.to_string()),
                15 => text = Some("[]".to_string()),
                _ => {}
            }
        }
        let text = text.unwrap_or_else(|| serde_json::to_string(&json!({"instances": items})).unwrap());
        std::fs::write(&path, text).unwrap();
    }
    total
}

/// Runs evaluate.py on the same predictions and asserts every number equals ours.
fn compare_with_python(py: &str, root: &Path, pred: &Path, flags: &[String], rep: &EvalReport) -> usize {
    let out_json = pred.join("python_scores.out");
    let status = Command::new(py)
        .arg(root.join("evaluate.py"))
        .arg("--set")
        .arg(root.join("dev"))
        .arg("--pred")
        .arg(pred)
        .arg("--json")
        .arg(&out_json)
        .args(flags)
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success(), "evaluate.py failed");
    let theirs: Value = serde_json::from_slice(&std::fs::read(&out_json).unwrap()).unwrap();
    let num = |v: Option<&Value>| v.and_then(Value::as_f64);
    for key in ["MR", "MP", "MF"] {
        let ours = rep.to_json()[key].as_f64();
        assert_eq!(ours.map(f64::to_bits), num(theirs.get(key)).map(f64::to_bits), "{key}: {ours:?}");
    }
    assert_eq!(num(theirs.get("failed")), Some(rep.overall.failed as f64));
    let Some(Value::Array(rows)) = theirs.get("scenes") else { panic!("no scenes in evaluate.py's JSON") };
    assert_eq!(rows.len(), rep.scenes.len());
    let by_name: BTreeMap<&str, &Value> = rows
        .iter()
        .map(|r| match r.get("scene") {
            Some(Value::String(s)) => (s.as_str(), r),
            _ => panic!("row without scene"),
        })
        .collect();
    for ours in &rep.scenes {
        let t = by_name[ours.scene.as_str()];
        let s = &ours.score;
        let ctx = &ours.scene;
        for (key, v) in [
            ("targets", s.targets),
            ("predictions", s.predictions),
            ("tp", s.tp),
            ("fp", s.fp),
            ("ignored", s.ignored),
        ] {
            assert_eq!(num(t.get(key)), Some(v as f64), "{ctx} {key}");
        }
        for (key, v) in [
            ("recall", Some(s.recall)),
            ("precision", Some(s.precision)),
            ("mean_rre_deg", s.mean_rre_deg),
            ("mean_rte_m", s.mean_rte_m),
        ] {
            let theirs = num(t.get(key));
            assert_eq!(
                v.map(f64::to_bits),
                theirs.map(f64::to_bits),
                "{ctx} {key}: ours {v:?}, evaluate.py {theirs:?}"
            );
        }
        assert_eq!(t.get("failed"), Some(&Value::Bool(ours.failed)), "{ctx} failed ({:?})", ours.error);
    }
    rep.scenes.len()
}

#[test]
fn perturbed_predictions_agree_with_evaluate_py() {
    let Some(root) = bench_root() else { return };
    let set = BenchSet::open(&root.join("dev")).unwrap();
    let py = python();
    if py.is_none() {
        eprintln!("notice: no python3; checking focusreg alone");
    }
    let summation = py.as_ref().map_or(Summation::Sequential, |p| p.1);
    let rounds = [
        (1, EvalOptions { summation, ..Default::default() }, true),
        (2, EvalOptions { min_visib: 0.5, rre_max_deg: 10.0, rte_voxels: 2.5, summation }, false),
        (3, EvalOptions { min_visib: 0.0, rre_max_deg: 20.0, rte_voxels: 6.0, summation }, true),
        (4, EvalOptions { summation, ..Default::default() }, false),
    ];
    let (mut scenes, mut predictions) = (0, 0);
    for (seed, opts, special) in rounds {
        let dir = tempfile::tempdir().unwrap();
        let n = perturbed_predictions(&set, dir.path(), seed, opts.rte_voxels, special);
        let rep = evaluate_set(&set, dir.path(), &opts).unwrap();
        // The perturbations must produce every kind of outcome, or the comparison proves little.
        let o = &rep.overall;
        assert!(o.tp > 100 && o.fp > 50 && o.mr < 1.0 && o.mp < 1.0, "{o:?}");
        assert!(o.ignored > 0 || opts.min_visib == 0.0, "{o:?}");
        assert_eq!(o.failed, if special { 5 } else { 0 }, "{rep}");
        if special {
            let nan_scene = &rep.scenes[4];
            assert!(!nan_scene.failed);
        }
        if let Some((exe, _)) = &py {
            let flags = [
                format!("--min-visib={}", opts.min_visib),
                format!("--rre={}", opts.rre_max_deg),
                format!("--rte-voxels={}", opts.rte_voxels),
            ];
            scenes += compare_with_python(exe, &root, dir.path(), &flags, &rep);
            predictions += n;
        }
    }
    eprintln!("agreement with evaluate.py: {scenes} scenes, {predictions} predictions");
}
