//! Decoding a scene sent by a client: packed little-endian float32 xyz, or a file.

use bytes::Bytes;
use nalgebra::Point3;

use super::error::ServiceError;
use crate::cloud::{
    DepthCamera, DepthEncoding, NonFinite, PointCloud, ReadOptions, depth_to_points, read_bytes_counted,
};
use crate::scene::Acquisition;

/// A decoded scene and how many of its points were dropped for a NaN / infinite coordinate.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedScene {
    pub cloud: PointCloud,
    pub dropped_points: usize,
    /// How the points were taken (a depth image: its pixel pitch, known exactly).
    pub acquisition: Acquisition,
}

/// A scene as it arrives.
#[derive(Debug, Clone)]
pub enum SceneInput {
    /// x, y, z per point, float32 little-endian, 12 bytes a point.
    XyzF32(Bytes),
    /// A PLY / PCD / XYZ file (format detected from content).
    File(Bytes),
    /// A depth image and how to back-project it (points in the request's units).
    Depth { bytes: Bytes, encoding: DepthEncoding, camera: DepthCamera },
}

impl SceneInput {
    pub fn len_bytes(&self) -> usize {
        match self {
            SceneInput::XyzF32(b) | SceneInput::File(b) | SceneInput::Depth { bytes: b, .. } => b.len(),
        }
    }

    /// Points the scene claims (exact for packed xyz, a byte-based guess for files), used to
    /// size batches before decoding.
    pub fn approx_points(&self) -> usize {
        match self {
            SceneInput::XyzF32(b) => b.len() / 12,
            SceneInput::File(b) => b.len() / 12,
            // At most one point a pixel: 2 bytes a pixel for a PNG before compression.
            SceneInput::Depth { bytes, encoding: DepthEncoding::F32 { .. }, .. } => bytes.len() / 4,
            SceneInput::Depth { bytes, encoding: DepthEncoding::Png16, .. } => bytes.len() / 2,
        }
    }

    /// Decodes and validates: non-empty, at most `max_points`, and non-finite points dropped
    /// (counted) or refused by `non_finite`.
    pub fn decode(&self, max_points: usize, non_finite: NonFinite) -> Result<DecodedScene, ServiceError> {
        let acquisition = match self {
            SceneInput::Depth { camera, .. } => Acquisition::of_camera(&camera.intrinsics),
            _ => Acquisition::Unknown,
        };
        let (cloud, dropped_points) = match self {
            SceneInput::XyzF32(b) => {
                if b.is_empty() {
                    return Err(ServiceError::InvalidArgument("the scene has no points".into()));
                }
                if b.len() % 12 != 0 {
                    return Err(ServiceError::InvalidArgument(format!(
                        "packed xyz float32 scene has {} bytes, not a multiple of 12",
                        b.len()
                    )));
                }
                let n = b.len() / 12;
                if n > max_points {
                    return Err(ServiceError::TooLarge {
                        what: "scene points".into(),
                        size: n as u64,
                        limit: max_points as u64,
                    });
                }
                let f = |o: usize| f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
                let mut points = Vec::with_capacity(n);
                for i in 0..n {
                    let p = Point3::new(f(12 * i), f(12 * i + 4), f(12 * i + 8));
                    if p.x.is_finite() && p.y.is_finite() && p.z.is_finite() {
                        points.push(p);
                    } else if non_finite == NonFinite::Reject {
                        return Err(ServiceError::InvalidArgument(format!(
                            "scene point {i} has a NaN or infinite coordinate (non_finite=reject)"
                        )));
                    }
                }
                let dropped = n - points.len();
                if points.is_empty() {
                    return Err(ServiceError::InvalidArgument(format!(
                        "the scene has no finite point ({dropped} NaN / infinite dropped)"
                    )));
                }
                (PointCloud::new(points), dropped)
            }
            SceneInput::File(b) => {
                let opts = ReadOptions { max_points, non_finite, ..ReadOptions::default() };
                let d = read_bytes_counted(b, None, &opts)?;
                (d.shape.into_cloud(), d.dropped_non_finite)
            }
            // A pixel without a depth is no point (not a NaN one): the policy does not apply.
            SceneInput::Depth { bytes, encoding, camera } => {
                let d = depth_to_points(bytes, *encoding, camera, max_points)?;
                (d.cloud, 0)
            }
        };
        Ok(DecodedScene { cloud, dropped_points, acquisition })
    }
}

/// Packs points as little-endian float32 xyz (what clients send).
pub fn pack_xyz_f32(points: &[Point3<f32>]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * 12);
    for p in points {
        for v in [p.x, p.y, p.z] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packed_round_trip_and_errors() {
        let pts = vec![Point3::new(0.1f32, -0.2, 0.5), Point3::new(0.0, 0.0, 1.0)];
        let bytes = Bytes::from(pack_xyz_f32(&pts));
        let decode = |b: &Bytes, max: usize| SceneInput::XyzF32(b.clone()).decode(max, NonFinite::Reject);
        assert_eq!(decode(&bytes, 10).unwrap().cloud.points, pts);
        assert!(matches!(decode(&bytes, 1), Err(ServiceError::TooLarge { .. })));
        assert!(matches!(decode(&bytes.slice(..23), 10), Err(ServiceError::InvalidArgument(_))));
        assert!(matches!(decode(&Bytes::new(), 10), Err(ServiceError::InvalidArgument(_))));
        let file = SceneInput::File(Bytes::from_static(b"0 0 1\n0 1 1\n"));
        assert_eq!(file.decode(10, NonFinite::Reject).unwrap().cloud.len(), 2);
        assert!(matches!(
            SceneInput::File(Bytes::from_static(b"0 0 1\n0 1\n")).decode(10, NonFinite::Drop),
            Err(ServiceError::InvalidArgument(_))
        ));
    }

    #[test]
    fn non_finite_points_are_dropped_and_counted_or_refused() {
        let nan = Bytes::from(pack_xyz_f32(&[
            Point3::new(f32::NAN, 0.0, 1.0),
            Point3::new(0.0, 0.0, 1.0),
            Point3::new(0.0, f32::INFINITY, 1.0),
        ]));
        let e = SceneInput::XyzF32(nan.clone()).decode(10, NonFinite::Reject).unwrap_err();
        assert!(e.to_string().contains("point 0"), "{e}");
        let d = SceneInput::XyzF32(nan).decode(10, NonFinite::Drop).unwrap();
        assert_eq!((d.cloud.len(), d.dropped_points), (1, 2));
        // The same in a file (an organised PCD-like text cloud).
        let text = Bytes::from_static(b"0 0 1\nnan nan nan\n0 1 1\nnan nan nan\n");
        let d = SceneInput::File(text.clone()).decode(10, NonFinite::Drop).unwrap();
        assert_eq!((d.cloud.len(), d.dropped_points), (2, 2));
        assert!(matches!(
            SceneInput::File(text).decode(10, NonFinite::Reject),
            Err(ServiceError::InvalidArgument(m)) if m.contains("non_finite=drop")
        ));
        // Nothing finite at all is an error, not an empty scene.
        let all_nan = Bytes::from(pack_xyz_f32(&[Point3::new(f32::NAN, 0.0, 1.0)]));
        assert!(SceneInput::XyzF32(all_nan).decode(10, NonFinite::Drop).is_err());
    }
}
