//! PCD, the Point Cloud Library's format, as Kinect/PCL tools write it: a text header naming
//! fields (x, y, z, optional normal_x/y/z; rgb, intensity, curvature, padding `_` and other
//! fields are stepped over), then `ascii`, `binary` (records) or `binary_compressed` (one LZF
//! block holding the fields one after another) data. Organized clouds (HEIGHT > 1) mark
//! missing pixels with NaN, which is why [`NonFinite::Drop`](super::NonFinite) exists.

use std::io::{self, Write};

use nalgebra::{Point3, Vector3};

use super::finite::{self, FirstBad};
use super::scalar::Scalar;
use super::text::{HeaderCaps, Lines, clip, utf8};
use super::write_util::{buffered, check_normals, finish};
use super::{CloudError, Format, PointCloud, ReadOptions, lzf_block};

const F: Format = Format::Pcd;

/// How the data section of a PCD file is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcdEncoding {
    Ascii,
    Binary,
    BinaryCompressed,
}

#[derive(Debug)]
struct Field {
    name: String,
    size: usize,
    ty: char,
    count: usize,
}

impl Field {
    fn bytes(&self) -> Option<usize> {
        self.size.checked_mul(self.count)
    }
}

#[derive(Debug)]
struct Header {
    fields: Vec<Field>,
    points: usize,
    encoding: PcdEncoding,
    fields_line: usize,
    body: usize,
    body_line: usize,
}

/// Parses a header line's values after the keyword.
fn values<'a, T: std::str::FromStr>(
    tok: impl Iterator<Item = &'a str>,
    no: usize,
    key: &str,
) -> Result<Vec<T>, CloudError> {
    tok.map(|t| {
        t.parse::<T>().map_err(|_| CloudError::header(F, no, format!("{key}: bad value '{}'", clip(t))))
    })
    .collect()
}

fn one<T: Copy>(v: &[T], no: usize, key: &str) -> Result<T, CloudError> {
    match v {
        [x] => Ok(*x),
        _ => Err(CloudError::header(F, no, format!("{key} takes one value"))),
    }
}

