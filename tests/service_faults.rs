//! Faults against the real binary: SIGKILL during an upload and during feature computation,
//! corrupted and truncated stored files, a full disk, and a worker that panics.
//!
//! The deterministic ones use the test-only fault hooks of `focusreg::service::faults`
//! (`FOCUSREG_TEST_FAULTS=1`): a preparation delay, so the kill lands while features are being
//! computed, and a model id prefix that panics on a worker.

mod common;

use std::io::Write;
use std::net::TcpStream;
use std::path::Path;
use std::time::Duration;

use common::*;
use focusreg::service::proto;
use focusreg::service::scene_input::pack_xyz_f32;
use tonic::Code;

/// A valid binary STL of about `bytes` bytes: the nut's triangles repeated.
fn big_stl(bytes: usize) -> Vec<u8> {
    let nut = builtin_stl("nut");
    let tris = &nut[84..];
    let copies = bytes / tris.len() + 1;
    let mut out = nut[..80].to_vec();
    out.extend_from_slice(&((tris.len() / 50 * copies) as u32).to_le_bytes());
    for _ in 0..copies {
        out.extend_from_slice(tris);
    }
    out
}

fn scene_xyz() -> Vec<u8> {
    let mesh = focusreg::synth::shapes::builtin("nut").unwrap();
    pack_xyz_f32(&focusreg::synth::scene::quick_scene(&mesh, 3, 11).scan.points)
}

fn model(addr: std::net::SocketAddr, id: &str) -> serde_json::Value {
    http_get(addr, &format!("/v1/models/{id}")).unwrap().json()
}

fn temp_files(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            if e.path().is_dir() {
                stack.push(e.path());
            } else if e.file_name().to_string_lossy().contains(".tmp-") {
                out.push(e.path().display().to_string());
            }
        }
    }
    out
}

const FAULTS: (&str, &str) = ("FOCUSREG_TEST_FAULTS", "1");
/// Registrations on one loaded CI core can take longer than the default 30 s deadline; these
/// tests are about faults, not deadlines.
const LONG_DEADLINE: [&str; 2] = ["--default-timeout-ms", "600000"];

/// SIGKILL while an upload's body is arriving, and while a new version's features are being
/// computed (held there by the test-only delay): after each restart the model is the complete
/// old version or the complete new one, never a broken one, and the interrupted preparation
/// is resumed.
#[test]
fn sigkill_during_upload_and_during_preparation_keeps_a_complete_version() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let xyz = scene_xyz();
    let nut = builtin_stl("nut");

    let mut a = Server::start_ready(&data, &[]);
    upload_ready(a.http, "part", &nut);
    // Kill in the middle of a 4 MB upload body (the new version was never complete).
    let big = big_stl(4 << 20);
    let mut s = TcpStream::connect(a.http).unwrap();
    write!(s, "PUT /v1/models/part HTTP/1.1\r\nHost: x\r\nContent-Length: {}\r\n\r\n", big.len()).unwrap();
    s.write_all(&big[..big.len() / 2]).unwrap();
    s.flush().unwrap();
    std::thread::sleep(Duration::from_millis(200));
    a.kill();
    drop(s);

    let delay = [FAULTS, ("FOCUSREG_TEST_PREPARE_DELAY_MS", "600000")];
    let mut b = Server::start_with_env(&data, &[], &delay);
    b.wait_ready();
    let v = model(b.http, "part");
    assert_eq!(
        (v["status"].as_str(), v["version"].as_u64(), &v["pending_version"]),
        (Some("ready"), Some(1), &serde_json::Value::Null),
        "after the kill during the upload: {v}"
    );
    // Version 2 of part and a first version of fresh: both held in preparation, then killed.
    http_upload(b.http, "part", &builtin_stl("tee"));
    http_upload(b.http, "fresh", &nut);
    poll(Duration::from_secs(30), "both preparations started", || {
        (b.logs().matches("test fault: delaying the preparation").count() >= 2).then_some(())
    });
    let v = model(b.http, "part");
    assert_eq!((v["version"].as_u64(), v["pending_version"].as_u64()), (Some(1), Some(2)), "{v}");
    b.kill();

    let c = Server::start_ready(&data, &LONG_DEADLINE);
    // Right after the restart: the old version serves (or the new one is done already).
    let v = model(c.http, "part");
    assert_eq!(v["status"], "ready", "{v}");
    assert!(v["version"] == 1 || v["version"] == 2, "{v}");
    let r = http_request(c.http, "POST", "/v1/models/part/register?encoding=xyz-f32", &[], &xyz).unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    // The interrupted preparations are resumed, to the complete new versions.
    let part = poll(READY_TIMEOUT, "part version 2", || {
        let v = model(c.http, "part");
        assert_ne!(v["status"], "failed", "{v}");
        (v["version"] == 2 && v["pending_version"].is_null()).then_some(v)
    });
    assert_eq!(
        part["num_faces"].as_u64(),
        Some(focusreg::synth::shapes::builtin("tee").unwrap().faces.len() as u64)
    );
    assert_eq!(wait_model_ready(c.http, "fresh")["version"], 1);
    assert!(temp_files(&data).is_empty(), "{:?}", temp_files(&data));
    assert!(!c.logs().contains("unusable"), "{}", c.logs());
}

