//! Parity of the learned focusing network with its training code, on committed golden data
//! (`tests/data/focus_golden`, made by `train/export.py` from a `focusreg train-data` sample of
//! an object outside the training range):
//! - the Rust pre-processing of the raw scene and model reproduces the golden inputs;
//! - ONNX Runtime from Rust reproduces the PyTorch outputs within 1e-4;
//! - the Rust post-processing gives the Python centers.
//!
//! Needs the ONNX Runtime library (`scripts/setup.sh`; cargo's config points `ORT_DYLIB_PATH` at it).

use std::path::{Path, PathBuf};

use focusreg::cloud::{ReadOptions, read_cloud, read_mesh};
use focusreg::learned::dataset::read_inputs;
use focusreg::learned::focuser::{centers_from, model_inputs, to_diameters};
use focusreg::learned::inputs::build;
use focusreg::learned::npy::Array;
use focusreg::learned::runtime::{ModelFeatures, SceneOutputs};
use focusreg::learned::{FocusNetConfig, FocusNetwork, LearnedError};
use focusreg::model::{PrepareParams, PreparedModel};
use focusreg::scene::prepare_scene;

mod golden;
use golden::{assert_same_inputs, max_abs_diff};

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/focus_golden")
}

fn network() -> FocusNetwork {
    FocusNetwork::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("models/focus"), 1, 1)
        .expect("the shipped focusing network loads (run scripts/setup.sh for the ONNX Runtime library)")
}

fn f32s(name: &str) -> Array<f32> {
    golden::f32s(&golden_dir(), name)
}

#[test]
fn preprocessing_reproduces_the_golden_inputs() {
    let cfg = network().config;
    assert_eq!(cfg, FocusNetConfig::default(), "shipped config.json and the built-in defaults differ");
    let read = ReadOptions::default();
    let mesh = read_mesh(&golden_dir().join("model.stl"), &read).unwrap();
    let model = PreparedModel::prepare(&mesh, &PrepareParams::default()).unwrap();
    let scan = read_cloud(&golden_dir().join("scene.ply"), &read).unwrap();
    let scene = prepare_scene(&scan, &model, true, focusreg::deadline::Deadline::NONE).unwrap();
    let scene_inputs = build(&to_diameters(&scene.fine.points, model.diameter), &cfg, true).unwrap();
    assert_same_inputs(&scene_inputs, &read_inputs(&golden_dir(), "scene", 3).unwrap());
    assert_same_inputs(
        &model_inputs(&model, &cfg).unwrap(),
        &read_inputs(&golden_dir(), "model", 3).unwrap(),
    );
}

#[test]
fn onnx_outputs_and_centers_match_pytorch() {
    let net = network();
    let model_in = read_inputs(&golden_dir(), "model", 3).unwrap();
    let scene_in = read_inputs(&golden_dir(), "scene", 3).unwrap();
    let features = net.model_features(&model_in).unwrap();
    let want = f32s("out_model_layers.npy");
    assert_eq!(features.shape.to_vec(), want.shape);
    let d = max_abs_diff(&features.data, &want.data);
    assert!(d <= 1e-4, "model branch differs by {d}");
    // The scene branch on the golden model features, so that its error is its own.
    let golden_features = ModelFeatures { network: net.id.clone(), shape: features.shape, data: want.data };
    let out = net.scene_outputs(&scene_in, &golden_features).unwrap();
    let obj = f32s("out_objectness.npy");
    let off = f32s("out_offset.npy");
    let (d_obj, d_off) = (max_abs_diff(&out.objectness, &obj.data), max_abs_diff(&out.offset, &off.data));
    assert!(d_obj <= 1e-4 && d_off <= 1e-4, "scene branch differs: objectness {d_obj}, offset {d_off}");
    // Post-processing on the PyTorch outputs gives the Python centers, in the same order.
    let torch_out = SceneOutputs { objectness: obj.data, offset: off.data };
    let centers = centers_from(scene_in.nodes(), &torch_out, &net.config);
    let want_c = f32s("out_centers.npy");
    let want_s = f32s("out_center_scores.npy");
    assert!(!centers.is_empty(), "the golden scene should yield centers");
    assert_eq!(centers.len(), want_c.shape[0]);
    for (k, (c, s)) in centers.iter().enumerate() {
        for a in 0..3 {
            assert!((c[a] - want_c.data[3 * k + a]).abs() <= 1e-4, "center {k} differs");
        }
        assert!((s - want_s.data[k]).abs() <= 1e-3 * want_s.data[k].max(1.0), "score {k} differs");
    }
    // And on the ONNX outputs too (within the parity tolerance the clusters do not change).
    assert_eq!(centers_from(scene_in.nodes(), &out, &net.config).len(), centers.len());
}

#[test]
fn stale_features_and_bad_weights_are_clear_errors() {
    let net = network();
    let scene_in = read_inputs(&golden_dir(), "scene", 3).unwrap();
    let stale =
        ModelFeatures { network: "focusnet-00000000".into(), shape: [3, 1, 64], data: vec![0.0; 64 * 3] };
    assert!(matches!(net.scene_outputs(&scene_in, &stale), Err(LearnedError::StaleFeatures { .. })));
    let empty = tempfile::tempdir().unwrap();
    assert!(matches!(FocusNetwork::load(empty.path(), 1, 1), Err(LearnedError::Weights { .. })));
    std::fs::write(empty.path().join("config.json"), serde_json::to_vec(&FocusNetConfig::default()).unwrap())
        .unwrap();
    std::fs::write(empty.path().join("model_branch.onnx"), b"not a graph").unwrap();
    std::fs::write(empty.path().join("scene_branch.onnx"), b"not a graph").unwrap();
    assert!(matches!(FocusNetwork::load(empty.path(), 1, 1), Err(LearnedError::Weights { .. })));
}
