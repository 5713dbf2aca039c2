//! Access control against the real binary: API keys from a file and from the environment, the
//! admin and client roles over HTTP and gRPC, open health endpoints, and model ids that try to
//! escape the data directory, on both protocols.

mod common;

use common::*;
use focusreg::service::proto;
use focusreg::service::scene_input::pack_xyz_f32;
use tonic::Code;
use tonic::metadata::MetadataValue;

const ADMIN: &str = "admin-0f3c9a7e5b2d4c61";
const CLIENT: &str = "client-8d1e6b3a9c7f2e40";
/// A second client key, given through the environment.
const ENV_CLIENT: &str = "client-env-5a4b3c2d1e0f";

fn bearer(key: &str) -> String {
    format!("Bearer {key}")
}

fn with_key<T>(msg: T, key: Option<&str>) -> tonic::Request<T> {
    let mut req = tonic::Request::new(msg);
    if let Some(k) = key {
        let v: MetadataValue<_> = bearer(k).parse().unwrap();
        req.metadata_mut().insert("authorization", v);
    }
    req
}

fn code<T: std::fmt::Debug>(r: Result<T, tonic::Status>) -> Code {
    match r {
        Ok(_) => Code::Ok,
        Err(s) => s.code(),
    }
}

#[test]
fn api_keys_roles_open_health_and_id_validation() {
    let tmp = tempfile::tempdir().unwrap();
    let keys = tmp.path().join("keys");
    std::fs::write(&keys, format!("# the cell's keys\nadmin:{ADMIN}\nclient:{CLIENT}\n")).unwrap();
    let server = Server::start_with_env(
        &tmp.path().join("data"),
        &["--api-keys-file", keys.to_str().unwrap()],
        &[("FOCUSREG_API_KEYS", &format!("client:{ENV_CLIENT}"))],
    );
    // Readiness needs no key (wait_ready polls /readyz without one).
    server.wait_ready();
    let addr = server.http;
    assert!(server.logs().contains("access control on"), "{}", server.logs());

    // --- HTTP ---
    for open in ["/healthz", "/readyz", "/metrics", "/openapi.json"] {
        assert_eq!(http_get(addr, open).unwrap().status, 200, "{open} stays open");
    }
    let req = |method: &str, path: &str, key: Option<&str>, body: &[u8]| {
        let auth = key.map(bearer);
        let headers: Vec<(&str, &str)> = auth.iter().map(|a| ("authorization", a.as_str())).collect();
        http_request(addr, method, path, &headers, body).unwrap()
    };
    let r = req("GET", "/v1/models", None, b"");
    assert_eq!((r.status, r.error_kind().as_str()), (401, "unauthenticated"), "{}", r.text());
    assert_eq!(r.header("www-authenticate"), Some("Bearer"));
    let r = req("GET", "/v1/models", Some("client-wrong-0000000000"), b"");
    assert_eq!((r.status, r.error_kind().as_str()), (401, "unauthenticated"));
    let r = http_request(addr, "GET", "/v1/models", &[("authorization", &format!("Basic {CLIENT}"))], b"")
        .unwrap();
    assert_eq!(r.status, 401, "only bearer tokens are accepted");
    for key in [CLIENT, ENV_CLIENT, ADMIN] {
        assert_eq!(req("GET", "/v1/models", Some(key), b"").status, 200, "list with {key}");
    }
    // Uploads and deletes are admin-only; refused before the body is looked at.
    let stl = builtin_stl("nut");
    let r = req("PUT", "/v1/models/nut", Some(CLIENT), &stl);
    assert_eq!((r.status, r.error_kind().as_str()), (403, "permission_denied"), "{}", r.text());
    let r = req("PUT", "/v1/models/nut", None, &stl);
    assert_eq!(r.status, 401);
    let r = req("PUT", "/v1/models/nut", Some(ADMIN), &stl);
    assert_eq!(r.status, 202, "{}", r.text());
    let ready = poll(READY_TIMEOUT, "nut ready", || {
        let v = req("GET", "/v1/models/nut", Some(CLIENT), b"").json();
        (v["status"] == "ready").then_some(v)
    });
    assert_eq!(ready["version"], 1);
    // A client may register.
    let mesh = focusreg::synth::shapes::builtin("nut").unwrap();
    let scene = focusreg::synth::scene::quick_scene(&mesh, 3, 7);
    let xyz = pack_xyz_f32(&scene.scan.points);
    let r = req("POST", "/v1/models/nut/register?encoding=xyz-f32", Some(ENV_CLIENT), &xyz);
    assert_eq!(r.status, 200, "{}", r.text());
    assert!(!r.json()["instances"].as_array().unwrap().is_empty());
    assert_eq!(req("POST", "/v1/models/nut/register?encoding=xyz-f32", None, &xyz).status, 401);
    // Without FOCUSREG_TEST_FAULTS the fault-injection prefix is an ordinary id.
    let r = req("POST", "/v1/models/fault-panic-x/register?encoding=xyz-f32", Some(CLIENT), &xyz);
    assert_eq!((r.status, r.error_kind().as_str()), (404, "not_found"), "{}", r.text());
    let r = req("DELETE", "/v1/models/nut", Some(CLIENT), b"");
    assert_eq!(r.status, 403);
    // Ids that try to leave the store's directory, on every route that takes one.
    for id in ["..", "%2E%2E", "..%2Fetc", "a%2F..%2F..%2Fetc", "%2Fetc%2Fpasswd", "x%00y", ".ssh"] {
        for (method, path) in [
            ("GET", format!("/v1/models/{id}")),
            ("PUT", format!("/v1/models/{id}")),
            ("DELETE", format!("/v1/models/{id}")),
            ("POST", format!("/v1/models/{id}/register?encoding=xyz-f32")),
        ] {
            let r = req(method, &path, Some(ADMIN), &xyz);
            assert_eq!((r.status, r.error_kind().as_str()), (400, "invalid_argument"), "{method} {path}");
        }
    }
    let long = "a".repeat(65);
    assert_eq!(req("PUT", &format!("/v1/models/{long}"), Some(ADMIN), &stl).status, 400, "65 characters");

    // --- gRPC ---
    let rt = runtime();
    rt.block_on(async {
        let mut c = server.client().await;
        assert_eq!(
            code(c.list_models(with_key(proto::ListModelsRequest {}, None)).await),
            Code::Unauthenticated
        );
        assert_eq!(
            code(c.list_models(with_key(proto::ListModelsRequest {}, Some("nope-nope-nope-nope"))).await),
            Code::Unauthenticated
        );
        let listed = c.list_models(with_key(proto::ListModelsRequest {}, Some(CLIENT))).await.unwrap();
        assert_eq!(listed.into_inner().models.len(), 1);
        let get = |id: &str, key| with_key(proto::GetModelRequest { id: id.into() }, key);
        assert_eq!(code(c.get_model(get("nut", Some(ENV_CLIENT))).await), Code::Ok);
        let upload = |key| with_key(tokio_stream::iter(upload_chunks("other", &stl, 4096)), key);
        assert_eq!(code(c.upload_model(upload(Some(CLIENT))).await), Code::PermissionDenied);
        assert_eq!(code(c.upload_model(upload(None)).await), Code::Unauthenticated);
        let del = |id: &str, key| with_key(proto::DeleteModelRequest { id: id.into() }, key);
        assert_eq!(code(c.delete_model(del("nut", Some(CLIENT))).await), Code::PermissionDenied);
        let reg = |key| with_key(xyz_request("nut", xyz.clone()), key);
        assert_eq!(code(c.register(reg(None)).await), Code::Unauthenticated);
        let r = c.register(reg(Some(CLIENT))).await.expect("a client registers").into_inner();
        assert!(!r.instances.is_empty());
        for id in ["..", "../etc", "a/../../b", "/etc/passwd", "x\0y", ".ssh", &"b".repeat(65)] {
            assert_eq!(code(c.get_model(get(id, Some(ADMIN))).await), Code::InvalidArgument, "get {id:?}");
            assert_eq!(
                code(c.delete_model(del(id, Some(ADMIN))).await),
                Code::InvalidArgument,
                "delete {id:?}"
            );
            let up = with_key(tokio_stream::iter(upload_chunks(id, &stl, 4096)), Some(ADMIN));
            assert_eq!(code(c.upload_model(up).await), Code::InvalidArgument, "upload {id:?}");
            let reg = with_key(xyz_request(id, xyz.clone()), Some(ADMIN));
            assert_eq!(code(c.register(reg).await), Code::InvalidArgument, "register {id:?}");
        }
        // Health stays open.
        let mut h = tonic_health::pb::health_client::HealthClient::new(server.channel().await);
        let s = h.check(tonic_health::pb::HealthCheckRequest { service: SERVICE_NAME.into() }).await.unwrap();
        assert_eq!(
            s.into_inner().status,
            tonic_health::pb::health_check_response::ServingStatus::Serving as i32
        );
        // The admin deletes.
        assert_eq!(code(c.delete_model(del("nut", Some(ADMIN))).await), Code::Ok);
    });
    // Nothing outside the data directory was created, and only the one model ever was.
    let data_entries: Vec<_> =
        std::fs::read_dir(tmp.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(data_entries.len(), 2, "{data_entries:?}");
    // Refusals are counted by kind.
    let m = Metrics::scrape(addr);
    assert!(m.sum("focusreg_errors_total", &[("kind", "unauthenticated")]) >= 6.0);
    assert!(m.sum("focusreg_errors_total", &[("kind", "permission_denied")]) >= 4.0);
}

/// `focusreg client` carries the key (`--api-key` / `FOCUSREG_API_KEY`); a wrong one fails.
#[test]
fn the_cli_client_sends_its_api_key() {
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start_with_env(
        &tmp.path().join("data"),
        &[],
        &[("FOCUSREG_API_KEYS", &format!("admin:{ADMIN},client:{CLIENT}"))],
    );
    server.wait_ready();
    let stl = tmp.path().join("nut.stl");
    std::fs::write(&stl, builtin_stl("nut")).unwrap();
    let client = |key: Option<&str>, args: &[&str]| {
        let mut cmd = std::process::Command::new(BIN);
        cmd.args(["client", "--server", &server.grpc_url()]).args(args);
        cmd.env_remove("FOCUSREG_API_KEY");
        if let Some(k) = key {
            cmd.env("FOCUSREG_API_KEY", k);
        }
        cmd.output().unwrap()
    };
    let out = client(None, &["list"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).to_lowercase().contains("api key"), "{out:?}");
    let out = client(Some(CLIENT), &["upload", "--id", "nut", stl.to_str().unwrap()]);
    assert!(!out.status.success(), "a client key may not upload");
    assert!(String::from_utf8_lossy(&out.stderr).contains("admin role"), "{out:?}");
    let out = client(Some(ADMIN), &["upload", "--id", "nut", "--wait", stl.to_str().unwrap()]);
    assert!(out.status.success(), "{out:?}");
    let out = client(Some(CLIENT), &["list"]);
    assert!(out.status.success(), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("\"nut\""));
    let out = std::process::Command::new(BIN)
        .args(["client", "--server", &server.grpc_url(), "--api-key", ADMIN, "delete", "nut"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
}

/// Without keys the server runs open and says so.
#[test]
fn without_keys_access_control_is_off_with_a_warning() {
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    assert_eq!(http_get(server.http, "/v1/models").unwrap().status, 200);
    assert!(server.logs().contains("access control OFF"), "{}", server.logs());
}
