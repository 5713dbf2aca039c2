//! What every writer shares: buffering (callers may hand over an unbuffered `File`) and refusing
//! data that no reader could load back, as `InvalidInput` instead of a broken file.

use std::io::{self, BufWriter, Write};

use nalgebra::Vector3;

pub(crate) fn buffered<W: Write>(w: W) -> BufWriter<W> {
    BufWriter::with_capacity(1 << 16, w)
}

/// Flushes and surfaces the error a `BufWriter` would otherwise swallow on drop.
pub(crate) fn finish<W: Write>(w: BufWriter<W>) -> io::Result<()> {
    w.into_inner().map_err(|e| e.into_error())?.flush()
}

pub(crate) fn invalid(message: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, message)
}

/// Normals, when present, must pair one-to-one with the points.
pub(crate) fn check_normals(points: usize, normals: Option<&Vec<Vector3<f32>>>) -> io::Result<()> {
    match normals {
        Some(n) if n.len() != points => Err(invalid(format!("{} normals for {points} points", n.len()))),
        _ => Ok(()),
    }
}

/// Every face index must name a vertex.
pub(crate) fn check_faces(vertices: usize, faces: &[[u32; 3]]) -> io::Result<()> {
    match faces.iter().flatten().find(|&&i| i as usize >= vertices) {
        Some(i) => Err(invalid(format!("face index {i} out of range for {vertices} vertices"))),
        None => Ok(()),
    }
}
