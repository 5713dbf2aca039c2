//! Point pair features (Drost et al., CVPR 2010) and the model hash table they index.
//!
//! For two oriented points (m1, n1), (m2, n2) with d = m2 - m1 the feature is
//! `F = (|d|, angle(n1, d), angle(n2, d), angle(n1, n2))`. A pair's feature is invariant to
//! rigid motion, so a scene pair with the feature of a model pair proposes the pose that maps
//! one onto the other, up to the rotation `alpha` about the first normal, which the table
//! stores per model pair. Both the focusing stage (votes for instance centers) and the matching
//! stage (pose votes inside a proposal) are built on this table.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Quantisation of the feature space.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PpfQuantisation {
    /// Distance step (metres); Drost uses 0.05 x diameter.
    pub distance_step: f32,
    /// Number of bins over [0, pi] for each of the three angles.
    pub angle_bins: u32,
    /// Number of distance bins (covers the model diameter).
    pub distance_bins: u32,
}

impl PpfQuantisation {
    pub fn new(distance_step: f32, angle_bins: u32, diameter: f32) -> Self {
        let distance_bins = (diameter / distance_step).floor() as u32 + 1;
        Self { distance_step, angle_bins, distance_bins }
    }

    pub fn num_keys(&self) -> usize {
        self.distance_bins as usize * (self.angle_bins as usize).pow(3)
    }

    /// Table key of a feature, or `None` when the pair is longer than the model.
    #[inline]
    pub fn key(&self, f: &[f32; 4]) -> Option<u32> {
        let d = self.distance_bin(f[0])?;
        let na = self.angle_bins;
        Some(((d * na + self.angle_bin(f[1])) * na + self.angle_bin(f[2])) * na + self.angle_bin(f[3]))
    }

    #[inline]
    fn distance_bin(&self, distance: f32) -> Option<u32> {
        let d = (distance / self.distance_step) as u32;
        (d < self.distance_bins).then_some(d)
    }

    /// The bin of an angle in [0, pi].
    #[inline]
    fn angle_bin(&self, angle: f32) -> u32 {
        let na = self.angle_bins;
        ((angle * (na as f32 / std::f32::consts::PI)) as u32).min(na - 1)
    }
}

/// Table keys of oriented point pairs with as little trigonometry as possible. An angle's bin
/// follows from its cosine compared with the cosines of the bin edges, a dot product where the
/// feature needs a cross product, two square roots and an atan2 per angle (voting computes a
/// key for every scene pair, and the trigonometry was a fifth of its time). A cosine within
/// [`EDGE_MARGIN`] of an edge is decided by the feature's own atan2, so the keys are exactly
/// `quant.key(&pair_feature(..))`: tables built before and after agree, and so do the poses.
#[derive(Debug, Clone)]
pub struct PairKeyer {
    quant: PpfQuantisation,
    /// cos(k pi / angle_bins) for k = 1 .. angle_bins - 1, descending.
    edges: Vec<f32>,
}

/// Cosines this close to a bin edge take the exact path. The float error of a unit-vector
/// cosine is a few 1e-7; the margin also covers normals a little off unit length.
const EDGE_MARGIN: f32 = 1e-4;

impl PairKeyer {
    pub fn new(quant: PpfQuantisation) -> Self {
        let na = quant.angle_bins.max(1);
        let edges = (1..na).map(|k| (k as f64 * std::f64::consts::PI / na as f64).cos() as f32).collect();
        Self { quant, edges }
    }

    /// The bin of the angle between `a` and `b` whose cosine is `c`: the number of edges at
    /// or above `c` (an angle on an edge belongs to the bin above, as `floor` puts it).
    #[inline]
    fn bin(&self, c: f32, a: &Vector3<f32>, b: &Vector3<f32>) -> u32 {
        let mut bin = 0;
        let mut near = false;
        for &e in &self.edges {
            bin += u32::from(c <= e);
            near |= (c - e).abs() < EDGE_MARGIN;
        }
        if near { self.quant.angle_bin(angle(a, b)) } else { bin }
    }

    /// The key of the pair ((p1, n1), (p2, n2)) with unit normals, or `None` when the pair is
    /// longer than the model.
    #[inline]
    pub fn key(
        &self,
        p1: &Point3<f32>,
        n1: &Vector3<f32>,
        p2: &Point3<f32>,
        n2: &Vector3<f32>,
    ) -> Option<u32> {
        let d = p2 - p1;
        let len = d.norm();
        let db = self.quant.distance_bin(len)?;
        // A zero-length pair has zero angles to its normals, as atan2(0, 0) = 0 gives.
        let (c1, c2) = if len > 0.0 { (n1.dot(&d) / len, n2.dot(&d) / len) } else { (1.0, 1.0) };
        let na = self.quant.angle_bins;
        Some(
            ((db * na + self.bin(c1, n1, &d)) * na + self.bin(c2, n2, &d)) * na
                + self.bin(n1.dot(n2), n1, n2),
        )
    }
}

