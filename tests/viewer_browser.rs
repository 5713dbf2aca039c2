//! The web viewer in a real browser: headless Chromium (Debian `chromium`, driven by
//! playwright-core from `tests/browser/`) loads `/ui` from a real server with API keys on, asks
//! for a key on its first refused call and keeps it for the tab, uploads a model and a scene
//! through the page, registers by clicking (one call, the scene coming back with the result),
//! and the page's instance list and pose agree with the HTTP API; the screenshot of the 3D view
//! must show the scene and the instances.
//!
//! `./scripts/setup.sh` installs Chromium and the Node package. Without them this test fails
//! (it does not skip): the viewer is part of what CI checks.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::*;
use focusreg::pipeline::overlay::instance_colour;

const CHROMIUM: &str = "/usr/bin/chromium";
/// The page's clear colour (`BACKGROUND` in `src/service/ui/app.js`).
const BACKGROUND: [u8; 3] = [0x1b, 0x1e, 0x23];

fn browser_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser")
}

/// Fails with what to do when the browser tooling is missing.
fn require_tooling() {
    assert!(
        Path::new(CHROMIUM).exists(),
        "{CHROMIUM} is missing: run ./scripts/setup.sh (installs the Debian packages chromium and chromium-driver)"
    );
    assert!(
        browser_dir().join("node_modules/playwright-core/package.json").exists(),
        "tests/browser/node_modules is missing: run ./scripts/setup.sh (npm ci in tests/browser)"
    );
    let node = Command::new("node").arg("--version").output();
    assert!(node.is_ok_and(|o| o.status.success()), "node is not on PATH (Node 18+ is needed)");
}

/// RGB pixels of a PNG.
fn decode_png(path: &Path) -> (u32, u32, Vec<[u8; 3]>) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).expect("open png")));
    let mut reader = decoder.read_info().expect("png header");
    let mut buf = vec![0; reader.output_buffer_size().expect("png size")];
    let info = reader.next_frame(&mut buf).expect("png frame");
    let channels = info.color_type.samples();
    assert_eq!(info.bit_depth, png::BitDepth::Eight, "8-bit screenshot expected");
    assert!(channels >= 3, "colour screenshot expected, got {:?}", info.color_type);
    let pixels =
        buf[..info.buffer_size()].chunks_exact(channels).map(|p| [p[0], p[1], p[2]]).collect::<Vec<_>>();
    (info.width, info.height, pixels)
}

fn near(a: [u8; 3], b: [u8; 3], tol: u8) -> bool {
    a.iter().zip(&b).all(|(x, y)| x.abs_diff(*y) <= tol)
}

