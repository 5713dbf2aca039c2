//! STL: the CAD models' format. It stores a triangle soup (every triangle repeats its corners),
//! so identical corners are merged on read to give an indexed mesh. Facet normals are ignored:
//! they are recomputed from the winding wherever they are needed.

use std::io::{self, Write};

use nalgebra::Point3;
use rustc_hash::FxHashMap;

use super::text::{Lines, clip};
use super::write_util::{buffered, check_faces, finish, invalid};
use super::{CloudError, Format, Mesh, ReadOptions};

const F: Format = Format::Stl;
const HEADER: usize = 80;
const RECORD: usize = 50;

/// How an STL file is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StlEncoding {
    Binary,
    Ascii,
}

/// The binary STL size rule: 80-byte header, triangle count `n`, then exactly `n` 50-byte
/// records. Checked before anything else because binary headers may start with "solid".
pub(crate) fn binary_size_matches(bytes: &[u8]) -> bool {
    bytes.len() >= HEADER + 4
        && HEADER as u64 + 4 + RECORD as u64 * triangle_count(bytes) as u64 == bytes.len() as u64
}

fn triangle_count(bytes: &[u8]) -> u32 {
    u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]])
}

/// Reads either encoding: binary by the size rule, ascii if it starts with "solid" and looks
/// like text, else binary again (so a damaged binary file gets a binary error).
pub(crate) fn read(bytes: &[u8], opts: &ReadOptions) -> Result<Mesh, CloudError> {
    if binary_size_matches(bytes) {
        return read_binary(bytes, opts);
    }
    let head = &bytes[..bytes.len().min(1024)];
    if bytes.trim_ascii_start().starts_with(b"solid") && !head.contains(&0) {
        read_ascii(bytes, opts)
    } else {
        read_binary(bytes, opts)
    }
}

/// Merges identical corners (by bit pattern, with -0 == +0) into indexed vertices.
struct Welder {
    index: FxHashMap<[u32; 3], u32>,
    vertices: Vec<Point3<f32>>,
    corners: usize,
    max_points: usize,
}

impl Welder {
    fn new(triangles: usize, max_points: usize) -> Self {
        // Closed meshes have about half as many vertices as triangles.
        let guess = triangles / 2 + 4;
        let mut index = FxHashMap::default();
        index.reserve(guess);
        Self { index, vertices: Vec::with_capacity(guess), corners: 0, max_points }
    }

    fn add(&mut self, p: [f32; 3], line: Option<usize>) -> Result<u32, CloudError> {
        let corner = self.corners;
        self.corners += 1;
        if !p.iter().all(|v| v.is_finite()) {
            return Err(CloudError::NonFinite { format: F, index: corner, line });
        }
        let key = p.map(|v| (v + 0.0).to_bits());
        if let Some(&i) = self.index.get(&key) {
            return Ok(i);
        }
        if self.vertices.len() >= self.max_points {
            let count = self.vertices.len() as u64 + 1;
            return Err(CloudError::TooLarge { what: "points", count, limit: self.max_points });
        }
        let i = self.vertices.len() as u32;
        self.vertices.push(Point3::from(p));
        self.index.insert(key, i);
        Ok(i)
    }
}

fn read_binary(bytes: &[u8], opts: &ReadOptions) -> Result<Mesh, CloudError> {
    if bytes.len() < HEADER + 4 {
        return Err(CloudError::truncated(F, HEADER + 4, bytes.len()));
    }
    let n = triangle_count(bytes);
    if n as u64 > opts.max_faces as u64 {
        return Err(CloudError::TooLarge { what: "faces", count: n as u64, limit: opts.max_faces });
    }
    let expected = (HEADER + 4) as u64 + RECORD as u64 * n as u64;
    let got = bytes.len() as u64;
    if got < expected {
        return Err(CloudError::Truncated { format: F, expected_bytes: expected, got_bytes: got });
    }
    if got > expected {
        let held = (got - (HEADER + 4) as u64) / RECORD as u64;
        return Err(CloudError::CountMismatch {
            format: F,
            what: "triangles".into(),
            expected: n as u64,
            got: held,
        });
    }
    let n = n as usize;
    let mut welder = Welder::new(n, opts.max_points);
    let mut faces = Vec::with_capacity(n);
    let f = |r: &[u8], o: usize| f32::from_le_bytes([r[o], r[o + 1], r[o + 2], r[o + 3]]);
    for r in bytes[HEADER + 4..].chunks_exact(RECORD) {
        // 12 bytes of facet normal, then three corners, then a 2-byte attribute.
        let mut tri = [0u32; 3];
        for (k, t) in tri.iter_mut().enumerate() {
            let o = 12 + 12 * k;
            *t = welder.add([f(r, o), f(r, o + 4), f(r, o + 8)], None)?;
        }
        faces.push(tri);
    }
    Ok(Mesh { vertices: welder.vertices, normals: None, faces })
}

