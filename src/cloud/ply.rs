//! PLY (Stanford polygon file): the bench scenes' format (binary little-endian, float x,y,z)
//! and a common mesh exchange format. The header declares elements and their properties; we
//! read `vertex` (x,y,z and optional nx,ny,nz) and `face` (`vertex_indices` lists, polygons
//! fan-triangulated) and step over everything else, lists included.

use std::io::{self, Write};

use nalgebra::{Point3, Vector3};

use super::finite::{self, FirstBad};
use super::scalar::Scalar;
use super::text::{Lines, clip, utf8};
use super::write_util::{buffered, check_faces, check_normals, finish, invalid};
use super::{CloudError, Format, Mesh, PointCloud, ReadOptions, Shape};

const F: Format = Format::Ply;

/// How a PLY body is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

impl PlyEncoding {
    fn keyword(self) -> &'static str {
        match self {
            PlyEncoding::Ascii => "ascii",
            PlyEncoding::BinaryLittleEndian => "binary_little_endian",
            PlyEncoding::BinaryBigEndian => "binary_big_endian",
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug)]
struct Property {
    name: String,
    kind: Kind,
}

#[derive(Debug)]
struct Element {
    name: String,
    count: u64,
    props: Vec<Property>,
    line: usize,
}

impl Element {
    fn prop(&self, name: &str) -> Option<usize> {
        self.props.iter().position(|p| p.name == name)
    }

    /// Bytes per item when no property is a list.
    fn fixed_stride(&self) -> Option<usize> {
        self.props.iter().map(|p| if let Kind::Scalar(s) = p.kind { Some(s.size()) } else { None }).sum()
    }
}

#[derive(Debug)]
struct Header {
    encoding: PlyEncoding,
    elements: Vec<Element>,
    /// Byte offset and line number where the body starts.
    body: usize,
    body_line: usize,
}

fn parse_header(bytes: &[u8]) -> Result<Header, CloudError> {
    let mut lines = Lines::new(bytes, 0, 1);
    if !matches!(lines.next(), Some((_, b"ply"))) {
        return Err(CloudError::header(F, 1, "missing the 'ply' magic line"));
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let Some((no, raw)) = lines.next() else {
            return Err(CloudError::header(F, lines.next_no(), "the header has no end_header line"));
        };
        let line = std::str::from_utf8(raw)
            .map_err(|_| CloudError::header(F, no, "not UTF-8 text (binary data before end_header?)"))?;
        let mut tok = line.split_ascii_whitespace();
        let Some(key) = tok.next() else { continue };
        match key {
            "comment" | "obj_info" => {}
            "end_header" => break,
            "format" => {
                if encoding.is_some() {
                    return Err(CloudError::header(F, no, "a second format line"));
                }
                encoding = Some(match tok.next() {
                    Some("ascii") => PlyEncoding::Ascii,
                    Some("binary_little_endian") => PlyEncoding::BinaryLittleEndian,
                    Some("binary_big_endian") => PlyEncoding::BinaryBigEndian,
                    Some(other) => {
                        return Err(CloudError::header(F, no, format!("unknown encoding '{}'", clip(other))));
                    }
                    None => return Err(CloudError::header(F, no, "format line without an encoding")),
                });
                if tok.next().is_none() {
                    return Err(CloudError::header(F, no, "format line without a version"));
                }
            }
            "element" => {
                let (Some(name), Some(count)) = (tok.next(), tok.next()) else {
                    return Err(CloudError::header(F, no, "expected 'element <name> <count>'"));
                };
                let count = count.parse::<u64>().map_err(|_| {
                    CloudError::header(F, no, format!("element count '{}' is not a number", clip(count)))
                })?;
                if elements.iter().any(|e| e.name == name) {
                    return Err(CloudError::header(F, no, format!("a second '{}' element", clip(name))));
                }
                elements.push(Element { name: name.to_string(), count, props: Vec::new(), line: no });
            }
            "property" => {
                let Some(element) = elements.last_mut() else {
                    return Err(CloudError::header(F, no, "property before any element"));
                };
                let ty = |name: Option<&str>| -> Result<Scalar, CloudError> {
                    let name = name.ok_or_else(|| CloudError::header(F, no, "incomplete property line"))?;
                    Scalar::from_ply(name).ok_or_else(|| {
                        CloudError::header(F, no, format!("unknown property type '{}'", clip(name)))
                    })
                };
                let first = tok.next();
                let kind = if first == Some("list") {
                    let count = ty(tok.next())?;
                    let item = ty(tok.next())?;
                    if !count.is_integer() {
                        return Err(CloudError::header(F, no, "a list count type must be an integer type"));
                    }
                    Kind::List { count, item }
                } else {
                    Kind::Scalar(ty(first)?)
                };
                let name = tok.next().ok_or_else(|| CloudError::header(F, no, "property without a name"))?;
                element.props.push(Property { name: name.to_string(), kind });
            }
            other => {
                return Err(CloudError::header(F, no, format!("unknown header keyword '{}'", clip(other))));
            }
        }
    }
    let encoding = encoding.ok_or_else(|| CloudError::header(F, 2, "no format line"))?;
    Ok(Header { encoding, elements, body: lines.offset(), body_line: lines.next_no() })
}

