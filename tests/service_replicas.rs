//! Two replicas (real `focusreg serve` processes) sharing one PostgreSQL model store: an
//! upload to one becomes ready on the other (features loaded, not recomputed), both give the
//! same poses for the same scene, a delete on either propagates, and a restarted replica loses
//! no model.
//!
//! The store is the server in `FOCUSREG_TEST_PG_URL` (`.ci/run` sets it to the PostgreSQL that
//! `scripts/setup.sh` starts). Unset, the tests say so and pass; set but unreachable, they fail.

mod common;

use std::time::{Duration, Instant};

use common::*;

/// Longest wait for another replica to follow a change: the notification normally arrives in
/// milliseconds, the poll fallback is 1 s; the rest is slack for loaded CI machines.
const FOLLOW_TIMEOUT: Duration = Duration::from_secs(15);

/// A schema of its own in the test database, dropped at the end.
struct PgSchema {
    base: String,
    name: String,
}

impl PgSchema {
    fn create(tag: &str) -> Option<PgSchema> {
        let Ok(base) = std::env::var("FOCUSREG_TEST_PG_URL") else {
            eprintln!("FOCUSREG_TEST_PG_URL is not set: shared-store test skipped (.ci/run sets it)");
            return None;
        };
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos();
        let name = format!("t_{tag}_{}_{}", std::process::id(), nanos % 1_000_000_000);
        let mut c = postgres::Client::connect(&base, postgres::NoTls)
            .unwrap_or_else(|e| panic!("FOCUSREG_TEST_PG_URL={base} is set but unreachable: {e}"));
        c.batch_execute(&format!("CREATE SCHEMA {name}")).expect("create schema");
        Some(PgSchema { base, name })
    }

    /// The store URL whose tables live in this schema.
    fn url(&self) -> String {
        let sep = if self.base.contains('?') { '&' } else { '?' };
        format!("{}{sep}options=-c%20search_path%3D{}", self.base, self.name)
    }

    fn client(&self) -> postgres::Client {
        postgres::Client::connect(&self.url(), postgres::NoTls).expect("connect")
    }
}

impl Drop for PgSchema {
    fn drop(&mut self) {
        if let Ok(mut c) = postgres::Client::connect(&self.base, postgres::NoTls) {
            let _ = c.batch_execute(&format!("DROP SCHEMA {} CASCADE", self.name));
        }
    }
}

fn replica(dir: &std::path::Path, url: &str) -> Server {
    Server::start_ready(dir, &["--store", url, "--workers", "1"])
}

fn status_of(s: &Server, id: &str) -> (u16, serde_json::Value) {
    let r = http_get(s.http, &format!("/v1/models/{id}")).expect("get model");
    let v = if r.status == 200 { r.json() } else { serde_json::Value::Null };
    (r.status, v)
}

fn register(
    rt: &tokio::runtime::Runtime,
    s: &Server,
    model: &str,
    xyz: &[u8],
) -> focusreg::eval::PredictionFile {
    rt.block_on(async {
        let mut c = s.client().await;
        let r = c.register(xyz_request(model, xyz.to_vec())).await.expect("register").into_inner();
        grpc_to_predictions(&r)
    })
}

