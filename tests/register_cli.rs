//! `focusreg register` on one scene: the JSON result, and clear failures for bad input.

use std::path::Path;
use std::process::{Command, Output};

fn focusreg(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_focusreg"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("run focusreg")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn registers_a_scene_and_rejects_bad_input() {
    let tmp = tempfile::tempdir().unwrap();
    let set = tmp.path().join("set");
    let out = focusreg(&[
        "synth",
        "--mesh",
        "builtin:nut",
        "--scenes",
        "1",
        "--n-min",
        "5",
        "--n-max",
        "5",
        "--out",
        s(&set),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let model = set.join("models/nut.stl");
    let scene = set.join("scenes/nut_000/scene.ply");
    let result = tmp.path().join("result.json");

    let out = focusreg(&["register", "--model", s(&model), "--scene", s(&scene), "--out", s(&result)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&result).unwrap()).unwrap();
    let n = r["instances"].as_array().unwrap().len();
    assert!((3..=6).contains(&n), "{n} instances for 5 nuts");
    assert!(r["timing_ms"]["total"].as_f64().unwrap() > 0.0);

    // Standard output when --out is not given.
    let out = focusreg(&["register", "--model", s(&model), "--scene", s(&scene), "--max-instances", "2"]);
    assert!(out.status.success());
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["instances"].as_array().unwrap().len(), 2);

    // A scene with a NaN coordinate: a clear error naming the problem, exit code != 0.
    let nan = tmp.path().join("nan.xyz");
    std::fs::write(&nan, "0 0 0.5\n0.01 0 0.5\nnan 0 0.5\n").unwrap();
    let out = focusreg(&["register", "--model", s(&model), "--scene", s(&nan)]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("NaN") || err.contains("non-finite"), "{err}");
    assert!(err.contains("line 3"), "{err}");

    // A model file that is not a mesh, and a missing file.
    let out = focusreg(&["register", "--model", s(&scene), "--scene", s(&scene)]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("not a mesh"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = focusreg(&["register", "--model", s(&tmp.path().join("none.stl")), "--scene", s(&scene)]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("none.stl"));
}
