//! What operators see: the Prometheus scrape (names, labels, that the calls made are counted),
//! gRPC server reflection and the OpenAPI document.

mod common;

use std::time::Duration;

use common::*;
use focusreg::service::proto;
use tonic::Code;
use tonic_reflection::pb::v1::ServerReflectionRequest;
use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;

#[test]
fn metrics_count_the_calls_stages_queues_and_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 17);
    let scene = set.scenes()[0].clone();
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    let addr = server.http;

    // Before any traffic: the exposition is well-formed and the pre-registered series are there.
    let raw = http_get(addr, "/metrics").unwrap();
    assert_eq!(raw.status, 200);
    assert!(raw.header("content-type").unwrap().starts_with("text/plain"), "{:?}", raw.headers);
    let m0 = Metrics(parse_prometheus(&raw.text()));
    for q in ["scene", "match"] {
        assert!(m0.has("focusreg_queue_depth", &[("queue", q)]), "queue_depth{{queue={q}}}");
    }
    for s in ["pending", "ready", "failed"] {
        assert_eq!(m0.sum("focusreg_models", &[("state", s)]), 0.0, "models{{state={s}}} before uploads");
    }
    assert!(m0.sum("focusreg_process_resident_memory_bytes", &[]) > 0.0);

    upload_ready(addr, "nut", &set.model_bytes());
    let rt = runtime();
    rt.block_on(async {
        let mut c = server.client().await;
        for _ in 0..2 {
            c.register(xyz_request("nut", set.scene_xyz(&scene))).await.expect("Register");
        }
        assert_eq!(c.register(xyz_request("nope", vec![0; 36])).await.unwrap_err().code(), Code::NotFound);
        c.get_model(proto::GetModelRequest { id: "nut".into() }).await.expect("GetModel");
        // A deadline that expires while registering, as the server sees it.
        let r = raw_grpc_unary(
            server.grpc,
            "/focusreg.v1.RegistrationService/Register",
            &xyz_request("nut", set.scene_xyz(&scene)),
            &[("grpc-timeout", "50m")],
        )
        .await;
        assert_eq!(r.code, Code::DeadlineExceeded as i32, "{r:?}");
    });
    let ok = http_request(addr, "POST", "/v1/models/nut/register", &[], &set.scene_file(&scene)).unwrap();
    assert_eq!(ok.status, 200);
    let bad = http_request(addr, "POST", "/v1/models/nut/register", &[], b"\x00garbage\xff").unwrap();
    assert_eq!(bad.status, 400);

    let m = Metrics::scrape(addr);
    let delta = |name: &str, filter: &[(&str, &str)]| m.sum(name, filter) - m0.sum(name, filter);
    let req = "focusreg_requests_total";
    let http_reg = "POST /v1/models/{id}/register";
    assert_eq!(delta(req, &[("rpc", "Register"), ("code", "ok")]), 2.0);
    assert_eq!(delta(req, &[("rpc", "Register"), ("code", "not_found")]), 1.0);
    assert_eq!(delta(req, &[("rpc", "Register"), ("code", "deadline_exceeded")]), 1.0);
    assert_eq!(delta(req, &[("rpc", "GetModel"), ("code", "ok")]), 1.0);
    assert_eq!(delta(req, &[("rpc", http_reg), ("code", "ok")]), 1.0);
    assert_eq!(delta(req, &[("rpc", http_reg), ("code", "invalid_argument")]), 1.0);
    assert_eq!(delta(req, &[("rpc", "PUT /v1/models/{id}"), ("code", "ok")]), 1.0);
    assert!(delta(req, &[("rpc", "GET /v1/models/{id}"), ("code", "ok")]) >= 1.0);
    for kind in ["not_found", "invalid_argument", "deadline_exceeded"] {
        assert!(delta("focusreg_errors_total", &[("kind", kind)]) >= 1.0, "errors_total{{kind={kind}}}");
    }

    // Latency histograms: buckets cumulative up to +Inf == _count.
    let dur = "focusreg_request_duration_seconds";
    let labels = [("rpc", "Register"), ("code", "ok")];
    let buckets: Vec<&Sample> = m.find("focusreg_request_duration_seconds_bucket", &labels).collect();
    assert!(buckets.len() > 10, "{} buckets", buckets.len());
    assert!(buckets.windows(2).all(|w| w[0].value <= w[1].value), "buckets not cumulative");
    let inf = buckets.iter().find(|s| s.labels["le"] == "+Inf").expect("+Inf bucket");
    assert_eq!(inf.value, 2.0);
    assert_eq!(m.sum(&format!("{dur}_count"), &labels), 2.0);
    assert!(m.sum(&format!("{dur}_sum"), &labels) > 0.0);

    // Stage times of the three successful registrations (the warm-up is not a request).
    for stage in ["queue", "preprocess", "focus", "match", "refine"] {
        let f = [("stage", stage)];
        assert_eq!(m.sum("focusreg_stage_duration_seconds_count", &f), 3.0, "stage {stage}");
        assert!(m.has("focusreg_stage_duration_seconds_bucket", &f));
    }
    for q in ["scene", "match"] {
        let f = [("queue", q)];
        assert!(m.sum("focusreg_queue_wait_seconds_count", &f) > 0.0, "queue_wait {q}");
        assert!(m.has("focusreg_queue_wait_seconds_bucket", &f));
        assert_eq!(m.sum("focusreg_queue_depth", &f), 0.0, "queue {q} empty at rest");
    }
    assert_eq!(m.sum("focusreg_instances_returned_count", &[]), 3.0);
    assert_eq!(m.sum("focusreg_models", &[("state", "ready")]), 1.0);
    assert_eq!(m.sum("focusreg_models", &[("state", "pending")]), 0.0);
    assert_eq!(m.sum("focusreg_inflight_requests", &[]), 0.0);
    assert!(m.sum("focusreg_process_resident_memory_bytes", &[]) > 1e6);
    // Every series is ours, finite and non-negative.
    for s in &m.0 {
        assert!(s.name.starts_with("focusreg_"), "foreign metric {}", s.name);
        assert!(s.value.is_finite() && s.value >= 0.0, "{s:?}");
    }
    let text = http_get(addr, "/metrics").unwrap().text();
    for (name, kind) in [
        ("focusreg_requests_total", "counter"),
        ("focusreg_request_duration_seconds", "histogram"),
        ("focusreg_queue_depth", "gauge"),
    ] {
        assert!(text.contains(&format!("# TYPE {name} {kind}")), "no TYPE line for {name}");
    }
    // Every family has its HELP line (what promtool checks; tests/service_interop.rs runs it).
    for s in &m.0 {
        let family = ["_bucket", "_sum", "_count"]
            .iter()
            .find_map(|suffix| s.name.strip_suffix(suffix))
            .filter(|f| text.contains(&format!("# TYPE {f} histogram")))
            .unwrap_or(&s.name);
        assert!(text.contains(&format!("# HELP {family} ")), "no HELP line for {family}");
    }
}

