//! Parity of the learned matching network with its training code, on committed golden data
//! (`tests/data/match_golden`, made by `train/export_match.py` from a `focusreg train-match-data`
//! crop of a validation object, outside the training objects):
//! - the Rust pre-processing rebuilds the golden crop and model inputs;
//! - ONNX Runtime from Rust reproduces the PyTorch outputs of the three graphs within 1e-4;
//! - the Rust post-processing (masks, coarse matching, Sinkhorn, local-to-global) gives the
//!   Python correspondences and poses.
//!
//! Needs the ONNX Runtime library (`scripts/setup.sh`; cargo's config points `ORT_DYLIB_PATH` at it).

use std::path::{Path, PathBuf};

use nalgebra::{Matrix4, Point3};

use focusreg::cloud::{ReadOptions, read_mesh};
use focusreg::learned::LearnedError;
use focusreg::learned::dataset::read_match_side;
use focusreg::learned::match_inputs::MatchSide;
use focusreg::learned::match_post::{MatchOutputs, Side, postprocess};
use focusreg::learned::match_runtime::MatchNetwork;
use focusreg::learned::match_views::{model_center, model_view_sides};
use focusreg::learned::matcher::match_model_side;
use focusreg::model::{PrepareParams, PreparedModel};

mod golden;
use golden::{assert_same_inputs, f32s, i64s, max_abs_diff};

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/match_golden")
}

fn network() -> MatchNetwork {
    MatchNetwork::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("models/match"), 1, 1)
        .expect("the shipped matching network loads (run scripts/setup.sh for the ONNX Runtime library)")
}

fn points(a: &[f32]) -> Vec<Point3<f32>> {
    a.chunks_exact(3).map(|c| Point3::new(c[0], c[1], c[2])).collect()
}

/// The model's center in the golden model side's frame (read only by networks trained on views).
fn golden_center() -> [f32; 3] {
    let path = dir().join("model_center.npy");
    if !path.exists() {
        return [0.0; 3];
    }
    f32s(&dir(), "model_center.npy").data.try_into().expect("three values")
}

fn torch_outputs() -> MatchOutputs {
    let o = |n: &str| f32s(&dir(), &format!("out_{n}.npy")).data;
    MatchOutputs {
        inst_logit: o("inst_logit"),
        overlap_logit: o("overlap_logit"),
        crop_node_feat: o("crop_node_feat"),
        model_node_feat: o("model_node_feat"),
        crop_fine_feat: o("crop_fine_feat"),
        model_fine_feat: o("model_fine_feat"),
    }
}

#[test]
fn preprocessing_rebuilds_the_golden_inputs() {
    let net = network();
    let crop = read_match_side(&dir(), "crop", 3).unwrap();
    let rebuilt =
        MatchSide::build(&points(&f32s(&dir(), "crop_source.npy").data), &net.config.inputs).unwrap();
    assert_same_inputs(&rebuilt.inputs, &crop.inputs);
    assert_eq!(rebuilt.up_1, crop.up_1);
    let mesh = read_mesh(&dir().join("model.stl"), &ReadOptions::default()).unwrap();
    let model = PreparedModel::prepare(&mesh, &PrepareParams::default()).unwrap();
    // A network trained on views was exported with a crop's view of the model (meta.json's
    // model_view), otherwise with the whole model.
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir().join("meta.json")).unwrap()).unwrap();
    let side = match meta["model_view"].as_u64() {
        Some(k) => {
            assert_eq!(
                meta["model_views"].as_u64(),
                Some(net.config.model_views as u64),
                "views of the golden crop"
            );
            model_view_sides(&model, &net.config.inputs, net.config.model_views)[k as usize].clone().unwrap()
        }
        None => match_model_side(&model, &net).unwrap(),
    };
    if dir().join("model_center.npy").exists() {
        assert_eq!(
            model_center(&model).to_vec(),
            f32s(&dir(), "model_center.npy").data,
            "the model's center"
        );
    }
    let golden_model = read_match_side(&dir(), "model", 3).unwrap();
    assert_same_inputs(&side.inputs, &golden_model.inputs);
    assert_eq!(side.up_1, golden_model.up_1);
}