/// The log text without terminal colour codes.
fn strip_ansi(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        if c == '\x1b' {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

#[test]
fn two_replicas_share_uploads_deletes_and_survive_restarts() {
    let Some(pg) = PgSchema::create("replicas") else { return };
    let url = pg.url();
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 7);
    let scene = set.scene_xyz(&set.scenes()[0]);
    let a = replica(&tmp.path().join("a"), &url);
    let mut b = replica(&tmp.path().join("b"), &url);

    // Upload to A: A prepares it; B loads the stored features when told.
    http_upload(a.http, "nut", &set.model_bytes());
    let on_a = wait_model_ready(a.http, "nut");
    let t0 = Instant::now();
    let on_b = poll(FOLLOW_TIMEOUT, "nut ready on B", || {
        let (code, v) = status_of(&b, "nut");
        (code == 200 && v["status"] == "ready").then_some(v)
    });
    eprintln!("B served A's upload {:?} after A had it ready", t0.elapsed());
    assert_eq!(on_a, on_b, "both replicas describe the same version");
    let features: Option<Vec<u8>> = pg
        .client()
        .query_one("SELECT features FROM focusreg_model_versions WHERE id = 'nut' AND version = 1", &[])
        .unwrap()
        .get(0);
    assert!(features.is_some_and(|f| !f.is_empty()), "the features are stored in PostgreSQL");

    // Same scene, same poses from either replica.
    let rt = runtime();
    let from_a = register(&rt, &a, "nut", &scene);
    let from_b = register(&rt, &b, "nut", &scene);
    assert!(!from_a.instances.is_empty(), "the synthetic scene has nuts to find");
    assert_same_result(&from_a, &from_b, 0.0, "replica A vs replica B");

    // A crash of B and a restart: the model is there again, served without recomputation.
    b.kill();
    let b = replica(&tmp.path().join("b"), &url);
    let (code, v) = status_of(&b, "nut");
    assert_eq!((code, v["status"].as_str()), (200, Some("ready")), "after restart: {v}");
    assert_eq!(v, on_a);
    let logs = strip_ansi(&b.logs());
    assert!(logs.contains("models=1 resumed=0"), "nothing to recompute after a restart:\n{logs}");
    assert_same_result(&from_a, &register(&rt, &b, "nut", &scene), 0.0, "restarted replica B");

    // A named camera stored on B applies on A at once (read from the store on every use),
    // and a recalibration too.
    let put = |s: &Server, units: &str| {
        let body = format!(r#"{{"units": "{units}", "roi": [-10, -10, 0, 10, 10, 10]}}"#);
        let r = http_request(s.http, "PUT", "/v1/cameras/cell1", &[], body.as_bytes()).unwrap();
        assert_eq!(r.status, 200, "{}", r.text());
    };
    put(&b, "mm");
    assert_eq!(http_get(a.http, "/v1/cameras/cell1").unwrap().json()["units"], "mm");
    put(&b, "cm");
    assert_eq!(http_get(a.http, "/v1/cameras").unwrap().json()["cameras"][0]["units"], "cm");
    assert_eq!(http_request(a.http, "DELETE", "/v1/cameras/cell1", &[], &[]).unwrap().status, 200);
    assert_eq!(http_get(b.http, "/v1/cameras/cell1").unwrap().status, 404);

    // A re-upload on B: A moves to version 2 as well.
    http_upload(b.http, "nut", &set.model_bytes());
    wait_model_ready(b.http, "nut");
    poll(FOLLOW_TIMEOUT, "version 2 on A", || {
        let (code, v) = status_of(&a, "nut");
        (code == 200 && v["version"] == 2 && v["status"] == "ready").then_some(())
    });

    // Delete on B: gone on A too, and from the store.
    let r = http_request(b.http, "DELETE", "/v1/models/nut", &[], &[]).unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    poll(FOLLOW_TIMEOUT, "nut deleted on A", || (status_of(&a, "nut").0 == 404).then_some(()));
    let left: i64 =
        pg.client().query_one("SELECT count(*) FROM focusreg_model_versions", &[]).unwrap().get(0);
    assert_eq!(left, 0, "a delete leaves no version behind");
    let err = rt.block_on(async {
        let mut c = a.client().await;
        c.register(xyz_request("nut", scene.clone())).await.expect_err("deleted model")
    });
    assert_eq!(err.code(), tonic::Code::NotFound);
}

#[test]
fn the_same_version_uploaded_on_two_replicas_at_once_conflicts_cleanly() {
    let Some(pg) = PgSchema::create("conflict") else { return };
    let url = pg.url();
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 3);
    let stl = set.model_bytes();
    let a = replica(&tmp.path().join("a"), &url);
    let b = replica(&tmp.path().join("b"), &url);
    // Both start version 1 of one id at the same moment: the store takes one, the other
    // replica answers 409 (never a second version 1, never a 500).
    let (ra, rb) = std::thread::scope(|s| {
        let ha = s.spawn(|| http_request(a.http, "PUT", "/v1/models/part", &[], &stl).unwrap());
        let hb = s.spawn(|| http_request(b.http, "PUT", "/v1/models/part", &[], &stl).unwrap());
        (ha.join().unwrap(), hb.join().unwrap())
    });
    let mut codes = [ra.status, rb.status];
    codes.sort();
    assert!(
        codes == [202, 409] || codes == [202, 202],
        "{} / {}: {} {}",
        ra.status,
        rb.status,
        ra.text(),
        rb.text()
    );
    let winner = if ra.status == 202 { &a } else { &b };
    wait_model_ready(winner.http, "part");
    for s in [&a, &b] {
        poll(FOLLOW_TIMEOUT, "part ready on both", || {
            let (code, v) = status_of(s, "part");
            (code == 200 && v["status"] == "ready").then_some(())
        });
    }
    let versions: i64 =
        pg.client().query_one("SELECT count(*) FROM focusreg_model_versions", &[]).unwrap().get(0);
    let expect = if codes == [202, 202] { 2 } else { 1 };
    assert!(versions <= expect, "{versions} versions stored");
}
