//! Every error class of the service, over both protocols: the HTTP status with its JSON
//! `kind`, and the gRPC code, as `service::error` documents them.

mod common;

use std::net::SocketAddr;
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use common::*;
use focusreg::service::proto::{self, register_request};
use tonic::Code;

/// `POST /v1/models/{id}/register` with a query and headers.
fn http_register(
    addr: SocketAddr,
    id: &str,
    query: &str,
    headers: &[(&str, &str)],
    body: &[u8],
) -> HttpResponse {
    http_request(addr, "POST", &format!("/v1/models/{id}/register{query}"), headers, body).expect("register")
}

fn assert_http_error(r: &HttpResponse, status: u16, kind: &str, what: &str) {
    assert_eq!(r.status, status, "{what}: {}", r.text());
    assert_eq!(r.error_kind(), kind, "{what}");
}

fn assert_code<T: std::fmt::Debug>(
    r: Result<tonic::Response<T>, tonic::Status>,
    code: Code,
    what: &str,
) -> tonic::Status {
    match r {
        Ok(v) => panic!("{what}: expected {code:?}, got an answer {:?}", v.get_ref()),
        Err(s) => {
            assert_eq!(s.code(), code, "{what}: {s:?}");
            s
        }
    }
}

fn file_request(model: &str, bytes: Vec<u8>) -> proto::RegisterRequest {
    proto::RegisterRequest {
        model_id: model.into(),
        model_ids: Vec::new(),
        scene: Some(register_request::Scene::File(bytes.into())),
        options: None,
    }
}

const GARBAGE: &[u8] = b"\x00\x01\x02 this is not a point cloud \xff\xfe\x80 nor a mesh \x7f\x00";

/// An ASCII PLY of three points, the second with a NaN coordinate.
const NAN_PLY: &str = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
                       property float z\nend_header\n0 0 0.5\nnan 0 0.5\n0.01 0 0.5\n";
const NAN_XYZ: &str = "0 0 0.5\n0.01 0 0.5\nnan 0 0.5\n";

