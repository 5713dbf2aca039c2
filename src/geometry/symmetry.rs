//! Rotational symmetries of a CAD model, found numerically, plus the mass properties they are
//! searched around.
//!
//! A symmetric part (a nut, a screw, a gear) has several poses that look the same; the bench
//! lists them per model (`models.json: symmetries`), the evaluator accepts any of them, and
//! de-duplication of hypotheses needs them too. The search follows the bench tool
//! (`tools/sim/symmetry.py`), with far fewer samples so that it takes a second or two:
//!
//! * candidates are rotations about the centroid (volume centroid of a closed mesh, else the
//!   surface centroid): k-fold rotations (k = 2..64) about each principal axis, and 180-degree
//!   flips about axes perpendicular to each principal axis (scanned in 1-degree steps, refined to
//!   0.1 degree), then the group the accepted ones generate;
//! * a rotation R is scored by nearest-neighbour distances from rotated surface samples (R q and
//!   R^-1 q) to a dense surface sample, capped at 0.05 diameter;
//! * it is accepted when the symmetric Chamfer distance is below 0.01 diameter, the 99th
//!   percentile below 0.02 diameter, and its angle is a local minimum of the percentile (0.5-degree
//!   neighbours); a k-fold axis gets the largest k whose every multiple passes too. The Chamfer
//!   rule alone is too loose: small rotations of any compact part pass it;
//! * an axis about which at least 80 % of the k pass, and every 1-degree rotation, is continuous;
//!   its symmetries are then listed in 5-degree steps.
//!
//! Scores reject early: once more than 1 % of the distances exceed the percentile threshold the
//! rotation cannot pass, which ends most of the hopeless candidates after a few hundred queries.

use std::collections::HashMap;

use nalgebra::{Matrix3, Point3, Rotation3, SymmetricEigen, Translation3, Unit, UnitQuaternion, Vector3};
use rayon::prelude::*;

use super::kdtree::KdIndex;
use super::sampling::{diameter, sample_surface, surface_centroid};
use super::transform::Pose;
use crate::cloud::Mesh;

/// True when the mesh is a closed 2-manifold surface with consistent winding: every edge (between
/// distinct vertex positions) is used exactly once in each direction. Vertices are matched by
/// exact position, so an unwelded triangle soup (as read from STL) counts as closed too.
pub fn is_watertight(mesh: &Mesh) -> bool {
    if mesh.faces.is_empty() {
        return false;
    }
    let mut ids: HashMap<[u32; 3], u32> = HashMap::with_capacity(mesh.vertices.len());
    let canon: Vec<u32> = mesh
        .vertices
        .iter()
        .map(|p| {
            let key = [p.x, p.y, p.z].map(|c| (c + 0.0).to_bits()); // +0.0 folds -0.0 into 0.0
            let next = ids.len() as u32;
            *ids.entry(key).or_insert(next)
        })
        .collect();
    let mut edges: HashMap<(u32, u32), u32> = HashMap::with_capacity(mesh.faces.len() * 3);
    for f in &mesh.faces {
        let v = f.map(|i| canon.get(i as usize).copied());
        let [Some(a), Some(b), Some(c)] = v else { return false };
        if a == b || b == c || a == c {
            return false;
        }
        for e in [(a, b), (b, c), (c, a)] {
            *edges.entry(e).or_insert(0) += 1;
        }
    }
    edges.iter().all(|(&(a, b), &n)| n == 1 && edges.get(&(b, a)) == Some(&1))
}

/// Volume, centroid and second moments of the solid a closed mesh bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MassProperties {
    /// Signed volume: positive for outward (counter-clockwise) winding.
    pub volume: f64,
    pub centroid: Point3<f64>,
    /// Second moment of the volume about the centroid, divided by the volume
    /// (`integral (x - c)(x - c)^T dV / V`); its eigenvectors are the principal axes of inertia.
    pub covariance: Matrix3<f64>,
}

