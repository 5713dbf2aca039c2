//! Registration through the running service: accuracy on synthetic bins scored by the
//! evaluator, equality with the `focusreg register` CLI (the pipeline is deterministic),
//! streamed == unary == HTTP, and concurrent clients == sequential ones.

mod common;

use std::process::Command;

use common::*;
use focusreg::dataset::BenchSet;
use focusreg::eval::{EvalOptions, PredictionFile, evaluate_set};
use focusreg::service::proto;

const TOL: f64 = 1e-6;

/// `focusreg register --model ... --scene ...`: the CLI's answer on the same scene.
fn cli_register(set: &SynthSet, scene: &str, out: &std::path::Path) -> PredictionFile {
    let o = Command::new(BIN)
        .arg("register")
        .arg("--model")
        .arg(set.model_path())
        .arg("--scene")
        .arg(set.scene_path(scene))
        .arg("--out")
        .arg(out)
        .env("RUST_LOG", "warn")
        .output()
        .expect("run focusreg register");
    assert!(o.status.success(), "focusreg register: {}", String::from_utf8_lossy(&o.stderr));
    PredictionFile::read(out).expect("CLI prediction file")
}

#[test]
fn grpc_http_and_stream_agree_with_the_cli_and_score_well() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 2, 7);
    let bench = BenchSet::open(&set.root).unwrap();
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    let model = upload_ready(server.http, "nut", &set.model_bytes());
    let version = model["version"].as_u64().unwrap();
    let (grpc_dir, http_dir) = (tmp.path().join("pred-grpc"), tmp.path().join("pred-http"));
    std::fs::create_dir_all(&grpc_dir).unwrap();
    std::fs::create_dir_all(&http_dir).unwrap();
    let rt = runtime();
    let mut c = rt.block_on(server.client());

    for scene in set.scenes() {
        let xyz = set.scene_xyz(&scene);
        let file = set.scene_file(&scene);
        let (unary, stream_xyz, stream_file) = rt.block_on(async {
            let unary = c.register(xyz_request("nut", xyz.clone())).await.expect("Register").into_inner();
            // Chunks that do not fall on point boundaries: the server concatenates before decoding.
            let chunks = stream_chunks("nut", proto::SceneEncoding::XyzF32, &xyz, 100_003);
            let stream_xyz =
                c.register_stream(tokio_stream::iter(chunks)).await.expect("stream").into_inner();
            let chunks = stream_chunks("nut", proto::SceneEncoding::File, &file, 1 << 18);
            let stream_file =
                c.register_stream(tokio_stream::iter(chunks)).await.expect("stream").into_inner();
            (unary, stream_xyz, stream_file)
        });
        for r in [&unary, &stream_xyz, &stream_file] {
            assert_eq!((r.model_id.as_str(), r.model_version), ("nut", version));
            let t = r.timing.expect("timing");
            assert!(t.total_ms > 0.0 && t.preprocess_ms > 0.0 && t.focus_ms > 0.0, "{t:?}");
            for i in &r.instances {
                assert_eq!(i.pose.len(), 16);
                assert!((0.0..=1.0).contains(&i.confidence));
                let (q, tr) = (i.rotation.expect("rotation"), i.translation.expect("translation"));
                // Unit up to the pipeline's float32 arithmetic, and the rotation of `pose`.
                let n = q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z;
                assert!((n - 1.0).abs() < 1e-6, "quaternion norm² {n}: {q:?}");
                let rot =
                    nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
                let m = rot.to_rotation_matrix();
                for (r, c) in (0..3).flat_map(|r| (0..3).map(move |c| (r, c))) {
                    assert!(
                        (m[(r, c)] - i.pose[4 * r + c]).abs() < 1e-6,
                        "rotation vs pose: {q:?} {:?}",
                        i.pose
                    );
                }
                assert_eq!([tr.x, tr.y, tr.z], [i.pose[3], i.pose[7], i.pose[11]]);
            }
        }
        let grpc = grpc_to_predictions(&unary);
        assert!(!grpc.instances.is_empty(), "{scene}: nothing found");
        assert_same_result(&grpc, &grpc_to_predictions(&stream_xyz), TOL, "RegisterStream (xyz) vs Register");
        assert_same_result(
            &grpc,
            &grpc_to_predictions(&stream_file),
            TOL,
            "RegisterStream (file) vs Register",
        );

        let r = http_request(server.http, "POST", "/v1/models/nut/register", &[], &file).unwrap();
        assert_eq!(r.status, 200, "{}", r.text());
        let json = r.json();
        assert_eq!((json["model_id"].as_str(), json["model_version"].as_u64()), (Some("nut"), Some(version)));
        for stage in ["queue", "preprocess", "focus", "match", "refine", "total"] {
            assert!(json["timing_ms"][stage].as_f64().is_some(), "timing_ms.{stage}: {json}");
        }
        let http = http_to_predictions(&r.body);
        assert_same_result(&grpc, &http, TOL, "HTTP vs gRPC");
        // Packed xyz over HTTP too.
        let r =
            http_request(server.http, "POST", "/v1/models/nut/register?encoding=xyz-f32", &[], &xyz).unwrap();
        assert_eq!(r.status, 200, "{}", r.text());
        assert_same_result(&grpc, &http_to_predictions(&r.body), TOL, "HTTP xyz-f32 vs gRPC");

        let cli = cli_register(&set, &scene, &tmp.path().join(format!("{scene}-cli.json")));
        assert_same_result(&cli, &grpc, TOL, "gRPC vs the CLI");

        grpc.write(&PredictionFile::path_for(&grpc_dir, &scene)).unwrap();
        http.write(&PredictionFile::path_for(&http_dir, &scene)).unwrap();
    }

    for (what, dir) in [("gRPC", &grpc_dir), ("HTTP", &http_dir)] {
        let report = evaluate_set(&bench, dir, &EvalOptions::default()).unwrap();
        let o = &report.overall;
        eprintln!("{what}: MR {:.3} MP {:.3} MF {:.3} ({} scenes)", o.mr, o.mp, o.mf, o.scenes);
        assert_eq!((o.scenes, o.failed), (2, 0));
        assert!(o.mf >= 0.85, "{what}: MF {:.3} below the floor (MR {:.3}, MP {:.3})", o.mf, o.mr, o.mp);
    }
}

