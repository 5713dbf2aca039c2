//! The learned focusing stage through the service: chosen per request over HTTP and gRPC,
//! its model branch computed at upload, unknown methods refused, and a server without the
//! network answering `learned` and `cascade` with 503 / UNAVAILABLE while `auto` still works;
//! the same for learned matching and the full learned method.

mod common;

use common::*;
use focusreg::service::proto;

#[test]
fn learned_focusing_is_served_per_request_and_refused_clearly_without_the_network() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 11);
    let scene = &set.scenes()[0];
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    assert!(server.logs().contains("learned focusing loaded"), "{}", server.logs());
    upload_ready(server.http, "nut", &set.model_bytes());
    let body = set.scene_file(scene);
    let path = |m: &str| format!("/v1/models/nut/register?method={m}");
    let learned = http_request(server.http, "POST", &path("learned"), &[], &body).unwrap();
    assert_eq!(learned.status, 200, "{}", learned.text());
    let found = learned.json()["instances"].as_array().unwrap().len();
    assert!(found >= 3, "learned focusing found only {found} nuts");
    let bogus = http_request(server.http, "POST", &path("neural"), &[], &body).unwrap();
    assert_eq!(bogus.status, 400, "{}", bogus.text());
    assert!(bogus.text().contains("method"), "{}", bogus.text());
    // gRPC, same scene: the same instances as HTTP (the pipeline is deterministic).
    let rt = runtime();
    let grpc = rt.block_on(async {
        let mut c = server.client().await;
        let mut req = xyz_request("nut", set.scene_xyz(scene));
        req.options = Some(proto::RegisterOptions {
            method: proto::Method::Learned as i32,
            max_instances: 0,
            min_confidence: None,
        });
        c.register(req).await.map(|r| r.into_inner())
    });
    let grpc = grpc.expect("gRPC register with METHOD_LEARNED");
    assert_eq!(grpc.instances.len(), found);
    // The cascade (network first, point-pair voting on what it left) is what auto and the
    // default run where the network is loaded; it keeps what the network's round found.
    let cascade = http_request(server.http, "POST", &path("cascade"), &[], &body).unwrap();
    assert_eq!(cascade.status, 200, "{}", cascade.text());
    let cascade = cascade.json()["instances"].clone();
    assert!(cascade.as_array().unwrap().len() >= found, "{cascade}");
    let auto = http_request(server.http, "POST", "/v1/models/nut/register", &[], &body).unwrap();
    assert_eq!(auto.json()["instances"], cascade, "the default is not the cascade");
    let grpc = rt.block_on(async {
        let mut c = server.client().await;
        let mut req = xyz_request("nut", set.scene_xyz(scene));
        req.options =
            Some(proto::RegisterOptions { method: proto::Method::Cascade as i32, ..Default::default() });
        c.register(req).await.map(|r| r.into_inner())
    });
    assert_eq!(
        grpc.expect("gRPC register with METHOD_CASCADE").instances.len(),
        cascade.as_array().unwrap().len()
    );
    drop(server);

    // Without the network: learned is unavailable, auto (the default) is geometric.
    let server = Server::start_ready(
        &tmp.path().join("data2"),
        &["--models-dir", tmp.path().join("none").to_str().unwrap()],
    );
    upload_ready(server.http, "nut", &set.model_bytes());
    for m in ["learned", "cascade"] {
        let r = http_request(server.http, "POST", &path(m), &[], &body).unwrap();
        assert_eq!(r.status, 503, "{m}: {}", r.text());
        assert!(r.text().contains("learned focusing is not loaded"), "{}", r.text());
    }
    let r = http_request(server.http, "POST", &path("auto"), &[], &body).unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    assert!(!r.json()["instances"].as_array().unwrap().is_empty());
}

/// The learned matching stage and the full learned method: loaded at start, chosen per request
/// over both APIs, the model branch computed at upload; a server that has only the focusing
/// network refuses them with 503 / UNAVAILABLE and names what is missing.
#[test]
fn learned_matching_and_the_full_method_are_served_and_refused_clearly_without_the_network() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 12);
    let scene = &set.scenes()[0];
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    assert!(server.logs().contains("learned matching loaded"), "{}", server.logs());
    upload_ready(server.http, "nut", &set.model_bytes());
    let body = set.scene_file(scene);
    let path = |m: &str| format!("/v1/models/nut/register?method={m}");
    for m in ["learned-matching", "learned-full", "masked", "learned-masked"] {
        let r = http_request(server.http, "POST", &path(m), &[], &body).unwrap();
        assert_eq!(r.status, 200, "{m}: {}", r.text());
        let instances = r.json()["instances"].as_array().unwrap().clone();
        // Whatever the network finds passed the same verification as point-pair matching.
        for i in &instances {
            let c = i["confidence"].as_f64().unwrap();
            assert!((0.6..=1.0).contains(&c), "{m}: confidence {c}");
        }
    }
    let rt = runtime();
    let grpc = rt.block_on(async {
        let mut c = server.client().await;
        let mut req = xyz_request("nut", set.scene_xyz(scene));
        req.options = Some(proto::RegisterOptions {
            method: proto::Method::LearnedFull as i32,
            max_instances: 0,
            min_confidence: None,
        });
        c.register(req).await.map(|r| r.into_inner())
    });
    grpc.expect("gRPC register with METHOD_LEARNED_FULL");
    drop(server);

    // Only the focusing network shipped: learned matching is unavailable, learned focusing works.
    let models = tmp.path().join("models");
    std::fs::create_dir_all(&models).unwrap();
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/focus");
    let focus = models.join("focus");
    std::fs::create_dir_all(&focus).unwrap();
    for f in std::fs::read_dir(&shipped).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, focus.join(f.file_name().unwrap())).unwrap();
    }
    let server = Server::start_ready(&tmp.path().join("data2"), &["--models-dir", models.to_str().unwrap()]);
    upload_ready(server.http, "nut", &set.model_bytes());
    for m in ["learned-matching", "learned-full", "masked", "learned-masked"] {
        let r = http_request(server.http, "POST", &path(m), &[], &body).unwrap();
        assert_eq!(r.status, 503, "{m}: {}", r.text());
        assert!(r.text().contains("learned matching is not loaded"), "{}", r.text());
    }
    let status = rt.block_on(async {
        let mut c = server.client().await;
        let mut req = xyz_request("nut", set.scene_xyz(scene));
        req.options = Some(proto::RegisterOptions {
            method: proto::Method::LearnedMatching as i32,
            max_instances: 0,
            min_confidence: None,
        });
        c.register(req).await.map(|_| ()).unwrap_err()
    });
    assert_eq!(status.code(), tonic::Code::Unavailable, "{status:?}");
    let r = http_request(server.http, "POST", &path("learned"), &[], &body).unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
}
