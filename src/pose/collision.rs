//! Two parts cannot occupy the same space: the physical check between instances of different
//! models in one request (a mixed bin whose other parts the client named).
//!
//! One view cannot refute a pose whose unseen half lies inside another part: a tee whose flange
//! lies on a box face, its stem hidden in the box, explains every return it covers. Once the
//! box is found as well, the two solids overlap, and the one with more of its own surface
//! inside the other is the impossible one: the box's seen faces are where the tee's stem would
//! have to be, while only a sliver of the box lies inside the tee. Confidence cannot decide it,
//! as both are well supported by what the camera saw.

use nalgebra::Point3;

use crate::geometry::{KdIndex, Pose};
use crate::model::PreparedModel;

/// A candidate's surface more than this share inside another part makes it impossible. Parts
/// resting on each other at their true poses have almost none (it takes a pose error beyond
/// the depth tolerance to get any).
pub const MAX_INSIDE: f64 = 0.1;

/// Depth below a part's surface, in voxels of the coarser of the two models, beyond which a
/// sample is inside it: well past the pose error of a verified instance (about a voxel).
const DEPTH_VOXELS: f64 = 2.0;

/// A model as a solid: its surface samples with outward normals, indexed.
pub struct Solid<'a> {
    model: &'a PreparedModel,
    index: KdIndex,
}

impl<'a> Solid<'a> {
    pub fn new(model: &'a PreparedModel) -> Self {
        Self { model, index: KdIndex::new(&model.samples.points) }
    }
}

/// A posed candidate: which of the request's models, and where.
#[derive(Debug, Clone, Copy)]
pub struct Placed {
    pub model: usize,
    pub pose: Pose,
    pub center: Point3<f64>,
}

/// Share of `a`'s surface (its pair-feature samples, placed by `pose_a`) deeper than `depth`
/// inside `b` placed by `pose_b`. A point is inside where the nearest surface sample's outward
/// normal points away from it.
pub fn share_inside(a: &PreparedModel, pose_a: &Pose, b: &Solid<'_>, pose_b: &Pose, depth: f64) -> f64 {
    let points = &a.ppf_points.points;
    let Some(normals) = b.model.samples.normals.as_deref() else {
        return 0.0;
    };
    if points.is_empty() || normals.is_empty() {
        return 0.0;
    }
    let to_b = (pose_b.inverse() * pose_a).cast::<f32>();
    // No point beyond the bounding sphere is inside: the cheap test first, as overlapping
    // spheres mostly put few of `a`'s samples within `b`'s.
    let (center, radius) = (b.model.center.cast::<f32>(), b.model.radius as f32);
    let inside = points
        .iter()
        .filter(|p| {
            let q = to_b * **p;
            (q - center).norm_squared() <= radius * radius
                && b.index.nearest(&q).is_some_and(|n| {
                    let s = b.model.samples.points[n.index];
                    ((s - q).dot(&normals[n.index]) as f64) > depth
                })
        })
        .count();
    inside as f64 / points.len() as f64
}

/// Which candidates are impossible: for each overlapping pair of instances of different
/// models, the one with more than [`MAX_INSIDE`] of its surface inside the other (the larger
/// share, if both are). The deepest overlaps are settled first, and a candidate already found
/// impossible removes nothing more: a wrong pose sunk into one part must not also take a
/// right one that it merely grazes.
pub fn impossible(placed: &[Placed], models: &[&PreparedModel]) -> Vec<bool> {
    // Indexed only for models in some overlapping pair: most requests have none.
    let solids: Vec<std::cell::OnceCell<Solid<'_>>> = models.iter().map(|_| Default::default()).collect();
    let solid = |k: usize| solids[k].get_or_init(|| Solid::new(models[k]));
    // (share inside, the candidate inside, the other)
    let mut overlaps: Vec<(f64, usize, usize)> = Vec::new();
    for i in 0..placed.len() {
        for j in i + 1..placed.len() {
            let (a, b) = (&placed[i], &placed[j]);
            if a.model == b.model {
                continue;
            }
            let (ma, mb) = (models[a.model], models[b.model]);
            if (a.center - b.center).norm() >= ma.radius + mb.radius {
                continue;
            }
            let depth = DEPTH_VOXELS * ma.voxel.max(mb.voxel);
            let a_in_b = share_inside(ma, &a.pose, solid(b.model), &b.pose, depth);
            let b_in_a = share_inside(mb, &b.pose, solid(a.model), &a.pose, depth);
            let overlap = if a_in_b >= b_in_a { (a_in_b, i, j) } else { (b_in_a, j, i) };
            if overlap.0 > MAX_INSIDE {
                overlaps.push(overlap);
            }
        }
    }
    settle(overlaps, placed.len())
}

