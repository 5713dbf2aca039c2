//! Point clouds, triangle meshes and the file formats they arrive in.
//!
//! Everything is in metres and `f32`: sensor data has no more precision than that, and halving
//! the memory of million-point scenes matters more than the last bits. Pose maths (in
//! [`crate::geometry`]) is done in `f64`.
//!
//! Readers never panic on bad input: every problem is a [`CloudError`] naming the format, the
//! problem and, for text formats, the line.

mod depth;
mod detect;
mod error;
mod finite;
mod lzf_block;
mod obj;
mod pcd;
mod ply;
mod scalar;
mod stl;
mod text;
mod units;
mod write_util;
mod xyz;

#[cfg(test)]
mod api_tests;
#[cfg(test)]
mod fuzz_tests;
#[cfg(test)]
mod test_data;

use std::path::Path;

pub use depth::{DepthCamera, DepthEncoding, DepthPoints, Intrinsics, depth_to_points, encode_png16};
pub use detect::{Format, detect_format};
pub use error::CloudError;
use nalgebra::{Point3, Vector3};
pub use pcd::PcdEncoding;
pub use ply::PlyEncoding;
pub use stl::StlEncoding;
pub use units::{Units, UnknownUnits, scale_cloud, shape_to_metres};

/// A set of points with optional per-point unit normals.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PointCloud {
    pub points: Vec<Point3<f32>>,
    /// Same length as `points` when present.
    pub normals: Option<Vec<Vector3<f32>>>,
}

impl PointCloud {
    pub fn new(points: Vec<Point3<f32>>) -> Self {
        Self { points, normals: None }
    }

    pub fn with_normals(points: Vec<Point3<f32>>, normals: Vec<Vector3<f32>>) -> Self {
        debug_assert_eq!(points.len(), normals.len());
        Self { points, normals: Some(normals) }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Points as plain arrays, the layout the k-d tree and the wire formats use.
    pub fn as_arrays(&self) -> Vec<[f32; 3]> {
        self.points.iter().map(|p| [p.x, p.y, p.z]).collect()
    }

    /// Keeps the points at `indices` (and their normals), in that order.
    pub fn select(&self, indices: &[usize]) -> PointCloud {
        PointCloud {
            points: indices.iter().map(|&i| self.points[i]).collect(),
            normals: self.normals.as_ref().map(|n| indices.iter().map(|&i| n[i]).collect()),
        }
    }
}

/// A triangle mesh. Polygons from OBJ/PLY are fan-triangulated on read.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    pub vertices: Vec<Point3<f32>>,
    /// Per-vertex normals when the file had them.
    pub normals: Option<Vec<Vector3<f32>>>,
    /// Vertex indices, counter-clockwise seen from outside.
    pub faces: Vec<[u32; 3]>,
}

impl Mesh {
    /// Unit normal of face `f` from its winding (zero for a degenerate face).
    pub fn face_normal(&self, f: usize) -> Vector3<f32> {
        let [a, b, c] = self.triangle(f);
        let n = (b - a).cross(&(c - a));
        let l = n.norm();
        if l > 0.0 { n / l } else { Vector3::zeros() }
    }

    pub fn face_area(&self, f: usize) -> f32 {
        let [a, b, c] = self.triangle(f);
        0.5 * (b - a).cross(&(c - a)).norm()
    }

    pub fn triangle(&self, f: usize) -> [Point3<f32>; 3] {
        let [i, j, k] = self.faces[f];
        [self.vertices[i as usize], self.vertices[j as usize], self.vertices[k as usize]]
    }

    pub fn surface_area(&self) -> f64 {
        (0..self.faces.len()).map(|f| self.face_area(f) as f64).sum()
    }
}

/// What a file holds: a mesh (it has faces) or a bare point cloud.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    Cloud(PointCloud),
    Mesh(Mesh),
}

impl Shape {
    /// The points of either kind (mesh vertices keep their normals).
    pub fn into_cloud(self) -> PointCloud {
        match self {
            Shape::Cloud(c) => c,
            Shape::Mesh(m) => PointCloud { points: m.vertices, normals: m.normals },
        }
    }

    pub fn num_points(&self) -> usize {
        match self {
            Shape::Cloud(c) => c.len(),
            Shape::Mesh(m) => m.vertices.len(),
        }
    }
}

/// A borrowed cloud or mesh, for writers that take either (OBJ).
#[derive(Debug, Clone, Copy)]
pub enum ShapeRef<'a> {
    Cloud(&'a PointCloud),
    Mesh(&'a Mesh),
}

impl<'a> From<&'a PointCloud> for ShapeRef<'a> {
    fn from(c: &'a PointCloud) -> Self {
        ShapeRef::Cloud(c)
    }
}