/// Where the coordinates sit among the vertex properties.
struct VertexLayout {
    xyz: [usize; 3],
    normal: Option<[usize; 3]>,
}

fn scalar_props(element: &Element, names: [&str; 3]) -> Result<Option<[usize; 3]>, CloudError> {
    let found = names.map(|n| element.prop(n));
    let [Some(a), Some(b), Some(c)] = found else { return Ok(None) };
    for i in [a, b, c] {
        if matches!(element.props[i].kind, Kind::List { .. }) {
            let msg = format!("vertex property '{}' is a list, expected a number", element.props[i].name);
            return Err(CloudError::header(F, element.line, msg));
        }
    }
    Ok(Some([a, b, c]))
}

/// What the body reader collects.
#[derive(Default)]
struct Collected {
    points: Vec<Point3<f32>>,
    normals: Option<Vec<Vector3<f32>>>,
    faces: Vec<[u32; 3]>,
    first_bad: FirstBad,
}

/// Adds a fan-triangulated polygon, checking indices and the face limit.
struct FaceSink<'a> {
    faces: &'a mut Vec<[u32; 3]>,
    num_vertices: usize,
    max_faces: usize,
}

impl FaceSink<'_> {
    /// `polygon` yields the raw indices (None: not an integer). `face` numbers the element item.
    fn add(
        &mut self,
        face: usize,
        len: usize,
        line: Option<usize>,
        mut polygon: impl Iterator<Item = Option<i64>>,
    ) -> Result<(), CloudError> {
        let grown = (self.faces.len() as u64).saturating_add(len.saturating_sub(2) as u64);
        if grown > self.max_faces as u64 {
            return Err(CloudError::TooLarge { what: "faces", count: grown, limit: self.max_faces });
        }
        let num_vertices = self.num_vertices;
        let mut next = || -> Result<u32, CloudError> {
            let raw = polygon.next().flatten().unwrap_or(-1);
            if raw < 0 || raw as u64 >= num_vertices as u64 {
                return Err(CloudError::BadFaceIndex { format: F, face, index: raw, num_vertices, line });
            }
            Ok(raw as u32)
        };
        let first = next()?;
        let mut prev = next()?;
        for _ in 2..len {
            let cur = next()?;
            self.faces.push([first, prev, cur]);
            prev = cur;
        }
        Ok(())
    }
}

