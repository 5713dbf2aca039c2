//! The learned focusing stage through the service: chosen per request over HTTP and gRPC,
//! its model branch computed at upload, unknown methods refused, and a server without the
//! network answering `learned` with 503 / UNAVAILABLE while `auto` still works.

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
    drop(server);

    // Without the network: learned is unavailable, auto (the default) is geometric.
    let server = Server::start_ready(
        &tmp.path().join("data2"),
        &["--models-dir", tmp.path().join("none").to_str().unwrap()],
    );
    upload_ready(server.http, "nut", &set.model_bytes());
    let r = http_request(server.http, "POST", &path("learned"), &[], &body).unwrap();
    assert_eq!(r.status, 503, "{}", r.text());
    assert!(r.text().contains("learned focusing is not loaded"), "{}", r.text());
    let r = http_request(server.http, "POST", &path("auto"), &[], &body).unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    assert!(!r.json()["instances"].as_array().unwrap().is_empty());
}