#[test]
fn bad_input_unknown_models_bad_ids_and_deadlines() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 3);
    let scene = set.scenes()[0].clone();
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    let addr = server.http;
    upload_ready(addr, "nut", &set.model_bytes());
    let mut nan_xyz = set.scene_xyz(&scene);
    nan_xyz[12 * 100..12 * 100 + 4].copy_from_slice(&f32::NAN.to_le_bytes());

    // --- HTTP ---
    // A scene that is no known format, a packed scene of a length that is not 12k.
    assert_http_error(
        &http_register(addr, "nut", "", &[], GARBAGE),
        400,
        "invalid_argument",
        "garbage scene",
    );
    assert_http_error(
        &http_register(addr, "nut", "?encoding=xyz-f32", &[], &[0u8; 25]),
        400,
        "invalid_argument",
        "25-byte packed scene",
    );
    // NaN coordinates (organised clouds mark missing pixels so): dropped and counted by
    // default, refused with non_finite=reject; packed, ASCII PLY, XYZ.
    for (what, query, body) in [
        ("packed NaN", "?encoding=xyz-f32", nan_xyz.as_slice()),
        ("PLY NaN", "", NAN_PLY.as_bytes()),
        ("XYZ NaN", "", NAN_XYZ.as_bytes()),
    ] {
        let sep = if query.is_empty() { "?" } else { "&" };
        let r = http_register(addr, "nut", &format!("{query}{sep}non_finite=reject"), &[], body);
        assert_http_error(&r, 400, "invalid_argument", what);
        assert!(r.json()["error"].as_str().unwrap().contains("NaN"), "{}", r.text());
        let r = http_register(addr, "nut", query, &[], body);
        // The tiny PLY / XYZ scenes are too small to register once the NaN is gone: 400 for
        // that, not for the NaN.
        if r.status == 200 {
            assert_eq!(r.json()["dropped_points"], 1, "{what}: {}", r.text());
        } else {
            assert!(r.text().contains("at least"), "{what}: {}", r.text());
        }
    }
    let r = http_register(addr, "nut", "?non_finite=keep", &[], NAN_XYZ.as_bytes());
    assert_http_error(&r, 400, "invalid_argument", "non_finite=keep");
    assert_eq!(r.header("content-type"), Some("application/json"), "query errors are JSON too");
    let r = http_register(addr, "nut", "?max_instances=-1", &[], NAN_XYZ.as_bytes());
    assert_http_error(&r, 400, "invalid_argument", "max_instances=-1");
    assert_eq!(r.header("content-type"), Some("application/json"), "extractor rejections are JSON too");
    // Options out of range (on an otherwise good scene: the error is the option's).
    let good = set.scene_file(&scene);
    for (query, header, names) in [
        ("?min_confidence=2", None, "min_confidence"),
        ("", Some(("x-request-timeout-ms", "soon")), "x-request-timeout-ms"),
        ("?encoding=bogus", None, "encoding"),
    ] {
        let r = http_register(addr, "nut", query, header.as_slice(), &good);
        assert_http_error(&r, 400, "invalid_argument", names);
        assert!(r.json()["error"].as_str().unwrap().contains(names), "{}", r.text());
    }
    // A model upload that is no mesh.
    let r = http_request(addr, "PUT", "/v1/models/junk", &[], GARBAGE).unwrap();
    assert_http_error(&r, 400, "invalid_argument", "garbage model");
    // Unknown models.
    assert_http_error(
        &http_register(addr, "nope", "", &[], &set.scene_file(&scene)),
        404,
        "not_found",
        "register nope",
    );
    assert_http_error(&http_get(addr, "/v1/models/nope").unwrap(), 404, "not_found", "get nope");
    assert_http_error(
        &http_request(addr, "DELETE", "/v1/models/nope", &[], &[]).unwrap(),
        404,
        "not_found",
        "delete nope",
    );
    // Invalid ids: they name directories of the store, so no path may get through.
    for id in ["a%2Fb", "..", ".hidden", "-x", "%2E%2E"] {
        let r = http_request(addr, "PUT", &format!("/v1/models/{id}"), &[], &set.model_bytes()).unwrap();
        assert_http_error(&r, 400, "invalid_argument", &format!("upload id {id}"));
    }
    // The deadline expires while registering.
    let r = http_register(addr, "nut", "", &[("x-request-timeout-ms", "1")], &set.scene_file(&scene));
    assert_http_error(&r, 504, "deadline_exceeded", "1 ms deadline");
    // None of it stored a model.
    let list = http_get(addr, "/v1/models").unwrap().json();
    let ids: Vec<&str> =
        list["models"].as_array().unwrap().iter().map(|m| m["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ["nut"]);

    // --- gRPC ---
    let rt = runtime();
    rt.block_on(async {
        let mut c = server.client().await;
        assert_code(
            c.register(file_request("nut", GARBAGE.to_vec())).await,
            Code::InvalidArgument,
            "garbage",
        );
        assert_code(c.register(xyz_request("nut", vec![0u8; 25])).await, Code::InvalidArgument, "25 bytes");
        assert_code(
            c.register(proto::RegisterRequest { model_id: "nut".into(), ..Default::default() }).await,
            Code::InvalidArgument,
            "no scene",
        );
        // NaN points: refused with NON_FINITE_REJECT, dropped and counted by default.
        let reject = |r: proto::RegisterRequest| proto::RegisterRequest {
            options: Some(proto::RegisterOptions {
                non_finite: proto::NonFinite::Reject as i32,
                ..Default::default()
            }),
            ..r
        };
        for (what, req) in [
            ("packed NaN", xyz_request("nut", nan_xyz.clone())),
            ("PLY NaN", file_request("nut", NAN_PLY.into())),
            ("XYZ NaN", file_request("nut", NAN_XYZ.into())),
        ] {
            let s = assert_code(c.register(reject(req)).await, Code::InvalidArgument, what);
            assert!(s.message().contains("NaN"), "{what}: {s:?}");
        }
        let r = c.register(xyz_request("nut", nan_xyz.clone())).await.expect("NaN dropped").into_inner();
        assert_eq!(r.dropped_points, 1);
        let bad_opts = proto::RegisterRequest {
            options: Some(proto::RegisterOptions { method: 77, ..Default::default() }),
            ..xyz_request("nut", set.scene_xyz(&scene))
        };
        assert_code(c.register(bad_opts).await, Code::InvalidArgument, "unknown method");
        assert_code(
            c.upload_model(tokio_stream::iter(upload_chunks("junk", GARBAGE, 8))).await,
            Code::InvalidArgument,
            "garbage model",
        );
        assert_code(
            c.register_stream(tokio_stream::iter(stream_chunks(
                "nut",
                proto::SceneEncoding::File,
                GARBAGE,
                7,
            )))
            .await,
            Code::InvalidArgument,
            "garbage stream",
        );
        // A stream that does not start with its header.
        let headless = stream_chunks("nut", proto::SceneEncoding::XyzF32, &[0u8; 24], 12).split_off(1);
        assert_code(
            c.register_stream(tokio_stream::iter(headless)).await,
            Code::InvalidArgument,
            "no header",
        );

        assert_code(
            c.register(xyz_request("nope", set.scene_xyz(&scene))).await,
            Code::NotFound,
            "register nope",
        );
        assert_code(
            c.get_model(proto::GetModelRequest { id: "nope".into() }).await,
            Code::NotFound,
            "get nope",
        );
        assert_code(
            c.delete_model(proto::DeleteModelRequest { id: "nope".into() }).await,
            Code::NotFound,
            "del",
        );
        for id in ["a/b", "..", "../../etc", ""] {
            assert_code(
                c.upload_model(tokio_stream::iter(upload_chunks(id, &set.model_bytes(), 4096))).await,
                Code::InvalidArgument,
                &format!("upload id {id:?}"),
            );
        }

        // An expiring deadline. tonic's channel enforces `grpc-timeout` itself and reports its
        // own CANCELLED ("Timeout expired") whatever the server answers; the server's answer
        // is checked with a client that only sends the header.
        let mut req = tonic::Request::new(xyz_request("nut", set.scene_xyz(&scene)));
        req.set_timeout(Duration::from_millis(1));
        let t0 = Instant::now();
        let s = c.register(req).await.expect_err("1 ms grpc-timeout");
        assert!(matches!(s.code(), Code::DeadlineExceeded | Code::Cancelled), "{s:?}");
        assert!(t0.elapsed() < Duration::from_secs(1), "the call outlived its deadline: {:?}", t0.elapsed());
        let register = "/focusreg.v1.RegistrationService/Register";
        for timeout in ["1m", "100m", "1n"] {
            let r = raw_grpc_unary(
                server.grpc,
                register,
                &xyz_request("nut", set.scene_xyz(&scene)),
                &[("grpc-timeout", timeout)],
            )
            .await;
            assert_eq!(r.code, Code::DeadlineExceeded as i32, "Register, grpc-timeout {timeout}: {r:?}");
        }
        let chunks: Vec<Vec<u8>> =
            stream_chunks("nut", proto::SceneEncoding::File, &set.scene_file(&scene), 1 << 16)
                .iter()
                .map(prost::Message::encode_to_vec)
                .collect();
        let stream = "/focusreg.v1.RegistrationService/RegisterStream";
        for timeout in ["1m", "100m"] {
            let r = raw_grpc(server.grpc, stream, &chunks, &[("grpc-timeout", timeout)]).await;
            assert_eq!(
                r.code,
                Code::DeadlineExceeded as i32,
                "RegisterStream, grpc-timeout {timeout}: {r:?}"
            );
        }
        let m = tokio::task::spawn_blocking({
            let addr = server.http;
            move || Metrics::scrape(addr)
        })
        .await
        .unwrap();
        // The six expiries the server saw (the tonic client's may not have reached it).
        let expired = m.sum("focusreg_requests_total", &[("code", "deadline_exceeded")]);
        assert!(expired >= 6.0, "{expired} deadline_exceeded counted");
        assert_eq!(m.sum("focusreg_errors_total", &[("kind", "deadline_exceeded")]), expired);
        // A deadline that leaves time enough is no error.
        let r = raw_grpc(server.grpc, stream, &chunks, &[("grpc-timeout", "60S")]).await;
        assert_eq!(r.code, 0, "{r:?}");
        assert!(!r.body.is_empty());

        // The server still works after all of that.
        let ok = c.register(xyz_request("nut", set.scene_xyz(&scene))).await.expect("a good request");
        assert!(!ok.get_ref().instances.is_empty());
    });
}

/// Bodies, messages and streams beyond the configured limits: 413 / RESOURCE_EXHAUSTED.
#[test]
fn oversized_requests_and_uploads_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 5);
    let scene = set.scenes()[0].clone();
    // Scenes up to 4 KiB, uploads up to 64 KiB (the nut's STL, 11 KB, fits).
    let server = Server::start_ready(
        &tmp.path().join("data"),
        &["--max-request-bytes", "4096", "--max-upload-bytes", "65536"],
    );
    let addr = server.http;
    upload_ready(addr, "nut", &set.model_bytes());
    // Bodies a little over the limits, so that they fit the socket buffers even when the server
    // answers without reading them.
    let scene_5k = set.scene_xyz(&scene)[..12 * 420].to_vec();
    let upload_70k = vec![b'x'; 70_000];

    let r = http_register(addr, "nut", "?encoding=xyz-f32", &[], &scene_5k);
    assert_http_error(&r, 413, "too_large", "5 KB scene");
    let msg = r.json()["error"].as_str().unwrap().to_string();
    assert!(msg.contains("4096"), "the error names the limit: {msg}");
    let r = http_request(addr, "PUT", "/v1/models/big", &[], &upload_70k).unwrap();
    assert_http_error(&r, 413, "too_large", "70 KB upload");
    assert!(r.json()["error"].as_str().unwrap().contains("65536"), "{}", r.text());

    let rt = runtime();
    rt.block_on(async {
        let mut c = server.client().await;
        assert_code(
            c.register(xyz_request("nut", scene_5k.clone())).await,
            Code::ResourceExhausted,
            "unary 5 KB",
        );
        // A stream message over the message limit.
        assert_code(
            c.register_stream(tokio_stream::iter(stream_chunks(
                "nut",
                proto::SceneEncoding::XyzF32,
                &scene_5k,
                scene_5k.len(),
            )))
            .await,
            Code::ResourceExhausted,
            "a 5 KB stream message",
        );
        // Streamed in chunks that each fit a message: the total is what is too large.
        let big = set.scene_xyz(&scene)[..12 * 2000].to_vec();
        assert_code(
            c.register_stream(tokio_stream::iter(stream_chunks(
                "nut",
                proto::SceneEncoding::XyzF32,
                &big,
                2400,
            )))
            .await,
            Code::ResourceExhausted,
            "streamed 24 KB scene",
        );
        assert_code(
            c.upload_model(tokio_stream::iter(upload_chunks("big", &upload_70k, 2000))).await,
            Code::ResourceExhausted,
            "streamed 70 KB upload",
        );
        // Within the limits everything works: a small scene, the model streamed in chunks.
        let small = set.scene_xyz(&scene)[..12 * 300].to_vec();
        // (Whether 300 points hold a part is not the question: the size is accepted.)
        let unary = c.register(xyz_request("nut", small.clone())).await;
        let streamed = c
            .register_stream(tokio_stream::iter(stream_chunks(
                "nut",
                proto::SceneEncoding::XyzF32,
                &small,
                1000,
            )))
            .await;
        for (what, r) in [("unary", unary), ("streamed", streamed)] {
            if let Err(s) = r {
                assert_ne!(s.code(), Code::ResourceExhausted, "{what} 300-point scene: {s:?}");
            }
        }
        c.upload_model(tokio_stream::iter(upload_chunks("nut2", &set.model_bytes(), 2000)))
            .await
            .expect("upload");
    });
    wait_model_ready(addr, "nut2");
    // Each refusal is counted under its call, including the one tonic's decoder made.
    let m = Metrics::scrape(addr);
    for (rpc, n) in [
        ("Register", 1.0),
        ("RegisterStream", 2.0),
        ("UploadModel", 1.0),
        ("POST /v1/models/{id}/register", 1.0),
        ("PUT /v1/models/{id}", 1.0),
    ] {
        let got = m.sum("focusreg_requests_total", &[("rpc", rpc), ("code", "too_large")]);
        assert_eq!(got, n, "requests_total{{rpc={rpc:?},code=too_large}}");
    }
    assert_eq!(m.sum("focusreg_errors_total", &[("kind", "too_large")]), 6.0);
}

