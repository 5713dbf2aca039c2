//! Health over the life of the process: NOT_SERVING while warming up, SERVING once warm, back
//! to NOT_SERVING on SIGTERM while requests in flight drain; liveness throughout; a clean exit.

mod common;

use std::time::{Duration, Instant};

use common::*;
use tonic::Code;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

async fn check(
    h: &mut HealthClient<tonic::transport::Channel>,
    service: &str,
) -> Result<ServingStatus, tonic::Status> {
    let r = h.check(HealthCheckRequest { service: service.into() }).await?;
    Ok(ServingStatus::try_from(r.into_inner().status).expect("known status"))
}

/// Right after the listening line the server is warming up (a registration of a built-in part,
/// a second or more): readiness must say so, on both protocols, until it is done.
#[test]
fn readiness_follows_warm_up_and_liveness_holds() {
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start(&tmp.path().join("data"), &[]);
    let rt = runtime();
    let (mut not_serving_grpc, mut not_serving_http, mut refused_while_starting) = (0, 0, 0);
    rt.block_on(async {
        let mut h = HealthClient::new(server.channel().await);
        let mut c = server.client().await;
        let t0 = Instant::now();
        loop {
            let all = check(&mut h, "").await.expect("Check \"\"");
            let ours = check(&mut h, SERVICE_NAME).await.expect("Check service");
            let ready = http_get(server.http, "/readyz").expect("readyz");
            let live = http_get(server.http, "/healthz").expect("healthz");
            assert_eq!(live.status, 200, "liveness while starting");
            match (all, ours, ready.status) {
                (ServingStatus::Serving, ServingStatus::Serving, 200) => break,
                (ServingStatus::NotServing, ServingStatus::NotServing, 503) => {
                    not_serving_grpc += 1;
                    not_serving_http += 1;
                    assert_eq!(ready.text(), "starting");
                    // A registration now is refused as unavailable, if the server was still
                    // starting after it (start-up only goes one way, so then it was during).
                    let r = c.register(xyz_request("nut", vec![0u8; 36])).await;
                    let hr = http_request(server.http, "POST", "/v1/models/nut/register", &[], b"0 0 0.5\n")
                        .expect("register over HTTP");
                    let still = http_get(server.http, "/readyz").unwrap().status == 503;
                    if still {
                        assert_eq!(r.expect_err("register while starting").code(), Code::Unavailable);
                        assert_eq!(
                            (hr.status, hr.error_kind().as_str()),
                            (503, "unavailable"),
                            "{}",
                            hr.text()
                        );
                        refused_while_starting += 1;
                    }
                }
                // The two protocols flip at slightly different moments.
                (a, b, s) => {
                    not_serving_grpc +=
                        usize::from(a == ServingStatus::NotServing || b == ServingStatus::NotServing);
                    not_serving_http += usize::from(s == 503);
                }
            }
            assert!(t0.elapsed() < READY_TIMEOUT, "not ready in {READY_TIMEOUT:?}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let took = t0.elapsed();
        eprintln!("ready after {took:?}");
        // Ready within 3 s of start on an idle machine (BENCHMARKS.md); bounded generously here,
        // where other test binaries share a small CI machine.
        assert!(took < Duration::from_secs(20), "ready only after {took:?}");
        // Unknown services are reported as such.
        assert_eq!(
            check(&mut h, "no.such.Service").await.expect_err("unknown service").code(),
            Code::NotFound
        );
    });
    // The line is printed before the warm-up (which prepares a model and registers a scene),
    // so the first probes, milliseconds later, see NOT_SERVING.
    assert!(not_serving_grpc > 0, "gRPC health never reported NOT_SERVING during warm-up");
    assert!(not_serving_http > 0, "/readyz never reported 503 during warm-up");
    assert!(refused_while_starting > 0, "no registration was refused while starting");
    let r = http_get(server.http, "/readyz").unwrap();
    assert_eq!((r.status, r.text().as_str()), (200, "ready"));
    assert_eq!(http_get(server.http, "/healthz").unwrap().status, 200);
}

/// SIGTERM with a registration in flight and a health watcher: the watcher sees NOT_SERVING,
/// the registration completes, and the process exits 0 well before the drain bound.
#[test]
fn sigterm_reports_not_serving_drains_and_exits_cleanly() {
    const DRAIN_S: u64 = 15;
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 13);
    let scene = set.scenes()[0].clone();
    let mut server = Server::start_ready(
        &tmp.path().join("data"),
        &["--drain-timeout-s", &DRAIN_S.to_string(), "--workers", "1"],
    );
    upload_ready(server.http, "nut", &set.model_bytes());
    let rt = runtime();
    let (t_term, in_flight, _watch) = rt.block_on(async {
        let mut h = HealthClient::new(server.channel().await);
        let mut watch =
            h.watch(HealthCheckRequest { service: SERVICE_NAME.into() }).await.expect("Watch").into_inner();
        let first = watch.message().await.unwrap().expect("a first status");
        assert_eq!(first.status, ServingStatus::Serving as i32);

        // A registration (about a second on one worker) in flight when the signal comes.
        let mut c = server.client().await;
        let xyz = set.scene_xyz(&scene);
        let in_flight = tokio::spawn(async move { c.register(xyz_request("nut", xyz)).await });
        poll_async(|| async {
            let m = tokio::task::spawn_blocking({
                let addr = server.http;
                move || Metrics::scrape(addr)
            })
            .await
            .unwrap();
            m.sum("focusreg_inflight_requests", &[]) >= 1.0
        })
        .await;
        server.sigterm();
        let t_term = Instant::now();
        let next = tokio::time::timeout(Duration::from_secs(10), watch.message())
            .await
            .expect("no health update within 10 s of SIGTERM");
        match next {
            Ok(Some(m)) => assert_eq!(m.status, ServingStatus::NotServing as i32, "after SIGTERM"),
            other => panic!("the watch ended without reporting NOT_SERVING: {other:?}"),
        }
        // ... and then the end of the stream, which would otherwise hold the drain open.
        let end = tokio::time::timeout(Duration::from_secs(10), watch.message())
            .await
            .expect("the health watch stayed open while draining");
        assert!(!matches!(end, Ok(Some(_))), "a further status while draining: {end:?}");
        let r = in_flight.await.unwrap().expect("the request in flight completes during the drain");
        // The watcher keeps watching (as a load balancer would) until the process is gone.
        (t_term, r.into_inner(), watch)
    });
    assert!(!in_flight.instances.is_empty());
    let status =
        server.wait_exit(Duration::from_secs(DRAIN_S + 10)).expect("still running after the drain bound");
    let took = t_term.elapsed();
    eprintln!("exited {status} {took:?} after SIGTERM");
    assert!(status.success(), "exit status after SIGTERM: {status}");
    assert!(
        took < Duration::from_secs(DRAIN_S),
        "the drain took {took:?}, the whole bound: something held it"
    );
}

/// A SIGTERM while still warming up stops the server too (it must not be lost, leaving a server
/// that turns ready afterwards and ignores the signal).
#[test]
fn sigterm_during_warm_up_stops_the_server() {
    let tmp = tempfile::tempdir().unwrap();
    let mut server = Server::start(&tmp.path().join("data"), &[]);
    assert_eq!(http_get(server.http, "/readyz").unwrap().status, 503, "already warm?");
    server.sigterm();
    let status = server.wait_exit(Duration::from_secs(30)).unwrap_or_else(|| {
        let ready = http_get(server.http, "/readyz").map(|r| r.status);
        panic!("SIGTERM during warm-up was ignored (readyz now {ready:?})")
    });
    assert!(status.success(), "exit status: {status}");
}

async fn poll_async<F, Fut>(mut f: F)
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = bool>,
{
    let t0 = Instant::now();
    while !f().await {
        assert!(t0.elapsed() < READY_TIMEOUT, "timed out");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}
