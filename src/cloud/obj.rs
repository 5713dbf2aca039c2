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

#[cfg(test)]
pub(crate) fn read(bytes: &[u8], opts: &ReadOptions) -> Result<Shape, CloudError> {
    read_counted(bytes, opts).map(|(s, _)| s)
}

/// Reads an OBJ file: a mesh when it has faces, else a cloud of its `v` lines.
pub(crate) fn read_counted(bytes: &[u8], opts: &ReadOptions) -> Result<(Shape, usize), CloudError> {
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
    let dropped = finite::apply(F, first_bad, opts.non_finite, is_mesh, &mut vertices, &mut normals)?;
    let shape = if is_mesh {
        Shape::Mesh(Mesh { vertices, normals, faces })
    } else {
        Shape::Cloud(PointCloud { points: vertices, normals })
    };
    Ok((shape, dropped))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::NonFinite;
    use crate::cloud::test_data::{cloud, cube};

    fn opts() -> ReadOptions {
        ReadOptions::default()
    }

    fn mesh(text: &str) -> Mesh {
        match read(text.as_bytes(), &opts()).unwrap() {
            Shape::Mesh(m) => m,
            Shape::Cloud(_) => panic!("expected a mesh"),
        }
    }

    #[test]
    fn every_index_form_negative_indices_and_polygons() {
        let text = "# comment\nmtllib x.mtl\no thing\ng group\ns 1\nusemtl red\n\
                    v 0 0 0\nv 1 0 0 1.0\nv 1 1 0 0.5 0.2 0.1\nv 0 1 0\n\
                    vt 0 0\nvt 1 0\nvn 0 0 1\n\
                    f 1 2 3\nf 1/1 3/2 4/1\nf 1//1 2//1 3//1\nf 1/1/1 2/2/1 3/2/1\nf -4 -3 -2 -1\n\
                    l 1 2\np 3\n";
        let m = mesh(text);
        assert_eq!(m.vertices.len(), 4);
        assert_eq!(m.vertices[2], Point3::new(1.0, 1.0, 0.0));
        assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3], [0, 1, 2], [0, 1, 2], [0, 1, 2], [0, 2, 3]]);
        // Some corners have no normal: none are kept.
        assert_eq!(m.normals, None);
    }

    #[test]
    fn line_continuations_join_lines() {
        let m = mesh("v 0 0 \\\n 0\nv 1 0 0\nv 0 1 0\nf 1 \\\n2 3\n");
        assert_eq!(m.vertices.len(), 3);
        assert_eq!(m.faces, vec![[0, 1, 2]]);
    }

    #[test]
    fn normals_kept_only_when_consistent() {
        let base = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nvn 0 0 1\nvn 1 0 0\n";
        // Every vertex gets one normal value (two indices with equal values are fine).
        let m = mesh(&format!("{base}f 1//1 2//2 3//1\n"));
        assert_eq!(m.normals, Some(vec![Vector3::z(); 3]));
        // A vertex with two different normals (a crease): none.
        let m = mesh(&format!("{base}f 1//1 2//1 3//1\nf 1//3 3//1 2//1\n"));
        assert_eq!(m.normals, None);
        // A vertex no face uses, with vn not 1:1: none.
        let m = mesh(&format!("{base}v 5 5 5\nv 6 6 6\nf 1//1 2//1 3//1\n"));
        assert_eq!(m.normals, None);
    }

    #[test]
    fn a_file_without_faces_is_a_cloud_with_paired_normals() {
        let Shape::Cloud(c) = read(b"v 1 2 3\nv 4 5 6\nvn 0 0 1\nvn 0 1 0\n", &opts()).unwrap() else {
            panic!()
        };
        assert_eq!(c.points.len(), 2);
        assert_eq!(c.normals, Some(vec![Vector3::z(), Vector3::y()]));
        let Shape::Cloud(c) = read(b"v 1 2 3\nv 4 5 6\nvn 0 0 1\n", &opts()).unwrap() else { panic!() };
        assert_eq!(c.normals, None);
    }

    #[test]
    fn round_trips_meshes_and_clouds() {
        for normals in [false, true] {
            let m = cube(normals);
            let mut buf = Vec::new();
            write(&mut buf, &m).unwrap();
            assert_eq!(read(&buf, &opts()).unwrap(), Shape::Mesh(m.clone()), "normals {normals}");
            let c = cloud(40, normals);
            let mut buf = Vec::new();
            write(&mut buf, &c).unwrap();
            assert_eq!(read(&buf, &opts()).unwrap(), Shape::Cloud(c.clone()));
            let mut buf = Vec::new();
            write(&mut buf, &Shape::Cloud(c.clone())).unwrap();
            assert_eq!(read(&buf, &opts()).unwrap(), Shape::Cloud(c));
        }
    }

    #[test]
    fn non_finite_policy() {
        let text = b"v 0 0 0\nv nan 0 0\nv 1 1 1\n";
        assert!(matches!(read(text, &opts()), Err(CloudError::NonFinite { index: 1, line: Some(2), .. })));
        let drop = ReadOptions { non_finite: NonFinite::Drop, ..opts() };
        assert_eq!(read(text, &drop).unwrap().num_points(), 2);
        let with_face = b"v 0 0 0\nv nan 0 0\nv 1 1 1\nf 1 2 3\n";
        assert!(matches!(read(with_face, &drop), Err(CloudError::NonFinite { .. })));
    }

    #[test]
    fn malformed_inputs_give_the_specific_error() {
        let tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";
        type Check = fn(&CloudError) -> bool;
        let cases: Vec<(&str, String, ReadOptions, Check)> = vec![
            ("two coordinates", "v 1 2\n".into(), opts(), |e| matches!(e, CloudError::Parse { line: 1, .. })),
            (
                "bad number",
                format!("{tri}v 1 2 3,5\n"),
                opts(),
                |e| matches!(e, CloudError::Parse { line: 4, message, .. } if message.contains("3,5")),
            ),
            ("bad normal", format!("{tri}vn 0 0\n"), opts(), |e| {
                matches!(e, CloudError::Parse { line: 4, .. })
            }),
            ("index zero", format!("{tri}f 0 1 2\n"), opts(), |e| {
                matches!(e, CloudError::BadFaceIndex { index: 0, line: Some(4), .. })
            }),
            ("index past the end", format!("{tri}f 1 2 4\n"), opts(), |e| {
                matches!(
                    e,
                    CloudError::BadFaceIndex { face: 0, index: 4, num_vertices: 3, line: Some(4), .. }
                )
            }),
            ("negative index too far back", format!("{tri}f -1 -2 -4\n"), opts(), |e| {
                matches!(e, CloudError::BadFaceIndex { index: -4, line: Some(4), .. })
            }),
            ("forward reference", format!("f 1 2 3\n{tri}"), opts(), |e| {
                matches!(e, CloudError::BadFaceIndex { line: Some(1), .. })
            }),
            ("index not an integer", format!("{tri}f 1 2 3.0\n"), opts(), |e| {
                matches!(e, CloudError::Parse { line: 4, .. })
            }),
            (
                "normal index out of range",
                format!("{tri}vn 0 0 1\nf 1//1 2//2 3//1\n"),
                opts(),
                |e| matches!(e, CloudError::Parse { line: 5, message, .. } if message.contains("normal")),
            ),
            ("too many slashes", format!("{tri}f 1/1/1/1 2 3\n"), opts(), |e| {
                matches!(e, CloudError::Parse { line: 4, .. })
            }),
            ("two-corner face", format!("{tri}f 1 2\n"), opts(), |e| {
                matches!(e, CloudError::Parse { line: 4, .. })
            }),
            ("continuation at the end", format!("{tri}f 1 2 \\"), opts(), |e| {
                matches!(e, CloudError::Parse { line: 4, .. })
            }),
            ("too many vertices", tri.into(), ReadOptions { max_points: 2, ..opts() }, |e| {
                matches!(e, CloudError::TooLarge { what: "points", count: 3, limit: 2 })
            }),
            (
                "too many faces",
                format!("{tri}v 1 1 0\nf 1 2 3 4\n"),
                ReadOptions { max_faces: 1, ..opts() },
                |e| matches!(e, CloudError::TooLarge { what: "faces", count: 2, limit: 1 }),
            ),
        ];
        for (name, input, o, check) in cases {
            match read(input.as_bytes(), &o) {
                Err(e) => assert!(check(&e), "{name}: unexpected error {e:?}"),
                Ok(s) => panic!("{name}: read {} points", s.num_points()),
            }
        }
        let non_utf8 = b"v 0 0 0\nv 1 \xff 0\n";
        assert!(matches!(read(non_utf8, &opts()), Err(CloudError::Parse { line: 2, .. })));
        // Non-UTF-8 in ignored lines (a Latin-1 object name) is fine.
        assert!(read(b"o caf\xe9\nv 1 2 3\n", &opts()).is_ok());
    }
}
