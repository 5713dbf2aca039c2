//! Training samples on disk: one folder per scene holding the network inputs of the scene and
//! of its model (`.npy`, written by the same code that builds them at inference) and the
//! targets. `train/` reads these folders; the parity tests read the golden one back.
//!
//! ```text
//! <sample>/scene_points_<l>.npy  f32 [n_l, 3]     level points (diameters)
//! <sample>/scene_neighbors_<l>.npy i64 [n_l, h_l] radius neighbours (shadow = n_l)
//! <sample>/scene_pool_<l>.npy    i64 [n_l, p_l]   neighbours in level l-1 (l >= 1)
//! <sample>/scene_knn.npy, scene_dist.npy, scene_angle.npy, scene_geodesic.npy
//! <sample>/model_*.npy           the same for the model (no geodesic)
//! <sample>/node_instance.npy, node_offset.npy, pairs.npy, centers.npy   targets
//! ```
//!
//! Matching samples (one crop each) use prefixes `crop_` and `model_` (both with geodesics),
//! plus `<prefix>_up_1.npy` (level-1 parents), `crop_inst_{1,2}.npy` and `gt_pose.npy`.

use std::path::Path;

use nalgebra::Point3;

use super::inputs::{Level, NetInputs, NodeGraph, Pool};
use super::match_inputs::MatchSide;
use super::match_targets::MatchTargets;
use super::npy::Array;
use super::targets::FocusTargets;

fn points_array(points: &[Point3<f32>]) -> Array<f32> {
    Array::new(vec![points.len(), 3], points.iter().flat_map(|p| [p.x, p.y, p.z]).collect())
}

/// Writes one branch's inputs with file names starting `prefix_`.
pub fn write_inputs(dir: &Path, prefix: &str, inp: &NetInputs) -> std::io::Result<()> {
    let file = |name: String| dir.join(format!("{prefix}_{name}.npy"));
    for (l, level) in inp.levels.iter().enumerate() {
        points_array(&level.points).write(&file(format!("points_{l}")))?;
        Array::new(vec![level.len(), level.width], level.neighbors.clone())
            .write(&file(format!("neighbors_{l}")))?;
        if l > 0 {
            let pool = &inp.pools[l - 1];
            Array::new(vec![level.len(), pool.width], pool.indices.clone())
                .write(&file(format!("pool_{l}")))?;
        }
    }
    let g = &inp.graph;
    let n = inp.nodes().len();
    Array::new(vec![n, g.k], g.knn.clone()).write(&file("knn".into()))?;
    Array::new(vec![n, g.k], g.dist.clone()).write(&file("dist".into()))?;
    Array::new(vec![n, g.k, g.angle_k], g.angle.clone()).write(&file("angle".into()))?;
    if let Some(geo) = &g.geodesic {
        Array::new(vec![n, g.k], geo.clone()).write(&file("geodesic".into()))?;
    }
    Ok(())
}

/// Reads back what [`write_inputs`] wrote (`levels` levels).
pub fn read_inputs(dir: &Path, prefix: &str, levels: usize) -> Result<NetInputs, String> {
    let file = |name: String| dir.join(format!("{prefix}_{name}.npy"));
    let mut out_levels = Vec::new();
    let mut pools = Vec::new();
    for l in 0..levels {
        let p = Array::<f32>::read(&file(format!("points_{l}")))?;
        let nb = Array::<i64>::read(&file(format!("neighbors_{l}")))?;
        let points = p.data.chunks_exact(3).map(|c| Point3::new(c[0], c[1], c[2])).collect();
        out_levels.push(Level { points, width: nb.shape[1], neighbors: nb.data });
        if l > 0 {
            let pool = Array::<i64>::read(&file(format!("pool_{l}")))?;
            pools.push(Pool { width: pool.shape[1], indices: pool.data });
        }
    }
    let knn = Array::<i64>::read(&file("knn".into()))?;
    let dist = Array::<f32>::read(&file("dist".into()))?;
    let angle = Array::<f32>::read(&file("angle".into()))?;
    let geo_path = file("geodesic".into());
    let geodesic = if geo_path.exists() { Some(Array::<f32>::read(&geo_path)?.data) } else { None };
    let graph = NodeGraph {
        k: knn.shape[1],
        angle_k: angle.shape[2],
        knn: knn.data,
        dist: dist.data,
        angle: angle.data,
        geodesic,
    };
    Ok(NetInputs { levels: out_levels, pools, graph })
}

/// Writes the targets of a sample.
pub fn write_targets(dir: &Path, t: &FocusTargets, n_model_nodes: usize) -> std::io::Result<()> {
    let n = t.node_instance.len();
    Array::new(vec![n], t.node_instance.clone()).write(&dir.join("node_instance.npy"))?;
    Array::new(vec![n, 3], t.offsets.clone()).write(&dir.join("node_offset.npy"))?;
    Array::new(vec![n, n_model_nodes], t.pairs.clone()).write(&dir.join("pairs.npy"))?;
    Array::new(vec![t.centers.len() / 3, 3], t.centers.clone()).write(&dir.join("centers.npy"))?;
    Ok(())
}

/// Writes one side of a matching sample: its inputs (`prefix_*`) and `prefix_up_1.npy`.
pub fn write_match_side(dir: &Path, prefix: &str, side: &MatchSide) -> std::io::Result<()> {
    write_inputs(dir, prefix, &side.inputs)?;
    Array::new(vec![side.up_1.len()], side.up_1.clone()).write(&dir.join(format!("{prefix}_up_1.npy")))
}

/// Reads back what [`write_match_side`] wrote.
pub fn read_match_side(dir: &Path, prefix: &str, levels: usize) -> Result<MatchSide, String> {
    let inputs = read_inputs(dir, prefix, levels)?;
    let up_1 = Array::<i64>::read(&dir.join(format!("{prefix}_up_1.npy")))?.data;
    Ok(MatchSide { inputs, up_1 })
}

/// Writes the targets of a matching sample (`crop_inst_1.npy`, `crop_inst_2.npy`, `gt_pose.npy`).
pub fn write_match_targets(dir: &Path, t: &MatchTargets) -> std::io::Result<()> {
    Array::new(vec![t.inst_1.len()], t.inst_1.clone()).write(&dir.join("crop_inst_1.npy"))?;
    Array::new(vec![t.inst_2.len()], t.inst_2.clone()).write(&dir.join("crop_inst_2.npy"))?;
    Array::new(vec![4, 4], t.gt_pose.to_vec()).write(&dir.join("gt_pose.npy"))
}