#[test]
fn the_viewer_registers_a_scene_in_headless_chromium() {
    require_tooling();
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 5);
    let scene = set.scenes().remove(0);
    // A keyed server: the page must ask for the key and send it.
    const ADMIN: &str = "admin-viewer-0123456789";
    let server = Server::start_with_env(
        &tmp.path().join("data"),
        &[],
        &[("FOCUSREG_API_KEYS", &format!("admin:{ADMIN}"))],
    );
    server.wait_ready();
    let auth = format!("Bearer {ADMIN}");
    let headers = [("authorization", auth.as_str())];
    let r = http_request(server.http, "PUT", "/v1/models/nut", &headers, &set.model_bytes()).unwrap();
    assert_eq!(r.status, 202, "{}", r.text());
    poll(READY_TIMEOUT, "nut ready", || {
        let v = http_request(server.http, "GET", "/v1/models/nut", &headers, b"").unwrap().json();
        (v["status"] == "ready").then_some(())
    });
    // A named camera for the page's third registration: the identity pose, in metres.
    let cam = r#"{"pose": [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1], "units": "m"}"#;
    let r = http_request(server.http, "PUT", "/v1/cameras/cell-ui", &headers, cam.as_bytes()).unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    // What the API answers for the same scene (the pipeline is deterministic).
    let r = http_request(server.http, "POST", "/v1/models/nut/register", &headers, &set.scene_file(&scene))
        .unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    let expected = r.json();
    let expected = expected["instances"].as_array().unwrap();
    assert!(!expected.is_empty(), "the API found no instance in {scene}");

    let canvas = tmp.path().join("view.png");
    let out = Command::new("node")
        .arg(browser_dir().join("viewer.mjs"))
        .args(["--url", &format!("http://{}", server.http), "--model", "nut"])
        .arg("--scene")
        .arg(set.scene_path(&scene))
        .arg("--upload-file")
        .arg(set.model_path())
        .args(["--upload-id", "nut-ui", "--pick", "1", "--api-key", ADMIN])
        .arg("--canvas-png")
        .arg(&canvas)
        .output()
        .expect("run node");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the browser script failed ({}):\n{stderr}\n{}", out.status, server.logs());
    let stdout = String::from_utf8_lossy(&out.stdout);
    let page: serde_json::Value = serde_json::from_str(stdout.lines().last().expect("a JSON line"))
        .unwrap_or_else(|e| panic!("bad script output ({e}): {stdout}\n{stderr}"));
    eprintln!("page: {}", page["status"]);

    // The page lists what the API returns, and shows the clicked instance's pose.
    let listed = page["instances"].as_array().unwrap();
    assert_eq!(listed.len(), expected.len(), "{page}");
    for (l, e) in listed.iter().zip(expected) {
        let (c, want) = (l["confidence"].as_f64().unwrap(), e["confidence"].as_f64().unwrap());
        assert!((0.0..=1.0).contains(&c) && (c - want).abs() < 1e-9, "confidence {c} vs {want}");
    }
    let pick = page["pick"].as_u64().unwrap() as usize;
    let shown: Vec<f64> = page["pose"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let want: Vec<f64> =
        expected[pick]["pose"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    for (s, w) in shown.iter().zip(&want) {
        assert!((s - w).abs() < 1e-6, "pose shown {shown:?}\nvs API {want:?}");
    }
    assert!(page["timing"]["total"].as_f64().unwrap() > 0.0, "{page}");
    // The cell options of the form reach the server: with a camera pose the answer is in the
    // base frame, the same instances (the identity pose moves nothing).
    assert_eq!(page["frame"], "base", "{page}");
    assert_eq!(page["baseInstances"].as_u64(), Some(listed.len() as u64), "{page}");
    // And with the named camera instead of the pose: the same, in the camera's units.
    assert_eq!(
        (page["cameraFrame"].as_str(), page["cameraUnits"].as_str()),
        (Some("base"), Some("m")),
        "{page}"
    );
    assert_eq!(page["cameraInstances"].as_u64(), Some(listed.len() as u64), "{page}");
    assert!(page["errors"].as_array().unwrap().is_empty(), "page errors: {}", page["errors"]);
    assert_eq!(
        (page["askedForKey"].as_bool(), page["keyInStorage"].as_bool()),
        (Some(true), Some(true)),
        "{page}"
    );
    // The page's own upload went through the registry.
    let m = http_request(server.http, "GET", "/v1/models/nut-ui", &headers, b"").unwrap();
    assert_eq!(m.json()["status"], "ready", "{}", m.text());

    // The 3D view is not blank: the scene and the instances' colours are on the canvas.
    let (w, h, pixels) = decode_png(&canvas);
    assert!(w >= 400 && h >= 300, "canvas {w}x{h}");
    let drawn = pixels.iter().filter(|p| !near(**p, BACKGROUND, 2)).count();
    let share = drawn as f64 / pixels.len() as f64;
    let distinct: std::collections::BTreeSet<[u8; 3]> = pixels.iter().copied().collect();
    let instance_px: Vec<usize> = (0..expected.len())
        .map(|k| pixels.iter().filter(|p| near(**p, instance_colour(k), 3)).count())
        .collect();
    eprintln!(
        "canvas {w}x{h}: {:.1}% drawn, {} colours, instance pixels {instance_px:?}",
        100.0 * share,
        distinct.len()
    );
    assert!(share > 0.03, "only {:.2}% of the canvas differs from the background", 100.0 * share);
    assert!(distinct.len() >= 8, "only {} distinct colours", distinct.len());
    let seen = instance_px.iter().filter(|&&n| n >= 20).count();
    assert!(seen * 2 >= expected.len(), "instances visible in their colours: {instance_px:?}");
}