impl<'a> From<&'a Mesh> for ShapeRef<'a> {
    fn from(m: &'a Mesh) -> Self {
        ShapeRef::Mesh(m)
    }
}

impl<'a> From<&'a Shape> for ShapeRef<'a> {
    fn from(s: &'a Shape) -> Self {
        match s {
            Shape::Cloud(c) => ShapeRef::Cloud(c),
            Shape::Mesh(m) => ShapeRef::Mesh(m),
        }
    }
}

/// What to do with NaN / infinite coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NonFinite {
    /// Fail with [`CloudError::NonFinite`]: the default, because a NaN in a CAD model or a
    /// scan sent to the service is almost always a bug upstream.
    #[default]
    Reject,
    /// Drop such points. Organized PCL/Kinect clouds mark missing pixels with NaN, so this is
    /// what a caller reading raw sensor dumps wants. Not allowed for meshes (faces would dangle).
    Drop,
}

/// Limits and policies applied while reading; checked before large allocations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReadOptions {
    /// Most points (vertices) accepted; a header announcing more is rejected before reading.
    pub max_points: usize,
    /// Most faces accepted for meshes.
    pub max_faces: usize,
    pub non_finite: NonFinite,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self { max_points: 20_000_000, max_faces: 20_000_000, non_finite: NonFinite::Reject }
    }
}

/// Reads a cloud or mesh from memory; the format comes from the content, `hint` (usually the
/// file extension) only breaks ties such as XYZ vs. OBJ text.
pub fn read_bytes(bytes: &[u8], hint: Option<Format>, opts: &ReadOptions) -> Result<Shape, CloudError> {
    read_bytes_counted(bytes, hint, opts).map(|d| d.shape)
}

/// What a read produced, and how many points [`NonFinite::Drop`] removed on the way.
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded {
    pub shape: Shape,
    pub dropped_non_finite: usize,
}

/// [`read_bytes`], also counting the points dropped for NaN / infinite coordinates.
pub fn read_bytes_counted(
    bytes: &[u8],
    hint: Option<Format>,
    opts: &ReadOptions,
) -> Result<Decoded, CloudError> {
    if bytes.is_empty() {
        return Err(CloudError::Empty { format: hint });
    }
    read_format_counted(bytes, detect_format(bytes, hint)?, opts)
}

/// Reads bytes as one given format, without detection (what the per-format fuzz targets
/// drive); an empty result is an error like in [`read_bytes`].
pub fn read_format(bytes: &[u8], format: Format, opts: &ReadOptions) -> Result<Shape, CloudError> {
    read_format_counted(bytes, format, opts).map(|d| d.shape)
}

fn read_format_counted(bytes: &[u8], format: Format, opts: &ReadOptions) -> Result<Decoded, CloudError> {
    let (shape, dropped_non_finite) = match format {
        Format::Ply => ply::read_counted(bytes, opts)?,
        Format::Stl => (Shape::Mesh(stl::read(bytes, opts)?), 0),
        Format::Obj => obj::read_counted(bytes, opts)?,
        Format::Pcd => pcd::read_counted(bytes, opts).map(|(c, n)| (Shape::Cloud(c), n))?,
        Format::Xyz => xyz::read_counted(bytes, opts).map(|(c, n)| (Shape::Cloud(c), n))?,
    };
    if shape.num_points() == 0 {
        return Err(CloudError::Empty { format: Some(format) });
    }
    Ok(Decoded { shape, dropped_non_finite })
}

/// Reads a file; see [`read_bytes`]. The extension is used only as a hint.
pub fn read_path(path: &Path, opts: &ReadOptions) -> Result<Shape, CloudError> {
    let bytes =
        std::fs::read(path).map_err(|e| CloudError::Io { path: path.display().to_string(), source: e })?;
    read_bytes(&bytes, Format::from_path(path), opts)
}

/// Reads a mesh file (STL, OBJ or a PLY with faces).
pub fn read_mesh(path: &Path, opts: &ReadOptions) -> Result<Mesh, CloudError> {
    match read_path(path, opts)? {
        Shape::Mesh(m) => Ok(m),
        Shape::Cloud(_) => Err(CloudError::NotAMesh { path: path.display().to_string() }),
    }
}

/// Reads any supported file as a point cloud (mesh vertices become points).
pub fn read_cloud(path: &Path, opts: &ReadOptions) -> Result<PointCloud, CloudError> {
    Ok(read_path(path, opts)?.into_cloud())
}

/// Writers: one function per format and encoding; they never fail on valid data except for I/O.
pub mod write {
    pub use super::obj::write as obj;
    pub use super::pcd::write as pcd;
    pub use super::ply::{
        write_cloud as ply_cloud, write_coloured_cloud as ply_coloured_cloud, write_mesh as ply_mesh,
    };
    pub use super::stl::write as stl;
    pub use super::xyz::write as xyz;
}