/// Mass properties by summing signed tetrahedra (centroid, face) over the faces. Only meaningful
/// for a closed mesh (see [`is_watertight`]); zero volume gives the vertex mean and zeros.
pub fn mass_properties(mesh: &Mesh) -> MassProperties {
    // Work relative to the vertex mean: better conditioned for parts far from the origin.
    let n = mesh.vertices.len().max(1) as f64;
    let o: Vector3<f64> = mesh.vertices.iter().map(|p| p.coords.cast::<f64>()).sum::<Vector3<f64>>() / n;
    let (mut vol, mut first, mut second) = (0.0, Vector3::zeros(), Matrix3::zeros());
    for f in 0..mesh.faces.len() {
        let [a, b, c] = mesh.triangle(f).map(|p| p.coords.cast::<f64>() - o);
        let v = a.dot(&b.cross(&c)) / 6.0;
        let s = a + b + c;
        vol += v;
        first += s * (v / 4.0);
        second +=
            (a * a.transpose() + b * b.transpose() + c * c.transpose() + s * s.transpose()) * (v / 20.0);
    }
    if vol.abs() < f64::MIN_POSITIVE {
        return MassProperties { volume: 0.0, centroid: Point3::from(o), covariance: Matrix3::zeros() };
    }
    let c = first / vol;
    let cov = second / vol - c * c.transpose();
    MassProperties { volume: vol, centroid: Point3::from(c + o), covariance: cov }
}

/// Settings of the search; the defaults are the bench tool's thresholds with smaller samples.
#[derive(Debug, Clone, PartialEq)]
pub struct SymmetryParams {
    /// Chamfer threshold, relative to the diameter.
    pub tol_chamfer: f64,
    /// 99th-percentile threshold, relative to the diameter.
    pub tol_p99: f64,
    /// Largest k of the k-fold candidates.
    pub kmax: usize,
    /// Share of the k that must pass for a continuous axis.
    pub cont_frac: f64,
    /// Step of the listed rotations about a continuous axis, degrees.
    pub step_deg: f64,
    /// Size of the dense surface sample the distances are measured to.
    pub n_dense: usize,
    /// Query samples per direction for accept/reject decisions.
    pub n_query: usize,
    /// Query samples per direction for the 1-degree scans (flip ranking, continuous-axis check).
    pub n_coarse: usize,
    pub seed: u64,
}

impl Default for SymmetryParams {
    fn default() -> Self {
        Self {
            tol_chamfer: 0.01,
            tol_p99: 0.02,
            kmax: 64,
            cont_frac: 0.8,
            step_deg: 5.0,
            n_dense: 200_000,
            n_query: 3_000,
            n_coarse: 600,
            seed: 0,
        }
    }
}

/// A continuous rotational symmetry: rotations by any angle about `axis` through `point`.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousAxis {
    pub axis: Unit<Vector3<f64>>,
    pub point: Point3<f64>,
    pub step_deg: f64,
    /// More than one axis passed (a sphere-like part); only `axis` is listed.
    pub several: bool,
}

/// Scores and counts of a search, relative to the diameter (the bench's `symmetry_check`).
#[derive(Debug, Clone, PartialEq)]
pub struct SymmetryCheck {
    /// The identity's scores: the sampling-noise floor.
    pub floor_chamfer: f64,
    pub floor_p99: f64,
    pub max_chamfer_kept: Option<f64>,
    pub max_p99_kept: Option<f64>,
    pub group_size: usize,
    pub rejected_in_verify: usize,
    /// Passing k per principal axis (smallest moment first).
    pub passed_k: [Vec<usize>; 3],
    pub flips: usize,
}

/// Result of [`find_symmetries`].
#[derive(Debug, Clone, PartialEq)]
pub struct Symmetries {
    /// Model-frame transforms S (rotations about the centroid), identity first, sorted by angle:
    /// a pose P and P * S describe the same observation.
    pub transforms: Vec<Pose>,
    pub continuous: Option<ContinuousAxis>,
    pub centroid: Point3<f64>,
    pub diameter: f64,
    pub check: SymmetryCheck,
}

