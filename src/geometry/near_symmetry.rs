//! Turns under which a part looks almost, but not exactly, the same: a rotor about its shaft,
//! a coupling turned about its bore. Such a part has no symmetry (the evaluator and the robot
//! tell the turns apart), yet turned its surface barely moves, so its poses are confused;
//! [`near_symmetries`] lists the turns, [`crate::pose::ambiguity`] checks found poses
//! against them.

use nalgebra::{Point3, Rotation3, SymmetricEigen, Translation3, Unit, Vector3};

use super::kdtree::KdIndex;
use super::normals::covariance;
use super::transform::Pose;

/// A turn is a near-symmetry when the turned surface lies this close to the surface, on
/// average (voxels): well under the scan test's tolerance of two voxels.
pub const NEAR_SYMMETRY_VOXELS: f64 = 0.75;
/// A turn under which 99 % of the surface stays this close is an exact symmetry: any of
/// those poses is right, nothing to resolve.
const EXACT_SYMMETRY_VOXELS: f64 = 1.0;
/// Turns tried about each principal axis, and flips about axes in each principal plane: one
/// every 30 degrees (ICP settles about half that).
const STEP_DEG: f64 = 30.0;
/// Surface distances are truncated here (voxels): what is farther is simply not there.
const TRUNCATE_VOXELS: f64 = 3.0;
/// Samples each turn is measured on (evenly thinned): enough for a mean, cheap at upload.
const MEASURED_SAMPLES: usize = 2000;

/// The model-frame transforms (rotations about `center`) under which the surface lies within
/// [`NEAR_SYMMETRY_VOXELS`] of itself on average without being a symmetry, and with no
/// symmetry within ICP's reach ([`REACH_DEG`]: a gear turned by part of a tooth is ICP's to
/// settle): the turns a found pose must be checked against. Deterministic; empty for most
/// parts.
pub fn near_symmetries(
    points: &[Point3<f32>],
    normals: &[Vector3<f32>],
    center: Point3<f64>,
    voxel: f64,
) -> Vec<Pose> {
    if points.len() < 16 || normals.len() != points.len() {
        return Vec::new();
    }
    let surface = SelfMatch { points, normals, index: KdIndex::new(points), voxel };
    let probe = |n: usize| -> Vec<Point3<f64>> {
        let stride = points.len().div_ceil(n).max(1);
        points.iter().step_by(stride).map(|p| p.cast::<f64>()).collect()
    };
    let (fine, quick) = (probe(MEASURED_SAMPLES), probe(MEASURED_SAMPLES / 4));
    let axes = principal_axes(points);
    let mut found: Vec<(f64, Pose)> = candidate_turns(&axes, center)
        .into_iter()
        .map(|turn| (surface.distance(&turn, &fine), turn))
        .filter(|(d, _)| !d.exact() && d.mean <= NEAR_SYMMETRY_VOXELS)
        .filter(|(_, turn)| {
            axes.iter().all(|axis| !symmetry_within_reach(&surface, turn, axis, center, &quick))
        })
        .map(|(d, turn)| (d.mean, turn))
        .collect();
    found.sort_by(|a, b| a.0.total_cmp(&b.0));
    found.into_iter().map(|(_, t)| t).collect()
}

