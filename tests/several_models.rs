//! Several parts per request (kitting, mixed bins): on a generated bin of nuts and hex prisms,
//! one request for both models finds both parts' instances, each tagged with its model, and
//! no instance of one model sits on a part of the other (a surface claimed by one model's
//! instance cannot support another's). Then the same through the service, on both protocols,
//! with the errors of a bad model list.

mod common;

use std::sync::Arc;

use common::*;
use focusreg::cloud::PointCloud;
use focusreg::model::{PrepareParams, PreparedModel};
use focusreg::pipeline::{Pipeline, RegisterOptions};
use focusreg::scene::Acquisition;
use focusreg::service::proto;
use focusreg::service::scene_input::pack_xyz_f32;
use focusreg::synth::bin::{BinSpec, bin_for};
use focusreg::synth::placement::BodyKind;
use focusreg::synth::scene::{SceneParams, Setup, simulate};
use focusreg::synth::shapes::builtin;
use nalgebra::Point3;

/// A bin of `n_nuts` nuts and `n_others` copies of the built-in part `other`: the scan and
/// each part's true centers (camera frame), with the share of each nut the camera sees.
struct MixedBin {
    scan: PointCloud,
    nuts: Vec<(Point3<f64>, f64)>,
    others: Vec<Point3<f64>>,
}

fn mixed_bin(other: &str, n_nuts: usize, n_others: usize, seed: u64) -> MixedBin {
    let (nut, other) = (builtin("nut").unwrap(), builtin(other).unwrap());
    let (lo, hi) = focusreg::geometry::sampling::bounds(&other.vertices);
    let e = (hi - lo).cast::<f64>();
    let bin = BinSpec { inner: bin_for([e.x, e.y, e.z], n_nuts + n_others), wall: 0.008 };
    let setup = Setup::new(bin, (640, 480), 40.0, 0.64);
    let params = SceneParams { distractors: vec![other.clone(); n_others], ..SceneParams::default() };
    let sim = simulate(&nut, n_nuts, seed, &setup, &params);
    // Each part's center in its own frame, prepared once per mesh.
    let center = |mesh: &focusreg::cloud::Mesh| {
        PreparedModel::prepare(mesh, &PrepareParams::default()).unwrap().center
    };
    let (nut_center, other_center) = (center(&nut), center(&other));
    let nuts = sim.instances.iter().map(|i| (i.pose * nut_center, i.visib_fract())).collect();
    let others = sim
        .pile
        .bodies
        .iter()
        .filter(|b| matches!(b.kind, BodyKind::Clutter(_)))
        .map(|b| setup.t_cam_world * b.pose * other_center)
        .collect();
    MixedBin { scan: PointCloud::new(sim.scan.points), nuts, others }
}

fn nearest(c: &Point3<f64>, among: &[Point3<f64>]) -> f64 {
    among.iter().map(|g| (g - c).norm()).fold(f64::INFINITY, f64::min)
}

#[test]
fn one_request_for_two_models_finds_both_parts_and_keeps_them_apart() {
    // Hex prisms look like nuts from most sides: alone, the nut model is found on prisms too.
    let bin = mixed_bin("hex_prism", 5, 4, 21);
    let models: Vec<Arc<PreparedModel>> = ["nut", "hex_prism"]
        .iter()
        .map(|n| Arc::new(PreparedModel::prepare(&builtin(n).unwrap(), &PrepareParams::default()).unwrap()))
        .collect();
    let nuts: Vec<Point3<f64>> = bin.nuts.iter().map(|n| n.0).collect();
    let truth = |k: usize| if k == 0 { (&nuts, &bin.others) } else { (&bin.others, &nuts) };
    let on = |c: &Point3<f64>, parts: &[Point3<f64>], k: usize| nearest(c, parts) < 0.15 * models[k].diameter;
    let opts = RegisterOptions::default();
    let nuts_alone = Pipeline::geometric().register(&bin.scan, &models[0], &opts).unwrap();
    let on_prisms = nuts_alone.instances.iter().filter(|i| on(&i.center, &bin.others, 0)).count();
    assert!(on_prisms > 0, "the nut model alone no longer fires on prisms: the scene tests nothing");

    let r = Pipeline::geometric().register_models(&bin.scan, Acquisition::Unknown, &models, &opts).unwrap();
    // Every instance lies on a part of its own model: the prisms' surface went to the prisms.
    for i in &r.instances {
        let (own, other) = truth(i.model);
        assert!(
            on(&i.center, own, i.model),
            "model {} instance at {:?} ({:.3}) is on none of its parts ({:.1} mm; the other model's {:.1} mm)",
            i.model,
            i.center,
            i.confidence,
            1e3 * nearest(&i.center, own),
            1e3 * nearest(&i.center, other)
        );
    }
    // Both parts are found: the nuts the camera sees well, and the prisms the nut model alone
    // took for nuts.
    let of = |k: usize| r.instances.iter().filter(move |i| i.model == k);
    let seen: Vec<&Point3<f64>> = bin.nuts.iter().filter(|n| n.1 > 0.6).map(|n| &n.0).collect();
    let found = seen.iter().filter(|g| of(0).any(|i| on(&i.center, &[***g], 0))).count();
    assert_eq!(found, seen.len(), "{} nuts found, {} well seen", of(0).count(), seen.len());
    assert!(
        of(1).count() >= on_prisms,
        "{} prisms found, the nut model alone took {on_prisms}",
        of(1).count()
    );
    // One instance per part.
    for (k, a) in r.instances.iter().enumerate() {
        for b in &r.instances[..k] {
            assert!(
                (a.center - b.center).norm() > 0.2 * models[a.model].diameter,
                "two instances on one part"
            );
        }
    }
}