/// Six clients at once (their work interleaves and batches in the queues) get exactly the
/// answers one client gets alone.
#[test]
fn concurrent_clients_get_the_sequential_answers() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 2, 21);
    let scenes = set.scenes();
    // Six registrations at once on a shared, loaded machine can outlast the default 30 s
    // deadline; this test is about the answers, not the deadline.
    let server = Server::start_ready(&tmp.path().join("data"), &["--default-timeout-ms", "600000"]);
    upload_ready(server.http, "nut", &set.model_bytes());
    let xyz: Vec<Vec<u8>> = scenes.iter().map(|s| set.scene_xyz(s)).collect();
    let rt = runtime();
    let sequential: Vec<PredictionFile> = rt.block_on(async {
        let mut c = server.client().await;
        let mut out = Vec::new();
        for x in &xyz {
            out.push(grpc_to_predictions(
                &c.register(xyz_request("nut", x.clone())).await.unwrap().into_inner(),
            ));
        }
        out
    });
    const CLIENTS: usize = 6;
    let before = Metrics::scrape(server.http);
    let concurrent: Vec<PredictionFile> = rt.block_on(async {
        let mut tasks = Vec::new();
        for k in 0..CLIENTS {
            // Separate connections, as separate cell controllers would have.
            let mut c = server.client().await;
            let x = xyz[k % xyz.len()].clone();
            tasks.push(tokio::spawn(async move { c.register(xyz_request("nut", x)).await }));
        }
        let mut out = Vec::new();
        for t in tasks {
            out.push(grpc_to_predictions(&t.await.unwrap().expect("concurrent Register").into_inner()));
        }
        out
    });
    for (k, r) in concurrent.iter().enumerate() {
        assert_same_result(&sequential[k % scenes.len()], r, TOL, &format!("client {k} vs sequential"));
    }
    // They did overlap: six requests on two workers wait for each other.
    let queued = |m: &Metrics| m.sum("focusreg_stage_duration_seconds_sum", &[("stage", "queue")]);
    let waited = queued(&Metrics::scrape(server.http)) - queued(&before);
    assert!(waited > 0.2, "six concurrent clients queued only {waited:.3} s in all");
}