fn parse_header(bytes: &[u8], opts: &ReadOptions) -> Result<Header, CloudError> {
    let mut lines = Lines::new(bytes, 0, 1);
    let (mut names, mut sizes, mut types, mut counts) = (None::<Vec<String>>, None::<Vec<usize>>, None, None);
    let (mut width, mut height, mut points) = (None::<u64>, None::<u64>, None::<u64>);
    let mut field_line = 1;
    let caps = HeaderCaps::default();
    let encoding = loop {
        caps.check_bytes(F, lines.offset())?;
        let Some((no, raw)) = lines.next() else {
            return Err(CloudError::header(F, lines.next_no(), "the header has no DATA line"));
        };
        let line = std::str::from_utf8(raw).map_err(|_| CloudError::header(F, no, "not UTF-8 text"))?;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut tok = line.split_ascii_whitespace();
        let key = tok.next().unwrap_or_default();
        match key {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" => {
                let fields: Vec<String> = tok.map(str::to_string).collect();
                caps.check_properties(F, fields.len())?;
                names = Some(fields);
                field_line = no;
            }
            "SIZE" => sizes = Some(values::<usize>(tok, no, key)?),
            "TYPE" => types = Some(values::<char>(tok, no, key)?),
            "COUNT" => counts = Some(values::<usize>(tok, no, key)?),
            "WIDTH" => width = Some(one(&values::<u64>(tok, no, key)?, no, key)?),
            "HEIGHT" => height = Some(one(&values::<u64>(tok, no, key)?, no, key)?),
            "POINTS" => points = Some(one(&values::<u64>(tok, no, key)?, no, key)?),
            "DATA" => {
                break match tok.next() {
                    Some("ascii") => PcdEncoding::Ascii,
                    Some("binary") => PcdEncoding::Binary,
                    Some("binary_compressed") => PcdEncoding::BinaryCompressed,
                    Some(other) => {
                        return Err(CloudError::Unsupported {
                            format: F,
                            what: format!("DATA {}", clip(other)),
                        });
                    }
                    None => return Err(CloudError::header(F, no, "DATA without an encoding")),
                };
            }
            other => {
                return Err(CloudError::header(F, no, format!("unknown header keyword '{}'", clip(other))));
            }
        }
    };
    let (body, body_line) = (lines.offset(), lines.next_no());
    let data_line = body_line - 1;
    let names = names.ok_or_else(|| CloudError::header(F, data_line, "no FIELDS line"))?;
    let sizes = sizes.ok_or_else(|| CloudError::header(F, data_line, "no SIZE line"))?;
    let types = types.ok_or_else(|| CloudError::header(F, data_line, "no TYPE line"))?;
    let counts = counts.unwrap_or_else(|| vec![1; names.len()]);
    if sizes.len() != names.len() || types.len() != names.len() || counts.len() != names.len() {
        let msg = format!(
            "FIELDS has {} entries but SIZE {}, TYPE {}, COUNT {}",
            names.len(),
            sizes.len(),
            types.len(),
            counts.len()
        );
        return Err(CloudError::header(F, field_line, msg));
    }
    let mut fields = Vec::with_capacity(names.len());
    for (((name, size), ty), count) in names.into_iter().zip(sizes).zip(types).zip(counts) {
        if !matches!(ty, 'F' | 'I' | 'U') || size == 0 || count == 0 {
            let msg = format!("field '{}': TYPE {ty} SIZE {size} COUNT {count}", clip(&name));
            return Err(CloudError::header(F, field_line, msg));
        }
        fields.push(Field { name, size, ty, count });
    }
    let declared = match (width, points) {
        (Some(w), _) => {
            let wh = w.checked_mul(height.unwrap_or(1));
            let wh = wh.ok_or_else(|| CloudError::header(F, data_line, "WIDTH x HEIGHT overflows"))?;
            if let Some(p) = points.filter(|&p| p != wh) {
                return Err(CloudError::CountMismatch {
                    format: F,
                    what: "points (WIDTH x HEIGHT)".into(),
                    expected: wh,
                    got: p,
                });
            }
            wh
        }
        (None, Some(p)) => p,
        (None, None) => return Err(CloudError::header(F, data_line, "neither WIDTH nor POINTS")),
    };
    if declared > opts.max_points as u64 {
        return Err(CloudError::TooLarge { what: "points", count: declared, limit: opts.max_points });
    }
    Ok(Header { fields, points: declared as usize, encoding, fields_line: field_line, body, body_line })
}

/// A field we decode: its scalar type and where it sits.
#[derive(Clone, Copy)]
struct Slot {
    field: usize,
    ty: Scalar,
}

struct Layout {
    xyz: [Slot; 3],
    normal: Option<[Slot; 3]>,
}

fn layout(h: &Header) -> Result<Layout, CloudError> {
    let find = |names: [&str; 3]| -> Result<Option<[Slot; 3]>, CloudError> {
        let idx = names.map(|n| h.fields.iter().position(|f| f.name == n));
        let [Some(a), Some(b), Some(c)] = idx else { return Ok(None) };
        let slot = |i: usize| {
            let f = &h.fields[i];
            if f.count != 1 {
                let what = format!("field '{}' with COUNT {}", f.name, f.count);
                return Err(CloudError::Unsupported { format: F, what });
            }
            let ty = Scalar::from_pcd(f.ty, f.size).ok_or_else(|| CloudError::Unsupported {
                format: F,
                what: format!("field '{}' of TYPE {} SIZE {}", f.name, f.ty, f.size),
            })?;
            Ok(Slot { field: i, ty })
        };
        Ok(Some([slot(a)?, slot(b)?, slot(c)?]))
    };
    let xyz = find(["x", "y", "z"])?
        .ok_or_else(|| CloudError::header(F, h.fields_line, "FIELDS lacks x, y or z"))?;
    Ok(Layout { xyz, normal: find(["normal_x", "normal_y", "normal_z"])? })
}

#[cfg(test)]
pub(crate) fn read(bytes: &[u8], opts: &ReadOptions) -> Result<PointCloud, CloudError> {
    read_counted(bytes, opts).map(|(c, _)| c)
}

