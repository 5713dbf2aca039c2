//! Training targets of the focusing network, from the simulator's ground truth: which
//! superpoints lie on an instance (objectness), the vector from each to its instance's center
//! (offset), and which scene/model superpoint pairs show the same part of the surface (the
//! circle loss's positives and negatives, under every symmetry of the part).
//!
//! Only the training-data command uses this; inference never sees ground truth.

use nalgebra::Point3;

use super::config::FocusNetConfig;
use crate::geometry::kdtree::KdIndex;
use crate::geometry::transform::Pose;

/// Targets of one scene/model pair, in model diameters.
#[derive(Debug, Clone, PartialEq)]
pub struct FocusTargets {
    /// Index into the ground-truth instances per scene node, or -1 for background.
    pub node_instance: Vec<i64>,
    /// `n x 3`: center of the node's instance minus the node (zero for background).
    pub offsets: Vec<f32>,
    /// `n x m`: 1 same surface patch, -1 different, 0 in between (ignored).
    pub pairs: Vec<i8>,
    /// Instance centers (`n_instances x 3`).
    pub centers: Vec<f32>,
}

/// The ground truth the targets come from.
pub struct Truth<'a> {
    /// Scan points (metres) and the instance id of each (-1: bin, distractor).
    pub scan: &'a [Point3<f32>],
    pub scan_labels: &'a [i16],
    /// `(id, model -> scene pose)` per instance.
    pub instances: &'a [(i64, Pose)],
    /// Model-frame symmetries S (identity included): P and P S look the same.
    pub symmetries: &'a [Pose],
    /// Model center (model frame, metres): what an instance center means.
    pub center: Point3<f64>,
    pub diameter: f64,
}

/// Computes the targets for scene nodes and model nodes given in diameters.
pub fn focus_targets(
    scene_nodes: &[Point3<f32>],
    model_nodes: &[Point3<f32>],
    truth: &Truth,
    cfg: &FocusNetConfig,
) -> FocusTargets {
    let d = truth.diameter;
    let n = scene_nodes.len();
    let m = model_nodes.len();
    let scan_index = KdIndex::new(truth.scan);
    let centers: Vec<Point3<f64>> = truth.instances.iter().map(|(_, p)| p * truth.center).collect();
    let node_voxel = cfg.voxel(cfg.num_levels - 1) as f64;
    let (pos_r, neg_r) = (0.75 * node_voxel, 2.0 * node_voxel);
    let mut node_instance = vec![-1i64; n];
    let mut offsets = vec![0.0f32; n * 3];
    let mut pairs = vec![-1i8; n * m];
    for (i, node) in scene_nodes.iter().enumerate() {
        let metres = Point3::new(node.x * d as f32, node.y * d as f32, node.z * d as f32);
        let Some(near) = scan_index.nearest(&metres) else { continue };
        let id = truth.scan_labels[near.index] as i64;
        let Some(k) = truth.instances.iter().position(|(iid, _)| *iid == id) else { continue };
        node_instance[i] = k as i64;
        for a in 0..3 {
            offsets[i * 3 + a] = (centers[k][a] / d - node[a] as f64) as f32;
        }
        let local = truth.instances[k].1.inverse() * metres.cast::<f64>();
        let variants: Vec<Point3<f64>> = truth.symmetries.iter().map(|s| s.inverse() * local).collect();
        for (j, mn) in model_nodes.iter().enumerate() {
            let mp = mn.cast::<f64>() * d;
            let best = variants.iter().map(|v| (v - mp).norm()).fold(f64::INFINITY, f64::min) / d;
            pairs[i * m + j] = if best < pos_r {
                1
            } else if best > neg_r {
                -1
            } else {
                0
            };
        }
    }
    let centers =
        centers.iter().flat_map(|c| [(c.x / d) as f32, (c.y / d) as f32, (c.z / d) as f32]).collect();
    FocusTargets { node_instance, offsets, pairs, centers }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

    #[test]
    fn nodes_take_their_instance_and_point_at_its_center() {
        let cfg = FocusNetConfig::default();
        let d = 0.1;
        let pose = Isometry3::from_parts(
            Translation3::new(0.5, 0.0, 1.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7),
        );
        // A scan: points of the instance (id 7) and background far away (-1).
        let model_pts: Vec<Point3<f32>> =
            (0..50).map(|i| Point3::new(0.002 * i as f32 - 0.05, 0.01, 0.0)).collect();
        let mut scan: Vec<Point3<f32>> = model_pts.iter().map(|p| (pose * p.cast::<f64>()).cast()).collect();
        let mut labels = vec![7i16; scan.len()];
        scan.push(Point3::new(-1.0, -1.0, 1.0));
        labels.push(-1);
        let instances = [(7i64, pose)];
        let truth = Truth {
            scan: &scan,
            scan_labels: &labels,
            instances: &instances,
            symmetries: &[Isometry3::identity()],
            center: Point3::origin(),
            diameter: d,
        };
        let scene_nodes = [scan[10].map(|v| v / d as f32), Point3::new(-10.0, -10.0, 10.0)];
        let model_nodes = [model_pts[10].map(|v| v / d as f32), model_pts[45].map(|v| v / d as f32)];
        let t = focus_targets(&scene_nodes, &model_nodes, &truth, &cfg);
        assert_eq!(t.node_instance, vec![0, -1]);
        let c = pose * Point3::origin();
        for a in 0..3 {
            assert!((t.offsets[a] as f64 - (c[a] / d - scene_nodes[0][a] as f64)).abs() < 1e-5);
            assert_eq!(t.offsets[3 + a], 0.0);
        }
        // Node 0 is model node 0 itself; model node 1 is 0.7 diameters away.
        assert_eq!(&t.pairs[..2], &[1, -1]);
        assert_eq!(&t.pairs[2..], &[-1, -1]);
    }
}