/// Admission control: one request at a time on one worker; the others are refused at once with
/// a retry hint, and every request that is admitted succeeds.
#[test]
fn overload_is_refused_with_retry_after_and_the_rest_succeed() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 9);
    let scene = set.scenes()[0].clone();
    let server =
        Server::start_ready(&tmp.path().join("data"), &["--max-concurrent-requests", "1", "--workers", "1"]);
    upload_ready(server.http, "nut", &set.model_bytes());
    let file = Arc::new(set.scene_file(&scene));
    let xyz = set.scene_xyz(&scene);

    const HTTP: usize = 3;
    const GRPC: usize = 3;
    let barrier = Arc::new(Barrier::new(HTTP + GRPC));
    let http_threads: Vec<_> = (0..HTTP)
        .map(|_| {
            let (b, file, addr) = (Arc::clone(&barrier), Arc::clone(&file), server.http);
            std::thread::spawn(move || {
                b.wait();
                http_register(addr, "nut", "", &[], &file)
            })
        })
        .collect();
    let rt = runtime();
    let grpc_results = rt.block_on(async {
        let mut clients = Vec::new();
        for _ in 0..GRPC {
            clients.push(server.client().await);
        }
        let tasks: Vec<_> = clients
            .into_iter()
            .map(|mut c| {
                let (b, xyz) = (Arc::clone(&barrier), xyz.clone());
                tokio::spawn(async move {
                    tokio::task::spawn_blocking(move || b.wait()).await.unwrap();
                    c.register(xyz_request("nut", xyz)).await
                })
            })
            .collect();
        let mut out = Vec::new();
        for t in tasks {
            out.push(t.await.unwrap());
        }
        out
    });
    let http_results: Vec<HttpResponse> = http_threads.into_iter().map(|t| t.join().unwrap()).collect();

    let mut refused = 0;
    let mut served = 0;
    for r in &http_results {
        match r.status {
            200 => served += 1,
            429 => {
                refused += 1;
                assert_eq!(r.error_kind(), "overloaded");
                let after: u64 =
                    r.header("retry-after").expect("Retry-After").parse().expect("integer seconds");
                assert!(after >= 1);
            }
            s => panic!("HTTP: unexpected {s}: {}", r.text()),
        }
    }
    for r in &grpc_results {
        match r {
            Ok(_) => served += 1,
            Err(s) if s.code() == Code::ResourceExhausted => {
                refused += 1;
                let after: u64 = s
                    .metadata()
                    .get("retry-after")
                    .expect("retry-after metadata")
                    .to_str()
                    .unwrap()
                    .parse()
                    .expect("integer seconds");
                assert!(after >= 1);
            }
            Err(s) => panic!("gRPC: unexpected {s:?}"),
        }
    }
    assert!(served >= 1, "nothing was served");
    assert!(refused >= 1, "{} concurrent requests and none refused with one slot", HTTP + GRPC);
    assert_eq!(served + refused, HTTP + GRPC);
    let m = Metrics::scrape(server.http);
    assert_eq!(m.sum("focusreg_errors_total", &[("kind", "overloaded")]), refused as f64);
    assert_eq!(m.sum("focusreg_requests_total", &[("code", "overloaded")]), refused as f64);
    // Once the load is gone the server serves again.
    assert_eq!(http_register(server.http, "nut", "", &[], &file).status, 200);
}
