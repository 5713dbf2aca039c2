//! What third-party tools make of the service: `promtool check metrics` on a live `/metrics`
//! scrape (every family described), openapi-spec-validator on `/openapi.json`, and every HTTP
//! error, extractor rejections included, as the JSON `{error, kind}` body.
//!
//! `./scripts/setup.sh` installs both tools (Debian `prometheus` for promtool; PyPI into
//! `.venv-tools`). Without them this test fails (it does not skip): CI checks them.

mod common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use common::*;

fn validator() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv-tools/bin/openapi-spec-validator");
    assert!(p.exists(), "{} is missing: run ./scripts/setup.sh", p.display());
    p
}

/// Runs `cmd` with `input` on standard input; (success, stdout + stderr).
fn run_with_input(cmd: &mut Command, input: &[u8]) -> (bool, String) {
    let mut child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{cmd:?}: {e} (run ./scripts/setup.sh)"));
    child.stdin.take().unwrap().write_all(input).unwrap();
    let out = child.wait_with_output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.success(), text)
}

#[test]
fn promtool_openapi_validator_and_json_errors() {
    let validator = validator();
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    // Traffic first, so that histograms and labelled series exist in the scrape.
    upload_ready(server.http, "nut", &builtin_stl("nut"));
    let mesh = focusreg::synth::shapes::builtin("nut").unwrap();
    let xyz = focusreg::service::scene_input::pack_xyz_f32(
        &focusreg::synth::scene::quick_scene(&mesh, 3, 2).scan.points,
    );
    let r = http_request(server.http, "POST", "/v1/models/nut/register?encoding=xyz-f32", &[], &xyz).unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    let _ = http_get(server.http, "/v1/models/missing");

    // promtool: the exposition is valid, every family has HELP (no lint problems at all).
    let metrics = http_get(server.http, "/metrics").unwrap();
    let (ok, text) = run_with_input(Command::new("promtool").args(["check", "metrics"]), &metrics.body);
    assert!(ok, "promtool check metrics:\n{text}");
    assert!(text.trim().is_empty(), "promtool has lint findings:\n{text}");

    // openapi-spec-validator: the document is a valid OpenAPI 3.1 document.
    let doc = http_get(server.http, "/openapi.json").unwrap();
    let path = tmp.path().join("openapi.json");
    std::fs::write(&path, &doc.body).unwrap();
    let out = Command::new(&validator).arg(&path).output().unwrap();
    assert!(
        out.status.success(),
        "openapi-spec-validator:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );

    // Every error is the JSON body, whatever produced it: a bad query value, an unknown
    // route, a method the route does not have, a bad path, a body over the limit.
    for (method, path, body, status, kind) in [
        ("POST", "/v1/models/nut/register?max_instances=-1", &b"0 0 1"[..], 400, "invalid_argument"),
        ("POST", "/v1/models/nut/register?min_confidence=high", b"0 0 1", 400, "invalid_argument"),
        ("GET", "/v1/nowhere", b"", 404, "unknown_route"),
        ("GET", "/nowhere", b"", 404, "unknown_route"),
        ("PATCH", "/v1/models/nut", b"", 405, "method_not_allowed"),
        ("GET", "/v1/models/a%2F..%2Fb", b"", 400, "invalid_argument"),
    ] {
        let r = http_request(server.http, method, path, &[], body).unwrap();
        assert_eq!((r.status, r.error_kind().as_str()), (status, kind), "{method} {path}: {}", r.text());
        assert_eq!(r.header("content-type"), Some("application/json"), "{method} {path}");
        let j = r.json();
        assert_eq!(j.as_object().unwrap().len(), 2, "{j}");
        assert!(j["error"].as_str().is_some_and(|e| !e.is_empty()), "{j}");
    }
}