/// Reads a PLY file: a mesh when it has at least one face, else a cloud.
pub(crate) fn read(bytes: &[u8], opts: &ReadOptions) -> Result<Shape, CloudError> {
    let header = parse_header(bytes)?;
    let vertex = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| CloudError::header(F, header.body_line - 1, "no vertex element"))?;
    let v = &header.elements[vertex];
    let xyz = scalar_props(v, ["x", "y", "z"])?
        .ok_or_else(|| CloudError::header(F, v.line, "the vertex element lacks x, y or z"))?;
    let layout = VertexLayout { xyz, normal: scalar_props(v, ["nx", "ny", "nz"])? };
    if v.count > opts.max_points as u64 {
        return Err(CloudError::TooLarge { what: "points", count: v.count, limit: opts.max_points });
    }
    let num_vertices = v.count as usize;
    let mut face_list = None;
    if let Some(fi) = header.elements.iter().position(|e| e.name == "face") {
        let f = &header.elements[fi];
        if f.count > opts.max_faces as u64 {
            return Err(CloudError::TooLarge { what: "faces", count: f.count, limit: opts.max_faces });
        }
        let li = f.prop("vertex_indices").or_else(|| f.prop("vertex_index"));
        match li.map(|i| f.props[i].kind) {
            Some(Kind::List { item, .. }) if item.is_integer() => face_list = Some((fi, li.unwrap_or(0))),
            _ if f.count == 0 => {}
            _ => {
                let msg = "the face element has no integer list 'vertex_indices'";
                return Err(CloudError::header(F, f.line, msg));
            }
        }
    }
    let mut out = Collected::default();
    if layout.normal.is_some() {
        out.normals = Some(Vec::new());
    }
    let ctx =
        Ctx { header: &header, vertex, layout: &layout, face_list, num_vertices, max_faces: opts.max_faces };
    match header.encoding {
        PlyEncoding::Ascii => read_ascii(bytes, &ctx, &mut out)?,
        PlyEncoding::BinaryLittleEndian => read_binary(bytes, false, &ctx, &mut out)?,
        PlyEncoding::BinaryBigEndian => read_binary(bytes, true, &ctx, &mut out)?,
    }
    let is_mesh = !out.faces.is_empty();
    finite::apply(F, out.first_bad, opts.non_finite, is_mesh, &mut out.points, &mut out.normals)?;
    Ok(if is_mesh {
        Shape::Mesh(Mesh { vertices: out.points, normals: out.normals, faces: out.faces })
    } else {
        Shape::Cloud(PointCloud { points: out.points, normals: out.normals })
    })
}

struct Ctx<'a> {
    header: &'a Header,
    vertex: usize,
    layout: &'a VertexLayout,
    /// (face element, its index list property)
    face_list: Option<(usize, usize)>,
    num_vertices: usize,
    max_faces: usize,
}