#[test]
fn the_service_tags_instances_with_their_model_on_both_protocols() {
    let tmp = tempfile::tempdir().unwrap();
    let bin = mixed_bin("screw", 4, 3, 22);
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    upload_ready(server.http, "nut", &builtin_stl("nut"));
    upload_ready(server.http, "screw", &builtin_stl("screw"));
    let xyz = pack_xyz_f32(&bin.scan.points);

    let r = http_request(server.http, "POST", "/v1/register?models=nut,screw&encoding=xyz-f32", &[], &xyz)
        .unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    let http = r.json();
    let models: Vec<&str> =
        http["models"].as_array().unwrap().iter().map(|m| m["id"].as_str().unwrap()).collect();
    assert_eq!(models, ["nut", "screw"]);
    let tags: Vec<&str> =
        http["instances"].as_array().unwrap().iter().map(|i| i["model_id"].as_str().unwrap()).collect();
    assert!(tags.contains(&"nut") && tags.contains(&"screw"), "{tags:?}");

    let rt = runtime();
    rt.block_on(async {
        let mut c = server.client().await;
        let req = proto::RegisterRequest {
            model_id: "nut".into(),
            model_ids: vec!["screw".into()],
            ..xyz_request("", xyz.clone())
        };
        let g = c.register(req).await.unwrap().into_inner();
        let grpc_tags: Vec<&str> = g.instances.iter().map(|i| i.model_id.as_str()).collect();
        assert_eq!(grpc_tags, tags, "gRPC and HTTP give the same instances");
        assert_eq!(g.models.len(), 2);
        assert_eq!((g.model_id.as_str(), g.models[1].id.as_str()), ("nut", "screw"));
        // The same through the streamed call, header with both models.
        let header = proto::RegisterHeader {
            model_id: String::new(),
            model_ids: vec!["nut".into(), "screw".into()],
            encoding: proto::SceneEncoding::XyzF32 as i32,
            options: None,
        };
        let mut chunks =
            vec![proto::RegisterChunk { part: Some(proto::register_chunk::Part::Header(header)) }];
        chunks
            .push(proto::RegisterChunk { part: Some(proto::register_chunk::Part::Data(xyz.clone().into())) });
        let s = c.register_stream(tokio_stream::iter(chunks)).await.unwrap().into_inner();
        assert_eq!(s.instances.len(), g.instances.len());
        // A bad list: unknown, repeated, none, too many.
        let bad = |ids: Vec<&str>| proto::RegisterRequest {
            model_ids: ids.into_iter().map(String::from).collect(),
            ..xyz_request("", xyz.clone())
        };
        let e = c.register(bad(vec!["nut", "gear"])).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::NotFound, "{e:?}");
        assert!(e.message().contains("gear"), "{}", e.message());
        let e = c.register(bad(vec!["nut", "nut"])).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
        let e = c.register(bad(vec![])).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
        let e = c.register(bad(vec!["nut"; 9])).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
    });
    let r = http_request(server.http, "POST", "/v1/register?encoding=xyz-f32", &[], &xyz).unwrap();
    assert_eq!((r.status, r.error_kind().as_str()), (400, "invalid_argument"), "{}", r.text());
    let r = http_request(server.http, "POST", "/v1/register?models=nut,gear&encoding=xyz-f32", &[], &xyz)
        .unwrap();
    assert_eq!(r.status, 404, "{}", r.text());
}