#[derive(Debug, Clone, Copy)]
struct Score {
    chamfer: f64,
    p99: f64,
}

/// Distances of rotated query samples to a dense sample of the same surface.
struct Scorer {
    queries: Vec<Vector3<f64>>,
    tree: KdIndex,
    centre: Point3<f64>,
    diam: f64,
    cap: f64,
}

/// Linear-interpolated percentile of `v` (sorted in place), `q` in 0..=1.
fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_unstable_by(f64::total_cmp);
    let pos = q * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

impl Scorer {
    /// Scores `rot` with the first `n` queries; `None` once the p99 provably exceeds `reject_p99`
    /// (relative to the diameter).
    fn score(&self, rot: &Matrix3<f64>, n: usize, reject_p99: Option<f64>) -> Option<Score> {
        let n = n.min(self.queries.len()).max(1);
        let thr = reject_p99.map_or(f64::INFINITY, |t| t * self.diam);
        // With k values above thr, the interpolated percentile exceeds thr once k reaches this.
        let limit = n - (0.99 * (n - 1) as f64).floor() as usize;
        let (mut d1, mut d2) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let (mut k1, mut k2) = (0, 0);
        let rt = rot.transpose();
        let dist = |v: Vector3<f64>| {
            let p = (self.centre + v).cast::<f32>();
            // Bounded search: an unbounded nearest-neighbour query far from the surface visits
            // many cells (about 10x slower), and capped distances are all the score needs.
            self.tree
                .knn_within(&p, 1, self.cap as f32)
                .first()
                .map_or(self.cap, |nb| (nb.distance as f64).min(self.cap))
        };
        for q in &self.queries[..n] {
            let (a, b) = (dist(rot * q), dist(rt * q));
            k1 += usize::from(a > thr);
            k2 += usize::from(b > thr);
            if k1 >= limit || k2 >= limit {
                return None;
            }
            d1.push(a);
            d2.push(b);
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let chamfer = 0.5 * (mean(&d1) + mean(&d2)) / self.diam;
        let p99 = percentile(&mut d1, 0.99).max(percentile(&mut d2, 0.99)) / self.diam;
        Some(Score { chamfer, p99 })
    }
}

fn rot(axis: &Vector3<f64>, angle: f64) -> Matrix3<f64> {
    *UnitQuaternion::from_axis_angle(&Unit::new_normalize(*axis), angle).to_rotation_matrix().matrix()
}

/// The unit quaternion of an (orthonormal up to rounding) rotation matrix, in closed form.
/// (`UnitQuaternion::from_matrix` is iterative from the identity and can stall on 180-degree
/// rotations, which are exactly the flips searched here.)
fn quat(m: &Matrix3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*m))
}

fn max_abs_diff(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    (a - b).abs().max()
}

/// Keeps the first of every group of rotations closer than `tol` (max entry difference).
fn unique(mats: Vec<Matrix3<f64>>, tol: f64) -> Vec<Matrix3<f64>> {
    let mut out: Vec<Matrix3<f64>> = Vec::new();
    for m in mats {
        if out.iter().all(|o| max_abs_diff(o, &m) >= tol) {
            out.push(m);
        }
    }
    out
}

/// The group generated by `gens` (breadth-first products, re-orthonormalised), identity first.
fn closure(gens: &[Matrix3<f64>], max_size: usize, tol: f64) -> Vec<Matrix3<f64>> {
    let mut group = vec![Matrix3::identity()];
    let mut frontier = vec![Matrix3::identity()];
    while !frontier.is_empty() && group.len() < max_size {
        let mut next = Vec::new();
        for a in &frontier {
            for g in gens {
                let c = *quat(&(g * a)).to_rotation_matrix().matrix();
                if group.iter().all(|m| max_abs_diff(m, &c) >= tol) && group.len() < max_size {
                    group.push(c);
                    next.push(c);
                }
            }
        }
        frontier = next;
    }
    group
}