/// Angle between two vectors in [0, pi], robust near 0 and pi (atan2 of |cross| and dot).
#[inline]
fn angle(a: &Vector3<f32>, b: &Vector3<f32>) -> f32 {
    a.cross(b).norm().atan2(a.dot(b))
}

/// The four-dimensional point pair feature.
#[inline]
pub fn pair_feature(p1: &Point3<f32>, n1: &Vector3<f32>, p2: &Point3<f32>, n2: &Vector3<f32>) -> [f32; 4] {
    let d = p2 - p1;
    [d.norm(), angle(n1, &d), angle(n2, &d), angle(n1, n2)]
}

/// Rigid transform taking `p` to the origin and its normal `n` onto +x: the local frame in which
/// pairs sharing a first point differ only by a rotation about x.
pub fn local_frame(p: &Point3<f32>, n: &Vector3<f32>) -> Isometry3<f32> {
    let x = Vector3::x();
    let rot = UnitQuaternion::rotation_between(n, &x).unwrap_or_else(|| {
        // n is anti-parallel to x: any half turn about an axis orthogonal to x works.
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f32::consts::PI)
    });
    Isometry3::from_parts(Translation3::from(rot * -p.coords), rot)
}

/// Angle of a point about the x axis in a local frame (atan2(z, y)), in (-pi, pi].
#[inline]
pub fn alpha_of(frame: &Isometry3<f32>, q: &Point3<f32>) -> f32 {
    let v = frame * q;
    v.z.atan2(v.y)
}

/// One model pair in the table: its first point and its angle about that point's normal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairEntry {
    pub first: u32,
    pub alpha: f32,
}

/// The model's pair table in compressed-row form: entries of key `k` are
/// `entries[offsets[k]..offsets[k + 1]]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PpfTable {
    pub quant: PpfQuantisation,
    pub offsets: Vec<u32>,
    pub entries: Vec<PairEntry>,
}

impl PpfTable {
    /// Builds the table from all ordered pairs of model points. Buckets holding more than
    /// `bucket_cap` pairs keep a uniform random subset (seeded): such features (flat faces)
    /// say little about the pose, and capping them keeps voting time proportional to the
    /// informative pairs instead of to the model's planar area.
    pub fn build(
        points: &[Point3<f32>],
        normals: &[Vector3<f32>],
        quant: PpfQuantisation,
        bucket_cap: usize,
    ) -> Self {
        assert_eq!(points.len(), normals.len());
        let frames: Vec<Isometry3<f32>> =
            points.iter().zip(normals).map(|(p, n)| local_frame(p, n)).collect();
        let keyer = PairKeyer::new(quant);
        let mut keyed: Vec<(u32, PairEntry)> =
            Vec::with_capacity(points.len() * points.len().saturating_sub(1));
        for i in 0..points.len() {
            for j in 0..points.len() {
                if i == j {
                    continue;
                }
                if let Some(k) = keyer.key(&points[i], &normals[i], &points[j], &normals[j]) {
                    keyed.push((k, PairEntry { first: i as u32, alpha: alpha_of(&frames[i], &points[j]) }));
                }
            }
        }
        keyed.sort_by_key(|e| e.0);
        let keyed = cap_buckets(keyed, bucket_cap.max(1));
        let mut offsets = vec![0u32; quant.num_keys() + 1];
        for (k, _) in &keyed {
            offsets[*k as usize + 1] += 1;
        }
        for k in 0..quant.num_keys() {
            offsets[k + 1] += offsets[k];
        }
        Self { quant, offsets, entries: keyed.into_iter().map(|e| e.1).collect() }
    }

    /// The model pairs sharing a key.
    #[inline]
    pub fn bucket(&self, key: u32) -> &[PairEntry] {
        let k = key as usize;
        &self.entries[self.offsets[k] as usize..self.offsets[k + 1] as usize]
    }
}

/// Keeps at most `cap` entries per key (sorted input), chosen by a seeded shuffle.
fn cap_buckets(keyed: Vec<(u32, PairEntry)>, cap: usize) -> Vec<(u32, PairEntry)> {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x99f);
    let mut out = Vec::with_capacity(keyed.len());
    for run in keyed.chunk_by(|a, b| a.0 == b.0) {
        if run.len() <= cap {
            out.extend_from_slice(run);
        } else {
            let mut v = run.to_vec();
            v.shuffle(&mut rng);
            v.truncate(cap);
            out.extend(v);
        }
    }
    out
}

