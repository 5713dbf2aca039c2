//! Wavefront OBJ: `v`, `vn` and `f` lines (every index form, negative = relative), polygons
//! fan-triangulated; texture coordinates, groups, materials, lines and points are ignored.
//!
//! OBJ indexes normals per face corner, our meshes per vertex: normals are kept only when each
//! vertex gets one normal from all its corners (or when `vn` pairs 1:1 with `v`); otherwise the
//! mesh has none rather than wrong ones.

use std::borrow::Cow;
use std::io::{self, Write};

use nalgebra::{Point3, Vector3};

use super::finite::{self, FirstBad};
use super::text::{Lines, clip, number, utf8};
use super::write_util::{buffered, check_faces, check_normals, finish};
use super::{CloudError, Format, Mesh, PointCloud, ReadOptions, Shape, ShapeRef};

const F: Format = Format::Obj;
const NONE: u32 = u32::MAX;

/// Per-vertex normal bookkeeping while faces arrive.
struct NormalMap {
    /// The `vn` index each vertex got from its corners, `NONE` if none yet.
    of_vertex: Vec<u32>,
    /// No corner lacked a normal and no vertex got two different ones.
    consistent: bool,
    /// Every corner used the normal with its vertex's own index (`f 1//1 2//2 ...`).
    identity: bool,
}

impl NormalMap {
    fn corner(&mut self, v: u32, vn: Option<u32>, normals: &[Vector3<f32>]) {
        let Some(vn) = vn else {
            self.consistent = false;
            self.identity = false;
            return;
        };
        self.identity &= vn == v;
        let slot = &mut self.of_vertex[v as usize];
        if *slot == NONE {
            *slot = vn;
        } else if *slot != vn && normals[*slot as usize] != normals[vn as usize] {
            self.consistent = false;
        }
    }

    fn resolve(
        self,
        num_vertices: usize,
        normals: Vec<Vector3<f32>>,
        has_faces: bool,
    ) -> Option<Vec<Vector3<f32>>> {
        if normals.is_empty() {
            return None;
        }
        if (!has_faces || self.identity) && normals.len() == num_vertices {
            return Some(normals);
        }
        if !has_faces || !self.consistent || self.of_vertex.contains(&NONE) {
            return None;
        }
        Some(self.of_vertex.iter().map(|&i| normals[i as usize]).collect())
    }
}

/// Reads an OBJ file: a mesh when it has faces, else a cloud of its `v` lines.
pub(crate) fn read(bytes: &[u8], opts: &ReadOptions) -> Result<Shape, CloudError> {
    let mut vertices: Vec<Point3<f32>> = Vec::new();
    let mut normals: Vec<Vector3<f32>> = Vec::new();
    let mut faces: Vec<[u32; 3]> = Vec::new();
    let mut map = NormalMap { of_vertex: Vec::new(), consistent: true, identity: true };
    let mut first_bad = FirstBad::default();
    let mut face_lines = 0usize;
    let mut polygon: Vec<(u32, Option<u32>)> = Vec::new();
    let mut joined: Vec<u8> = Vec::new();
    let mut joined_no = 0;
    for (no, raw) in Lines::new(bytes, 0, 1) {
        // A trailing backslash continues the line; the joined line reports its first number.
        if let Some(head) = raw.strip_suffix(b"\\") {
            if joined.is_empty() {
                joined_no = no;
            }
            joined.extend_from_slice(head);
            joined.push(b' ');
            continue;
        }
        let (no, line): (usize, Cow<[u8]>) = if joined.is_empty() {
            (no, Cow::Borrowed(raw))
        } else {
            joined.extend_from_slice(raw);
            (joined_no, Cow::Owned(std::mem::take(&mut joined)))
        };
        let line = line.trim_ascii();
        let key_end = line.iter().position(|b| b.is_ascii_whitespace()).unwrap_or(line.len());
        let key = &line[..key_end];
        if !matches!(key, b"v" | b"vn" | b"f") {
            continue; // comments, vt, g, o, s, usemtl, mtllib, l, p, ...
        }
        let rest = utf8(F, no, &line[key_end..])?;
        let mut tok = rest.split_ascii_whitespace();
        match key {
            b"v" | b"vn" => {
                let mut c = [0f32; 3];
                for v in &mut c {
                    let t =
                        tok.next().ok_or_else(|| CloudError::parse(F, no, "expected three coordinates"))?;
                    *v = number(F, no, t)?;
                }
                if key == b"v" {
                    if vertices.len() >= opts.max_points {
                        let count = vertices.len() as u64 + 1;
                        return Err(CloudError::TooLarge { what: "points", count, limit: opts.max_points });
                    }
                    let p = Point3::from(c);
                    first_bad.check(vertices.len(), Some(no), &p, None);
                    vertices.push(p);
                    map.of_vertex.push(NONE);
                } else {
                    normals.push(Vector3::from(c));
                }
            }
            _ => {
                polygon.clear();
                for t in tok {
                    polygon.push(corner(t, no, face_lines, vertices.len(), normals.len())?);
                }
                if polygon.len() < 3 {
                    return Err(CloudError::parse(F, no, format!("a face with {} vertices", polygon.len())));
                }
                let grown = faces.len() + polygon.len() - 2;
                if grown > opts.max_faces {
                    return Err(CloudError::TooLarge {
                        what: "faces",
                        count: grown as u64,
                        limit: opts.max_faces,
                    });
                }
                for &(v, vn) in &polygon {
                    map.corner(v, vn, &normals);
                }
                let first = polygon[0].0;
                faces.extend(polygon.windows(2).skip(1).map(|w| [first, w[0].0, w[1].0]));
                face_lines += 1;
            }
        }
    }
    if !joined.is_empty() {
        return Err(CloudError::parse(F, joined_no, "the file ends in a line continuation"));
    }
    let is_mesh = !faces.is_empty();
    let mut normals = map.resolve(vertices.len(), normals, is_mesh);
    finite::apply(F, first_bad, opts.non_finite, is_mesh, &mut vertices, &mut normals)?;
    Ok(if is_mesh {
        Shape::Mesh(Mesh { vertices, normals, faces })
    } else {
        Shape::Cloud(PointCloud { points: vertices, normals })
    })
}

