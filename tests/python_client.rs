//! The Python client (`clients/python`, installed into `.venv-client` by scripts/setup.sh) as a
//! cell controller would use it: its example uploads the model, waits until it is ready and
//! registers the scene as a file and as a numpy array, against a real server. Missing
//! `.venv-client` fails the test (it does not skip): the client is part of what CI checks.

mod common;

use std::path::Path;
use std::process::Command;

use common::*;

#[test]
fn the_python_example_uploads_and_registers_against_a_real_server() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = root.join(".venv-client/bin/python");
    assert!(
        python.exists(),
        "{} is missing: run ./scripts/setup.sh (installs clients/python)",
        python.display()
    );
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 21);
    let scene = set.scenes()[0].clone();
    let packed = tmp.path().join("scene.xyzf32");
    std::fs::write(&packed, set.scene_xyz(&scene)).unwrap();
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    let out = Command::new(&python)
        .arg(root.join("clients/python/examples/register_scene.py"))
        .args([
            "--server",
            &format!("127.0.0.1:{}", server.grpc.port()),
            "--model-id",
            "nut",
            "--sort",
            "height",
            "--camera-id",
            "cell1",
        ])
        .arg("--model-file")
        .arg(set.model_path())
        .arg("--scene")
        .arg(set.scene_path(&scene))
        .arg("--points")
        .arg(&packed)
        .output()
        .expect("run the example");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "example failed: {stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let lines: Vec<serde_json::Value> =
        stdout.lines().map(|l| serde_json::from_str(l).expect("JSON lines")).collect();
    assert_eq!(lines[0]["status"], "ready", "{}", lines[0]);
    assert_eq!(lines[0]["symmetries"], 11, "the nut's symmetries reach the client: {}", lines[0]);
    let instances = |source: &str| -> Vec<&serde_json::Value> {
        lines.iter().filter(|l| l["source"] == source && l.get("pose").is_some()).collect()
    };
    let (file, numpy, camera) = (instances("file"), instances("numpy"), instances("camera"));
    assert!(file.len() >= 2, "{} instances from the file", file.len());
    assert_eq!(file.len(), numpy.len(), "file and numpy array give different answers");
    assert_eq!(file.len(), camera.len(), "the named camera gives a different answer");
    assert!(file.iter().all(|l| l["model_id"] == "nut"), "instances name their model");
    let summary =
        |source: &str| lines.iter().find(|l| l["source"] == source && l.get("instances").is_some()).unwrap();
    assert_eq!(summary("camera")["camera"][0], "cell1", "the applied camera reaches the client");
    assert!(summary("file")["camera"].is_null());
    // The same scene each way: the same poses, highest first (camera frame: nearest first).
    for (a, b) in file.iter().zip(&numpy).chain(file.iter().zip(&camera)) {
        let (pa, pb) = (a["pose"].as_array().unwrap(), b["pose"].as_array().unwrap());
        assert_eq!(pa.len(), 16);
        let diff = pa
            .iter()
            .zip(pb)
            .map(|(x, y)| (x.as_f64().unwrap() - y.as_f64().unwrap()).abs())
            .fold(0.0, f64::max);
        assert!(diff < 1e-6, "file and numpy poses differ by {diff}");
    }
    let z: Vec<f64> = file.iter().map(|l| l["center"][2].as_f64().unwrap()).collect();
    assert!(z.windows(2).all(|w| w[0] <= w[1]), "not nearest first: {z:?}");
}
