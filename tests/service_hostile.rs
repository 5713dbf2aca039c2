//! Hostile clients against the real binary: bodies with pathological PLY headers sent while a
//! normal client registers, and slow clients holding connections (slowloris headers, trickled
//! bodies) while others are served.

mod common;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use common::*;

/// The probe's hostile body: a PLY header of 200 000 properties (4.5 MB), whose parsing was
/// quadratic (133 s of CPU each).
fn hostile_ply() -> Vec<u8> {
    let mut h = String::from("ply\nformat binary_little_endian 1.0\nelement vertex 1\n");
    h.push_str("property float x\nproperty float y\nproperty float z\n");
    for i in 0..200_000 {
        h.push_str(&format!("property uchar p{i}\n"));
    }
    h.push_str("end_header\n");
    let mut b = h.into_bytes();
    b.extend_from_slice(&[0u8; 12]);
    b
}

/// Median wall time of `n` registrations of `xyz`.
fn median_registration_ms(addr: SocketAddr, xyz: &[u8], n: usize) -> f64 {
    let mut t: Vec<f64> = (0..n)
        .map(|_| {
            let t0 = Instant::now();
            let r = http_request(addr, "POST", "/v1/models/nut/register?encoding=xyz-f32", &[], xyz).unwrap();
            assert_eq!(r.status, 200, "{}", r.text());
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[n / 2]
}

/// Two clients keep hostile PLY headers in flight (to `/register` and to `/scenes/decode`,
/// anonymously, one after the other as fast as the answers come, with a short pause) while
/// a normal client registers: each hostile request is refused with a typed 400 within
/// milliseconds, and the normal registrations take at most 20% longer than without them.
#[test]
fn hostile_headers_beside_a_registration_cost_it_little() {
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start_ready(&tmp.path().join("data"), &["--default-timeout-ms", "600000"]);
    upload_ready(server.http, "nut", &builtin_stl("nut"));
    let mesh = focusreg::synth::shapes::builtin("nut").unwrap();
    let xyz = focusreg::service::scene_input::pack_xyz_f32(
        &focusreg::synth::scene::quick_scene(&mesh, 3, 21).scan.points,
    );
    let hostile = hostile_ply();
    let addr = server.http;
    // One answer first: the refusal, its kind, and how fast it is.
    let t0 = Instant::now();
    let r = http_request(addr, "POST", "/v1/scenes/decode", &[], &hostile).unwrap();
    let one = t0.elapsed();
    assert_eq!((r.status, r.error_kind().as_str()), (400, "invalid_argument"), "{}", r.text());
    assert!(r.text().contains("header"), "{}", r.text());
    assert!(one < Duration::from_secs(5), "a hostile header took {one:?} to refuse");

    let _ = median_registration_ms(addr, &xyz, 1); // warm
    // Up to three attempts, each measuring both conditions: other work on a shared CI machine
    // can slow one measurement, the hostile clients slow every one.
    let mut seen = Vec::new();
    for _ in 0..3 {
        let alone = median_registration_ms(addr, &xyz, 5);
        let stop = AtomicBool::new(false);
        let refused = AtomicUsize::new(0);
        let beside = std::thread::scope(|s| {
            for path in ["/v1/models/nut/register", "/v1/scenes/decode"] {
                let (stop, refused, hostile) = (&stop, &refused, &hostile);
                s.spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        let r = http_request(addr, "POST", path, &[], hostile).unwrap();
                        assert_eq!(r.status, 400, "{path}: {}", r.text());
                        refused.fetch_add(1, Ordering::Relaxed);
                        std::thread::sleep(Duration::from_millis(50));
                    }
                });
            }
            let m = median_registration_ms(addr, &xyz, 5);
            stop.store(true, Ordering::Relaxed);
            m
        });
        let refused = refused.load(Ordering::Relaxed);
        eprintln!(
            "registration median {alone:.0} ms alone, {beside:.0} ms beside {refused} hostile requests"
        );
        assert!(refused >= 4, "the hostile clients got {refused} answers");
        if beside <= 1.2 * alone {
            return;
        }
        seen.push((alone, beside));
    }
    panic!(
        "hostile headers slowed registrations by more than 20% in every attempt (alone, beside ms): {seen:?}"
    );
}