/// Whether turning `turn` on by up to [`REACH_DEG`] about `axis` comes to a symmetry (other
/// than the identity): 2-degree steps, then the best step narrowed to 0.1 degree.
fn symmetry_within_reach(
    surface: &SelfMatch<'_>,
    turn: &Pose,
    axis: &Vector3<f64>,
    center: Point3<f64>,
    probe: &[Point3<f64>],
) -> bool {
    let nudged = |deg: f64| -> Option<f64> {
        let t = turn * about(axis, deg.to_radians(), center);
        // Back to where it started: the identity is no symmetry to find.
        (t.rotation.angle().to_degrees() > IDENTITY_DEG).then(|| surface.distance(&t, probe).p99)
    };
    let steps = (REACH_DEG / 2.0) as i32;
    let Some((best, _)) = (-steps..=steps)
        .filter_map(|k| nudged(2.0 * k as f64).map(|d| (2.0 * k as f64, d)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
    else {
        return false;
    };
    let (mut lo, mut hi) = (best - 2.0, best + 2.0);
    let at = |deg: f64| nudged(deg).unwrap_or(f64::INFINITY);
    while hi - lo > 0.1 {
        let (a, b) = (lo + (hi - lo) / 3.0, hi - (hi - lo) / 3.0);
        if at(a) < at(b) { hi = b } else { lo = a }
    }
    at((lo + hi) / 2.0) <= EXACT_SYMMETRY_VOXELS
}

/// Turns closer to the identity than this (degrees) are the found pose itself.
const IDENTITY_DEG: f64 = 5.0;

/// A turn that comes this close to an exact symmetry is settled by ICP (degrees): one step
/// of the turns, so that a part with an exact symmetry every 60 degrees or less (a hex nut, a
/// gear) has no near-symmetry about that axis.
const REACH_DEG: f64 = 30.0;

/// The model's samples, indexed to measure how far a turned copy lies from them.
struct SelfMatch<'a> {
    points: &'a [Point3<f32>],
    normals: &'a [Vector3<f32>],
    index: KdIndex,
    voxel: f64,
}

impl SelfMatch<'_> {
    /// How far the turned `probe` lies from the surface (voxels, truncated).
    fn distance(&self, turn: &Pose, probe: &[Point3<f64>]) -> SelfDistance {
        let v = self.voxel;
        let mut d: Vec<f64> = probe
            .iter()
            .map(|q| {
                let p = turn * q;
                match self.index.nearest(&p.cast::<f32>()) {
                    // Near the surface, the distance to its tangent plane: free of how the
                    // samples happen to fall within it.
                    Some(n) if (n.distance as f64) <= 1.5 * v => {
                        let (s, m) =
                            (self.points[n.index].cast::<f64>(), self.normals[n.index].cast::<f64>());
                        m.dot(&(p - s)).abs() / v
                    }
                    Some(n) => (n.distance as f64 / v).min(TRUNCATE_VOXELS),
                    None => TRUNCATE_VOXELS,
                }
            })
            .collect();
        if d.is_empty() {
            return SelfDistance { mean: TRUNCATE_VOXELS, p99: TRUNCATE_VOXELS };
        }
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        let k = (d.len() * 99 / 100).min(d.len() - 1);
        let p99 = *d.select_nth_unstable_by(k, f64::total_cmp).1;
        SelfDistance { mean, p99 }
    }
}

/// A turned surface's distance from itself, in voxels.
#[derive(Debug, Clone, Copy)]
struct SelfDistance {
    mean: f64,
    p99: f64,
}

impl SelfDistance {
    /// Nothing of the surface moves by more than a voxel: the turn is a symmetry, as the
    /// evaluator's rule (a 99th percentile bound) has it. A rotor turned by two of its five
    /// blades is not one: its hub's keys move.
    fn exact(&self) -> bool {
        self.p99 <= EXACT_SYMMETRY_VOXELS
    }
}

fn principal_axes(points: &[Point3<f32>]) -> [Vector3<f64>; 3] {
    let eig = SymmetricEigen::new(covariance(points));
    std::array::from_fn(|k| eig.eigenvectors.column(k).into_owned())
}

/// The rotation by `angle` about `axis` through `center`: x -> R (x - c) + c.
pub fn about(axis: &Vector3<f64>, angle: f64, center: Point3<f64>) -> Pose {
    let r = Rotation3::from_axis_angle(&Unit::new_normalize(*axis), angle);
    Pose::from_parts(Translation3::from(center.coords - r * center.coords), r.into())
}

