//! The model registry through the service: uploads, status, listing, re-uploads, deletion,
//! conflicts while a version is being prepared, and the registry surviving a restart and a
//! crash of the process.

mod common;

use std::time::{Duration, Instant};

use common::*;
use focusreg::dataset::{BenchSet, read_json};
use focusreg::service::proto;
use tonic::Code;

/// Face count of a binary STL (the u32 after its 80-byte header).
fn stl_faces(bytes: &[u8]) -> u64 {
    u32::from_le_bytes(bytes[80..84].try_into().unwrap()) as u64
}

#[test]
fn upload_status_list_reupload_and_delete() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 1);
    let stl = set.model_bytes();
    let faces = stl_faces(&stl);
    let truth: serde_json::Value = read_json(&set.root.join("models/models.json")).unwrap();
    let truth_diameter = truth["nut"]["diameter_m"].as_f64().unwrap();
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    let addr = server.http;

    // Accepted at once, prepared in the background.
    let t0 = Instant::now();
    let v = http_upload(addr, "nut", &stl);
    assert_eq!(v["id"], "nut");
    assert_eq!(v["version"], 1);
    assert!(matches!(v["status"].as_str(), Some("pending" | "ready")), "{v}");
    assert_eq!(v["num_faces"].as_u64(), Some(faces));
    assert_eq!(v["source_format"], "stl");
    let ready = wait_model_ready(addr, "nut");
    eprintln!("nut prepared in {:?}", t0.elapsed());
    assert_eq!(ready["version"], 1);
    assert_eq!(ready["num_faces"].as_u64(), Some(faces));
    assert!(ready["num_vertices"].as_u64().unwrap() > 0);
    assert!(ready["num_samples"].as_u64().unwrap() > 0);
    assert_eq!(ready["feature_version"].as_u64(), Some(focusreg::model::FEATURE_VERSION as u64));
    let diameter = ready["diameter_m"].as_f64().unwrap();
    assert!((diameter - truth_diameter).abs() < 1e-5, "diameter {diameter} vs models.json {truth_diameter}");
    let voxel = ready["voxel_size_m"].as_f64().unwrap();
    assert!(voxel > 0.0 && voxel < diameter);
    assert!(ready.get("error").is_none() && ready.get("pending_version").is_none(), "{ready}");
    // RFC 3339 UTC, e.g. 2026-01-31T12:00:00Z.
    let created = ready["created"].as_str().unwrap();
    assert!(created.len() >= 20 && created.ends_with('Z') && created.as_bytes()[10] == b'T', "{created}");
    assert_eq!(created, v["created"].as_str().unwrap());

    let list = http_get(addr, "/v1/models").unwrap();
    assert_eq!(list.status, 200);
    let models = list.json()["models"].as_array().unwrap().clone();
    assert_eq!(models.len(), 1);
    assert_eq!(models[0], ready, "the list shows the same view as GET");

    // The gRPC view agrees.
    let rt = runtime();
    rt.block_on(async {
        let mut c = server.client().await;
        let info = c.get_model(proto::GetModelRequest { id: "nut".into() }).await.unwrap().into_inner();
        assert_eq!(info.status, proto::ModelStatus::Ready as i32);
        assert_eq!(info.version, 1);
        assert_eq!(info.num_faces, faces);
        assert_eq!(info.diameter_m, diameter);
        assert_eq!(info.created, created);
        assert_eq!(info.feature_version, focusreg::model::FEATURE_VERSION);
        let all = c.list_models(proto::ListModelsRequest {}).await.unwrap().into_inner().models;
        assert_eq!(all, vec![info]);
    });

    // A re-upload (over gRPC this time) is version 2; version 1 serves until it is ready.
    rt.block_on(async {
        let mut c = server.client().await;
        let info =
            c.upload_model(tokio_stream::iter(upload_chunks("nut", &stl, 4096))).await.unwrap().into_inner();
        if info.status == proto::ModelStatus::Ready as i32 && info.version == 1 {
            assert_eq!(info.pending_version, Some(2), "{info:?}");
        }
    });
    let v2 = poll(READY_TIMEOUT, "version 2 served", || {
        let v = http_get(addr, "/v1/models/nut").unwrap().json();
        assert_eq!(v["status"], "ready", "the served version stays ready: {v}");
        (v["version"] == 2).then_some(v)
    });
    assert!(v2.get("pending_version").is_none(), "{v2}");

    // Delete: gone from the list and from the data directory.
    let r = http_request(addr, "DELETE", "/v1/models/nut", &[], &[]).unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["deleted"], true);
    assert_eq!(http_get(addr, "/v1/models/nut").unwrap().status, 404);
    assert_eq!(http_get(addr, "/v1/models").unwrap().json()["models"].as_array().unwrap().len(), 0);
    assert!(!server.data_dir.join("models/nut").exists(), "deleted model left files behind");
}