/// Reads what the server sends until it closes the connection (or `limit` passes); whether it
/// closed.
fn closed_within(s: &mut TcpStream, limit: Duration) -> bool {
    s.set_read_timeout(Some(limit)).unwrap();
    let mut buf = [0u8; 4096];
    let t0 = Instant::now();
    loop {
        match s.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => return true,
            Err(_) => return false,
        }
        if t0.elapsed() > limit {
            return false;
        }
    }
}

/// Slow clients hold connections: some send their headers a byte at a time, some announce a
/// body and trickle it. Others are served meanwhile; the slow ones are dropped after the read
/// timeout; and when more slow clients come than the connection cap, a newcomer waits at most
/// about one read timeout for a slot instead of forever.
#[test]
fn slow_clients_are_cut_off_and_do_not_starve_the_others() {
    let tmp = tempfile::tempdir().unwrap();
    let server =
        Server::start_ready(&tmp.path().join("data"), &["--read-timeout-s", "2", "--max-connections", "8"]);
    let addr = server.http;
    let slowloris = |n: usize| -> Vec<TcpStream> {
        (0..n)
            .map(|_| {
                let mut s = TcpStream::connect(addr).unwrap();
                s.write_all(b"GET /v1/models HTTP/1.1\r\nHo").unwrap();
                s
            })
            .collect()
    };
    let trickle = |n: usize| -> Vec<TcpStream> {
        (0..n)
            .map(|_| {
                let mut s = TcpStream::connect(addr).unwrap();
                s.write_all(
                    b"POST /v1/scenes/decode HTTP/1.1\r\nHost: x\r\nContent-Length: 100000\r\n\r\n0 0 1\n",
                )
                .unwrap();
                s
            })
            .collect()
    };
    // Below the cap: others are served at once while the slow ones hang on.
    let mut slow = slowloris(3);
    slow.extend(trickle(3));
    std::thread::sleep(Duration::from_millis(300));
    for _ in 0..3 {
        let t0 = Instant::now();
        let r = http_get(addr, "/v1/models").unwrap();
        assert_eq!(r.status, 200);
        assert!(t0.elapsed() < Duration::from_secs(1), "a normal request took {:?}", t0.elapsed());
    }
    // The slow ones are dropped after the read timeout (2 s): a 408 for the trickled bodies.
    let t0 = Instant::now();
    for (k, s) in slow.iter_mut().enumerate() {
        assert!(
            closed_within(s, Duration::from_secs(8)),
            "slow client {k} still connected after {:?}",
            t0.elapsed()
        );
    }
    assert!(t0.elapsed() < Duration::from_secs(8));
    // More slow clients than the cap: a newcomer waits for a slot, about one read timeout.
    let mut slow = slowloris(8);
    std::thread::sleep(Duration::from_millis(300));
    let t0 = Instant::now();
    let r = http_get(addr, "/v1/models").unwrap();
    let waited = t0.elapsed();
    assert_eq!(r.status, 200);
    assert!(waited < Duration::from_secs(8), "the newcomer waited {waited:?}");
    for s in &mut slow {
        assert!(closed_within(s, Duration::from_secs(8)));
    }
    // And the trickled bodies were answered with the timeout's kind before the close.
    let mut s = trickle(1).remove(0);
    s.set_read_timeout(Some(Duration::from_secs(8))).unwrap();
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw);
    let text = String::from_utf8_lossy(&raw);
    assert!(text.starts_with("HTTP/1.1 408"), "{text}");
    assert!(text.contains("read_timeout"), "{text}");
}