/// The pose a vote stands for: scene frame^-1 * Rx(alpha) * model frame.
pub fn vote_pose(scene_frame: &Isometry3<f32>, model_frame: &Isometry3<f32>, alpha: f32) -> Isometry3<f64> {
    let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), alpha);
    let t: Isometry3<f32> =
        scene_frame.inverse() * Isometry3::from_parts(Translation3::identity(), rx.into()) * model_frame;
    t.cast::<f64>()
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::geometry::transform::random_rotation;

    #[test]
    fn feature_is_rigid_invariant_and_alpha_recovers_the_pose() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..200 {
            let p1 = Point3::from(Vector3::from_fn(|_, _| rng.random_range(-0.1f32..0.1)));
            let p2 = Point3::from(Vector3::from_fn(|_, _| rng.random_range(-0.1f32..0.1)));
            let n1 = Vector3::from_fn(|_, _| rng.random_range(-1.0f32..1.0)).normalize();
            let n2 = Vector3::from_fn(|_, _| rng.random_range(-1.0f32..1.0)).normalize();
            let t = Isometry3::from_parts(
                Translation3::from(Vector3::from_fn(|_, _| rng.random_range(-1.0f32..1.0))),
                random_rotation(&mut rng).cast::<f32>(),
            );
            let (q1, q2, m1, m2) = (t * p1, t * p2, t * n1, t * n2);
            let fa = pair_feature(&p1, &n1, &p2, &n2);
            let fb = pair_feature(&q1, &m1, &q2, &m2);
            for k in 0..4 {
                assert!((fa[k] - fb[k]).abs() < 1e-4, "{fa:?} {fb:?}");
            }
            // alpha difference gives the pose: model (p) -> scene (q).
            let fm = local_frame(&p1, &n1);
            let fs = local_frame(&q1, &m1);
            let alpha = alpha_of(&fs, &q2) - alpha_of(&fm, &p2);
            let est = vote_pose(&fs, &fm, alpha).cast::<f32>();
            assert!((est * p1 - q1).norm() < 1e-4);
            assert!((est * p2 - q2).norm() < 1e-4);
            assert!((est * n1 - m1).norm() < 1e-4);
        }
    }

    #[test]
    fn keyer_gives_the_feature_keys() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let q = PpfQuantisation::new(0.01, 15, 0.2);
        let keyer = PairKeyer::new(q);
        let (mut same, mut total) = (0, 0);
        for _ in 0..20_000 {
            let p1 = Point3::from(Vector3::from_fn(|_, _| rng.random_range(-0.1f32..0.1)));
            let p2 = Point3::from(Vector3::from_fn(|_, _| rng.random_range(-0.1f32..0.1)));
            let n1 = Vector3::from_fn(|_, _| rng.random_range(-1.0f32..1.0)).normalize();
            let n2 = Vector3::from_fn(|_, _| rng.random_range(-1.0f32..1.0)).normalize();
            let want = q.key(&pair_feature(&p1, &n1, &p2, &n2));
            total += 1;
            same += usize::from(keyer.key(&p1, &n1, &p2, &n2) == want);
        }
        assert_eq!(same, total, "keys differ");
        // Exactly on the axes: parallel, orthogonal and opposite normals, and a zero-length pair.
        let (x, y) = (Vector3::x(), Vector3::y());
        let (o, p) = (Point3::origin(), Point3::new(0.05, 0.0, 0.0));
        for (n1, n2) in [(x, x), (x, y), (x, -x), (y, -x)] {
            assert_eq!(keyer.key(&o, &n1, &p, &n2), q.key(&pair_feature(&o, &n1, &p, &n2)), "{n1:?} {n2:?}");
        }
        assert_eq!(keyer.key(&o, &x, &o, &y), q.key(&pair_feature(&o, &x, &o, &y)));
        assert_eq!(keyer.key(&o, &x, &Point3::new(0.5, 0.0, 0.0), &x), None);
    }

    #[test]
    fn local_frame_handles_antiparallel_normals() {
        let f = local_frame(&Point3::new(1.0, 2.0, 3.0), &-Vector3::x());
        assert!((f * Point3::new(1.0, 2.0, 3.0)).coords.norm() < 1e-6);
        assert!((f.rotation * -Vector3::x() - Vector3::x()).norm() < 1e-6);
    }

    #[test]
    fn table_buckets_hold_every_in_range_pair() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let pts: Vec<Point3<f32>> = (0..60)
            .map(|_| Point3::from(Vector3::from_fn(|_, _| rng.random_range(-0.05f32..0.05))))
            .collect();
        let ns: Vec<Vector3<f32>> =
            (0..60).map(|_| Vector3::from_fn(|_, _| rng.random_range(-1.0f32..1.0)).normalize()).collect();
        let q = PpfQuantisation::new(0.01, 15, 0.2);
        let t = PpfTable::build(&pts, &ns, q, usize::MAX);
        assert_eq!(t.entries.len(), 60 * 59);
        assert_eq!(*t.offsets.last().unwrap() as usize, t.entries.len());
        let f = pair_feature(&pts[3], &ns[3], &pts[7], &ns[7]);
        assert!(t.bucket(q.key(&f).unwrap()).iter().any(|e| e.first == 3));
        let capped = PpfTable::build(&pts, &ns, q, 2);
        assert!(capped.offsets.windows(2).all(|w| w[1] - w[0] <= 2));
        assert!(capped.entries.len() < t.entries.len());
    }
}