#[derive(Debug, PartialEq, Eq, Clone, Copy)]
enum State {
    /// Before `solid` or after `endsolid`.
    Outside,
    Solid,
    Facet,
    Loop,
    EndLoop,
}

fn read_ascii(bytes: &[u8], opts: &ReadOptions) -> Result<Mesh, CloudError> {
    let mut welder = Welder::new((bytes.len() / 256).min(opts.max_faces), opts.max_points);
    let mut faces: Vec<[u32; 3]> = Vec::new();
    let mut state = State::Outside;
    let mut solids = 0;
    let mut polygon: Vec<u32> = Vec::with_capacity(3);
    let mut last = 0;
    for (no, raw) in Lines::new(bytes, 0, 1) {
        last = no;
        let mut tok = raw.split(|b| b.is_ascii_whitespace()).filter(|t| !t.is_empty());
        let Some(key) = tok.next() else { continue };
        let unexpected = |what: &[u8]| {
            let what = String::from_utf8_lossy(what);
            let wanted = match state {
                State::Outside => "'solid'",
                State::Solid => "'facet' or 'endsolid'",
                State::Facet => "'outer loop'",
                State::Loop => "'vertex' or 'endloop'",
                State::EndLoop => "'endfacet'",
            };
            CloudError::parse(F, no, format!("expected {wanted}, found '{}'", clip(&what)))
        };
        state = match (state, key) {
            (State::Outside, b"solid") => {
                solids += 1;
                State::Solid
            }
            (State::Solid, b"facet") => State::Facet,
            (State::Solid, b"endsolid") => State::Outside,
            (State::Facet, b"outer") if tok.next() == Some(&b"loop"[..]) => State::Loop,
            (State::Loop, b"vertex") => {
                let mut p = [0f32; 3];
                for v in &mut p {
                    let t =
                        tok.next().ok_or_else(|| CloudError::parse(F, no, "a vertex needs x, y and z"))?;
                    let t = std::str::from_utf8(t).unwrap_or("?");
                    *v = t
                        .parse()
                        .map_err(|_| CloudError::parse(F, no, format!("'{}' is not a number", clip(t))))?;
                }
                if tok.next().is_some() {
                    return Err(CloudError::parse(F, no, "more than three coordinates on a vertex line"));
                }
                polygon.push(welder.add(p, Some(no))?);
                State::Loop
            }
            (State::Loop, b"endloop") => {
                if polygon.len() < 3 {
                    return Err(CloudError::parse(F, no, format!("a facet with {} vertices", polygon.len())));
                }
                let grown = faces.len() + polygon.len() - 2;
                if grown > opts.max_faces {
                    return Err(CloudError::TooLarge {
                        what: "faces",
                        count: grown as u64,
                        limit: opts.max_faces,
                    });
                }
                faces.extend((2..polygon.len()).map(|k| [polygon[0], polygon[k - 1], polygon[k]]));
                polygon.clear();
                State::EndLoop
            }
            (State::EndLoop, b"endfacet") => State::Solid,
            (_, other) => return Err(unexpected(other)),
        };
    }
    if state != State::Outside || solids == 0 {
        let msg = if solids == 0 { "no 'solid'" } else { "the file ends before 'endsolid' (truncated?)" };
        return Err(CloudError::parse(F, last.max(1), msg));
    }
    Ok(Mesh { vertices: welder.vertices, normals: None, faces })
}

