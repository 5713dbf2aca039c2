//! Degenerate but valid scenes give a clear answer (no instance) or a clear error, never a
//! panic or a run that takes for ever: all points on a plane, one point, duplicated points,
//! a model larger than the scene, and a scene in millimetres (scale x1000). Through the
//! pipeline, and the error cases through the service (HTTP 400 with the reason).

mod common;

use std::sync::Arc;
use std::time::{Duration, Instant};

use common::*;
use focusreg::cloud::PointCloud;
use focusreg::model::{PrepareParams, PreparedModel};
use focusreg::pipeline::{Pipeline, PipelineError, RegisterOptions};
use focusreg::scene::SceneError;
use focusreg::service::scene_input::pack_xyz_f32;
use focusreg::synth::scene::quick_scene;
use focusreg::synth::shapes::builtin;
use nalgebra::Point3;

fn nut() -> (focusreg::cloud::Mesh, Arc<PreparedModel>) {
    let mesh = builtin("nut").unwrap();
    let model = PreparedModel::prepare(&mesh, &PrepareParams::default()).unwrap();
    (mesh, Arc::new(model))
}

fn register(scan: &PointCloud, model: &Arc<PreparedModel>) -> Result<usize, PipelineError> {
    let t0 = Instant::now();
    let r = Pipeline::geometric().register(scan, model, &RegisterOptions::default());
    // Not a timing assert on the result: a guard against a degenerate input that makes the
    // pipeline run away (generous for a loaded CI machine).
    assert!(t0.elapsed() < Duration::from_secs(120), "took {:?}", t0.elapsed());
    r.map(|r| r.instances.len())
}

/// A bin floor and nothing else: a 0.5 m square at 0.8 m, 1 mm noise-free grid.
fn plane() -> PointCloud {
    let n = 250;
    let pts = (0..n * n)
        .map(|i| Point3::new((i % n) as f32 * 0.002 - 0.25, (i / n) as f32 * 0.002 - 0.25, 0.8))
        .collect();
    PointCloud::new(pts)
}

#[test]
fn degenerate_scenes_through_the_pipeline() {
    let (mesh, model) = nut();
    // All points on a plane: a valid scene with no part in it.
    assert_eq!(register(&plane(), &model), Ok(0), "a bare plane");
    // Not asserted: with support-plane removal off (`--keep-planes`), a bare plane gives false
    // positives (41 "nuts" at confidence >= 0.6 were seen: the nut's flat face is explained by
    // the plane). RELIABILITY.md lists it as an open finding.
    // One point, and one point repeated: too few to register, said so.
    let one = PointCloud::new(vec![Point3::new(0.0, 0.0, 0.7)]);
    assert!(matches!(
        register(&one, &model),
        Err(PipelineError::Scene(SceneError::TooFewPoints { got: 1, .. }))
    ));
    let same = PointCloud::new(vec![Point3::new(0.01, 0.0, 0.7); 5000]);
    assert!(matches!(
        register(&same, &model),
        Err(PipelineError::Scene(SceneError::TooFewPoints { got: 1, .. }))
    ));
    // Every point of a real scene duplicated: the same parts are found.
    let scene = PointCloud::new(quick_scene(&mesh, 4, 3).scan.points);
    let found = register(&scene, &model).unwrap();
    assert!(found >= 2, "the plain scene: {found} instances");
    let doubled = PointCloud::new(scene.points.iter().flat_map(|p| [*p, *p, *p]).collect::<Vec<_>>());
    assert_eq!(register(&doubled, &model), Ok(found), "duplicated points change the answer");
    // A model 20 times larger than the parts in the scene: nothing matches, or the scene is
    // too small at the model's voxel size; either way no instance and no panic.
    let mut big = mesh.clone();
    big.vertices.iter_mut().for_each(|v| v.coords *= 20.0);
    let big = Arc::new(PreparedModel::prepare(&big, &PrepareParams::default()).unwrap());
    match register(&scene, &big) {
        Ok(n) => assert_eq!(n, 0, "a 20x model found in a scene of small nuts"),
        Err(e) => assert!(matches!(e, PipelineError::Scene(SceneError::TooFewPoints { .. })), "{e}"),
    }
    // The scene in millimetres: refused at once with a units hint.
    let mm = PointCloud::new(scene.points.iter().map(|p| Point3::from(p.coords * 1000.0)).collect());
    let t0 = Instant::now();
    let e = register(&mm, &model).unwrap_err();
    assert!(matches!(e, PipelineError::Scene(SceneError::ImplausibleScale { .. })), "{e}");
    assert!(e.to_string().contains("millimetres"), "{e}");
    assert!(t0.elapsed() < Duration::from_secs(10), "the check comes before the work");
    // The same scene in metres far away is fine (distance is not extent).
    let far = PointCloud::new(scene.points.iter().map(|p| Point3::new(p.x, p.y, p.z + 5.0)).collect());
    assert!(register(&far, &model).is_ok());
}

#[test]
fn degenerate_scenes_through_the_service() {
    let tmp = tempfile::tempdir().unwrap();
    // A deadline no loaded CI machine reaches: this test is about the answers.
    let server = Server::start_ready(&tmp.path().join("data"), &["--default-timeout-ms", "600000"]);
    let mesh = builtin("nut").unwrap();
    upload_ready(server.http, "nut", &builtin_stl("nut"));
    let post = |points: &[Point3<f32>]| {
        http_request(
            server.http,
            "POST",
            "/v1/models/nut/register?encoding=xyz-f32",
            &[],
            &pack_xyz_f32(points),
        )
        .unwrap()
    };
    let r = post(&plane().points);
    assert_eq!(r.status, 200, "{}", r.text());
    assert!(r.json()["instances"].as_array().unwrap().is_empty());
    let r = post(&[Point3::new(0.0, 0.0, 0.7)]);
    assert_eq!((r.status, r.error_kind().as_str()), (400, "invalid_argument"));
    assert!(r.text().contains("at least"), "{}", r.text());
    let scene = quick_scene(&mesh, 3, 5).scan;
    let mm: Vec<Point3<f32>> = scene.points.iter().map(|p| Point3::from(p.coords * 1000.0)).collect();
    let r = post(&mm);
    assert_eq!((r.status, r.error_kind().as_str()), (400, "invalid_argument"));
    assert!(r.text().contains("millimetres"), "{}", r.text());
    // And the server is fine afterwards.
    assert_eq!(post(&scene.points).status, 200);
}
