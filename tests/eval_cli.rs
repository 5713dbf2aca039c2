//! `focusreg eval` as a program: a small crafted set with hand-computed scores, the JSON it
//! writes, and clear failures (exit code != 0) for sets it cannot score.

use std::path::Path;
use std::process::{Command, Output};

use serde_json::{Value, json};

const I: [f64; 16] = [1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.];
/// Half turn about the model z axis: a symmetry of the crafted model.
const RZ180: [f64; 16] = [-1., 0., 0., 0., 0., -1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.];

fn at(x: f64) -> [f64; 16] {
    let mut p = I;
    p[3] = x;
    p[11] = 0.5;
    p
}

fn write(path: &Path, v: &Value) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, serde_json::to_string_pretty(v).unwrap()).unwrap();
}

fn gt(instances: Value) -> Value {
    json!({"model": "../../models/block.stl", "units": "m", "voxel_size": 0.001, "instances": instances})
}

/// Set: s1 with two targets and an ignored instance, s2 without instances, s3 with one target.
fn crafted_set(root: &Path) {
    write(
        &root.join("models/models.json"),
        &json!({"block": {"file": "block.stl", "diameter_m": 0.04, "voxel_size": 0.002, "symmetries": [I, RZ180]}}),
    );
    write(
        &root.join("scenes/s1/gt.json"),
        &gt(json!([
            {"id": 0, "pose": at(0.0), "visib_fract": 0.9},
            {"id": 1, "pose": at(0.05), "visib_fract": 0.8},
            {"id": 2, "pose": at(-0.05), "visib_fract": 0.1},
        ])),
    );
    write(&root.join("scenes/s2/gt.json"), &gt(json!([])));
    write(&root.join("scenes/s3/gt.json"), &gt(json!([{"id": 0, "pose": at(0.0)}])));
}