/// A truncated features file and a corrupted source (its features gone, so it must be
/// prepared again) are detected by their checksums at start-up: those models are failed with
/// the reason, the server starts and serves the others, and a new upload replaces them.
#[test]
fn corrupted_and_truncated_stored_files_fail_their_model_not_the_server() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let nut = builtin_stl("nut");
    let mut a = Server::start_ready(&data, &[]);
    for id in ["truncated", "flipped", "intact"] {
        upload_ready(a.http, id, &nut);
    }
    a.sigterm();
    a.wait_exit(Duration::from_secs(25)).expect("exit");
    let features = data.join("models/truncated/1/features");
    let len = std::fs::metadata(&features).unwrap().len();
    std::fs::OpenOptions::new().write(true).open(&features).unwrap().set_len(len / 2).unwrap();
    let source = data.join("models/flipped/1/source");
    let mut bytes = std::fs::read(&source).unwrap();
    bytes[100] ^= 0x40;
    std::fs::write(&source, bytes).unwrap();
    std::fs::remove_file(data.join("models/flipped/1/features")).unwrap();
    std::fs::write(data.join("models/intact/1/.features.tmp-1-1"), b"leftover").unwrap();

    let b = Server::start_ready(&data, &LONG_DEADLINE);
    let t = model(b.http, "truncated");
    assert_eq!(t["status"], "failed", "{t}");
    assert!(t["error"].as_str().unwrap().contains("truncated"), "{t}");
    let f = model(b.http, "flipped");
    assert_eq!(f["status"], "failed", "{f}");
    assert!(f["error"].as_str().unwrap().contains("checksum"), "{f}");
    assert_eq!(model(b.http, "intact")["status"], "ready");
    let xyz = scene_xyz();
    let reg = |id: &str| {
        http_request(b.http, "POST", &format!("/v1/models/{id}/register?encoding=xyz-f32"), &[], &xyz)
            .unwrap()
    };
    let r = reg("truncated");
    assert_eq!((r.status, r.error_kind().as_str()), (409, "not_ready"));
    assert_eq!(reg("intact").status, 200);
    // The failure is recorded in the store, and a new upload repairs the model.
    let meta = std::fs::read_to_string(data.join("models/truncated/1/meta.json")).unwrap();
    assert!(meta.contains("failed"), "{meta}");
    http_upload(b.http, "truncated", &nut);
    let v = wait_model_ready(b.http, "truncated");
    assert_eq!(v["version"], 2);
    assert_eq!(reg("truncated").status, 200);
    assert!(temp_files(&data).is_empty(), "the leftover temporary file is swept at start-up");
}

/// A data directory on a 4 MiB tmpfs (needs root to mount; skipped with a notice otherwise):
/// an upload that does not fit fails with 500 and leaves nothing behind, a small one after it
/// succeeds.
#[test]
fn a_full_disk_fails_the_upload_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    let mnt = tmp.path().join("small-disk");
    std::fs::create_dir(&mnt).unwrap();
    let mounted = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=4m", "tmpfs"])
        .arg(&mnt)
        .output();
    match &mounted {
        Ok(o) if o.status.success() => {}
        other => {
            eprintln!(
                "SKIPPED a_full_disk_fails_the_upload_cleanly: cannot mount a tmpfs (needs root): {other:?}"
            );
            return;
        }
    }
    struct Unmount<'a>(&'a Path);
    impl Drop for Unmount<'_> {
        fn drop(&mut self) {
            let _ = std::process::Command::new("umount").arg("-l").arg(self.0).status();
        }
    }
    let _unmount = Unmount(&mnt);
    let data = mnt.join("data");
    let server = Server::start_ready(&data, &LONG_DEADLINE);
    let big = big_stl(6 << 20);
    let r = http_request(server.http, "PUT", "/v1/models/big", &[], &big).unwrap();
    assert_eq!((r.status, r.error_kind().as_str()), (500, "internal"), "{}", r.text());
    assert!(r.text().contains("No space left on device"), "{}", r.text());
    assert_eq!(http_get(server.http, "/v1/models/big").unwrap().status, 404);
    assert!(!data.join("models/big").exists(), "the failed upload left its directory");
    assert!(temp_files(&data).is_empty(), "{:?}", temp_files(&data));
    // The space is free again: a normal model fits and is served.
    upload_ready(server.http, "nut", &builtin_stl("nut"));
    let xyz = scene_xyz();
    let r = http_request(server.http, "POST", "/v1/models/nut/register?encoding=xyz-f32", &[], &xyz).unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
}

