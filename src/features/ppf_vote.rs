//! Drost-style pose voting with a model [`PpfTable`].
//!
//! Each scene reference point is paired with its scene neighbours within the model diameter;
//! every model pair with the same quantised feature votes for (model point, alpha) in an
//! accumulator private to that reference. The accumulator's peak is the pose hypothesis that
//! reference point supports. Reference points are independent, so they run in parallel.

use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;

use super::ppf::{PairEntry, PairKeyer, PpfTable, alpha_of, local_frame, vote_pose};
use crate::deadline::{Deadline, Expired};
use crate::geometry::kdtree::squared_distance;
use crate::geometry::{KdIndex, Pose};

/// Scene side of a vote: oriented points, and an index over them where voting needs one
/// (see [`partner_index`]).
pub struct VoteScene<'a> {
    pub points: &'a [Point3<f32>],
    pub normals: &'a [Vector3<f32>],
    pub index: Option<&'a KdIndex>,
}

/// Model side: the table and its points (the table's `first` indexes them).
pub struct VoteModel<'a> {
    pub table: &'a PpfTable,
    pub points: &'a [Point3<f32>],
    pub normals: &'a [Vector3<f32>],
    pub diameter: f32,
}

/// Voting settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoteParams {
    /// Bins of the rotation about the reference normal over a full turn (30 = 12 degrees).
    pub alpha_bins: u32,
    /// Peaks kept per reference point (distinct accumulator cells, best first).
    pub peaks_per_ref: usize,
    /// Most partners paired with one reference point; with more neighbours an evenly strided
    /// subset is used. A peak needs a few dozen consistent pairs, not every neighbour, and this
    /// bounds the cost per reference whatever the scene density.
    pub max_partners: usize,
}

impl Default for VoteParams {
    fn default() -> Self {
        Self { alpha_bins: 30, peaks_per_ref: 1, max_partners: 256 }
    }
}

/// A hypothesis supported by one reference point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefVote {
    /// Index of the reference point in the scene points.
    pub reference: usize,
    pub pose: Pose,
    pub votes: u32,
}

/// Votes for every reference point in `refs`; returns each one's peak(s) with at least one vote.
pub fn vote(
    scene: &VoteScene<'_>,
    model: &VoteModel<'_>,
    refs: &[usize],
    params: &VoteParams,
    deadline: Deadline,
) -> Result<Vec<RefVote>, Expired> {
    let na = params.alpha_bins as usize;
    let cells = model.points.len() * na;
    let alpha_scale = na as f32 / std::f32::consts::TAU;
    let keyer = PairKeyer::new(model.table.quant);
    let votes: Vec<RefVote> = refs
        .par_iter()
        .map_init(
            || (Accumulator::new(cells), Vec::new()),
            |(acc, partners), &r| {
                // One clock read per reference: a vote of thousands of references stops within
                // one reference's work of its deadline.
                if deadline.expired() {
                    return Vec::new();
                }
                let sr = &scene.points[r];
                let nr = &scene.normals[r];
                let frame = local_frame(sr, nr);
                let mut touched_any = false;
                partners_of(scene, sr, model.diameter, partners);
                // Over index order, so the subset is spread evenly and deterministic.
                let stride = partners.len().div_ceil(params.max_partners.max(1)).max(1);
                for &j in partners.iter().step_by(stride) {
                    if j == r {
                        continue;
                    }
                    let Some(key) = keyer.key(sr, nr, &scene.points[j], &scene.normals[j]) else { continue };
                    let bucket = model.table.bucket(key);
                    if bucket.is_empty() {
                        continue;
                    }
                    touched_any = true;
                    acc.vote_bucket(bucket, alpha_of(&frame, &scene.points[j]), na, alpha_scale);
                }
                if !touched_any {
                    return Vec::new();
                }
                let peaks = acc.take_top(params.peaks_per_ref);
                peaks
                    .into_iter()
                    .map(|(cell, votes)| {
                        let (m, bin) = (cell / na, cell % na);
                        let alpha = (bin as f32 + 0.5) / alpha_scale;
                        let mframe: Isometry3<f32> = local_frame(&model.points[m], &model.normals[m]);
                        RefVote { reference: r, pose: vote_pose(&frame, &mframe, alpha), votes }
                    })
                    .collect::<Vec<_>>()
            },
        )
        .flatten()
        .collect();
    deadline.check()?;
    Ok(votes)
}