/// One face corner `v`, `v/vt`, `v//vn` or `v/vt/vn`, resolved to 0-based (vertex, normal).
fn corner(t: &str, no: usize, face: usize, nv: usize, nn: usize) -> Result<(u32, Option<u32>), CloudError> {
    let mut parts = t.split('/');
    let v = parts.next().unwrap_or_default();
    let _vt = parts.next();
    let vn = parts.next().filter(|s| !s.is_empty());
    if parts.next().is_some() {
        return Err(CloudError::parse(F, no, format!("bad face corner '{}'", clip(t))));
    }
    let index = |s: &str| {
        s.parse::<i64>()
            .map_err(|_| CloudError::parse(F, no, format!("face index '{}' is not an integer", clip(s))))
    };
    let resolve = |i: i64, count: usize| -> Option<u32> {
        let r = if i > 0 { i - 1 } else { count as i64 + i };
        (i != 0 && r >= 0 && (r as u64) < count as u64).then_some(r as u32)
    };
    let raw = index(v)?;
    let v = resolve(raw, nv).ok_or(CloudError::BadFaceIndex {
        format: F,
        face,
        index: raw,
        num_vertices: nv,
        line: Some(no),
    })?;
    let vn = match vn {
        None => None,
        Some(s) => {
            let raw = index(s)?;
            Some(resolve(raw, nn).ok_or_else(|| {
                CloudError::parse(F, no, format!("normal index {raw} out of range ({nn} normals so far)"))
            })?)
        }
    };
    Ok((v, vn))
}

/// Writes a mesh (`v`, `vn`, `f a//a ...`) or a cloud (`v` and `vn` lines only).
pub fn write<'a, W: Write>(w: W, shape: impl Into<ShapeRef<'a>>) -> io::Result<()> {
    let (points, normals, faces): (&[Point3<f32>], _, &[[u32; 3]]) = match shape.into() {
        ShapeRef::Cloud(c) => (&c.points, c.normals.as_ref(), &[]),
        ShapeRef::Mesh(m) => (&m.vertices, m.normals.as_ref(), &m.faces),
    };
    check_normals(points.len(), normals)?;
    check_faces(points.len(), faces)?;
    let mut w = buffered(w);
    writeln!(w, "# written by focusreg")?;
    for p in points {
        writeln!(w, "v {} {} {}", p.x, p.y, p.z)?;
    }
    for n in normals.into_iter().flatten() {
        writeln!(w, "vn {} {} {}", n.x, n.y, n.z)?;
    }
    for f in faces {
        let [a, b, c] = f.map(|i| i as u64 + 1);
        if normals.is_some() {
            writeln!(w, "f {a}//{a} {b}//{b} {c}//{c}")?;
        } else {
            writeln!(w, "f {a} {b} {c}")?;
        }
    }
    finish(w)
}
