//! Small deterministic clouds and meshes for the format tests, and helpers to compare them.

use nalgebra::{Point3, Vector3};

use super::{Mesh, PointCloud};

/// `n` points with awkward (non-round) coordinates; unit normals when asked.
pub(crate) fn cloud(n: usize, with_normals: bool) -> PointCloud {
    let points = (0..n)
        .map(|i| {
            let t = i as f32;
            Point3::new(0.1 * t - 1.7, (0.37 * t).sin() * 0.25, 0.5 + 1e-3 * t * t)
        })
        .collect();
    if !with_normals {
        return PointCloud::new(points);
    }
    let normals = (0..n)
        .map(|i| {
            let a = i as f32 * 0.7;
            Vector3::new(a.cos(), a.sin(), 0.5).normalize()
        })
        .collect();
    PointCloud::with_normals(points, normals)
}

/// A unit cube (8 vertices, 12 outward triangles), optionally with corner normals.
pub(crate) fn cube(with_normals: bool) -> Mesh {
    let vertices: Vec<Point3<f32>> = (0..8)
        .map(|i| {
            Point3::new((i & 1) as f32 * 0.05, ((i >> 1) & 1) as f32 * 0.05, ((i >> 2) & 1) as f32 * 0.05)
        })
        .collect();
    let faces = vec![
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6],
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7],
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5],
    ];
    let normals = with_normals.then(|| {
        let c = Point3::new(0.025, 0.025, 0.025);
        vertices.iter().map(|v| (v - c).normalize()).collect()
    });
    Mesh { vertices, normals, faces }
}

/// The triangles of a mesh as coordinates, for comparing meshes whose vertex order differs.
pub(crate) fn triangles(m: &Mesh) -> Vec<[[f32; 3]; 3]> {
    (0..m.faces.len()).map(|f| m.triangle(f).map(|p| [p.x, p.y, p.z])).collect()
}

/// A PLY file from header lines (without the magic and end_header) and a body.
pub(crate) fn ply(header: &str, body: &[u8]) -> Vec<u8> {
    let mut b = format!("ply\n{}\nend_header\n", header.trim()).into_bytes();
    b.extend_from_slice(body);
    b
}

/// Little-endian bytes of a list of values, each tagged with its type.
#[derive(Clone, Copy)]
pub(crate) enum V {
    I8(i8),
    U8(u8),
    I16(i16),
    U16(u16),
    I32(i32),
    U32(u32),
    F32(f32),
    F64(f64),
}

pub(crate) fn bytes(values: &[V], big_endian: bool) -> Vec<u8> {
    let mut out = Vec::new();
    macro_rules! put {
        ($v:expr) => {
            out.extend_from_slice(&if big_endian { $v.to_be_bytes() } else { $v.to_le_bytes() })
        };
    }
    for v in values {
        match *v {
            V::I8(x) => put!(x),
            V::U8(x) => put!(x),
            V::I16(x) => put!(x),
            V::U16(x) => put!(x),
            V::I32(x) => put!(x),
            V::U32(x) => put!(x),
            V::F32(x) => put!(x),
            V::F64(x) => put!(x),
        }
    }
    out
}