/// A registration whose worker job panics is answered INTERNAL / 500; the single worker goes on
/// and the registrations around it succeed.
#[test]
fn a_panicking_worker_answers_internal_and_the_others_continue() {
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start_with_env(
        &tmp.path().join("data"),
        &["--workers", "1", LONG_DEADLINE[0], LONG_DEADLINE[1]],
        &[FAULTS],
    );
    server.wait_ready();
    upload_ready(server.http, "nut", &builtin_stl("nut"));
    let xyz = scene_xyz();
    let addr = server.http;
    let register = |id: &str| {
        http_request(addr, "POST", &format!("/v1/models/{id}/register?encoding=xyz-f32"), &[], &xyz).unwrap()
    };
    std::thread::scope(|s| {
        let good: Vec<_> = (0..2).map(|_| s.spawn(|| register("nut"))).collect();
        let bad: Vec<_> = (0..3).map(|_| s.spawn(|| register("fault-panic-nut"))).collect();
        for h in bad {
            let r = h.join().unwrap();
            assert_eq!((r.status, r.error_kind().as_str()), (500, "internal"), "{}", r.text());
            assert!(r.text().contains("a worker failed"), "{}", r.text());
        }
        for h in good {
            let r = h.join().unwrap();
            assert_eq!(r.status, 200, "{}", r.text());
            assert!(!r.json()["instances"].as_array().unwrap().is_empty());
        }
    });
    let rt = runtime();
    rt.block_on(async {
        let mut c = server.client().await;
        let s = c.register(xyz_request("fault-panic-x", xyz.clone())).await.expect_err("panics");
        assert_eq!(s.code(), Code::Internal, "{s:?}");
        let r = c.register(xyz_request("nut", xyz.clone())).await.expect("the worker still serves");
        assert!(!r.into_inner().instances.is_empty());
        let listed = c.list_models(proto::ListModelsRequest {}).await.unwrap().into_inner();
        assert_eq!(listed.models.len(), 1);
    });
    let m = Metrics::scrape(addr);
    assert!(m.sum("focusreg_dropped_total", &[("reason", "panic")]) >= 4.0);
    assert_eq!(http_get(addr, "/readyz").unwrap().status, 200);
}

/// A panic inside an ONNX Runtime session call (the test-only `fault-ort-panic-` prefix arms
/// one for the registration's first network call) answers that request INTERNAL and loses no
/// session: with one session per graph (`--workers 1`), the registrations after it, more than
/// there are sessions, all run the network (the cascade) and succeed.
#[test]
fn a_panic_inside_a_network_call_gives_its_session_back() {
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start_with_env(
        &tmp.path().join("data"),
        &["--workers", "1", LONG_DEADLINE[0], LONG_DEADLINE[1]],
        &[FAULTS],
    );
    server.wait_ready();
    let nut = builtin_stl("nut");
    upload_ready(server.http, "nut", &nut);
    upload_ready(server.http, "fault-ort-panic-nut", &nut);
    let xyz = scene_xyz();
    let register = |id: &str| {
        http_request(server.http, "POST", &format!("/v1/models/{id}/register?encoding=xyz-f32"), &[], &xyz)
            .unwrap()
    };
    let r = register("fault-ort-panic-nut");
    assert_eq!((r.status, r.error_kind().as_str()), (500, "internal"), "{}", r.text());
    assert!(r.text().contains("ONNX Runtime session"), "{}", r.text());
    for k in 0..4 {
        let r = register("nut");
        assert_eq!(r.status, 200, "registration {k} after the panic: {}", r.text());
        assert_eq!(r.json()["method"], "cascade", "the network ran");
    }
    assert!(server.logs().contains("worker job panicked"), "{}", server.logs());
}