/// Turns about each principal axis and flips (half turns) about axes in each principal plane,
/// [`STEP_DEG`] apart, all about `center`; the duplicates a half turn about a principal axis makes (it is
/// both) appear once.
fn candidate_turns(axes: &[Vector3<f64>; 3], center: Point3<f64>) -> Vec<Pose> {
    let steps = (360.0 / STEP_DEG).round() as usize;
    let mut turns: Vec<Pose> = Vec::new();
    let mut push = |t: Pose| {
        if !turns.iter().any(|u| u.rotation.angle_to(&t.rotation) < 1e-3) {
            turns.push(t);
        }
    };
    for (k, a) in axes.iter().enumerate() {
        for s in 1..steps {
            push(about(a, (s as f64 * STEP_DEG).to_radians(), center));
        }
        // Flip axes in the plane normal to this axis, from one of its other principal axes.
        let (u, v) = (axes[(k + 1) % 3], axes[(k + 2) % 3]);
        for s in 0..steps / 2 {
            let phi = (s as f64 * STEP_DEG).to_radians();
            push(about(&(u * phi.cos() + v * phi.sin()), std::f64::consts::PI, center));
        }
    }
    turns
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Samples of a closed cylinder (radius 30 mm, height 30 mm, axis z) with outward normals,
    /// and a bump on the rim at angle 0 that breaks its symmetry when `bump` is set.
    pub(crate) fn cylinder(bump: bool) -> (Vec<Point3<f32>>, Vec<Vector3<f32>>) {
        cylinder_at(bump, 0.001)
    }

    /// A scan of the cylinder at `pose`: the camera-facing side of a denser sampling, with
    /// its normals (the part is convex but for the bump, so facing is seen).
    pub(crate) fn scan_of(bump: bool, pose: &Pose) -> (Vec<Point3<f32>>, Vec<Vector3<f32>>) {
        use crate::geometry::transform::{rotate_vectors, transform_points};
        let (dense, dense_normals) = cylinder_at(bump, 0.0004);
        let (pts, ns) = (transform_points(pose, &dense), rotate_vectors(pose, &dense_normals));
        (0..pts.len()).filter(|&i| ns[i].dot(&pts[i].coords) < 0.0).map(|i| (pts[i], ns[i])).unzip()
    }

    /// [`cylinder`] sampled every `v` metres.
    pub(crate) fn cylinder_at(bump: bool, v: f32) -> (Vec<Point3<f32>>, Vec<Vector3<f32>>) {
        let (r, h) = (0.03f32, 0.03f32);
        let (mut p, mut n) = (Vec::new(), Vec::new());
        let around = (2.0 * std::f32::consts::PI * r / v) as usize;
        for i in 0..around {
            let a = i as f32 / around as f32 * 2.0 * std::f32::consts::PI;
            // A 6 mm bump over 30 degrees of the rim: a lug's worth of asymmetry.
            let rr = if bump && a.to_degrees() < 30.0 { r + 0.006 } else { r };
            for j in 0..=(h / v) as usize {
                p.push(Point3::new(rr * a.cos(), rr * a.sin(), j as f32 * v - h / 2.0));
                n.push(Vector3::new(a.cos(), a.sin(), 0.0));
            }
        }
        let n_cap = (r / v).round() as i32;
        for i in -n_cap..=n_cap {
            for j in -n_cap..=n_cap {
                let (x, y) = (i as f32 * v, j as f32 * v);
                if x * x + y * y < r * r {
                    for s in [-1.0f32, 1.0] {
                        p.push(Point3::new(x, y, s * h / 2.0));
                        n.push(Vector3::new(0.0, 0.0, s));
                    }
                }
            }
        }
        (p, n)
    }

    #[test]
    fn a_nearly_round_part_has_near_symmetries_and_a_round_one_none() {
        // The plain disc: every turn about its axis and every flip is exact (sampling noise).
        let (p, n) = cylinder(false);
        let c = Point3::origin();
        assert!(near_symmetries(&p, &n, c, 0.001).is_empty());
        // With a bump on the rim the turns about the axis and the flips are near-symmetries.
        let (p, n) = cylinder(true);
        let near = near_symmetries(&p, &n, c, 0.001);
        let about_axis = near.iter().filter(|t| t.rotation.axis().is_some_and(|a| a.z.abs() > 0.99)).count();
        assert_eq!(about_axis, 11, "every 30-degree turn about the axis: {near:?}");
        assert!(near.len() > 11, "flips too: {}", near.len());
        for t in &near {
            // About the center: the center stays.
            assert!((t * c).coords.norm() < 1e-12);
        }
    }

    #[test]
    fn a_box_with_distinct_sides_has_no_near_symmetry() {
        // A 60 x 30 x 10 mm slab's surface, 1 mm samples: its half turns are exact, and every
        // other turn moves the surface by far more than a voxel.
        let v = 0.001f32;
        let (a, b, c) = (0.03f32, 0.015f32, 0.005f32);
        let (mut p, mut n) = (Vec::new(), Vec::new());
        let mut face = |o: Vector3<f32>, du: Vector3<f32>, dv: Vector3<f32>, nu: usize, nv: usize| {
            let normal = du.cross(&dv).normalize();
            for i in 0..=nu {
                for j in 0..=nv {
                    p.push(Point3::from(o + du * (i as f32 * v) + dv * (j as f32 * v)));
                    n.push(normal);
                }
            }
        };
        let (x, y, z) = (Vector3::x(), Vector3::y(), Vector3::z());
        let steps = |l: f32| (2.0 * l / v).round() as usize;
        let (nx, ny, nz) = (steps(a), steps(b), steps(c));
        face(Vector3::new(-a, -b, c), x, y, nx, ny);
        face(Vector3::new(-a, b, -c), x, -y, nx, ny);
        face(Vector3::new(-a, -b, -c), z, x, nz, nx);
        face(Vector3::new(-a, b, -c), x, z, nx, nz);
        face(Vector3::new(-a, -b, -c), y, z, ny, nz);
        face(Vector3::new(a, -b, -c), z, y, nz, ny);
        assert!(near_symmetries(&p, &n, Point3::origin(), v as f64).is_empty());
    }
}