/// Writes a mesh as STL (facet normals from the winding). The binary header never starts
/// with "solid", so naive readers are not misled.
pub fn write<W: Write>(w: W, mesh: &Mesh, encoding: StlEncoding) -> io::Result<()> {
    check_faces(mesh.vertices.len(), &mesh.faces)?;
    let mut w = buffered(w);
    match encoding {
        StlEncoding::Binary => {
            let n = u32::try_from(mesh.faces.len())
                .map_err(|_| invalid("too many faces for binary STL".into()))?;
            let mut header = [0u8; HEADER];
            let tag = b"binary STL written by focusreg";
            header[..tag.len()].copy_from_slice(tag);
            w.write_all(&header)?;
            w.write_all(&n.to_le_bytes())?;
            for f in 0..mesh.faces.len() {
                let mut rec = [0u8; RECORD];
                let n = mesh.face_normal(f);
                let [a, b, c] = mesh.triangle(f);
                let vals = [n.x, n.y, n.z, a.x, a.y, a.z, b.x, b.y, b.z, c.x, c.y, c.z];
                for (k, v) in vals.iter().enumerate() {
                    rec[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
                }
                w.write_all(&rec)?;
            }
        }
        StlEncoding::Ascii => {
            writeln!(w, "solid focusreg")?;
            for f in 0..mesh.faces.len() {
                let n = mesh.face_normal(f);
                writeln!(w, "  facet normal {} {} {}\n    outer loop", n.x, n.y, n.z)?;
                for p in mesh.triangle(f) {
                    writeln!(w, "      vertex {} {} {}", p.x, p.y, p.z)?;
                }
                writeln!(w, "    endloop\n  endfacet")?;
            }
            writeln!(w, "endsolid focusreg")?;
        }
    }
    finish(w)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_data::{cube, triangles};

    fn opts() -> ReadOptions {
        ReadOptions::default()
    }

    fn binary(header: &[u8], tris: &[[[f32; 3]; 3]]) -> Vec<u8> {
        let mut b = vec![0u8; HEADER];
        b[..header.len()].copy_from_slice(header);
        b.extend_from_slice(&(tris.len() as u32).to_le_bytes());
        for t in tris {
            b.extend_from_slice(&[0u8; 12]);
            for v in t.iter().flatten() {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.extend_from_slice(&[0, 0]);
        }
        b
    }

    const TWO: [[[f32; 3]; 3]; 2] = [
        [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, -0.0]],
    ];

    #[test]
    fn binary_merges_identical_corners_even_with_a_solid_header() {
        for header in [&b"plain header"[..], b"solid but binary"] {
            let m = read(&binary(header, &TWO), &opts()).unwrap();
            // -0.0 and 0.0 are the same corner.
            assert_eq!(m.vertices.len(), 4);
            assert_eq!(m.faces, vec![[0, 1, 2], [1, 3, 2]]);
            assert_eq!(m.normals, None);
        }
    }

    #[test]
    fn ascii_with_names_crlf_quads_and_two_solids() {
        let text = "solid part NAME\r\n  facet normal 0 0 1\r\n    outer loop\r\n      vertex 0 0 0\r\n\
                    vertex 1 0 0\r\n vertex 1 1 0\r\n vertex 0 1 0\r\n    endloop\r\n  endfacet\r\nendsolid part\r\n\
                    solid second\nfacet normal nan nan nan\nouter loop\nvertex 0 0 0\nvertex 0 1 0\nvertex 0 0 1\nendloop\n\
                    endfacet\nendsolid\n";
        // The solid's name is in Latin-1, not UTF-8: names are never decoded.
        let bytes = text
            .replace("NAME", "\u{1}")
            .into_bytes()
            .iter()
            .map(|&b| if b == 1 { 0xe9 } else { b })
            .collect::<Vec<u8>>();
        let m = read(&bytes, &opts()).unwrap();
        assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3], [0, 3, 4]]);
        assert_eq!(m.vertices[4], Point3::new(0.0, 0.0, 1.0));
    }

    #[test]
    fn round_trips_binary_and_ascii() {
        for enc in [StlEncoding::Binary, StlEncoding::Ascii] {
            let m = cube(false);
            let mut buf = Vec::new();
            write(&mut buf, &m, enc).unwrap();
            if enc == StlEncoding::Binary {
                assert!(binary_size_matches(&buf) && !buf.starts_with(b"solid"));
            }
            let back = read(&buf, &opts()).unwrap();
            assert_eq!(back.vertices.len(), 8);
            assert_eq!(triangles(&back), triangles(&m), "{enc:?}");
            // Winding survives: the recomputed normals match.
            for f in 0..m.faces.len() {
                assert_eq!(back.face_normal(f), m.face_normal(f));
            }
        }
    }

    #[test]
    fn writer_refuses_bad_indices() {
        let mut m = cube(false);
        m.faces[3] = [0, 1, 99];
        assert!(write(Vec::new(), &m, StlEncoding::Binary).is_err());
    }

    #[test]
    fn malformed_inputs_give_the_specific_error() {
        let good = binary(b"x", &TWO);
        let mut nan = TWO;
        nan[1][2][0] = f32::NAN;
        let mut lying = good.clone();
        lying[80..84].copy_from_slice(&u32::MAX.to_le_bytes());
        let mut extra = good.clone();
        extra.extend_from_slice(&[0; 60]);
        let facet = "solid s\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\n";
        type Check = fn(&CloudError) -> bool;
        let cases: Vec<(&str, Vec<u8>, ReadOptions, Check)> = vec![
            ("short header", good[..50].to_vec(), opts(), |e| {
                matches!(e, CloudError::Truncated { expected_bytes: 84, got_bytes: 50, .. })
            }),
            ("truncated records", good[..good.len() - 7].to_vec(), opts(), |e| {
                matches!(e, CloudError::Truncated { expected_bytes: 184, got_bytes: 177, .. })
            }),
            ("trailing records", extra, opts(), |e| {
                matches!(e, CloudError::CountMismatch { expected: 2, got: 3, .. })
            }),
            ("count too large", lying, opts(), |e| matches!(e, CloudError::TooLarge { what: "faces", .. })),
            ("faces over the limit", good.clone(), ReadOptions { max_faces: 1, ..opts() }, |e| {
                matches!(e, CloudError::TooLarge { what: "faces", count: 2, limit: 1 })
            }),
            ("vertices over the limit", good.clone(), ReadOptions { max_points: 3, ..opts() }, |e| {
                matches!(e, CloudError::TooLarge { what: "points", count: 4, limit: 3 })
            }),
            ("NaN corner", binary(b"x", &nan), opts(), |e| {
                matches!(e, CloudError::NonFinite { index: 5, line: None, .. })
            }),
            ("ascii without endsolid", facet.as_bytes().to_vec(), opts(), |e| {
                matches!(e, CloudError::Parse { line: 8, .. })
            }),
            ("ascii cut inside a facet", facet.as_bytes()[..facet.len() - 18].to_vec(), opts(), |e| {
                matches!(e, CloudError::Parse { line: 6, .. })
            }),
            (
                "ascii bad number",
                facet.replace("vertex 1 0 0", "vertex 1 O 0").into_bytes(),
                opts(),
                |e| matches!(e, CloudError::Parse { line: 5, message, .. } if message.contains("'O'")),
            ),
            (
                "ascii two coordinates",
                facet.replace("vertex 1 0 0", "vertex 1 0").into_bytes(),
                opts(),
                |e| matches!(e, CloudError::Parse { line: 5, .. }),
            ),
            (
                "ascii four coordinates",
                facet.replace("vertex 1 0 0", "vertex 1 0 0 0").into_bytes(),
                opts(),
                |e| matches!(e, CloudError::Parse { line: 5, .. }),
            ),
            ("ascii two corners", facet.replace("vertex 0 1 0\n", "").into_bytes(), opts(), |e| {
                matches!(e, CloudError::Parse { line: 6, .. })
            }),
            (
                "ascii missing outer loop",
                facet.replace("outer loop\n", "").into_bytes(),
                opts(),
                |e| matches!(e, CloudError::Parse { line: 3, message, .. } if message.contains("outer loop")),
            ),
            ("ascii NaN vertex", facet.replace("vertex 1 0 0", "vertex 1 nan 0").into_bytes(), opts(), |e| {
                matches!(e, CloudError::NonFinite { index: 1, line: Some(5), .. })
            }),
            ("ascii garbage keyword", format!("{facet}bogus\nendsolid\n").into_bytes(), opts(), |e| {
                matches!(e, CloudError::Parse { line: 9, .. })
            }),
            (
                "ascii non-ASCII number",
                facet.replace("vertex 1 0 0", "vertex 1 \u{e9} 0").into_bytes(),
                opts(),
                |e| matches!(e, CloudError::Parse { line: 5, .. }),
            ),
        ];
        for (name, input, o, check) in cases {
            match read(&input, &o) {
                Err(e) => assert!(check(&e), "{name}: unexpected error {e:?}"),
                Ok(m) => panic!("{name}: read {} faces", m.faces.len()),
            }
        }
    }
}