fn focusreg(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_focusreg")).args(args).output().unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn scores_a_crafted_set() {
    let dir = tempfile::tempdir().unwrap();
    let (set, pred) = (dir.path().join("set"), dir.path().join("pred"));
    crafted_set(&set);
    let b = arith_mul(&at(0.05), &RZ180);
    write(
        &pred.join("s1.json"),
        &json!({"instances": [
            {"pose": at(0.0), "confidence": 0.9},
            {"pose": at(0.0005), "confidence": 0.8},                 // duplicate: FP
            {"pose": b, "confidence": 0.7},                         // symmetric variant of id 1: TP
            {"pose": at(-0.05), "confidence": 0.6},                 // ignored instance
            {"pose": at(0.2), "confidence": 0.95},                  // nothing there: FP
        ]}),
    );
    // s2: no file (failed, but without targets both scores are 1); s3: malformed (failed).
    std::fs::create_dir_all(&pred).unwrap();
    std::fs::write(pred.join("s3.json"), "{\"instances\": [").unwrap();
    let out_json = dir.path().join("scores.json");
    let out = focusreg(&["eval", "--set", s(&set), "--pred", s(&pred), "--json", s(&out_json)]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("failed scenes: 2"), "{stdout}");
    assert!(stdout.lines().any(|l| l.starts_with("block")), "{stdout}");

    let j: Value = serde_json::from_str(&std::fs::read_to_string(&out_json).unwrap()).unwrap();
    let mr = (1.0 + 1.0 + 0.0) / 3.0;
    let mp = (0.5 + 1.0 + 0.0) / 3.0;
    assert_eq!(j["MR"].as_f64(), Some(mr));
    assert_eq!(j["MP"].as_f64(), Some(mp));
    assert_eq!(j["MF"].as_f64(), Some(2.0 * mr * mp / (mr + mp)));
    assert_eq!(j["failed"], 2);
    let s1 = &j["scenes"][0];
    assert_eq!(s1["scene"], "s1");
    assert_eq!(
        [&s1["targets"], &s1["predictions"], &s1["tp"], &s1["fp"], &s1["ignored"]],
        [&json!(2), &json!(5), &json!(2), &json!(2), &json!(1)]
    );
    assert_eq!((s1["recall"].as_f64(), s1["precision"].as_f64()), (Some(1.0), Some(0.5)));
    assert_eq!(s1["mean_rte_m"].as_f64(), Some(0.0));
    assert_eq!(s1["failed"], false);
    let s2 = &j["scenes"][1];
    assert_eq!(
        (&s2["failed"], s2["recall"].as_f64(), s2["precision"].as_f64()),
        (&json!(true), Some(1.0), Some(1.0))
    );
    let s3 = &j["scenes"][2];
    assert_eq!(
        (&s3["failed"], s3["recall"].as_f64(), s3["precision"].as_f64()),
        (&json!(true), Some(0.0), Some(0.0))
    );
    assert!(s3["mean_rre_deg"].is_null());
    assert!(j["errors"]["s3"].as_str().unwrap().contains("invalid JSON"), "{}", j["errors"]);
    let block = &j["per_object"]["block"];
    assert_eq!(
        (&block["scenes"], &block["tp"], &block["fp"], &block["targets"]),
        (&json!(3), &json!(2), &json!(2), &json!(3))
    );
    assert_eq!(j["options"]["rre_max_deg"].as_f64(), Some(15.0));

    // Options reach the scorer: with --min-visib 0.05 the ignored instance becomes a target.
    let out = focusreg(&[
        "eval",
        "--set",
        s(&set),
        "--pred",
        s(&pred),
        "--json",
        s(&out_json),
        "--min-visib",
        "0.05",
    ]);
    assert!(out.status.success());
    let j: Value = serde_json::from_str(&std::fs::read_to_string(&out_json).unwrap()).unwrap();
    let s1 = &j["scenes"][0];
    assert_eq!(
        [&s1["targets"], &s1["tp"], &s1["fp"], &s1["ignored"]],
        [&json!(3), &json!(3), &json!(2), &json!(0)]
    );
    assert_eq!(s1["precision"].as_f64(), Some(0.6));

    // The reference scorer, where there is one, agrees.
    let bench = std::env::var_os("FOCUSREG_BENCH")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/bench"));
    let python = std::env::var("FOCUSREG_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = bench.join("evaluate.py");
    let py_json = dir.path().join("py.json");
    let run = Command::new(&python)
        .arg(&script)
        .args(["--set", s(&set), "--pred", s(&pred), "--json", s(&py_json)])
        .output();
    match run {
        Ok(out) if script.is_file() => {
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            let p: Value = serde_json::from_str(&std::fs::read_to_string(&py_json).unwrap()).unwrap();
            assert_eq!((p["MR"].as_f64(), p["MP"].as_f64(), &p["failed"]), (Some(mr), Some(mp), &json!(2)));
            assert_eq!(p["scenes"][0]["tp"], 2);
            assert_eq!(p["scenes"][0]["ignored"], 1);
        }
        _ => eprintln!("notice: no {python} or no {}; not compared", script.display()),
    }
}

fn arith_mul(a: &[f64; 16], b: &[f64; 16]) -> [f64; 16] {
    let mut o = [0.0; 16];
    for i in 0..4 {
        for j in 0..4 {
            o[i * 4 + j] = (0..4).map(|k| a[i * 4 + k] * b[k * 4 + j]).sum();
        }
    }
    o
}

#[test]
fn unusable_sets_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let pred = dir.path().join("pred");
    std::fs::create_dir_all(&pred).unwrap();
    let fails = |set: &Path, pred: &Path, needle: &str| {
        let out = focusreg(&["eval", "--set", s(set), "--pred", s(pred)]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "should fail: {needle}");
        assert!(err.contains(needle), "expected '{needle}' in: {err}");
    };
    // No models.json.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(empty.join("scenes/a")).unwrap();
    fails(&empty, &pred, "models.json");
    // Models but no scenes.
    let noscenes = dir.path().join("noscenes");
    write(&noscenes.join("models/models.json"), &json!({}));
    std::fs::create_dir_all(noscenes.join("scenes")).unwrap();
    fails(&noscenes, &pred, "no scenes");
    // A blind copy: gt.json without instances.
    let blind = dir.path().join("blind");
    crafted_set(&blind);
    write(&blind.join("scenes/s1/gt.json"), &json!({"model": "../../models/block.stl", "voxel_size": 0.001}));
    fails(&blind, &pred, "no \"instances\"");
    // A scene whose model is not in models.json.
    let unknown = dir.path().join("unknown");
    crafted_set(&unknown);
    write(&unknown.join("scenes/s2/gt.json"), &json!({"model": "../../models/other.stl", "instances": []}));
    fails(&unknown, &pred, "not in models.json");
    // No prediction folder.
    let good = dir.path().join("good");
    crafted_set(&good);
    fails(&good, &dir.path().join("missing"), "prediction folder");
}
