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

/// A ready server with an admin and a client key (from the environment).
fn keyed_server(dir: &std::path::Path) -> Server {
    let server = Server::start_with_env(
        &dir.join("data"),
        &[],
        &[("FOCUSREG_API_KEYS", &format!("admin:{ADMIN},client:{CLIENT}"))],
    );
    server.wait_ready();
    server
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
    let server = keyed_server(tmp.path());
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

/// The routes and their access as README's route table lists them: `(method, path, access)`.
fn readme_routes() -> Vec<(String, String, String)> {
    let readme =
        std::fs::read_to_string(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).unwrap();
    let table = readme.split("| route | access |").nth(1).expect("README has the route table");
    table
        .lines()
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            let route = cells[1].trim_matches('`');
            let (method, path) = route.split_once(' ').expect("METHOD /path");
            (method.to_string(), path.to_string(), cells[2].to_string())
        })
        .collect()
}

/// The HTTP calls the viewer's script makes: `api('METHOD', '/path...')`, with `${...}`
/// parameters as `{id}` and query strings dropped.
fn viewer_calls() -> Vec<(String, String)> {
    let app = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src/service/ui/app.js"),
    )
    .unwrap();
    let mut out = Vec::new();
    for part in app.split("api('").skip(1) {
        let Some((method, rest)) = part.split_once("', ") else { continue };
        let quote = rest.chars().next().unwrap();
        if !matches!(quote, '\'' | '`') {
            continue;
        }
        let path: String = rest[1..].chars().take_while(|c| *c != quote).collect();
        let mut p = String::new();
        let mut it = path.split("${");
        p.push_str(it.next().unwrap());
        for seg in it {
            let (_, after) = seg.split_once('}').unwrap();
            p.push_str("{id}");
            p.push_str(after);
        }
        let p = p.split('?').next().unwrap().to_string();
        out.push((method.to_string(), p));
    }
    out
}

/// Every route of `/openapi.json`, every call the viewer makes and every row of README's table
/// agree, and each answers as its access says: open routes never ask for a key; client routes
/// refuse no key, a wrong key and `Basic` credentials with 401 and take a client key; admin
/// routes refuse a client key with 403.
#[test]
fn every_route_has_the_access_the_readme_table_says() {
    let tmp = tempfile::tempdir().unwrap();
    let server = keyed_server(tmp.path());
    let addr = server.http;
    let table = readme_routes();
    assert!(table.len() >= 10, "{table:?}");
    let access_of = |method: &str, path: &str| {
        table.iter().find(|(m, p, _)| m == method && p == path).map(|(_, _, a)| a.clone())
    };
    // The document's routes are all in the table, and every /v1 route of the table is in it.
    let doc = http_get(addr, "/openapi.json").unwrap().json();
    let mut documented = Vec::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for method in item.as_object().unwrap().keys() {
            let m = method.to_uppercase();
            assert!(access_of(&m, path).is_some(), "{m} {path} is in /openapi.json, not in README's table");
            documented.push((m, path.clone()));
        }
    }
    for (m, p, _) in table.iter().filter(|(_, p, _)| p.starts_with("/v1")) {
        assert!(
            documented.contains(&(m.clone(), p.clone())),
            "{m} {p} is in README's table, not in /openapi.json"
        );
    }
    // The viewer calls nothing the table does not list.
    let calls = viewer_calls();
    assert!(calls.len() >= 4, "{calls:?}");
    for (m, p) in &calls {
        assert!(access_of(m, p).is_some(), "the viewer calls {m} {p}, which README's table does not list");
    }
    // Each route, with no key, a wrong key, Basic credentials and a client key.
    let stl = builtin_stl("nut");
    let status = |method: &str, path: &str, auth: Option<&str>| {
        let concrete = path.replace("{id}", "nut").replace("{*path}", "app.js");
        let headers: Vec<(&str, &str)> = auth.iter().map(|a| ("authorization", *a)).collect();
        let body: &[u8] = if method == "PUT" { &stl } else { b"" };
        http_request(addr, method, &concrete, &headers, body).unwrap()
    };
    let (wrong, basic, client) =
        ("Bearer client-wrong-0000000000".to_string(), format!("Basic {CLIENT}"), format!("Bearer {CLIENT}"));
    for (method, path, access) in &table {
        let ctx = format!("{method} {path} ({access})");
        match access.as_str() {
            "open" => {
                let r = status(method, path, None);
                assert!(r.status != 401 && r.status != 403, "{ctx}: {} {}", r.status, r.text());
            }
            "client" | "admin" => {
                for auth in [None, Some(wrong.as_str()), Some(basic.as_str())] {
                    let r = status(method, path, auth);
                    assert_eq!(
                        (r.status, r.error_kind().as_str()),
                        (401, "unauthenticated"),
                        "{ctx} with {auth:?}"
                    );
                    assert_eq!(r.header("www-authenticate"), Some("Bearer"), "{ctx}");
                }
                let r = status(method, path, Some(&client));
                if access == "admin" {
                    assert_eq!((r.status, r.error_kind().as_str()), (403, "permission_denied"), "{ctx}");
                } else {
                    assert!(
                        r.status != 401 && r.status != 403,
                        "{ctx} with a client key: {} {}",
                        r.status,
                        r.text()
                    );
                }
            }
            other => panic!("{ctx}: unknown access {other:?}"),
        }
    }
    // Paths that are no route give nothing away without a key, and a JSON 404 with one.
    let r = status("GET", "/v1/nothing-here", None);
    assert_eq!(r.status, 401);
    let r = status("GET", "/v1/nothing-here", Some(&client));
    assert_eq!((r.status, r.error_kind().as_str()), (404, "unknown_route"), "{}", r.text());
    let r = status("PATCH", "/v1/models", Some(&client));
    assert_eq!((r.status, r.error_kind().as_str()), (405, "method_not_allowed"), "{}", r.text());
}