/// One property value of a binary item.
enum Field<'a> {
    Scalar(&'a [u8]),
    List { len: usize, items: &'a [u8] },
}

/// Walks one binary item starting at `pos`; returns the position after it.
fn walk_item<'a>(
    bytes: &'a [u8],
    mut pos: usize,
    props: &[Property],
    be: bool,
    mut visit: impl FnMut(usize, Field<'a>) -> Result<(), CloudError>,
) -> Result<usize, CloudError> {
    let need = |pos: usize, n: usize| -> Result<usize, CloudError> {
        match pos.checked_add(n) {
            Some(end) if end <= bytes.len() => Ok(end),
            _ => Err(CloudError::Truncated {
                format: F,
                expected_bytes: (pos as u64).saturating_add(n as u64),
                got_bytes: bytes.len() as u64,
            }),
        }
    };
    for (i, p) in props.iter().enumerate() {
        match p.kind {
            Kind::Scalar(s) => {
                let end = need(pos, s.size())?;
                visit(i, Field::Scalar(&bytes[pos..end]))?;
                pos = end;
            }
            Kind::List { count, item } => {
                let end = need(pos, count.size())?;
                let len = count.read_int(&bytes[pos..end], be).filter(|&n| n >= 0).ok_or_else(|| {
                    CloudError::corrupt(F, pos, format!("negative or huge list length in '{}'", p.name))
                })?;
                let len = usize::try_from(len).unwrap_or(usize::MAX);
                let items_end = need(end, len.saturating_mul(item.size()))?;
                visit(i, Field::List { len, items: &bytes[end..items_end] })?;
                pos = items_end;
            }
        }
    }
    Ok(pos)
}

fn read_binary(bytes: &[u8], be: bool, ctx: &Ctx<'_>, out: &mut Collected) -> Result<(), CloudError> {
    let mut pos = ctx.header.body;
    for (ei, element) in ctx.header.elements.iter().enumerate() {
        if ei == ctx.vertex {
            pos = read_binary_vertices(bytes, pos, be, element, ctx.layout, out)?;
        } else if let Some((_, list)) = ctx.face_list.filter(|&(fi, _)| fi == ei) {
            pos = read_binary_faces(bytes, pos, be, element, list, ctx, &mut out.faces)?;
        } else if let Some(stride) = element.fixed_stride() {
            let n = usize::try_from(element.count).unwrap_or(usize::MAX);
            let end = pos.checked_add(n.saturating_mul(stride)).filter(|&e| e <= bytes.len());
            pos = end.ok_or(CloudError::Truncated {
                format: F,
                expected_bytes: (pos as u64).saturating_add(element.count.saturating_mul(stride as u64)),
                got_bytes: bytes.len() as u64,
            })?;
        } else {
            // Every item holds at least one list length byte, so a lying count runs out of data.
            for _ in 0..element.count {
                pos = walk_item(bytes, pos, &element.props, be, |_, _| Ok(()))?;
            }
        }
    }
    Ok(())
}

fn read_binary_vertices(
    bytes: &[u8],
    pos: usize,
    be: bool,
    element: &Element,
    layout: &VertexLayout,
    out: &mut Collected,
) -> Result<usize, CloudError> {
    let n = element.count as usize; // bounded by max_points
    let ty = |i: usize| match element.props[i].kind {
        Kind::Scalar(s) => s,
        Kind::List { .. } => unreachable!("checked by scalar_props"),
    };
    let Some(stride) = element.fixed_stride() else {
        // Rare: a list among the vertex properties; walk item by item.
        let mut pos = pos;
        out.points.reserve(n.min((bytes.len() - pos) / 3));
        for i in 0..n {
            let (mut p, mut nr) = ([0f32; 3], [0f32; 3]);
            pos = walk_item(bytes, pos, &element.props, be, |pi, field| {
                if let Field::Scalar(b) = field {
                    if let Some(k) = layout.xyz.iter().position(|&x| x == pi) {
                        p[k] = ty(pi).read_f32(b, be);
                    } else if let Some(k) = layout.normal.and_then(|nn| nn.iter().position(|&x| x == pi)) {
                        nr[k] = ty(pi).read_f32(b, be);
                    }
                }
                Ok(())
            })?;
            push_vertex(out, i, None, p, layout.normal.map(|_| nr));
        }
        return Ok(pos);
    };
    let end = n.checked_mul(stride).and_then(|len| pos.checked_add(len)).filter(|&e| e <= bytes.len());
    let end = end.ok_or(CloudError::Truncated {
        format: F,
        expected_bytes: (pos as u64).saturating_add(element.count.saturating_mul(stride as u64)),
        got_bytes: bytes.len() as u64,
    })?;
    let offset = |i: usize| {
        element.props[..i]
            .iter()
            .map(|p| if let Kind::Scalar(s) = p.kind { s.size() } else { 0 })
            .sum::<usize>()
    };
    let [ox, oy, oz] = layout.xyz.map(offset);
    let [tx, ty_, tz] = layout.xyz.map(ty);
    out.points.reserve_exact(n);
    let records = bytes[pos..end].chunks_exact(stride);
    match layout.normal {
        None if (tx, ty_, tz) == (Scalar::F32, Scalar::F32, Scalar::F32) && !be => {
            // The bench scenes: little-endian float x,y,z.
            let f = |r: &[u8], o: usize| f32::from_le_bytes([r[o], r[o + 1], r[o + 2], r[o + 3]]);
            for (i, r) in records.enumerate() {
                let p = Point3::new(f(r, ox), f(r, oy), f(r, oz));
                out.first_bad.check(i, None, &p, None);
                out.points.push(p);
            }
        }
        None => {
            for (i, r) in records.enumerate() {
                let p = Point3::new(
                    tx.read_f32(&r[ox..], be),
                    ty_.read_f32(&r[oy..], be),
                    tz.read_f32(&r[oz..], be),
                );
                out.first_bad.check(i, None, &p, None);
                out.points.push(p);
            }
        }
        Some(nn) => {
            let [onx, ony, onz] = nn.map(offset);
            let [tnx, tny, tnz] = nn.map(ty);
            let normals = out.normals.get_or_insert_with(Vec::new);
            normals.reserve_exact(n);
            for (i, r) in records.enumerate() {
                let p = Point3::new(
                    tx.read_f32(&r[ox..], be),
                    ty_.read_f32(&r[oy..], be),
                    tz.read_f32(&r[oz..], be),
                );
                let v = Vector3::new(
                    tnx.read_f32(&r[onx..], be),
                    tny.read_f32(&r[ony..], be),
                    tnz.read_f32(&r[onz..], be),
                );
                out.first_bad.check(i, None, &p, Some(&v));
                out.points.push(p);
                normals.push(v);
            }
        }
    }
    Ok(end)
}

fn push_vertex(out: &mut Collected, i: usize, line: Option<usize>, p: [f32; 3], n: Option<[f32; 3]>) {
    let p = Point3::from(p);
    let n = n.map(Vector3::from);
    out.first_bad.check(i, line, &p, n.as_ref());
    out.points.push(p);
    if let (Some(ns), Some(n)) = (out.normals.as_mut(), n) {
        ns.push(n);
    }
}

fn read_binary_faces(
    bytes: &[u8],
    mut pos: usize,
    be: bool,
    element: &Element,
    list: usize,
    ctx: &Ctx<'_>,
    faces: &mut Vec<[u32; 3]>,
) -> Result<usize, CloudError> {
    let Kind::List { item, .. } = element.props[list].kind else { unreachable!("checked in read") };
    // A lying count must not reserve gigabytes: each face takes at least 4 bytes.
    faces.reserve((element.count as usize).min((bytes.len() - pos) / 4));
    let mut sink = FaceSink { faces, num_vertices: ctx.num_vertices, max_faces: ctx.max_faces };
    for face in 0..element.count as usize {
        let start = pos;
        pos = walk_item(bytes, pos, &element.props, be, |pi, field| match field {
            Field::List { len, items } if pi == list => {
                if len < 3 {
                    return Err(CloudError::corrupt(F, start, format!("face {face} has {len} vertices")));
                }
                let polygon = items.chunks_exact(item.size()).map(|b| item.read_int(b, be));
                sink.add(face, len, None, polygon)
            }
            _ => Ok(()),
        })?;
    }
    Ok(pos)
}

fn read_ascii(bytes: &[u8], ctx: &Ctx<'_>, out: &mut Collected) -> Result<(), CloudError> {
    let mut lines = Lines::new(bytes, ctx.header.body, ctx.header.body_line);
    let remaining = bytes.len() - ctx.header.body;
    for (ei, element) in ctx.header.elements.iter().enumerate() {
        if element.props.is_empty() {
            continue;
        }
        let is_vertex = ei == ctx.vertex;
        let face_list = ctx.face_list.filter(|&(fi, _)| fi == ei).map(|(_, l)| l);
        if is_vertex {
            out.points.reserve((element.count as usize).min(remaining / 6));
        } else if face_list.is_some() {
            out.faces.reserve((element.count as usize).min(remaining / 8));
        }
        let mut item = 0u64;
        while item < element.count {
            let Some((no, raw)) = lines.next() else {
                return Err(CloudError::CountMismatch {
                    format: F,
                    what: format!("'{}' elements", element.name),
                    expected: element.count,
                    got: item,
                });
            };
            if raw.trim_ascii().is_empty() {
                continue;
            }
            let line = utf8(F, no, raw)?;
            let mut tok = line.split_ascii_whitespace();
            let mut next = |what: &str| {
                tok.next()
                    .ok_or_else(|| CloudError::parse(F, no, format!("too few values: {what} is missing")))
            };
            let (mut p, mut nr) = ([0f32; 3], [0f32; 3]);
            for (pi, prop) in element.props.iter().enumerate() {
                match prop.kind {
                    Kind::Scalar(_) => {
                        let t = next(&prop.name)?;
                        let v = ascii_value(t, no)?;
                        if is_vertex {
                            if let Some(k) = ctx.layout.xyz.iter().position(|&x| x == pi) {
                                p[k] = v;
                            } else if let Some(k) =
                                ctx.layout.normal.and_then(|n| n.iter().position(|&x| x == pi))
                            {
                                nr[k] = v;
                            }
                        }
                    }
                    Kind::List { .. } => {
                        let t = next(&prop.name)?;
                        let len = t.parse::<usize>().map_err(|_| {
                            CloudError::parse(F, no, format!("list length '{}' is not a count", clip(t)))
                        })?;
                        if face_list == Some(pi) {
                            if len < 3 {
                                return Err(CloudError::parse(F, no, format!("a face with {len} vertices")));
                            }
                            let mut err = None;
                            let polygon = (0..len).map(|_| {
                                let index = next("a face index").and_then(|t| {
                                    t.parse::<i64>().map_err(|_| {
                                        CloudError::parse(
                                            F,
                                            no,
                                            format!("face index '{}' is not an integer", clip(t)),
                                        )
                                    })
                                });
                                index.map_err(|e| err.get_or_insert(e)).ok()
                            });
                            let mut sink = FaceSink {
                                faces: &mut out.faces,
                                num_vertices: ctx.num_vertices,
                                max_faces: ctx.max_faces,
                            };
                            let r = sink.add(item as usize, len, Some(no), polygon);
                            if let Some(e) = err {
                                return Err(e);
                            }
                            r?;
                        } else {
                            for _ in 0..len {
                                ascii_value(next(&prop.name)?, no)?;
                            }
                        }
                    }
                }
            }
            if tok.next().is_some() {
                let msg = format!("more values than the '{}' element declares", element.name);
                return Err(CloudError::parse(F, no, msg));
            }
            if is_vertex {
                push_vertex(out, item as usize, Some(no), p, ctx.layout.normal.map(|_| nr));
            }
            item += 1;
        }
    }
    for (no, raw) in lines {
        if !raw.trim_ascii().is_empty() {
            return Err(CloudError::parse(F, no, "data after the last element the header declares"));
        }
    }
    Ok(())
}

fn ascii_value(t: &str, no: usize) -> Result<f32, CloudError> {
    t.parse::<f32>().map_err(|_| CloudError::parse(F, no, format!("'{}' is not a number", clip(t))))
}

/// Writes a cloud as a `vertex` element of float x,y,z (and nx,ny,nz).
pub fn write_cloud<W: Write>(w: W, cloud: &PointCloud, encoding: PlyEncoding) -> io::Result<()> {
    write_impl(w, &cloud.points, cloud.normals.as_ref(), None, encoding)
}

/// Writes a mesh: float vertices (and normals) plus a `face` element of `uchar int` lists.
pub fn write_mesh<W: Write>(w: W, mesh: &Mesh, encoding: PlyEncoding) -> io::Result<()> {
    write_impl(w, &mesh.vertices, mesh.normals.as_ref(), Some(&mesh.faces), encoding)
}

fn write_impl<W: Write>(
    w: W,
    points: &[Point3<f32>],
    normals: Option<&Vec<Vector3<f32>>>,
    faces: Option<&[[u32; 3]]>,
    encoding: PlyEncoding,
) -> io::Result<()> {
    check_normals(points.len(), normals)?;
    if let Some(faces) = faces {
        check_faces(points.len(), faces)?;
        if points.len() > i32::MAX as usize {
            return Err(invalid("more vertices than PLY 'int' indices can address".into()));
        }
    }
    let mut w = buffered(w);
    writeln!(w, "ply\nformat {} 1.0\ncomment written by focusreg", encoding.keyword())?;
    writeln!(w, "element vertex {}\nproperty float x\nproperty float y\nproperty float z", points.len())?;
    if normals.is_some() {
        writeln!(w, "property float nx\nproperty float ny\nproperty float nz")?;
    }
    if let Some(faces) = faces {
        writeln!(w, "element face {}\nproperty list uchar int vertex_indices", faces.len())?;
    }
    writeln!(w, "end_header")?;
    let be = encoding == PlyEncoding::BinaryBigEndian;
    let f32_bytes = |v: f32| if be { v.to_be_bytes() } else { v.to_le_bytes() };
    for (i, p) in points.iter().enumerate() {
        let n = normals.map(|n| n[i]);
        if encoding == PlyEncoding::Ascii {
            match n {
                Some(n) => writeln!(w, "{} {} {} {} {} {}", p.x, p.y, p.z, n.x, n.y, n.z)?,
                None => writeln!(w, "{} {} {}", p.x, p.y, p.z)?,
            }
        } else {
            let mut rec = [0u8; 24];
            let vals =
                [p.x, p.y, p.z, n.map_or(0.0, |n| n.x), n.map_or(0.0, |n| n.y), n.map_or(0.0, |n| n.z)];
            for (k, v) in vals.iter().enumerate() {
                rec[4 * k..4 * k + 4].copy_from_slice(&f32_bytes(*v));
            }
            w.write_all(&rec[..if n.is_some() { 24 } else { 12 }])?;
        }
    }
    for f in faces.unwrap_or_default() {
        if encoding == PlyEncoding::Ascii {
            writeln!(w, "3 {} {} {}", f[0], f[1], f[2])?;
        } else {
            let mut rec = [3u8; 13];
            for (k, &i) in f.iter().enumerate() {
                let i = i as i32;
                rec[1 + 4 * k..5 + 4 * k].copy_from_slice(&if be {
                    i.to_be_bytes()
                } else {
                    i.to_le_bytes()
                });
            }
            w.write_all(&rec)?;
        }
    }
    finish(w)
}