/// Reads a PCD file as a cloud.
pub(crate) fn read_counted(bytes: &[u8], opts: &ReadOptions) -> Result<(PointCloud, usize), CloudError> {
    let h = parse_header(bytes, opts)?;
    let layout = layout(&h)?;
    let mut points = Vec::new();
    let mut normals = layout.normal.map(|_| Vec::new());
    let mut first_bad = FirstBad::default();
    match h.encoding {
        PcdEncoding::Ascii => read_ascii(bytes, &h, &layout, &mut points, &mut normals, &mut first_bad)?,
        PcdEncoding::Binary | PcdEncoding::BinaryCompressed => {
            let point_size = h
                .fields
                .iter()
                .try_fold(0usize, |acc, f| f.bytes().and_then(|b| acc.checked_add(b)))
                .ok_or_else(|| CloudError::header(F, h.body_line - 1, "SIZE x COUNT overflows"))?;
            let total = h.points.checked_mul(point_size);
            let total = total.ok_or_else(|| CloudError::header(F, h.body_line - 1, "data size overflows"))?;
            // Byte offset of each field: within a record (binary) or of its block (compressed).
            let mut offsets = Vec::with_capacity(h.fields.len());
            let mut acc = 0usize;
            let unit = if h.encoding == PcdEncoding::Binary { 1 } else { h.points };
            for f in &h.fields {
                offsets.push(acc);
                acc += f.size * f.count * unit; // <= total, checked above
            }
            let decompressed;
            let (data, stride) = if h.encoding == PcdEncoding::Binary {
                let end = h.body.checked_add(total).filter(|&e| e <= bytes.len());
                let end =
                    end.ok_or_else(|| CloudError::truncated(F, h.body.saturating_add(total), bytes.len()))?;
                (&bytes[h.body..end], point_size)
            } else {
                decompressed = decompress(bytes, h.body, total)?;
                (&decompressed[..], 0)
            };
            let at = |s: Slot, i: usize| -> f32 {
                let size = h.fields[s.field].size;
                let o = if stride > 0 { i * stride + offsets[s.field] } else { offsets[s.field] + i * size };
                s.ty.read_f32(&data[o..o + size], false)
            };
            points.reserve_exact(h.points);
            if let Some(ns) = normals.as_mut() {
                ns.reserve_exact(h.points);
            }
            let [x, y, z] = layout.xyz;
            for i in 0..h.points {
                let p = Point3::new(at(x, i), at(y, i), at(z, i));
                let n = layout.normal.map(|[a, b, c]| Vector3::new(at(a, i), at(b, i), at(c, i)));
                first_bad.check(i, None, &p, n.as_ref());
                points.push(p);
                if let (Some(ns), Some(n)) = (normals.as_mut(), n) {
                    ns.push(n);
                }
            }
        }
    }
    let dropped = finite::apply(F, first_bad, opts.non_finite, false, &mut points, &mut normals)?;
    Ok((PointCloud { points, normals }, dropped))
}

/// The `binary_compressed` block: u32 compressed size, u32 uncompressed size, LZF data.
fn decompress(bytes: &[u8], body: usize, expected: usize) -> Result<Vec<u8>, CloudError> {
    let sizes = bytes
        .get(body..body.saturating_add(8))
        .ok_or_else(|| CloudError::truncated(F, body + 8, bytes.len()))?;
    let compressed = u32::from_le_bytes([sizes[0], sizes[1], sizes[2], sizes[3]]) as usize;
    let uncompressed = u32::from_le_bytes([sizes[4], sizes[5], sizes[6], sizes[7]]) as usize;
    if uncompressed != expected {
        let msg = format!("uncompressed size {uncompressed} but the fields need {expected} bytes");
        return Err(CloudError::corrupt(F, body + 4, msg));
    }
    let start = body + 8;
    let end = start.checked_add(compressed).filter(|&e| e <= bytes.len());
    let end = end.ok_or_else(|| CloudError::truncated(F, start.saturating_add(compressed), bytes.len()))?;
    lzf_block::decompress(&bytes[start..end], expected).map_err(|m| CloudError::corrupt(F, start, m))
}

