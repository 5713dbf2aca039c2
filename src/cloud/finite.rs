//! Applying [`NonFinite`] after a read. Readers only note the first bad point while decoding
//! (one branch per point), and the policy is applied once at the end, when it is known whether
//! the file is a mesh (whose vertices cannot be dropped).

use nalgebra::{Point3, Vector3};

use super::{CloudError, Format, NonFinite};

/// The first point with a NaN/infinite coordinate or normal seen so far.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct FirstBad(Option<(usize, Option<usize>)>);

impl FirstBad {
    /// Notes point `index` (read at text `line`) unless it is finite.
    #[inline]
    pub(crate) fn check(
        &mut self,
        index: usize,
        line: Option<usize>,
        p: &Point3<f32>,
        n: Option<&Vector3<f32>>,
    ) {
        if self.0.is_none() && !(is_finite(p.coords) && n.is_none_or(|n| is_finite(*n))) {
            self.0 = Some((index, line));
        }
    }

    pub(crate) fn error(&self, format: Format) -> Option<CloudError> {
        self.0.map(|(index, line)| CloudError::NonFinite { format, index, line })
    }
}

#[inline]
fn is_finite(v: Vector3<f32>) -> bool {
    v.x.is_finite() && v.y.is_finite() && v.z.is_finite()
}

/// Applies the policy to a freshly read cloud: an error for `Reject` and for meshes, else the
/// non-finite points (and their normals) are removed in place. Returns how many were removed.
pub(crate) fn apply(
    format: Format,
    first_bad: FirstBad,
    policy: NonFinite,
    is_mesh: bool,
    points: &mut Vec<Point3<f32>>,
    normals: &mut Option<Vec<Vector3<f32>>>,
) -> Result<usize, CloudError> {
    let Some(err) = first_bad.error(format) else { return Ok(0) };
    if is_mesh || policy == NonFinite::Reject {
        return Err(err);
    }
    let before = points.len();
    match normals {
        None => points.retain(|p| is_finite(p.coords)),
        Some(ns) => {
            let mut kept = 0;
            for i in 0..points.len() {
                if is_finite(points[i].coords) && is_finite(ns[i]) {
                    points[kept] = points[i];
                    ns[kept] = ns[i];
                    kept += 1;
                }
            }
            points.truncate(kept);
            ns.truncate(kept);
        }
    }
    Ok(before - points.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drop_keeps_points_and_normals_paired() {
        let nan = f32::NAN;
        let mut pts =
            vec![Point3::new(0.0, 0.0, 0.0), Point3::new(nan, 0.0, 0.0), Point3::new(2.0, 0.0, 0.0)];
        let mut ns = Some(vec![Vector3::x(), Vector3::y(), Vector3::new(0.0, f32::INFINITY, 0.0)]);
        let mut bad = FirstBad::default();
        for (i, p) in pts.iter().enumerate() {
            bad.check(i, Some(i + 10), p, ns.as_ref().map(|n| &n[i]));
        }
        assert!(bad.error(Format::Pcd).is_some());
        let e = apply(Format::Pcd, bad, NonFinite::Reject, false, &mut pts.clone(), &mut ns.clone());
        assert!(matches!(e, Err(CloudError::NonFinite { index: 1, line: Some(11), .. })));
        assert!(apply(Format::Ply, bad, NonFinite::Drop, true, &mut pts.clone(), &mut ns.clone()).is_err());
        assert_eq!(apply(Format::Pcd, bad, NonFinite::Drop, false, &mut pts, &mut ns).unwrap(), 2);
        assert_eq!(pts, vec![Point3::origin()]);
        assert_eq!(ns, Some(vec![Vector3::x()]));
    }
}
