//! PLY (Stanford polygon file): the bench scenes' format (binary little-endian, float x,y,z)
//! and a common mesh exchange format. The header declares elements and their properties; we
//! read `vertex` (x,y,z and optional nx,ny,nz) and `face` (`vertex_indices` lists, polygons
//! fan-triangulated) and step over everything else, lists included.

use std::io::{self, Write};

use nalgebra::{Point3, Vector3};
use rustc_hash::FxHashSet;

use super::finite::{self, FirstBad};
use super::scalar::Scalar;
use super::text::{HeaderCaps, Lines, clip, utf8};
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

/// Parses the header in one pass, linear in its length: names already seen are kept in hash
/// sets (a list scan per line made a 200 000-property header cost minutes of CPU), and the
/// header's size, element count and property count are capped ([`HeaderCaps`]).
fn parse_header(bytes: &[u8]) -> Result<Header, CloudError> {
    let caps = HeaderCaps::default();
    let mut lines = Lines::new(bytes, 0, 1);
    if !matches!(lines.next(), Some((_, b"ply"))) {
        return Err(CloudError::header(F, 1, "missing the 'ply' magic line"));
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut element_names: FxHashSet<String> = FxHashSet::default();
    // Property names of the last element (the only one properties can still be added to).
    let mut prop_names: FxHashSet<String> = FxHashSet::default();
    let mut num_props = 0usize;
    loop {
        caps.check_bytes(F, lines.offset())?;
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
                if !element_names.insert(name.to_string()) {
                    return Err(CloudError::header(F, no, format!("a second '{}' element", clip(name))));
                }
                caps.check_elements(F, element_names.len())?;
                prop_names.clear();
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
                if !prop_names.insert(name.to_string()) {
                    return Err(CloudError::header(F, no, format!("a second property '{}'", clip(name))));
                }
                num_props += 1;
                caps.check_properties(F, num_props)?;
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

/// Where the coordinates sit among the vertex properties (property index, type).
struct VertexLayout {
    xyz: [(usize, Scalar); 3],
    normal: Option<[(usize, Scalar); 3]>,
}

fn scalar_props(element: &Element, names: [&str; 3]) -> Result<Option<[(usize, Scalar); 3]>, CloudError> {
    let found = names.map(|n| element.prop(n));
    let [Some(a), Some(b), Some(c)] = found else { return Ok(None) };
    let scalar = |i: usize| match element.props[i].kind {
        Kind::Scalar(s) => Ok((i, s)),
        Kind::List { .. } => {
            let msg = format!("vertex property '{}' is a list, expected a number", element.props[i].name);
            Err(CloudError::header(F, element.line, msg))
        }
    };
    Ok(Some([scalar(a)?, scalar(b)?, scalar(c)?]))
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

#[cfg(test)]
pub(crate) fn read(bytes: &[u8], opts: &ReadOptions) -> Result<Shape, CloudError> {
    read_counted(bytes, opts).map(|(s, _)| s)
}

/// Reads a PLY file: a mesh when it has at least one face, else a cloud.
pub(crate) fn read_counted(bytes: &[u8], opts: &ReadOptions) -> Result<(Shape, usize), CloudError> {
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
            Some(Kind::List { item, .. }) if item.is_integer() => {
                face_list = Some((fi, li.unwrap_or(0), item))
            }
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
    let dropped =
        finite::apply(F, out.first_bad, opts.non_finite, is_mesh, &mut out.points, &mut out.normals)?;
    let shape = if is_mesh {
        Shape::Mesh(Mesh { vertices: out.points, normals: out.normals, faces: out.faces })
    } else {
        Shape::Cloud(PointCloud { points: out.points, normals: out.normals })
    };
    Ok((shape, dropped))
}

struct Ctx<'a> {
    header: &'a Header,
    vertex: usize,
    layout: &'a VertexLayout,
    /// (face element, its index list property)
    face_list: Option<(usize, usize, Scalar)>,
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
        } else if let Some((_, list, item)) = ctx.face_list.filter(|&(fi, ..)| fi == ei) {
            pos = read_binary_faces(bytes, pos, be, element, (list, item), ctx, &mut out.faces)?;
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
    let Some(stride) = element.fixed_stride() else {
        // Rare: a list among the vertex properties; walk item by item.
        let mut pos = pos;
        out.points.reserve(n.min((bytes.len() - pos) / 3));
        for i in 0..n {
            let (mut p, mut nr) = ([0f32; 3], [0f32; 3]);
            pos = walk_item(bytes, pos, &element.props, be, |pi, field| {
                if let Field::Scalar(b) = field {
                    if let Some(k) = layout.xyz.iter().position(|s| s.0 == pi) {
                        p[k] = layout.xyz[k].1.read_f32(b, be);
                    } else if let Some(nn) = layout.normal
                        && let Some(k) = nn.iter().position(|s| s.0 == pi)
                    {
                        nr[k] = nn[k].1.read_f32(b, be);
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
    let [ox, oy, oz] = layout.xyz.map(|(i, _)| offset(i));
    let [tx, ty_, tz] = layout.xyz.map(|(_, t)| t);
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
            let [onx, ony, onz] = nn.map(|(i, _)| offset(i));
            let [tnx, tny, tnz] = nn.map(|(_, t)| t);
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
    (list, item): (usize, Scalar),
    ctx: &Ctx<'_>,
    faces: &mut Vec<[u32; 3]>,
) -> Result<usize, CloudError> {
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
        let face_list = ctx.face_list.filter(|&(fi, ..)| fi == ei).map(|(_, l, _)| l);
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
                            if let Some(k) = ctx.layout.xyz.iter().position(|s| s.0 == pi) {
                                p[k] = v;
                            } else if let Some(k) =
                                ctx.layout.normal.and_then(|n| n.iter().position(|s| s.0 == pi))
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
    write_impl(w, &cloud.points, cloud.normals.as_ref(), None, None, encoding)
}

/// Writes a cloud with a colour per point (`uchar red green blue` after x,y,z and normals),
/// the vertex layout MeshLab and CloudCompare show in colour. Our readers step over colours.
pub fn write_coloured_cloud<W: Write>(
    w: W,
    cloud: &PointCloud,
    colours: &[[u8; 3]],
    encoding: PlyEncoding,
) -> io::Result<()> {
    if colours.len() != cloud.len() {
        return Err(invalid(format!("{} colours for {} points", colours.len(), cloud.len())));
    }
    write_impl(w, &cloud.points, cloud.normals.as_ref(), None, Some(colours), encoding)
}

/// Writes a mesh: float vertices (and normals) plus a `face` element of `uchar int` lists.
pub fn write_mesh<W: Write>(w: W, mesh: &Mesh, encoding: PlyEncoding) -> io::Result<()> {
    write_impl(w, &mesh.vertices, mesh.normals.as_ref(), Some(&mesh.faces), None, encoding)
}

fn write_impl<W: Write>(
    w: W,
    points: &[Point3<f32>],
    normals: Option<&Vec<Vector3<f32>>>,
    faces: Option<&[[u32; 3]]>,
    colours: Option<&[[u8; 3]]>,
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
    if colours.is_some() {
        writeln!(w, "property uchar red\nproperty uchar green\nproperty uchar blue")?;
    }
    if let Some(faces) = faces {
        writeln!(w, "element face {}\nproperty list uchar int vertex_indices", faces.len())?;
    }
    writeln!(w, "end_header")?;
    let be = encoding == PlyEncoding::BinaryBigEndian;
    let f32_bytes = |v: f32| if be { v.to_be_bytes() } else { v.to_le_bytes() };
    for (i, p) in points.iter().enumerate() {
        let n = normals.map(|n| n[i]);
        let c = colours.map(|c| c[i]);
        if encoding == PlyEncoding::Ascii {
            write!(w, "{} {} {}", p.x, p.y, p.z)?;
            if let Some(n) = n {
                write!(w, " {} {} {}", n.x, n.y, n.z)?;
            }
            if let Some([r, g, b]) = c {
                write!(w, " {r} {g} {b}")?;
            }
            writeln!(w)?;
        } else {
            let mut rec = [0u8; 27];
            let vals =
                [p.x, p.y, p.z, n.map_or(0.0, |n| n.x), n.map_or(0.0, |n| n.y), n.map_or(0.0, |n| n.z)];
            for (k, v) in vals.iter().enumerate() {
                rec[4 * k..4 * k + 4].copy_from_slice(&f32_bytes(*v));
            }
            let mut len = if n.is_some() { 24 } else { 12 };
            if let Some(c) = c {
                rec[len..len + 3].copy_from_slice(&c);
                len += 3;
            }
            w.write_all(&rec[..len])?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::NonFinite;
    use crate::cloud::test_data::{V, bytes, cloud, cube, ply, triangles};

    fn opts() -> ReadOptions {
        ReadOptions::default()
    }

    fn read_cloud(b: &[u8]) -> PointCloud {
        match read(b, &opts()).unwrap() {
            Shape::Cloud(c) => c,
            Shape::Mesh(m) => panic!("expected a cloud, got a mesh with {} faces", m.faces.len()),
        }
    }

    fn read_mesh(b: &[u8]) -> Mesh {
        match read(b, &opts()).unwrap() {
            Shape::Mesh(m) => m,
            Shape::Cloud(_) => panic!("expected a mesh"),
        }
    }

    #[test]
    fn ascii_cloud_with_colours_comments_and_crlf() {
        let text = "ply\r\nformat ascii 1.0\r\ncomment made by hand\r\nobj_info scanner 3\r\n\
                    element vertex 2\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\n\
                    property uchar red\r\nproperty uchar green\r\nproperty uchar blue\r\nproperty int label\r\n\
                    end_header\r\n1 2 3 255 0 0 7\r\n-0.5 1e-3 4.25 0 255 0 -1\r\n";
        let c = read_cloud(text.as_bytes());
        assert_eq!(c.points, vec![Point3::new(1.0, 2.0, 3.0), Point3::new(-0.5, 1e-3, 4.25)]);
        assert_eq!(c.normals, None);
    }

    #[test]
    fn binary_le_double_coordinates_normals_and_skipped_properties_of_every_type() {
        let header = "format binary_little_endian 1.0
element vertex 2
property char a
property uchar b
property short c
property ushort d
property int e
property uint f
property double x
property float64 y
property float32 z
property int8 g
property uint8 h
property int16 i
property uint16 j
property int32 k
property uint32 l
property float nx
property float ny
property float nz
element edge 1
property list uchar int vertex_pair
property uchar crease";
        let mut body = Vec::new();
        for i in 0..2 {
            let f = i as f64;
            body.extend(bytes(
                &[
                    V::I8(-1),
                    V::U8(2),
                    V::I16(-3),
                    V::U16(4),
                    V::I32(-5),
                    V::U32(6),
                    V::F64(0.25 + f),
                    V::F64(-1.5),
                    V::F32(3.0 * i as f32),
                    V::I8(7),
                    V::U8(8),
                    V::I16(9),
                    V::U16(10),
                    V::I32(11),
                    V::U32(12),
                    V::F32(0.0),
                    V::F32(0.0),
                    V::F32(1.0),
                ],
                false,
            ));
        }
        body.extend(bytes(&[V::U8(2), V::I32(0), V::I32(1), V::U8(9)], false));
        let c = read_cloud(&ply(header, &body));
        assert_eq!(c.points, vec![Point3::new(0.25, -1.5, 0.0), Point3::new(1.25, -1.5, 3.0)]);
        assert_eq!(c.normals, Some(vec![Vector3::z(), Vector3::z()]));
    }

    #[test]
    fn binary_be_mesh_with_quads_face_first_and_face_properties() {
        // Faces before vertices, `vertex_index` with uint8/uint32 list types and a face flag.
        let header = "format binary_big_endian 1.0
element face 2
property uchar flags
property list uint8 uint32 vertex_index
element vertex 5
property float x
property float y
property float z
property list uchar float texcoord";
        let mut body = bytes(&[V::U8(1), V::U8(4), V::U32(0), V::U32(1), V::U32(2), V::U32(3)], true);
        body.extend(bytes(&[V::U8(0), V::U8(3), V::U32(1), V::U32(4), V::U32(2)], true));
        for i in 0..5 {
            body.extend(bytes(&[V::F32(i as f32), V::F32(0.5), V::F32(-(i as f32)), V::U8(2)], true));
            body.extend(bytes(&[V::F32(0.1), V::F32(0.2)], true));
        }
        let m = read_mesh(&ply(header, &body));
        assert_eq!(m.vertices.len(), 5);
        assert_eq!(m.vertices[4], Point3::new(4.0, 0.5, -4.0));
        assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3], [1, 4, 2]]);
    }

    #[test]
    fn ascii_mesh_with_polygon_and_other_element() {
        let text = "format ascii 1.0
element vertex 4
property float x
property float y
property float z
element face 2
property list uchar int vertex_indices
property uchar intensity
element material 1
property list int float colour";
        let body = b"0 0 0\n1 0 0\n1 1 0\n0 1 0\n\n4 0 1 2 3 9\n3 3 2 1 0\n3 0.5 0.5 0.5\n";
        let m = read_mesh(&ply(text, body));
        assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3], [3, 2, 1]]);
    }

    #[test]
    fn face_element_without_faces_is_a_cloud() {
        let text = "format ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n\
                    element face 0\nproperty list uchar int vertex_indices";
        assert_eq!(read_cloud(&ply(text, b"1 2 3\n")).len(), 1);
    }

    #[test]
    fn round_trips_every_encoding_cloud_and_mesh_with_and_without_normals() {
        for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian, PlyEncoding::BinaryBigEndian] {
            for normals in [false, true] {
                let c = cloud(50, normals);
                let mut buf = Vec::new();
                write_cloud(&mut buf, &c, enc).unwrap();
                assert_eq!(read_cloud(&buf), c, "{enc:?} normals {normals}");
                let m = cube(normals);
                let mut buf = Vec::new();
                write_mesh(&mut buf, &m, enc).unwrap();
                let back = read_mesh(&buf);
                assert_eq!(back, m, "{enc:?} normals {normals}");
                assert_eq!(triangles(&back), triangles(&m));
            }
        }
    }

    #[test]
    fn coloured_clouds_read_back_and_carry_their_colours() {
        for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian, PlyEncoding::BinaryBigEndian] {
            for normals in [false, true] {
                let c = cloud(20, normals);
                let colours: Vec<[u8; 3]> = (0..20u8).map(|i| [i, 255 - i, 7 * i]).collect();
                let mut buf = Vec::new();
                write_coloured_cloud(&mut buf, &c, &colours, enc).unwrap();
                assert_eq!(read_cloud(&buf), c, "{enc:?} normals {normals}");
                let head = parse_header(&buf).unwrap();
                let names: Vec<&str> = head.elements[0].props.iter().map(|p| p.name.as_str()).collect();
                assert_eq!(&names[names.len() - 3..], ["red", "green", "blue"]);
                let body = &buf[head.body..];
                if enc == PlyEncoding::Ascii {
                    let last: Vec<u8> = std::str::from_utf8(body)
                        .unwrap()
                        .lines()
                        .nth(19)
                        .unwrap()
                        .split(' ')
                        .skip(names.len() - 3)
                        .map(|t| t.parse().unwrap())
                        .collect();
                    assert_eq!(last, colours[19]);
                } else {
                    let stride = names.len() * 4 - 9;
                    assert_eq!(body.len(), 20 * stride);
                    assert_eq!(body[19 * stride + stride - 3..], colours[19]);
                }
            }
        }
        assert!(
            write_coloured_cloud(Vec::new(), &cloud(3, false), &[[0; 3]; 2], PlyEncoding::Ascii).is_err()
        );
    }

    /// A header of `props` distinct properties on one vertex element.
    fn wide_header(props: usize) -> Vec<u8> {
        let mut h = String::from("format binary_little_endian 1.0\nelement vertex 1\n");
        h.push_str("property float x\nproperty float y\nproperty float z\n");
        for i in 0..props {
            h.push_str(&format!("property uchar p{i}\n"));
        }
        ply(h.trim_end(), &[0u8; 12 + 1024])
    }

    #[test]
    fn hostile_headers_hit_the_caps_with_a_typed_error() {
        // Many properties (the quadratic header of the probe was 200 000 of them in 4.5 MB).
        for props in [2_000, 200_000] {
            match read(&wide_header(props), &opts()) {
                Err(CloudError::HeaderLimit { what, .. }) => assert!(what == "properties" || what == "bytes"),
                other => panic!("{props} properties: {:?}", other.map(|s| s.num_points())),
            }
        }
        // Many elements.
        let mut h = String::from(
            "format ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n",
        );
        for i in 0..100 {
            h.push_str(&format!("element e{i} 0\n"));
        }
        assert!(matches!(
            read(&ply(h.trim_end(), b"1 2 3\n"), &opts()),
            Err(CloudError::HeaderLimit { what: "elements", .. })
        ));
        // A header of comments that never ends.
        let endless = format!("ply\nformat ascii 1.0\n{}", "comment padding padding\n".repeat(10_000));
        assert!(matches!(
            read(endless.as_bytes(), &opts()),
            Err(CloudError::HeaderLimit { what: "bytes", .. })
        ));
        // Within the caps, every property is still read and stepped over.
        let Shape::Cloud(c) = read(&wide_header(1_000), &opts()).unwrap() else { panic!("a cloud") };
        assert_eq!(c.points, vec![Point3::origin()]);
    }

    #[test]
    fn duplicate_names_are_still_refused() {
        let twice = "format ascii 1.0\nelement vertex 1\nproperty float x\nproperty float x";
        assert!(matches!(read(&ply(twice, b"1 2\n"), &opts()), Err(CloudError::Header { .. })));
        let elements = "format ascii 1.0\nelement vertex 0\nelement vertex 0";
        assert!(matches!(read(&ply(elements, b""), &opts()), Err(CloudError::Header { .. })));
        // The same property name on two elements is fine.
        let ok = "format ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n\
                  element other 1\nproperty float x";
        assert_eq!(read(&ply(ok, b"1 2 3\n4\n"), &opts()).unwrap().num_points(), 1);
    }

    #[test]
    fn writers_refuse_inconsistent_data() {
        let mut c = cloud(3, true);
        c.normals.as_mut().unwrap().pop();
        assert!(write_cloud(Vec::new(), &c, PlyEncoding::Ascii).is_err());
        let mut m = cube(false);
        m.faces[0][1] = 8;
        assert!(write_mesh(Vec::new(), &m, PlyEncoding::BinaryLittleEndian).is_err());
    }

    #[test]
    fn non_finite_points_follow_the_policy() {
        let head = "format ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z";
        let b = ply(head, b"1 2 3\nnan 0 0\n4 5 inf\n");
        match read(&b, &opts()) {
            Err(CloudError::NonFinite { index: 1, line: Some(9), .. }) => {}
            other => panic!("{other:?}"),
        }
        let drop = ReadOptions { non_finite: NonFinite::Drop, ..opts() };
        let Shape::Cloud(c) = read(&b, &drop).unwrap() else { panic!() };
        assert_eq!(c.points, vec![Point3::new(1.0, 2.0, 3.0)]);
        // A mesh cannot drop vertices.
        let mesh = ply(
            &format!("{head}\nelement face 1\nproperty list uchar int vertex_indices"),
            b"1 2 3\nnan 0 0\n4 5 6\n3 0 1 2\n",
        );
        assert!(matches!(read(&mesh, &drop), Err(CloudError::NonFinite { index: 1, .. })));
        // Binary: no line.
        let mut body = bytes(&[V::F32(0.0), V::F32(f32::NAN), V::F32(0.0)], false);
        body.extend(bytes(&[V::F32(1.0); 0], false));
        let b = ply(
            "format binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z",
            &body,
        );
        assert!(matches!(read(&b, &opts()), Err(CloudError::NonFinite { index: 0, line: None, .. })));
    }

    #[test]
    fn huge_counts_are_rejected_before_reading() {
        let b = ply(
            "format binary_little_endian 1.0\nelement vertex 1000000000000\nproperty float x\nproperty float y\nproperty float z",
            &[0; 12],
        );
        assert!(matches!(
            read(&b, &opts()),
            Err(CloudError::TooLarge { what: "points", count: 1_000_000_000_000, limit: 20_000_000 })
        ));
        let small = ReadOptions { max_faces: 1, ..opts() };
        let b = ply(
            "format ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
             element face 2\nproperty list uchar int vertex_indices",
            b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 2\n",
        );
        assert!(matches!(read(&b, &small), Err(CloudError::TooLarge { what: "faces", count: 2, .. })));
        // A quad is two triangles.
        let b = ply(
            "format ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
             element face 1\nproperty list uchar int vertex_indices",
            b"0 0 0\n1 0 0\n0 1 0\n1 1 0\n4 0 1 3 2\n",
        );
        assert!(matches!(read(&b, &small), Err(CloudError::TooLarge { what: "faces", count: 2, .. })));
        // A lying count of a skipped element with a list runs out of data instead of looping.
        let b = ply(
            "format binary_little_endian 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\n\
             element junk 18446744073709551615\nproperty list uchar int stuff",
            &[0; 10],
        );
        assert!(matches!(read(&b, &opts()), Err(CloudError::Truncated { .. })));
    }

    const XYZ: &str = "element vertex 2\nproperty float x\nproperty float y\nproperty float z";
    const FACE: &str = "element face 1\nproperty list uchar int vertex_indices";

    /// Every malformed case with the error it must give.
    #[test]
    fn malformed_inputs_give_the_specific_error() {
        let bin = |h: &str, body: &[u8]| ply(&format!("format binary_little_endian 1.0\n{h}"), body);
        let asc = |h: &str, body: &str| ply(&format!("format ascii 1.0\n{h}"), body.as_bytes());
        let two_points = bytes(&[V::F32(0.0); 6], false);
        let mut with_face = two_points.clone();
        with_face.extend(bytes(&[V::U8(3), V::I32(0), V::I32(1)], false));
        let mut negative = two_points.clone();
        negative.extend(bytes(&[V::U8(3), V::I32(0), V::I32(1), V::I32(-1)], false));
        let mut two_corner = two_points.clone();
        two_corner.extend(bytes(&[V::U8(2), V::I32(0), V::I32(1)], false));
        type Check = fn(&CloudError) -> bool;
        let cases: Vec<(&str, Vec<u8>, Check)> = vec![
            ("no magic", b"plx\nformat ascii 1.0\n".to_vec(), |e| {
                matches!(e, CloudError::Header { line: 1, .. })
            }),
            ("no end_header", b"ply\nformat ascii 1.0\nelement vertex 0\n".to_vec(), |e| {
                matches!(e, CloudError::Header { line: 4, .. })
            }),
            ("no format", ply(XYZ, b""), |e| matches!(e, CloudError::Header { .. })),
            ("bad encoding", ply("format binary_middle_endian 1.0", b""), |e| {
                matches!(e, CloudError::Header { line: 2, .. })
            }),
            (
                "unknown property type",
                asc("element vertex 1\nproperty float16 x", ""),
                |e| matches!(e, CloudError::Header { line: 4, message, .. } if message.contains("float16")),
            ),
            ("unknown keyword", asc("elemnt vertex 1", ""), |e| {
                matches!(e, CloudError::Header { line: 3, .. })
            }),
            ("bad element count", asc("element vertex -1", ""), |e| {
                matches!(e, CloudError::Header { line: 3, .. })
            }),
            ("property before element", asc("property float x", ""), |e| {
                matches!(e, CloudError::Header { line: 3, .. })
            }),
            ("float list count", asc("element face 1\nproperty list float int vertex_indices", ""), |e| {
                matches!(e, CloudError::Header { line: 4, .. })
            }),
            ("no vertex element", asc("element face 0\nproperty list uchar int vertex_indices", ""), |e| {
                matches!(e, CloudError::Header { .. })
            }),
            ("no z", asc("element vertex 1\nproperty float x\nproperty float y", "1 2\n"), |e| {
                matches!(e, CloudError::Header { line: 3, .. })
            }),
            (
                "x is a list",
                asc("element vertex 1\nproperty list uchar float x\nproperty float y\nproperty float z", ""),
                |e| matches!(e, CloudError::Header { line: 3, .. }),
            ),
            ("duplicate property", asc(&format!("{XYZ}\nproperty float x"), ""), |e| {
                matches!(e, CloudError::Header { line: 7, .. })
            }),
            ("duplicate element", asc(&format!("{XYZ}\n{XYZ}"), ""), |e| {
                matches!(e, CloudError::Header { line: 7, .. })
            }),
            (
                "face without index list",
                asc(&format!("{XYZ}\nelement face 1\nproperty int n"), "0 0 0\n0 0 0\n1\n"),
                |e| matches!(e, CloudError::Header { .. }),
            ),
            ("non-UTF-8 header", b"ply\nformat ascii 1.0\ncomment \xff\xfe\nend_header\n".to_vec(), |e| {
                matches!(e, CloudError::Header { line: 3, .. })
            }),
            (
                "truncated vertices",
                bin(XYZ, &two_points[..20]),
                |e| matches!(e, CloudError::Truncated { expected_bytes, got_bytes, .. } if expected_bytes - got_bytes == 4),
            ),
            ("truncated face list", bin(&format!("{XYZ}\n{FACE}"), &with_face), |e| {
                matches!(e, CloudError::Truncated { .. })
            }),
            ("negative index", bin(&format!("{XYZ}\n{FACE}"), &negative), |e| {
                matches!(e, CloudError::BadFaceIndex { index: -1, line: None, .. })
            }),
            ("two-corner face (binary)", bin(&format!("{XYZ}\n{FACE}"), &two_corner), |e| {
                matches!(e, CloudError::Corrupt { .. })
            }),
            ("too few vertex lines", asc(XYZ, "1 2 3\n"), |e| {
                matches!(e, CloudError::CountMismatch { expected: 2, got: 1, .. })
            }),
            (
                "number does not parse",
                asc(XYZ, "1 2 3\n1 2 x3\n"),
                |e| matches!(e, CloudError::Parse { line: 9, message, .. } if message.contains("x3")),
            ),
            ("too few values", asc(XYZ, "1 2 3\n1 2\n"), |e| matches!(e, CloudError::Parse { line: 9, .. })),
            ("too many values", asc(XYZ, "1 2 3 4\n1 2 3\n"), |e| {
                matches!(e, CloudError::Parse { line: 8, .. })
            }),
            ("data after the last element", asc(XYZ, "1 2 3\n1 2 3\n4 5 6\n"), |e| {
                matches!(e, CloudError::Parse { line: 10, .. })
            }),
            ("face index out of range", asc(&format!("{XYZ}\n{FACE}"), "0 0 0\n1 1 1\n3 0 1 2\n"), |e| {
                matches!(
                    e,
                    CloudError::BadFaceIndex { face: 0, index: 2, num_vertices: 2, line: Some(12), .. }
                )
            }),
            ("face index not an integer", asc(&format!("{XYZ}\n{FACE}"), "0 0 0\n1 1 1\n3 0 1 a\n"), |e| {
                matches!(e, CloudError::Parse { line: 12, .. })
            }),
            ("face list too short", asc(&format!("{XYZ}\n{FACE}"), "0 0 0\n1 1 1\n3 0 1\n"), |e| {
                matches!(e, CloudError::Parse { line: 12, .. })
            }),
            ("two-corner face (ascii)", asc(&format!("{XYZ}\n{FACE}"), "0 0 0\n1 1 1\n2 0 1\n"), |e| {
                matches!(e, CloudError::Parse { line: 12, .. })
            }),
            (
                "non-UTF-8 body",
                asc(XYZ, "1 2 3\n1 \u{0} 3\n").iter().map(|&b| if b == 0 { 0xff } else { b }).collect(),
                |e| matches!(e, CloudError::Parse { line: 9, .. }),
            ),
        ];
        for (name, input, check) in cases {
            match read(&input, &opts()) {
                Err(e) => assert!(check(&e), "{name}: unexpected error {e:?}"),
                Ok(s) => panic!("{name}: read {} points", s.num_points()),
            }
        }
    }

    #[test]
    fn empty_vertex_element_is_empty_via_read_bytes() {
        let b = ply(&format!("format ascii 1.0\n{}", XYZ.replace("vertex 2", "vertex 0")), b"");
        assert!(matches!(
            crate::cloud::read_bytes(&b, None, &opts()),
            Err(CloudError::Empty { format: Some(Format::Ply) })
        ));
    }
}
