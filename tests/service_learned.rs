//! The methods the service offers and what it says it runs: `auto` (the default), `geometric`
//! and `cascade` over HTTP and gRPC; the research configurations refused with a pointer to
//! `focusreg bench`; `GET /v1/info` / `GetInfo` naming the networks and what `auto` resolves
//! to; every answer naming the method that ran; and a server without the focusing network
//! answering `cascade` with 503 / UNAVAILABLE while `auto` runs geometric.

mod common;

use common::*;
use focusreg::service::proto;

fn with_method(req: proto::RegisterRequest, method: proto::Method) -> proto::RegisterRequest {
    proto::RegisterRequest {
        options: Some(proto::RegisterOptions { method: method as i32, ..Default::default() }),
        ..req
    }
}

#[test]
fn the_product_methods_are_served_and_the_research_ones_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 11);
    let scene = &set.scenes()[0];
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    assert!(server.logs().contains("learned focusing loaded"), "{}", server.logs());
    // The matching network is research-only: the service does not load it.
    assert!(!server.logs().contains("learned matching loaded"), "{}", server.logs());
    let info = http_get(server.http, "/v1/info").unwrap().json();
    assert_eq!(info["auto_method"], "cascade", "{info}");
    assert_eq!(info["methods"], serde_json::json!(["auto", "geometric", "cascade"]), "{info}");
    assert_eq!(info["version"], env!("CARGO_PKG_VERSION"));
    let focusing = info["networks"].as_array().unwrap().iter().find(|n| n["name"] == "focusing").unwrap();
    assert_eq!(focusing["loaded"], true, "{info}");
    assert!(focusing["id"].as_str().unwrap().starts_with("focusnet-"), "{info}");
    assert!(!info["onnx_runtime"].as_str().unwrap().starts_with("not loaded"), "{info}");

    upload_ready(server.http, "nut", &set.model_bytes());
    let body = set.scene_file(scene);
    let path = |m: &str| format!("/v1/models/nut/register?method={m}");
    let cascade = http_request(server.http, "POST", &path("cascade"), &[], &body).unwrap();
    assert_eq!(cascade.status, 200, "{}", cascade.text());
    let cascade = cascade.json();
    assert_eq!(cascade["method"], "cascade");
    assert!(cascade["instances"].as_array().unwrap().len() >= 3, "{cascade}");
    // auto (the default) is the cascade here, and says so.
    let auto = http_request(server.http, "POST", "/v1/models/nut/register", &[], &body).unwrap().json();
    assert_eq!(auto["method"], "cascade");
    assert_eq!(auto["instances"], cascade["instances"], "the default is not the cascade");
    let geometric = http_request(server.http, "POST", &path("geometric"), &[], &body).unwrap().json();
    assert_eq!(geometric["method"], "geometric");
    assert!(!geometric["instances"].as_array().unwrap().is_empty());
    // The research configurations are bench's, named in the refusal; unknown names are 400.
    for m in ["learned", "learned-matching", "learned-full", "masked", "learned-masked"] {
        let r = http_request(server.http, "POST", &path(m), &[], &body).unwrap();
        assert_eq!((r.status, r.error_kind().as_str()), (400, "invalid_argument"), "{m}: {}", r.text());
        assert!(r.text().contains("focusreg bench"), "{}", r.text());
    }
    let bogus = http_request(server.http, "POST", &path("neural"), &[], &body).unwrap();
    assert_eq!(bogus.status, 400, "{}", bogus.text());
    assert!(bogus.text().contains("method"), "{}", bogus.text());

    // gRPC: the same instances as HTTP (the pipeline is deterministic), the method named; the
    // removed enum values are refused; GetInfo agrees with /v1/info.
    let rt = runtime();
    rt.block_on(async {
        let mut c = server.client().await;
        let r = c
            .register(with_method(xyz_request("nut", set.scene_xyz(scene)), proto::Method::Cascade))
            .await
            .expect("gRPC register with METHOD_CASCADE")
            .into_inner();
        assert_eq!(r.instances.len(), cascade["instances"].as_array().unwrap().len());
        assert_eq!(r.method, proto::Method::Cascade as i32);
        let r = c.register(xyz_request("nut", set.scene_xyz(scene))).await.unwrap().into_inner();
        assert_eq!(
            r.method,
            proto::Method::Cascade as i32,
            "METHOD_UNSPECIFIED is auto, which resolves to the cascade"
        );
        for removed in [2, 4, 5, 6, 7] {
            let mut req = xyz_request("nut", set.scene_xyz(scene));
            req.options = Some(proto::RegisterOptions { method: removed, ..Default::default() });
            let s = c.register(req).await.unwrap_err();
            assert_eq!(s.code(), tonic::Code::InvalidArgument, "method {removed}: {s:?}");
        }
        let i = c.get_info(proto::GetInfoRequest {}).await.unwrap().into_inner();
        assert_eq!(i.auto_method, proto::Method::Cascade as i32);
        assert_eq!(i.version, env!("CARGO_PKG_VERSION"));
        assert!(i.networks.iter().any(|n| n.name == "focusing" && n.loaded));
    });
    drop(server);

    // Without the network: the cascade is unavailable and says why, auto is geometric.
    let server = Server::start_ready(
        &tmp.path().join("data2"),
        &["--models-dir", tmp.path().join("none").to_str().unwrap()],
    );
    let info = http_get(server.http, "/v1/info").unwrap().json();
    assert_eq!(info["auto_method"], "geometric", "{info}");
    assert_eq!(info["methods"], serde_json::json!(["auto", "geometric"]), "{info}");
    upload_ready(server.http, "nut", &set.model_bytes());
    let r = http_request(server.http, "POST", &path("cascade"), &[], &body).unwrap();
    assert_eq!(r.status, 503, "{}", r.text());
    assert!(r.text().contains("learned focusing, which is not loaded"), "{}", r.text());
    let r = http_request(server.http, "POST", &path("auto"), &[], &body).unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["method"], "geometric");
    assert!(!r.json()["instances"].as_array().unwrap().is_empty());
}

/// The binary finds ONNX Runtime however it is started: from another working directory and
/// without `ORT_DYLIB_PATH`, the server still loads the network and `auto` is the cascade.
#[test]
fn the_runtime_and_the_networks_are_found_from_any_working_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let elsewhere = tmp.path().join("cwd");
    std::fs::create_dir_all(&elsewhere).unwrap();
    let server = Server::start_in(&elsewhere, &tmp.path().join("data"), &[], &[("ORT_DYLIB_PATH", "")]);
    server.wait_ready();
    let info = http_get(server.http, "/v1/info").unwrap().json();
    assert_eq!(info["auto_method"], "cascade", "{info}\n{}", server.logs());
    assert!(info["onnx_runtime"].as_str().unwrap().contains("libonnxruntime"), "{info}");
}