fn read_ascii(
    bytes: &[u8],
    h: &Header,
    layout: &Layout,
    points: &mut Vec<Point3<f32>>,
    normals: &mut Option<Vec<Vector3<f32>>>,
    first_bad: &mut FirstBad,
) -> Result<(), CloudError> {
    // Token position of each field's first value on a line.
    let mut column = Vec::with_capacity(h.fields.len());
    let mut acc = 0usize;
    for f in &h.fields {
        column.push(acc);
        acc = acc.saturating_add(f.count);
    }
    let columns = acc;
    // Each value takes at least one digit and a separator: a COUNT beyond what the body could
    // hold is a corrupt header, refused before the line buffer is sized by it.
    let room = (bytes.len() - h.body) / 2 + 1;
    if columns > room {
        return Err(CloudError::header(
            F,
            h.body_line.saturating_sub(1),
            format!("FIELDS and COUNT declare {columns} values per point; the data holds at most {room}"),
        ));
    }
    points.reserve(h.points.min((bytes.len() - h.body) / 6));
    let mut values = vec![0f32; columns];
    let mut lines = Lines::new(bytes, h.body, h.body_line);
    while points.len() < h.points {
        let Some((no, raw)) = lines.next() else {
            return Err(CloudError::CountMismatch {
                format: F,
                what: "points".into(),
                expected: h.points as u64,
                got: points.len() as u64,
            });
        };
        if raw.trim_ascii().is_empty() {
            continue;
        }
        let mut n = 0;
        for t in utf8(F, no, raw)?.split_ascii_whitespace() {
            if n == columns {
                return Err(CloudError::parse(
                    F,
                    no,
                    format!("more than the {columns} values FIELDS declares"),
                ));
            }
            values[n] =
                t.parse().map_err(|_| CloudError::parse(F, no, format!("'{}' is not a number", clip(t))))?;
            n += 1;
        }
        if n < columns {
            return Err(CloudError::parse(F, no, format!("{n} values, FIELDS declares {columns}")));
        }
        let get = |s: Slot| values[column[s.field]];
        let [x, y, z] = layout.xyz;
        let p = Point3::new(get(x), get(y), get(z));
        let nv = layout.normal.map(|[a, b, c]| Vector3::new(get(a), get(b), get(c)));
        first_bad.check(points.len(), Some(no), &p, nv.as_ref());
        points.push(p);
        if let (Some(ns), Some(nv)) = (normals.as_mut(), nv) {
            ns.push(nv);
        }
    }
    for (no, raw) in lines {
        if !raw.trim_ascii().is_empty() {
            return Err(CloudError::parse(F, no, "more points than POINTS declares"));
        }
    }
    Ok(())
}

