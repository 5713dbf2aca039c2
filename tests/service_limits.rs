//! The limits `tests/service_errors.rs` does not already drive, against the real binary: scene
//! points, model vertices and faces, models in the registry, and the queue length. Each
//! refusal is the documented one (413 / RESOURCE_EXHAUSTED `too_large`, 429 / `overloaded`
//! with Retry-After) and the server goes on serving what fits.

mod common;

use common::*;
use focusreg::cloud::{PlyEncoding, PointCloud, write};
use focusreg::service::proto;
use focusreg::service::scene_input::pack_xyz_f32;
use focusreg::synth::shapes::builtin;
use nalgebra::Point3;
use tonic::Code;

#[test]
fn scene_points_model_size_and_registry_size_are_bounded() {
    let tmp = tempfile::tempdir().unwrap();
    let nut_faces = builtin("nut").unwrap().faces.len();
    assert!(builtin("box").unwrap().faces.len() < nut_faces);
    let faces_limit = (nut_faces - 1).to_string();
    let server = Server::start_ready(
        &tmp.path().join("data"),
        &[
            "--max-scene-points",
            "500",
            "--max-model-faces",
            &faces_limit,
            "--max-model-vertices",
            "10000",
            "--max-models",
            "1",
        ],
    );
    let addr = server.http;
    let too_large = |r: &HttpResponse, what: &str| {
        assert_eq!((r.status, r.error_kind().as_str()), (413, "too_large"), "{what}: {}", r.text());
    };
    // A mesh with one face too many, and a point cloud model with too many vertices.
    let r = http_request(addr, "PUT", "/v1/models/nut", &[], &builtin_stl("nut")).unwrap();
    too_large(&r, "faces");
    assert!(r.text().contains("faces"), "{}", r.text());
    let cloud = PointCloud::new((0..10_001).map(|i| Point3::new(i as f32 * 1e-4, 0.0, 0.0)).collect());
    let mut xyz = Vec::new();
    write::xyz(&mut xyz, &cloud).unwrap();
    too_large(&http_request(addr, "PUT", "/v1/models/cloud", &[], &xyz).unwrap(), "vertices");
    // The registry holds one model: the second id is refused, a new version of the first is not.
    upload_ready(addr, "box", &builtin_stl("box"));
    let r = http_request(addr, "PUT", "/v1/models/other", &[], &builtin_stl("box")).unwrap();
    too_large(&r, "models");
    assert!(r.text().contains("models in the registry"), "{}", r.text());
    http_upload(addr, "box", &builtin_stl("box"));
    let v = poll(READY_TIMEOUT, "box v2", || {
        let v = http_get(addr, "/v1/models/box").unwrap().json();
        (v["version"] == 2).then_some(v)
    });
    assert_eq!(v["status"], "ready");
    // Scenes of 501 points, packed and as a PLY file; 500 are accepted.
    let pts: Vec<Point3<f32>> =
        (0..501).map(|i| Point3::new((i % 30) as f32 * 0.003, (i / 30) as f32 * 0.003, 0.7)).collect();
    let post = |body: &[u8], enc: &str| {
        http_request(addr, "POST", &format!("/v1/models/box/register?encoding={enc}"), &[], body).unwrap()
    };
    too_large(&post(&pack_xyz_f32(&pts), "xyz-f32"), "501 packed points");
    let mut ply = Vec::new();
    write::ply_cloud(&mut ply, &PointCloud::new(pts.clone()), PlyEncoding::BinaryLittleEndian).unwrap();
    too_large(&post(&ply, "file"), "501-point PLY");
    let r = post(&pack_xyz_f32(&pts[..500]), "xyz-f32");
    assert_ne!(r.status, 413, "500 points are within the limit: {}", r.text());

    let rt = runtime();
    rt.block_on(async {
        let mut c = server.client().await;
        let s = c.register(xyz_request("box", pack_xyz_f32(&pts))).await.expect_err("501 points");
        assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}");
        let s = c
            .upload_model(tokio_stream::iter(upload_chunks("third", &builtin_stl("box"), 4096)))
            .await
            .expect_err("registry full");
        assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}");
        let s = c
            .upload_model(tokio_stream::iter(upload_chunks("box", &builtin_stl("nut"), 4096)))
            .await
            .expect_err("faces");
        assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}");
        assert_eq!(c.list_models(proto::ListModelsRequest {}).await.unwrap().into_inner().models.len(), 1);
    });
    let m = Metrics::scrape(addr);
    assert!(m.sum("focusreg_errors_total", &[("kind", "too_large")]) >= 8.0);
}

/// A short queue (128; the warm-up fans out more than 48 proposals at once, fewer than 128) on one worker: a burst beyond it
/// is refused with 429 + Retry-After (the
/// queue's reason in the body), the admitted requests all succeed, and the server serves
/// normally once the burst is over.
#[test]
fn a_burst_beyond_the_queue_length_is_refused_with_429() {
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start_ready(
        &tmp.path().join("data"),
        &[
            "--max-queue-len",
            "128",
            "--workers",
            "1",
            "--max-concurrent-requests",
            "256",
            "--default-timeout-ms",
            "600000",
        ],
    );
    let addr = server.http;
    upload_ready(addr, "nut", &builtin_stl("nut"));
    // A cheap scene (a bare 0.4 m floor, no part): the test is about admission, not matching.
    let floor: Vec<Point3<f32>> = (0..200 * 200)
        .map(|i| Point3::new((i % 200) as f32 * 0.002, (i / 200) as f32 * 0.002, 0.8))
        .collect();
    let xyz = pack_xyz_f32(&floor);
    let post = || http_request(addr, "POST", "/v1/models/nut/register?encoding=xyz-f32", &[], &xyz).unwrap();
    let answers: Vec<HttpResponse> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..160).map(|_| s.spawn(post)).collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let refused: Vec<&HttpResponse> = answers.iter().filter(|r| r.status == 429).collect();
    assert!(!refused.is_empty(), "160 at once never filled a 128-item queue");
    for r in &refused {
        assert_eq!(r.error_kind(), "overloaded");
        assert!(r.text().contains("queue full"), "{}", r.text());
        assert!(r.header("retry-after").is_some());
    }
    for r in answers.iter().filter(|r| r.status != 429) {
        assert_eq!(r.status, 200, "{}", r.text());
    }
    assert_eq!(post().status, 200, "after the burst");
}