/// Finds the rotational symmetries of `mesh` (see the module documentation).
pub fn find_symmetries(mesh: &Mesh, p: &SymmetryParams) -> Symmetries {
    let dense = sample_surface(mesh, p.n_dense, p.seed);
    let q = sample_surface(mesh, p.n_query.max(p.n_coarse), p.seed + 1);
    let diam = diameter(&mesh.vertices).max(f64::MIN_POSITIVE);
    // Centroid and principal axes: of the solid when closed, else of the surface samples.
    let mp = if is_watertight(mesh) { Some(mass_properties(mesh)) } else { None };
    let (centre, cov) = match mp {
        Some(m) if m.volume > 0.0 => (m.centroid, m.covariance),
        _ => {
            let c = surface_centroid(mesh);
            let cov = dense.points.iter().fold(Matrix3::zeros(), |acc, x| {
                let d = x.cast::<f64>() - c;
                acc + d * d.transpose()
            }) / dense.len().max(1) as f64;
            (c, cov)
        }
    };
    let eig = SymmetricEigen::new(cov);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let axes: [Vector3<f64>; 3] = order.map(|i| {
        let v = eig.eigenvectors.column(i).into_owned().normalize();
        // Deterministic sign: the largest component positive.
        let k = v.iamax();
        if v[k] < 0.0 { -v } else { v }
    });
    let s = Scorer {
        queries: q.points.iter().map(|x| x.cast::<f64>() - centre).collect(),
        tree: KdIndex::new(&dense.points),
        centre,
        diam,
        cap: 0.05 * diam,
    };
    let nq = p.n_query;
    let floor = s.score(&Matrix3::identity(), nq, None).expect("unbounded score");
    let eps = 0.25 * floor.p99;
    let passes_with = |m: &Matrix3<f64>, n: usize| {
        s.score(m, n, Some(p.tol_p99)).is_some_and(|sc| sc.chamfer < p.tol_chamfer && sc.p99 < p.tol_p99)
    };
    let passes = |m: &Matrix3<f64>| passes_with(m, nq);
    // Tests 1-3 for a rotation by `ang` about `axis`.
    let accept = |axis: &Vector3<f64>, ang: f64| -> bool {
        let Some(sc) = s.score(&rot(axis, ang), nq, Some(p.tol_p99)) else { return false };
        if sc.chamfer >= p.tol_chamfer {
            return false;
        }
        let dt = 0.5f64.to_radians();
        let nb = |a: f64| s.score(&rot(axis, a), nq, Some(p.tol_p99)).map_or(f64::INFINITY, |x| x.p99);
        sc.p99 <= nb(ang - dt).min(nb(ang + dt)) + eps
    };

    // k-fold rotations about the principal axes.
    let ks: Vec<usize> = (2..=p.kmax.max(2)).collect();
    let mut passed_k: [Vec<usize>; 3] = Default::default();
    let mut rot_gens = Vec::new();
    let mut cont_axes: Vec<Vector3<f64>> = Vec::new();
    for (i, a) in axes.iter().enumerate() {
        let ok: Vec<bool> = ks.par_iter().map(|&k| accept(a, std::f64::consts::TAU / k as f64)).collect();
        passed_k[i] = ks.iter().zip(&ok).filter(|x| *x.1).map(|x| *x.0).collect();
        let passed = &passed_k[i];
        // Confirming a continuous axis takes 359 rotations: scored with the coarse queries.
        let continuous = passed.len() as f64 >= p.cont_frac * ks.len() as f64
            && (1..360).into_par_iter().all(|d| passes_with(&rot(a, (d as f64).to_radians()), p.n_coarse));
        if continuous {
            cont_axes.push(*a);
        } else {
            // The order: the largest passing k whose every multiple passes too (a 20-tooth gear
            // also "passes" k = 19 and 21, but not their multiples).
            let order = passed.iter().rev().copied().find(|&k| {
                (2..k).into_par_iter().all(|j| passes(&rot(a, std::f64::consts::TAU * j as f64 / k as f64)))
            });
            if let Some(m) = order {
                rot_gens.push(rot(a, std::f64::consts::TAU / m as f64));
            }
        }
    }

    // 180-degree flips about axes perpendicular to each principal axis.
    let comb =
        |sc: Option<Score>| sc.map_or(f64::INFINITY, |x| x.chamfer / p.tol_chamfer + x.p99 / p.tol_p99);
    let mut flip_gens = Vec::new();
    for (i, a) in axes.iter().enumerate() {
        let e1 = axes[(i + 1) % 3];
        let e2 = a.cross(&e1);
        let dir = |phi: f64| e1 * phi.cos() + e2 * phi.sin();
        let phis: Vec<f64> = (0..180).map(|d| (d as f64).to_radians()).collect();
        // Ranking scan with few queries. A true flip axis is within 0.5 degree of a scanned one,
        // which moves points by at most ~0.009 diameter, so scans that provably exceed twice the
        // p99 threshold can stop early (they rank as infinitely bad).
        let coarse =
            |f: f64| comb(s.score(&rot(&dir(f), std::f64::consts::PI), p.n_coarse, Some(2.0 * p.tol_p99)));
        let sc: Vec<f64> = phis.par_iter().map(|&f| coarse(f)).collect();
        let m = phis.len();
        let minima: Vec<usize> = (0..m)
            .filter(|&j| sc[j] <= sc[(j + m - 1) % m] && sc[j] <= sc[(j + 1) % m] && sc[j] < 3.0)
            .collect();
        let continuous_here = cont_axes.iter().any(|c| c.dot(a).abs() > 0.999);
        let found: Vec<Matrix3<f64>> = if continuous_here {
            // About a continuous axis one perpendicular flip is all the listing uses.
            minima
                .iter()
                .find_map(|&j| {
                    accept(&dir(phis[j]), std::f64::consts::PI)
                        .then(|| rot(&dir(phis[j]), std::f64::consts::PI))
                })
                .into_iter()
                .collect()
        } else {
            minima
                .par_iter()
                .filter_map(|&j| {
                    // Refine to 0.1 degree within +-1 degree, then decide with the full queries.
                    let (best, _) = (-10..=10)
                        .map(|t| phis[j] + (t as f64 * 0.1).to_radians())
                        .map(|f| (f, coarse(f)))
                        .fold((phis[j], f64::INFINITY), |b, x| if x.1 < b.1 { x } else { b });
                    let b = dir(best);
                    accept(&b, std::f64::consts::PI).then(|| rot(&b, std::f64::consts::PI))
                })
                .collect()
        };
        flip_gens.extend(found);
    }
    let flip_gens = unique(flip_gens, 0.05);
    let n_flips = flip_gens.len();

    let mut continuous = None;
    let group: Vec<Matrix3<f64>> = if let Some(a) = cont_axes.first() {
        let steps: Vec<Matrix3<f64>> = (0..(360.0 / p.step_deg).round() as usize)
            .map(|j| rot(a, (p.step_deg * j as f64).to_radians()))
            .collect();
        let perp = flip_gens.iter().find(|f| (*f * a).dot(a) < -0.95);
        let mut g = steps.clone();
        if let Some(f) = perp {
            g.extend(steps.iter().map(|st| st * f));
        }
        continuous = Some(ContinuousAxis {
            axis: Unit::new_normalize(*a),
            point: centre,
            step_deg: p.step_deg,
            several: cont_axes.len() > 1,
        });
        g
    } else {
        let gens: Vec<Matrix3<f64>> = rot_gens.iter().chain(&flip_gens).copied().collect();
        closure(&gens, 512, 0.05)
    };
    // Re-verify every element (the closure can combine near-misses into a miss).
    let scores: Vec<Option<Score>> = group
        .par_iter()
        .enumerate()
        .map(|(j, m)| if j == 0 { Some(floor) } else { s.score(m, nq, Some(p.tol_p99)) })
        .collect();
    let mut kept: Vec<(Matrix3<f64>, Score, f64)> = group
        .iter()
        .zip(&scores)
        .enumerate()
        .filter_map(|(j, (m, sc))| {
            let sc = (*sc)?;
            let ok = j == 0 || (sc.chamfer < p.tol_chamfer && sc.p99 < p.tol_p99);
            let angle = quat(m).angle();
            ok.then_some((*m, sc, if j == 0 { -1.0 } else { angle }))
        })
        .collect();
    kept.sort_by(|x, y| x.2.total_cmp(&y.2));
    let others = &kept[1..];
    let check = SymmetryCheck {
        floor_chamfer: floor.chamfer,
        floor_p99: floor.p99,
        max_chamfer_kept: others.iter().map(|x| x.1.chamfer).reduce(f64::max),
        max_p99_kept: others.iter().map(|x| x.1.p99).reduce(f64::max),
        group_size: group.len(),
        rejected_in_verify: group.len() - kept.len(),
        passed_k,
        flips: n_flips,
    };
    let transforms = kept
        .iter()
        .enumerate()
        .map(|(j, (m, _, _))| {
            if j == 0 {
                return Pose::identity();
            }
            let r = quat(m);
            // Rotation about the centroid: x -> R (x - c) + c.
            Pose::from_parts(Translation3::from(centre.coords - r * centre.coords), r)
        })
        .collect();
    Symmetries { transforms, continuous, centroid: centre, diameter: diam, check }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::transform::random_rotation;
    use crate::synth::shapes::{self, Part};
    use rand::SeedableRng;

    fn moved(m: &Mesh, pose: &Pose) -> Mesh {
        let mut out = m.clone();
        out.vertices = crate::geometry::transform::transform_points(pose, &m.vertices);
        out
    }

    fn count(m: &Mesh) -> (usize, bool, SymmetryCheck) {
        let t = std::time::Instant::now();
        let s = find_symmetries(m, &SymmetryParams::default());
        eprintln!("{} symmetries in {:.2}s: {:?}", s.transforms.len(), t.elapsed().as_secs_f64(), s.check);
        // Every listed transform maps the surface onto itself and fixes the centroid.
        assert_eq!(s.transforms[0], Pose::identity());
        for t in &s.transforms {
            assert!((t * s.centroid - s.centroid).norm() < 1e-9);
        }
        (s.transforms.len(), s.continuous.is_some(), s.check)
    }

    #[test]
    fn mass_properties_of_a_box() {
        let m = shapes::box_mesh([0.05, 0.03, 0.02]);
        let p = mass_properties(&m);
        assert!((p.volume - 3e-5).abs() < 1e-12);
        assert!(p.centroid.coords.norm() < 1e-9);
        // Box: variance a^2 / 12 along each axis.
        assert!((p.covariance[(0, 0)] - 0.05f64.powi(2) / 12.0).abs() < 1e-10);
        assert!(p.covariance[(0, 1)].abs() < 1e-12);
        assert!(is_watertight(&m));
        let mut open = m.clone();
        open.faces.pop();
        assert!(!is_watertight(&open));
        let mut flipped = m.clone();
        flipped.faces[0].swap(0, 1);
        assert!(!is_watertight(&flipped));
    }

    #[test]
    fn soup_counts_as_closed() {
        let m = shapes::box_mesh([0.05, 0.03, 0.02]);
        let mut soup = Mesh::default();
        for f in 0..m.faces.len() {
            let n = soup.vertices.len() as u32;
            soup.vertices.extend(m.triangle(f));
            soup.faces.push([n, n + 1, n + 2]);
        }
        assert!(is_watertight(&soup));
    }

    #[test]
    fn box_with_distinct_extents_has_four() {
        // Rotated and moved off the origin: the search must not rely on the model frame.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let pose = Pose::from_parts(Translation3::new(0.1, -0.05, 0.2), random_rotation(&mut rng));
        let (n, cont, _) = count(&moved(&shapes::box_mesh([0.05, 0.03, 0.02]), &pose));
        assert_eq!((n, cont), (4, false));
    }

    #[test]
    fn hexagonal_parts_have_twelve() {
        let (n, cont, _) = count(&Part::builtin("nut").unwrap().mesh());
        assert_eq!((n, cont), (12, false));
        let (n, _, _) = count(&Part::builtin("hex_prism").unwrap().mesh());
        assert_eq!(n, 12);
    }

    #[test]
    fn screw_has_six_and_tee_two() {
        assert_eq!(count(&Part::builtin("screw").unwrap().mesh()).0, 6);
        assert_eq!(count(&Part::builtin("tee").unwrap().mesh()).0, 2);
    }

    #[test]
    fn bracket_is_asymmetric() {
        let (n, cont, c) = count(&Part::builtin("bracket").unwrap().mesh());
        assert_eq!((n, cont), (1, false));
        assert!(c.max_chamfer_kept.is_none());
    }

    /// The bench's models (`$FOCUSREG_BENCH` or `<crate>/../shared/bench`, dev set), if present.
    fn bench_models() -> Option<std::path::PathBuf> {
        let root = std::env::var_os("FOCUSREG_BENCH")
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/bench"));
        [root.join("dev/models"), root.join("models")].into_iter().find(|p| p.join("models.json").is_file())
    }

    #[test]
    fn agrees_with_the_bench_models() {
        let Some(dir) = bench_models() else {
            eprintln!("no bench models found: skipped");
            return;
        };
        let info: std::collections::BTreeMap<String, crate::dataset::ModelInfo> =
            crate::dataset::read_json(&dir.join("models.json")).unwrap();
        for name in ["hex_nut_M16", "hex_head_screw_M10x40", "l_bracket", "spur_gear_m3_z16"] {
            let Some(entry) = info.get(name) else { continue };
            let mesh = crate::cloud::read_mesh(&dir.join(&entry.file), &Default::default()).unwrap();
            let t = std::time::Instant::now();
            let s = find_symmetries(&mesh, &SymmetryParams::default());
            eprintln!("{name}: {} in {:.2}s, {:?}", s.transforms.len(), t.elapsed().as_secs_f64(), s.check);
            assert_eq!(s.transforms.len(), entry.symmetries.len(), "{name}");
            assert!(s.continuous.is_none());
            assert!((s.diameter - entry.diameter_m).abs() < 1e-5, "{name}: diameter {}", s.diameter);
            // Same group: every bench symmetry is close to one found here.
            for b in &entry.symmetries {
                let bp = crate::geometry::transform::pose_from_row_major(b).unwrap();
                let best = s
                    .transforms
                    .iter()
                    .map(|t| crate::geometry::transform::rotation_error_deg(t, &bp))
                    .fold(f64::INFINITY, f64::min);
                assert!(best < 1.0, "{name}: bench symmetry {b:?} not found ({best:.2} deg)");
            }
        }
    }

    #[test]
    fn cylinder_is_continuous() {
        let s = find_symmetries(&Part::builtin("cylinder").unwrap().mesh(), &SymmetryParams::default());
        let c = s.continuous.as_ref().expect("continuous axis");
        assert!(c.axis.z.abs() > 0.999, "{:?}", c.axis);
        // 72 steps of 5 degrees, each also combined with a flip.
        assert_eq!(s.transforms.len(), 144);
    }
}