/// Writes an unorganized cloud (HEIGHT 1) of float x,y,z (and normal_x/y/z).
pub fn write<W: Write>(w: W, cloud: &PointCloud, encoding: PcdEncoding) -> io::Result<()> {
    check_normals(cloud.len(), cloud.normals.as_ref())?;
    let normals = cloud.normals.as_deref();
    let nf = if normals.is_some() { 6 } else { 3 };
    let mut w = buffered(w);
    let (fields, sizes, types, counts) = if normals.is_some() {
        ("x y z normal_x normal_y normal_z", "4 4 4 4 4 4", "F F F F F F", "1 1 1 1 1 1")
    } else {
        ("x y z", "4 4 4", "F F F", "1 1 1")
    };
    let n = cloud.len();
    let data = match encoding {
        PcdEncoding::Ascii => "ascii",
        PcdEncoding::Binary => "binary",
        PcdEncoding::BinaryCompressed => "binary_compressed",
    };
    write!(
        w,
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {sizes}\nTYPE {types}\n\
         COUNT {counts}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    )?;
    let value = |i: usize, k: usize| -> f32 {
        if k < 3 { cloud.points[i][k] } else { normals.map_or(0.0, |ns| ns[i][k - 3]) }
    };
    match encoding {
        PcdEncoding::Ascii => {
            for i in 0..n {
                let line: Vec<String> = (0..nf).map(|k| value(i, k).to_string()).collect();
                writeln!(w, "{}", line.join(" "))?;
            }
        }
        PcdEncoding::Binary => {
            for i in 0..n {
                for k in 0..nf {
                    w.write_all(&value(i, k).to_le_bytes())?;
                }
            }
        }
        PcdEncoding::BinaryCompressed => {
            // Field-major: all x, then all y, ...
            let mut soa = Vec::with_capacity(4 * nf * n);
            for k in 0..nf {
                for i in 0..n {
                    soa.extend_from_slice(&value(i, k).to_le_bytes());
                }
            }
            let block = lzf_block::compress(&soa);
            let too_big =
                |_| io::Error::new(io::ErrorKind::InvalidInput, "cloud too large for binary_compressed");
            w.write_all(&u32::try_from(block.len()).map_err(too_big)?.to_le_bytes())?;
            w.write_all(&u32::try_from(soa.len()).map_err(too_big)?.to_le_bytes())?;
            w.write_all(&block)?;
        }
    }
    finish(w)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::NonFinite;
    use crate::cloud::test_data::{V, bytes, cloud};

    fn opts() -> ReadOptions {
        ReadOptions::default()
    }

    /// A header with the given FIELDS/SIZE/TYPE/COUNT lines, size and DATA.
    fn header(fields: &str, size: &str, ty: &str, count: &str, w: usize, h: usize, data: &str) -> String {
        format!(
            "# .PCD v.7 - Point Cloud Data file format\nVERSION .7\nFIELDS {fields}\nSIZE {size}\nTYPE {ty}\n\
             COUNT {count}\nWIDTH {w}\nHEIGHT {h}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {}\nDATA {data}\n",
            w * h
        )
    }

    #[test]
    fn ascii_with_rgb_padding_intensity_and_normals() {
        let mut t = header(
            "x y z rgb _ normal_x normal_y normal_z curvature intensity",
            "4 4 4 4 1 4 4 4 4 2",
            "F F F F U F F F F U",
            "1 1 1 1 4 1 1 1 1 1",
            2,
            1,
            "ascii",
        );
        t += "1 2 3 4.2108e+06 0 0 0 0 0 0 1 0.01 300\n\n-1.5 0.25 1e-3 0 1 2 3 4 1 0 0 0 7\n";
        let c = read(t.as_bytes(), &opts()).unwrap();
        assert_eq!(c.points, vec![Point3::new(1.0, 2.0, 3.0), Point3::new(-1.5, 0.25, 1e-3)]);
        assert_eq!(c.normals, Some(vec![Vector3::z(), Vector3::x()]));
    }

    #[test]
    fn binary_with_doubles_padding_and_multi_count_fields() {
        let mut b = header("_ x y z hist label", "1 8 8 8 4 4", "U F F F F I", "3 1 1 1 3 1", 2, 1, "binary")
            .into_bytes();
        for i in 0..2 {
            b.extend_from_slice(&[9, 9, 9]);
            b.extend(bytes(&[V::F64(0.5 + i as f64), V::F64(-2.0), V::F64(1e-4)], false));
            b.extend(bytes(&[V::F32(1.0), V::F32(2.0), V::F32(3.0), V::I32(-1)], false));
        }
        let c = read(&b, &opts()).unwrap();
        assert_eq!(c.points, vec![Point3::new(0.5, -2.0, 1e-4), Point3::new(1.5, -2.0, 1e-4)]);
        assert_eq!(c.normals, None);
    }

    #[test]
    fn binary_compressed_is_field_major() {
        let n = 3;
        let mut soa = Vec::new();
        soa.extend(bytes(&[V::U8(1), V::U8(2), V::U8(3)], false)); // "flag" U1 for all points
        for axis in 0..3 {
            for i in 0..n {
                soa.extend_from_slice(&((axis * 10 + i) as f32).to_le_bytes());
            }
        }
        soa.extend(bytes(&[V::F32(0.5); 3], false)); // intensity
        let block = lzf_block::compress(&soa);
        let mut b =
            header("flag x y z intensity", "1 4 4 4 4", "U F F F F", "1 1 1 1 1", n, 1, "binary_compressed")
                .into_bytes();
        b.extend_from_slice(&(block.len() as u32).to_le_bytes());
        b.extend_from_slice(&(soa.len() as u32).to_le_bytes());
        b.extend_from_slice(&block);
        let c = read(&b, &opts()).unwrap();
        assert_eq!(
            c.points,
            vec![Point3::new(0.0, 10.0, 20.0), Point3::new(1.0, 11.0, 21.0), Point3::new(2.0, 12.0, 22.0)]
        );
    }

    #[test]
    fn organized_cloud_nans_follow_the_policy() {
        let mut t = header("x y z", "4 4 4", "F F F", "1 1 1", 2, 2, "ascii");
        t += "1 1 1\nnan nan nan\n2 2 2\nNaN NaN NaN\n";
        match read(t.as_bytes(), &opts()) {
            Err(e @ CloudError::NonFinite { index: 1, line: Some(13), .. }) => {
                assert!(e.to_string().contains("non_finite=drop"), "{e}");
            }
            other => panic!("{other:?}"),
        }
        let drop = ReadOptions { non_finite: NonFinite::Drop, ..opts() };
        let c = read(t.as_bytes(), &drop).unwrap();
        assert_eq!(c.points, vec![Point3::new(1.0, 1.0, 1.0), Point3::new(2.0, 2.0, 2.0)]);
        // The same in binary, with normals dropped alongside.
        let mut c = cloud(6, true);
        c.points[2].y = f32::NAN;
        c.normals.as_mut().unwrap()[4].x = f32::NAN;
        let mut buf = Vec::new();
        write(&mut buf, &c, PcdEncoding::Binary).unwrap();
        assert!(matches!(read(&buf, &opts()), Err(CloudError::NonFinite { index: 2, line: None, .. })));
        let back = read(&buf, &drop).unwrap();
        assert_eq!(back, c.select(&[0, 1, 3, 5]));
    }

    #[test]
    fn round_trips_every_encoding_with_and_without_normals() {
        for enc in [PcdEncoding::Ascii, PcdEncoding::Binary, PcdEncoding::BinaryCompressed] {
            for normals in [false, true] {
                for n in [1, 2, 500] {
                    let c = cloud(n, normals);
                    let mut buf = Vec::new();
                    write(&mut buf, &c, enc).unwrap();
                    assert_eq!(read(&buf, &opts()).unwrap(), c, "{enc:?} normals {normals} n {n}");
                }
            }
        }
        let mut buf = Vec::new();
        write(&mut buf, &PointCloud::default(), PcdEncoding::BinaryCompressed).unwrap();
        assert!(read(&buf, &opts()).unwrap().is_empty());
    }

    #[test]
    fn malformed_inputs_give_the_specific_error() {
        let xyz = |w: usize, h: usize, data: &str| header("x y z", "4 4 4", "F F F", "1 1 1", w, h, data);
        let points = bytes(&[V::F32(1.0); 6], false);
        let bin = |extra: &[u8]| {
            let mut b = xyz(2, 1, "binary").into_bytes();
            b.extend_from_slice(extra);
            b
        };
        let compressed = |csize: u32, usize_: u32, block: &[u8]| {
            let mut b = xyz(2, 1, "binary_compressed").into_bytes();
            b.extend_from_slice(&csize.to_le_bytes());
            b.extend_from_slice(&usize_.to_le_bytes());
            b.extend_from_slice(block);
            b
        };
        let block = lzf_block::compress(&points);
        let bl = block.len() as u32;
        type Check = fn(&CloudError) -> bool;
        let cases: Vec<(&str, Vec<u8>, Check)> = vec![
            ("no DATA", b"VERSION .7\nFIELDS x y z\n".to_vec(), |e| {
                matches!(e, CloudError::Header { line: 3, .. })
            }),
            // A COUNT no body could hold once sized a 444 GB line buffer (found by fuzzing).
            (
                "ascii COUNT beyond the body",
                format!(
                    "{}1 2 3\n",
                    header("x y z w", "4 4 4 4", "F F F F", "1 1 1 111111111111", 1, 1, "ascii")
                )
                .into_bytes(),
                |e| matches!(e, CloudError::Header { .. }) && e.to_string().contains("values per point"),
            ),
            ("unknown keyword", b"VERSION .7\nFIELD x y z\n".to_vec(), |e| {
                matches!(e, CloudError::Header { line: 2, .. })
            }),
            (
                "SIZE entries missing",
                header("x y z", "4 4", "F F F", "1 1 1", 1, 1, "ascii").into_bytes(),
                |e| matches!(e, CloudError::Header { line: 3, .. }),
            ),
            ("bad TYPE", header("x y z", "4 4 4", "F F Q", "1 1 1", 1, 1, "ascii").into_bytes(), |e| {
                matches!(e, CloudError::Header { line: 3, .. })
            }),
            (
                "SIZE not a number",
                header("x y z", "4 4 four", "F F F", "1 1 1", 1, 1, "ascii").into_bytes(),
                |e| matches!(e, CloudError::Header { line: 4, .. }),
            ),
            ("x with COUNT 2", header("x y z", "4 4 4", "F F F", "2 1 1", 1, 1, "ascii").into_bytes(), |e| {
                matches!(e, CloudError::Unsupported { .. })
            }),
            ("x as F2", header("x y z", "2 4 4", "F F F", "1 1 1", 1, 1, "ascii").into_bytes(), |e| {
                matches!(e, CloudError::Unsupported { .. })
            }),
            ("no z", header("x y", "4 4", "F F", "1 1", 1, 1, "ascii").into_bytes(), |e| {
                matches!(e, CloudError::Header { line: 3, .. })
            }),
            (
                "POINTS != WIDTH x HEIGHT",
                xyz(2, 1, "ascii").replace("POINTS 2", "POINTS 3").into_bytes(),
                |e| matches!(e, CloudError::CountMismatch { expected: 2, got: 3, .. }),
            ),
            ("unknown DATA", xyz(1, 1, "binary_lz4").into_bytes(), |e| {
                matches!(e, CloudError::Unsupported { .. })
            }),
            ("huge POINTS", xyz(1_000_000, 1_000_000, "binary").into_bytes(), |e| {
                matches!(e, CloudError::TooLarge { what: "points", count: 1_000_000_000_000, .. })
            }),
            (
                "WIDTH x HEIGHT overflows",
                xyz(1, 1, "binary")
                    .replace("WIDTH 1", "WIDTH 18446744073709551615")
                    .replace("HEIGHT 1", "HEIGHT 3")
                    .into_bytes(),
                |e| matches!(e, CloudError::Header { .. }),
            ),
            (
                "SIZE x COUNT overflows",
                header("x y z p", "4 4 4 4611686018427387904", "F F F U", "1 1 1 8", 1, 1, "binary")
                    .into_bytes(),
                |e| matches!(e, CloudError::Header { .. }),
            ),
            (
                "truncated binary",
                bin(&points[..23]),
                |e| matches!(e, CloudError::Truncated { expected_bytes, got_bytes, .. } if *expected_bytes == got_bytes + 1),
            ),
            ("compressed sizes missing", compressed(bl, 24, &[])[..xyz(2, 1, "").len() + 20].to_vec(), |e| {
                matches!(e, CloudError::Truncated { .. })
            }),
            ("uncompressed size lies", compressed(bl, 25, &block), |e| {
                matches!(e, CloudError::Corrupt { .. })
            }),
            ("compressed size lies", compressed(bl + 100, 24, &block), |e| {
                matches!(e, CloudError::Truncated { .. })
            }),
            ("compressed size too small", compressed(bl - 1, 24, &block), |e| {
                matches!(e, CloudError::Corrupt { .. })
            }),
            ("garbage LZF", compressed(3, 24, &[0xff, 0xff, 0xff]), |e| {
                matches!(e, CloudError::Corrupt { .. })
            }),
            ("too few ascii lines", (xyz(2, 1, "ascii") + "1 2 3\n").into_bytes(), |e| {
                matches!(e, CloudError::CountMismatch { expected: 2, got: 1, .. })
            }),
            ("bad ascii number", (xyz(2, 1, "ascii") + "1 2 3\n1 2 e\n").into_bytes(), |e| {
                matches!(e, CloudError::Parse { line: 13, .. })
            }),
            ("too few ascii values", (xyz(2, 1, "ascii") + "1 2\n1 2 3\n").into_bytes(), |e| {
                matches!(e, CloudError::Parse { line: 12, .. })
            }),
            ("too many ascii values", (xyz(2, 1, "ascii") + "1 2 3\n1 2 3 4\n").into_bytes(), |e| {
                matches!(e, CloudError::Parse { line: 13, .. })
            }),
            ("extra ascii line", (xyz(2, 1, "ascii") + "1 2 3\n1 2 3\n4 5 6\n").into_bytes(), |e| {
                matches!(e, CloudError::Parse { line: 14, .. })
            }),
            ("non-UTF-8 header", b"VERSION .7\nFIELDS x y \xff\n".to_vec(), |e| {
                matches!(e, CloudError::Header { line: 2, .. })
            }),
        ];
        for (name, input, check) in cases {
            match read(&input, &opts()) {
                Err(e) => assert!(check(&e), "{name}: unexpected error {e:?}"),
                Ok(c) => panic!("{name}: read {} points", c.len()),
            }
        }
    }
}