/// The candidates (of `n`) that `overlaps` (share inside, the candidate inside, the other)
/// remove, deepest first, each only while both of its pair are still there.
fn settle(mut overlaps: Vec<(f64, usize, usize)>, n: usize) -> Vec<bool> {
    overlaps.sort_by(|x, y| y.0.total_cmp(&x.0));
    let mut out = vec![false; n];
    for (_, inside, other) in overlaps {
        if !out[inside] && !out[other] {
            out[inside] = true;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    use super::*;
    use crate::model::PrepareParams;
    use crate::synth::shapes::builtin;

    fn prepared(name: &str) -> PreparedModel {
        PreparedModel::prepare(&builtin(name).unwrap(), &PrepareParams::default()).unwrap()
    }

    fn at(model: usize, m: &PreparedModel, x: f64, z: f64) -> Placed {
        let pose = Pose::from_parts(
            Translation3::new(x, 0.0, z),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.3),
        );
        Placed { model, pose, center: pose * m.center }
    }

    #[test]
    fn a_part_inside_another_is_impossible_and_neighbours_are_not() {
        let (tee, boxed) = (prepared("tee"), prepared("box"));
        let models = [&tee, &boxed];
        let box_pose = at(1, &boxed, 0.0, 0.5);
        // The tee's center where the box's is: much of it is inside the box (its flange is
        // wider than the box is deep), and only it goes.
        let mut tee_in = at(0, &tee, 0.0, 0.5);
        tee_in.pose = Pose::from_parts(
            Translation3::from(box_pose.center.coords - (tee_in.pose.rotation * tee.center).coords),
            tee_in.pose.rotation,
        );
        tee_in.center = tee_in.pose * tee.center;
        assert_eq!(impossible(&[tee_in, box_pose], &models), [true, false]);
        let s = share_inside(&tee, &tee_in.pose, &Solid::new(&boxed), &box_pose.pose, 2.0 * boxed.voxel);
        assert!(s > 0.3, "share of the tee inside the box: {s}");
        // Side by side, clear of each other: both stay.
        let beside = at(0, &tee, boxed.radius + tee.radius + 0.001, 0.5);
        assert_eq!(impossible(&[beside, box_pose], &models), [false, false]);
        // Touching (centers a box half-width plus a little apart, along the box's long side):
        // some overlap of the bounding spheres, but no surface deep inside the other.
        let touching = at(0, &tee, 0.5 * boxed.extents.x + 0.5 * tee.extents.x + 2.0 * boxed.voxel, 0.5);
        assert_eq!(impossible(&[touching, box_pose], &models), [false, false]);
        // Two instances of one model are the duplicate suppression's business, not this.
        let twice = at(1, &boxed, 0.001, 0.5);
        assert_eq!(impossible(&[twice, box_pose], &models), [false, false]);
    }

    #[test]
    fn the_deepest_overlap_is_settled_first() {
        // 0 sunk deep in 1, and 2 slightly inside 0: once 0 is gone, 2 has nothing to lose to.
        assert_eq!(settle(vec![(0.15, 2, 0), (0.6, 0, 1)], 3), [true, false, false]);
        // Unrelated overlaps each remove their own.
        assert_eq!(settle(vec![(0.2, 0, 1), (0.3, 3, 2)], 4), [true, false, false, true]);
        assert_eq!(settle(Vec::new(), 2), [false, false]);
    }
}
