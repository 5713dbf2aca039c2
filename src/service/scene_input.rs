//! Decoding a scene sent by a client: packed little-endian float32 xyz, or a file.

use bytes::Bytes;
use nalgebra::Point3;

use super::error::ServiceError;
use crate::cloud::{PointCloud, ReadOptions, read_bytes};

/// A scene as it arrives.
#[derive(Debug, Clone)]
pub enum SceneInput {
    /// x, y, z per point, float32 little-endian, 12 bytes a point.
    XyzF32(Bytes),
    /// A PLY / PCD / XYZ file (format detected from content).
    File(Bytes),
}

impl SceneInput {
    pub fn len_bytes(&self) -> usize {
        match self {
            SceneInput::XyzF32(b) | SceneInput::File(b) => b.len(),
        }
    }

    /// Points the scene claims (exact for packed xyz, a byte-based guess for files), used to
    /// size batches before decoding.
    pub fn approx_points(&self) -> usize {
        match self {
            SceneInput::XyzF32(b) => b.len() / 12,
            SceneInput::File(b) => b.len() / 12,
        }
    }

    /// Decodes and validates: non-empty, at most `max_points`, every coordinate finite.
    pub fn decode(&self, max_points: usize) -> Result<PointCloud, ServiceError> {
        let cloud = match self {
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
                    if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
                        return Err(ServiceError::InvalidArgument(format!(
                            "scene point {i} has a NaN or infinite coordinate"
                        )));
                    }
                    points.push(p);
                }
                PointCloud::new(points)
            }
            SceneInput::File(b) => {
                let opts = ReadOptions { max_points, ..ReadOptions::default() };
                read_bytes(b, None, &opts)?.into_cloud()
            }
        };
        Ok(cloud)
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
        assert_eq!(SceneInput::XyzF32(bytes.clone()).decode(10).unwrap().points, pts);
        assert!(matches!(SceneInput::XyzF32(bytes.clone()).decode(1), Err(ServiceError::TooLarge { .. })));
        assert!(matches!(
            SceneInput::XyzF32(bytes.slice(..23)).decode(10),
            Err(ServiceError::InvalidArgument(_))
        ));
        assert!(matches!(SceneInput::XyzF32(Bytes::new()).decode(10), Err(ServiceError::InvalidArgument(_))));
        let nan = Bytes::from(pack_xyz_f32(&[Point3::new(f32::NAN, 0.0, 1.0)]));
        let e = SceneInput::XyzF32(nan).decode(10).unwrap_err();
        assert!(e.to_string().contains("point 0"), "{e}");
        let file = SceneInput::File(Bytes::from_static(b"0 0 1\n0 1 1\n"));
        assert_eq!(file.decode(10).unwrap().len(), 2);
        assert!(matches!(
            SceneInput::File(Bytes::from_static(b"0 0 1\n0 1\n")).decode(10),
            Err(ServiceError::InvalidArgument(_))
        ));
    }
}