/// While a version is being prepared, a second upload of the same id is 409 / ALREADY_EXISTS
/// and registering against it is 409 / FAILED_PRECONDITION (`not_ready`).
///
/// Preparing the nut takes a fraction of a second, so the calls race with it. The check is made
/// reliable by reading the status *after* the calls: preparation only ever goes pending ->
/// ready, so if the model is still pending then, every call was made while it was pending.
/// A round where preparation won the race is retried under a new id.
#[test]
fn calls_while_a_version_is_pending_conflict() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 2);
    let stl = set.model_bytes();
    // A small scene keeps the calls quick (the model's state is checked before the scene).
    let scene = b"0 0 0.5\n0.001 0 0.5\n0 0.001 0.5\n".to_vec();
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    let addr = server.http;
    let rt = runtime();
    let mut c = rt.block_on(server.client());
    let mut checked = false;
    for round in 0..8 {
        let id = format!("pending-{round}");
        let first = http_request(addr, "PUT", &format!("/v1/models/{id}"), &[], &stl).unwrap();
        assert_eq!(first.status, 202, "{}", first.text());
        let again = http_request(addr, "PUT", &format!("/v1/models/{id}"), &[], &stl).unwrap();
        let (grpc_again, grpc_register) = rt.block_on(async {
            let a = c.upload_model(tokio_stream::iter(upload_chunks(&id, &stl, 4096))).await;
            let r = c
                .register(proto::RegisterRequest {
                    model_id: id.clone(),
                    scene: Some(proto::register_request::Scene::File(scene.clone().into())),
                    ..Default::default()
                })
                .await;
            (a, r)
        });
        let register = http_request(addr, "POST", &format!("/v1/models/{id}/register"), &[], &scene).unwrap();
        let after = http_get(addr, &format!("/v1/models/{id}")).unwrap().json();
        if after["status"] != "pending" {
            eprintln!("round {round}: preparation finished during the calls, again");
            continue;
        }
        assert_eq!(again.status, 409, "{}", again.text());
        assert_eq!(again.error_kind(), "already_exists");
        assert_eq!(grpc_again.expect_err("second gRPC upload").code(), Code::AlreadyExists);
        assert_eq!(register.status, 409, "{}", register.text());
        assert_eq!(register.error_kind(), "not_ready");
        assert_eq!(grpc_register.expect_err("register while pending").code(), Code::FailedPrecondition);
        assert_eq!(after["version"], 1, "no second version was stored: {after}");
        checked = true;
        break;
    }
    assert!(checked, "preparation always finished before the calls: the conflicts were never observed");
}

/// The registry is on disk: after a graceful stop (SIGTERM) and after a crash (SIGKILL), a new
/// process on the same data directory serves the same versions and gives the same poses.
#[test]
fn registry_survives_sigterm_and_sigkill() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 4);
    let scene = set.scenes()[0].clone();
    let data = tmp.path().join("data");
    let stl = set.model_bytes();
    let rt = runtime();

    let register = |s: &Server| {
        rt.block_on(async {
            let mut c = s.client().await;
            let r =
                c.register(xyz_request("nut", set.scene_xyz(&scene))).await.expect("register").into_inner();
            (r.model_version, grpc_to_predictions(&r))
        })
    };

    let mut first = Server::start_ready(&data, &["--drain-timeout-s", "20"]);
    upload_ready(first.http, "nut", &stl);
    // A second version, so that "the same version" is not just "version 1".
    http_upload(first.http, "nut", &stl);
    let v2 = poll(READY_TIMEOUT, "version 2", || {
        let v = http_get(first.http, "/v1/models/nut").unwrap().json();
        (v["version"] == 2).then_some(v)
    });
    let (version, before) = register(&first);
    assert_eq!(version, 2);
    assert!(!before.instances.is_empty());

    // Graceful stop: exit 0, well within the drain bound.
    let t0 = Instant::now();
    first.sigterm();
    let status =
        first.wait_exit(Duration::from_secs(25)).expect("no exit within the drain bound after SIGTERM");
    assert!(status.success(), "exit status after SIGTERM: {status}");
    assert!(t0.elapsed() < Duration::from_secs(20), "idle server took {:?} to stop", t0.elapsed());
    // Nothing half-written is left in the data directory after a clean stop.
    let leftovers: Vec<_> = walk(&data)
        .into_iter()
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().contains(".tmp")))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");

    let mut second = Server::start_ready(&data, &[]);
    let after = http_get(second.http, "/v1/models/nut").unwrap().json();
    assert_eq!(after, v2, "the model comes back as it was");
    assert_eq!(http_get(second.http, "/v1/models").unwrap().json()["models"].as_array().unwrap().len(), 1);
    let (version, again) = register(&second);
    assert_eq!(version, 2);
    assert_same_result(&before, &again, 1e-6, "after a restart");

    // A crash while another model is being prepared: both are there after the restart, the
    // interrupted one prepared again.
    http_upload(second.http, "other", &stl);
    second.kill();
    let third = Server::start_ready(&data, &[]);
    assert_eq!(http_get(third.http, "/v1/models/nut").unwrap().json(), v2);
    let other = wait_model_ready(third.http, "other");
    assert_eq!(other["version"], 1);
    let (_, once_more) = register(&third);
    assert_same_result(&before, &once_more, 1e-6, "after a crash");
    // The set is still a valid bench set (the service never writes into it).
    BenchSet::open(&set.root).unwrap();
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p.clone());
            }
            out.push(p);
        }
    }
    out
}
