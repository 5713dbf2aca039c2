//! Learned focusing as a [`Focuser`]: the network scores every superpoint for objectness and
//! predicts the offset to its instance's center; object superpoints, shifted by their offsets,
//! pile up at the centers, which DBSCAN separates (the reference's inference, §1.4 of the
//! digest). Mirrors `train/postprocess.py` exactly, which the parity test checks.

use std::sync::Arc;

use nalgebra::Point3;

use super::config::FocusNetConfig;
use super::inputs::{NetInputs, build};
use super::runtime::{FocusNetwork, LearnedError, SceneOutputs};
use crate::deadline::Deadline;
use crate::focus::{Center, FocusError, Focuser};
use crate::geometry::dbscan::dbscan;
use crate::model::PreparedModel;
use crate::scene::SceneData;

/// Scales metres to model diameters.
pub fn to_diameters(points: &[Point3<f32>], diameter: f64) -> Vec<Point3<f32>> {
    let s = (1.0 / diameter) as f32;
    points.iter().map(|p| Point3::new(p.x * s, p.y * s, p.z * s)).collect()
}

/// The model-branch inputs of a prepared model (its voxel-size surface samples).
pub fn model_inputs(model: &PreparedModel, cfg: &FocusNetConfig) -> Option<NetInputs> {
    build(&to_diameters(&model.samples.points, model.diameter), cfg, false)
}

/// Centers (diameters) and scores from the scene-branch outputs: nodes above the objectness
/// threshold, shifted by their offsets, clustered; score = summed object probability.
pub fn centers_from(
    nodes: &[Point3<f32>],
    out: &SceneOutputs,
    cfg: &FocusNetConfig,
) -> Vec<(Point3<f32>, f32)> {
    let mut shifted = Vec::new();
    let mut prob = Vec::new();
    for (i, node) in nodes.iter().enumerate() {
        let logit = out.objectness[i];
        if logit > cfg.objectness_logit {
            shifted.push(Point3::new(
                node.x + out.offset[3 * i],
                node.y + out.offset[3 * i + 1],
                node.z + out.offset[3 * i + 2],
            ));
            prob.push(1.0 / (1.0 + (-logit).exp()));
        }
    }
    let (labels, k) = dbscan(&shifted, cfg.dbscan_eps, cfg.dbscan_min_samples);
    let mut sums = vec![([0.0f64; 3], 0usize, 0.0f32); k];
    for (i, label) in labels.iter().enumerate() {
        if let Some(c) = label {
            let e = &mut sums[*c as usize];
            for (acc, v) in e.0.iter_mut().zip(shifted[i].iter()) {
                *acc += *v as f64;
            }
            e.1 += 1;
            e.2 += prob[i];
        }
    }
    let mut centers: Vec<(Point3<f32>, f32)> = sums
        .iter()
        .map(|(s, n, p)| {
            let n = *n as f64;
            (Point3::new((s[0] / n) as f32, (s[1] / n) as f32, (s[2] / n) as f32), *p)
        })
        .collect();
    // Stable: equal scores keep cluster order, as numpy's stable argsort.
    centers.sort_by(|a, b| b.1.total_cmp(&a.1));
    suppress_near(centers, cfg.center_suppression)
}

/// Keeps, strongest first, each center that lies at least `min_dist` from every kept one.
fn suppress_near(centers: Vec<(Point3<f32>, f32)>, min_dist: f32) -> Vec<(Point3<f32>, f32)> {
    let mut kept: Vec<(Point3<f32>, f32)> = Vec::with_capacity(centers.len());
    for c in centers {
        if kept.iter().all(|k| (k.0 - c.0).norm() >= min_dist) {
            kept.push(c);
        }
    }
    kept
}

/// Learned focusing: the network's centers, or an error the pipeline decides about (it falls
/// back to point-pair focusing).
pub struct LearnedFocuser {
    pub net: Arc<FocusNetwork>,
}

impl LearnedFocuser {
    pub fn new(net: Arc<FocusNetwork>) -> Self {
        Self { net }
    }

    /// Centers in metres, or why the network could not produce them.
    pub fn try_focus(&self, scene: &SceneData, model: &PreparedModel) -> Result<Vec<Center>, LearnedError> {
        let cfg = &self.net.config;
        let features = self.net.features_of(model)?;
        let Some(inputs) = build(&to_diameters(&scene.fine.points, model.diameter), cfg, true) else {
            return Ok(Vec::new());
        };
        let out = self.net.scene_outputs(&inputs, &features)?;
        let d = model.diameter;
        Ok(centers_from(inputs.nodes(), &out, cfg)
            .into_iter()
            .map(|(c, score)| Center { position: c.cast::<f64>() * d, score: score as f64 })
            .collect())
    }
}

impl Focuser for LearnedFocuser {
    fn name(&self) -> &'static str {
        "learned"
    }

    fn focus(
        &self,
        scene: &SceneData,
        model: &PreparedModel,
        deadline: Deadline,
    ) -> Result<Vec<Center>, FocusError> {
        deadline.check()?;
        let centers = self.try_focus(scene, model).map_err(|e| FocusError::Network(e.to_string()))?;
        deadline.check()?;
        Ok(centers)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_center_near_a_stronger_one_is_dropped() {
        let p = |x: f32| Point3::new(x, 0.0, 0.0);
        // Sorted strongest first, as centers_from leaves them.
        let centers = vec![(p(0.0), 9.0), (p(0.2), 5.0), (p(0.35), 4.0), (p(1.0), 1.0)];
        let kept = suppress_near(centers.clone(), 0.3);
        // 0.2 is within 0.3 of the strongest; 0.35 is not (it is near 0.2, which was dropped).
        assert_eq!(kept, vec![(p(0.0), 9.0), (p(0.35), 4.0), (p(1.0), 1.0)]);
        assert_eq!(suppress_near(centers.clone(), 0.0), centers);
    }
}