/// Scenes up to this many points are scanned for a reference's partners instead of queried:
/// a proposal's crop (a few hundred points) lies mostly within one diameter of each of its
/// references, so the tree would visit nearly every point anyway, and a scan yields them in
/// index order without a sort.
const SCAN_PARTNERS_UP_TO: usize = 4096;

/// The index [`vote`] needs over `points`: none for a cloud small enough to scan (a proposal's
/// crop), so that no tree is built for nothing.
pub fn partner_index(points: &[Point3<f32>]) -> Option<KdIndex> {
    (points.len() > SCAN_PARTNERS_UP_TO).then(|| KdIndex::new(points))
}

/// The scene points within `radius` of `q` (inclusive, as the tree's radius query), in index
/// order, into `out`.
fn partners_of(scene: &VoteScene<'_>, q: &Point3<f32>, radius: f32, out: &mut Vec<usize>) {
    out.clear();
    let tree = scene.index.filter(|_| scene.points.len() > SCAN_PARTNERS_UP_TO);
    if let Some(index) = tree {
        out.extend(index.within(q, radius));
        out.sort_unstable();
    } else {
        let r2 = radius * radius;
        out.extend(
            scene
                .points
                .iter()
                .enumerate()
                .filter(|(_, p)| squared_distance(&[p.x, p.y, p.z], q) <= r2)
                .map(|(j, _)| j),
        );
    }
}

/// One reference point's (model point, alpha) vote counts. A reference touches a few thousand
/// of the model's `points x bins` cells, so the touched ones are listed: finding the peaks and
/// clearing for the next reference cost what was voted, not the size of the model.
struct Accumulator {
    counts: Vec<u32>,
    /// The first `touched` entries are the cells voted for; sized for every cell so that a vote
    /// writes its cell unconditionally and only the count of listed cells depends on the data
    /// (a branch on "first vote for this cell" mispredicted on most votes).
    list: Vec<u32>,
    touched: usize,
}

impl Accumulator {
    fn new(cells: usize) -> Self {
        Self { counts: vec![0; cells], list: vec![0; cells + 1], touched: 0 }
    }

    #[inline]
    fn add(&mut self, cell: usize) {
        let c = &mut self.counts[cell];
        let first = usize::from(*c == 0);
        *c += 1;
        self.list[self.touched] = cell as u32;
        self.touched += first;
    }

    /// The votes of one scene pair: every model pair in its bucket votes for (its first point,
    /// the scene pair's alpha less its own). The innermost loop of voting, kept free of
    /// captured state so that nothing is reloaded per entry.
    #[inline]
    fn vote_bucket(&mut self, bucket: &[PairEntry], scene_alpha: f32, na: usize, alpha_scale: f32) {
        for e in bucket {
            let mut a = scene_alpha - e.alpha;
            if a < 0.0 {
                a += std::f32::consts::TAU;
            }
            let bin = ((a * alpha_scale) as usize).min(na - 1);
            self.add(e.first as usize * na + bin);
        }
    }

    /// The `k` largest cells (index, count), largest first, ties to the lower index; leaves
    /// the accumulator empty.
    fn take_top(&mut self, k: usize) -> Vec<(usize, u32)> {
        let touched = &self.list[..self.touched];
        let best = top_cells(touched.iter().map(|&i| (i as usize, self.counts[i as usize])), k);
        for &i in touched {
            self.counts[i as usize] = 0;
        }
        self.touched = 0;
        best
    }
}

/// The `k` largest non-zero cells of `(index, count)` pairs in any order: largest count
/// first, ties to the lower index (the order does not change the answer).
fn top_cells(cells: impl Iterator<Item = (usize, u32)>, k: usize) -> Vec<(usize, u32)> {
    let mut best: Vec<(usize, u32)> = Vec::with_capacity(k + 1);
    // `a` ranks before `b`.
    let before = |a: &(usize, u32), b: &(usize, u32)| a.1 > b.1 || (a.1 == b.1 && a.0 < b.0);
    for cell in cells {
        if k == 0 || cell.1 == 0 || (best.len() == k && !before(&cell, &best[k - 1])) {
            continue;
        }
        let pos = best.partition_point(|b| before(b, &cell));
        best.insert(pos, cell);
        best.truncate(k);
    }
    best
}

#[cfg(test)]
mod tests {
    use nalgebra::Translation3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::features::ppf::PpfQuantisation;
    use crate::geometry::transform::{
        random_rotation, rotate_vectors, rotation_error_deg, transform_points, translation_error,
    };