#[test]
fn reflection_and_openapi_describe_the_api() {
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start(&tmp.path().join("data"), &[]);
    let rt = runtime();
    rt.block_on(async {
        let mut r = ServerReflectionClient::new(server.channel().await);
        let ask =
            |m: MessageRequest| ServerReflectionRequest { host: String::new(), message_request: Some(m) };
        let requests = vec![
            ask(MessageRequest::ListServices(String::new())),
            ask(MessageRequest::FileContainingSymbol(SERVICE_NAME.into())),
        ];
        let mut answers = tokio::time::timeout(
            Duration::from_secs(30),
            r.server_reflection_info(tokio_stream::iter(requests)),
        )
        .await
        .expect("reflection answers")
        .expect("ServerReflectionInfo")
        .into_inner();
        let Some(MessageResponse::ListServicesResponse(list)) =
            answers.message().await.unwrap().unwrap().message_response
        else {
            panic!("not a service list")
        };
        let names: Vec<&str> = list.service.iter().map(|s| s.name.as_str()).collect();
        for want in [
            SERVICE_NAME,
            "grpc.health.v1.Health",
            "grpc.reflection.v1.ServerReflection",
            "grpc.reflection.v1alpha.ServerReflection",
        ] {
            assert!(names.contains(&want), "{want} not in {names:?}");
        }
        let Some(MessageResponse::FileDescriptorResponse(files)) =
            answers.message().await.unwrap().unwrap().message_response
        else {
            panic!("no file descriptor for {SERVICE_NAME}")
        };
        let all: Vec<u8> = files.file_descriptor_proto.concat();
        let contains = |s: &str| all.windows(s.len()).any(|w| w == s.as_bytes());
        for s in ["focusreg/v1/registration.proto", "RegisterStream", "UploadModel", "RegisterRequest"] {
            assert!(contains(s), "{s} not in the descriptor");
        }
        // v1alpha, which grpcio-reflection and older grpcurl call, answers the same.
        use tonic_reflection::pb::v1alpha as alpha;
        let mut old = alpha::server_reflection_client::ServerReflectionClient::new(server.channel().await);
        let req = alpha::ServerReflectionRequest {
            host: String::new(),
            message_request: Some(alpha::server_reflection_request::MessageRequest::FileContainingSymbol(
                SERVICE_NAME.into(),
            )),
        };
        let mut answers =
            old.server_reflection_info(tokio_stream::iter(vec![req])).await.expect("v1alpha").into_inner();
        let Some(alpha::server_reflection_response::MessageResponse::FileDescriptorResponse(files)) =
            answers.message().await.unwrap().unwrap().message_response
        else {
            panic!("v1alpha gave no file descriptor for {SERVICE_NAME}")
        };
        let all: Vec<u8> = files.file_descriptor_proto.concat();
        assert!(all.windows(14).any(|w| w == b"RegisterStream"), "v1alpha descriptor");
    });

    let r = http_get(server.http, "/openapi.json").unwrap();
    assert_eq!(r.status, 200);
    let doc = r.json();
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."), "{}", doc["openapi"]);
    let paths = doc["paths"].as_object().expect("paths");
    for (path, methods) in [
        ("/v1/models", &["get"][..]),
        ("/v1/models/{id}", &["put", "get", "delete"]),
        ("/v1/models/{id}/register", &["post"]),
        ("/healthz", &["get"]),
        ("/readyz", &["get"]),
        ("/metrics", &["get"]),
        ("/v1/models/{id}/points", &["get"]),
        ("/v1/scenes/decode", &["post"]),
    ] {
        let p = paths.get(path).unwrap_or_else(|| panic!("{path} missing from {:?}", paths.keys()));
        for m in methods {
            assert!(p.get(*m).is_some(), "{m} {path} missing");
        }
    }
    // The documented error body is the one the server sends.
    let schema = &doc["components"]["schemas"]["ErrorBody"]["properties"];
    assert!(schema.get("error").is_some() && schema.get("kind").is_some(), "{schema}");
    let e = http_get(server.http, "/v1/models/nope").unwrap();
    let body = e.json();
    assert_eq!(body.as_object().unwrap().len(), 2, "{body}");
    assert!(body["error"].is_string() && body["kind"] == "not_found");
}