#[test]
fn onnx_outputs_match_pytorch() {
    let net = network();
    let model_side = read_match_side(&dir(), "model", 3).unwrap();
    let crop = read_match_side(&dir(), "crop", 3).unwrap();
    let mut features = net.model_features(&model_side, &golden_center()).unwrap();
    let (nodes, fine) = (f32s(&dir(), "out_model_nodes.npy"), f32s(&dir(), "out_model_fine.npy"));
    let (dn, df) = (max_abs_diff(&features.nodes, &nodes.data), max_abs_diff(&features.fine, &fine.data));
    assert!(dn <= 1e-4 && df <= 1e-4, "model branch differs: nodes {dn}, fine {df}");
    let mut crop_features = net.crop_features(&crop).unwrap();
    let (crop_nodes, crop_fine) = (f32s(&dir(), "out_crop_nodes.npy"), f32s(&dir(), "out_crop_fine.npy"));
    let (dn, df) = (
        max_abs_diff(&crop_features.nodes, &crop_nodes.data),
        max_abs_diff(&crop_features.fine, &crop_fine.data),
    );
    assert!(dn <= 1e-4 && df <= 1e-4, "crop branch differs: nodes {dn}, fine {df}");
    // The proposal branch on the golden features of both sides, so that its error is its own.
    features.nodes = nodes.data;
    features.fine = fine.data;
    crop_features.nodes = crop_nodes.data;
    crop_features.fine = crop_fine.data;
    let out = net.proposal_outputs(&crop, &crop_features, &features).unwrap();
    let want = torch_outputs();
    for (name, a, b) in [
        ("inst_logit", &out.inst_logit, &want.inst_logit),
        ("overlap_logit", &out.overlap_logit, &want.overlap_logit),
        ("crop_node_feat", &out.crop_node_feat, &want.crop_node_feat),
        ("model_node_feat", &out.model_node_feat, &want.model_node_feat),
        ("crop_fine_feat", &out.crop_fine_feat, &want.crop_fine_feat),
        ("model_fine_feat", &out.model_fine_feat, &want.model_fine_feat),
    ] {
        let d = max_abs_diff(a, b);
        assert!(d <= 1e-4, "{name} differs by {d}");
    }
}

#[test]
fn postprocessing_matches_python() {
    let net = network();
    let crop = read_match_side(&dir(), "crop", 3).unwrap();
    let model = read_match_side(&dir(), "model", 3).unwrap();
    let r = postprocess(
        &torch_outputs(),
        &Side { points_1: crop.level(1), up_1: &crop.up_1 },
        &Side { points_1: model.level(1), up_1: &model.up_1 },
        net.config.inputs.d_model,
        net.config.c_fine,
        &net.config.matching,
    );
    let corr = f32s(&dir(), "pp_corr.npy");
    assert!(!r.corr.is_empty(), "the golden crop should give correspondences");
    assert_eq!(r.corr.len(), corr.shape[0], "number of correspondences");
    for (k, c) in r.corr.iter().enumerate() {
        let w = &corr.data[3 * k..3 * k + 3];
        assert_eq!((c.0, c.1), (w[0] as usize, w[1] as usize), "correspondence {k}");
        assert!((c.2 - w[2] as f64).abs() < 1e-5, "weight {k}: {} vs {}", c.2, w[2]);
    }
    let pairs = i64s(&dir(), "pp_node_pairs.npy");
    let got: Vec<i64> = r.node_pairs.iter().flat_map(|&(i, j)| [i as i64, j as i64]).collect();
    assert_eq!(got, pairs.data, "coarse node pairs");
    let hyps = f32s(&dir(), "pp_hyps.npy");
    assert_eq!(r.hypotheses.len(), hyps.shape[0], "number of hypotheses");
    for (k, h) in r.hypotheses.iter().enumerate() {
        let m: Matrix4<f64> = h.to_homogeneous();
        let want = &hyps.data[16 * k..16 * (k + 1)];
        for i in 0..4 {
            for j in 0..4 {
                let d = (m[(i, j)] - want[4 * i + j] as f64).abs();
                assert!(d < 1e-4, "hypothesis {k} entry ({i}, {j}) differs by {d}");
            }
        }
    }
}

#[test]
fn stale_features_and_missing_weights_are_clear_errors() {
    let net = network();
    let model_side = read_match_side(&dir(), "model", 3).unwrap();
    let crop = read_match_side(&dir(), "crop", 3).unwrap();
    let mut features = net.model_features(&model_side, &golden_center()).unwrap();
    features.network = "matchnet-00000000".into();
    let crop_features = net.crop_features(&crop).unwrap();
    assert!(matches!(
        net.proposal_outputs(&crop, &crop_features, &features),
        Err(LearnedError::StaleFeatures { .. })
    ));
    let empty = tempfile::tempdir().unwrap();
    assert!(matches!(MatchNetwork::load(empty.path(), 1, 1), Err(LearnedError::Weights { .. })));
}