    /// An asymmetric oriented point set: samples of three boxes of different sizes.
    fn object() -> (Vec<Point3<f32>>, Vec<Vector3<f32>>) {
        let mut pts = Vec::new();
        let mut ns = Vec::new();
        let mut face = |o: Vector3<f32>, u: Vector3<f32>, v: Vector3<f32>, n: Vector3<f32>| {
            for i in 0..8 {
                for j in 0..8 {
                    pts.push(Point3::from(o + u * (i as f32 / 7.0) + v * (j as f32 / 7.0)));
                    ns.push(n);
                }
            }
        };
        let (x, y, z) = (Vector3::x(), Vector3::y(), Vector3::z());
        face(Vector3::zeros(), x * 0.04, y * 0.02, -z);
        face(z * 0.01, x * 0.04, y * 0.02, z);
        face(Vector3::zeros(), x * 0.04, z * 0.01, -y);
        face(Vector3::zeros(), y * 0.02, z * 0.01, -x);
        face(Vector3::new(0.03, 0.02, 0.01), y * 0.015, z * 0.02, x);
        (pts, ns)
    }

    #[test]
    fn votes_recover_a_known_pose() {
        let (mp, mn) = object();
        let q = PpfQuantisation::new(0.004, 15, 0.06);
        let table = PpfTable::build(&mp, &mn, q, usize::MAX);
        let model = VoteModel { table: &table, points: &mp, normals: &mn, diameter: 0.06 };
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let gt = Pose::from_parts(Translation3::new(0.05, -0.02, 0.5), random_rotation(&mut rng));
        let sp = transform_points(&gt, &mp);
        let sn = rotate_vectors(&gt, &mn);
        let index = KdIndex::new(&sp);
        let scene = VoteScene { points: &sp, normals: &sn, index: Some(&index) };
        let refs: Vec<usize> = (0..sp.len()).step_by(5).collect();
        let votes = vote(&scene, &model, &refs, &VoteParams::default(), Deadline::NONE).unwrap();
        assert_eq!(votes.len(), refs.len());
        // Most reference points' peaks agree with the true pose within the alpha bin.
        let good = votes
            .iter()
            .filter(|v| rotation_error_deg(&v.pose, &gt) < 12.0 && translation_error(&v.pose, &gt) < 0.008)
            .count();
        assert!(good * 10 >= votes.len() * 7, "{good} of {}", votes.len());
    }

    /// The scan picks exactly the tree's points (boundary included), and both paths list them
    /// in index order.
    #[test]
    fn partners_are_the_trees_points_in_index_order() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for n in [300, SCAN_PARTNERS_UP_TO + 500] {
            let mut pts: Vec<Point3<f32>> = (0..n)
                .map(|_| Point3::new(rng.random::<f32>(), rng.random::<f32>(), rng.random::<f32>()))
                .collect();
            // A query and a point exactly one radius from it (binary fractions: no rounding).
            let q = Point3::new(0.5, 0.5, 0.5);
            pts[7] = q;
            pts[3] = Point3::new(0.75, 0.5, 0.5);
            let index = KdIndex::new(&pts);
            let normals = vec![Vector3::z(); n];
            let scene = VoteScene { points: &pts, normals: &normals, index: Some(&index) };
            let mut got = Vec::new();
            partners_of(&scene, &q, 0.25, &mut got);
            let mut want = index.within(&q, 0.25);
            want.sort_unstable();
            assert_eq!(got, want, "{n} points");
            assert!(got.contains(&3) && got.contains(&7));
        }
    }

    #[test]
    fn top_cells_orders_and_limits() {
        let dense = |c: &[u32], k| top_cells(c.iter().copied().enumerate(), k);
        assert_eq!(dense(&[0, 5, 2, 9, 5], 2), vec![(3, 9), (1, 5)]);
        assert_eq!(dense(&[0, 0], 3), vec![]);
        // Any visiting order gives the same cells, ties to the lower index.
        let shuffled = [(4, 5), (2, 2), (3, 9), (1, 5), (0, 0)];
        assert_eq!(top_cells(shuffled.into_iter(), 2), vec![(3, 9), (1, 5)]);
        let mut acc = Accumulator::new(6);
        for c in [5, 1, 5, 3, 1, 5] {
            acc.add(c);
        }
        assert_eq!(acc.take_top(2), vec![(5, 3), (1, 2)]);
        assert!(acc.counts.iter().all(|&c| c == 0) && acc.touched == 0);
    }
}
