//! XYZ: the plainest exchange format, one point per line as numbers separated by whitespace or
//! commas, `#` comments. Three columns are x y z; six are x y z nx ny nz only if every last
//! triple is a unit vector (colours are not); more columns keep x y z and ignore the rest.

use std::io::{self, Write};

use nalgebra::{Point3, Vector3};

use super::finite::{self, FirstBad};
use super::text::{Lines, number, utf8};
use super::write_util::{buffered, check_normals, finish};
use super::{CloudError, Format, PointCloud, ReadOptions};

const F: Format = Format::Xyz;

/// How far from 1 a normal's length may be (text rounding of unit vectors).
const UNIT_TOLERANCE: f32 = 1e-3;

/// Reads an XYZ file.
pub(crate) fn read(bytes: &[u8], opts: &ReadOptions) -> Result<PointCloud, CloudError> {
    let mut points = Vec::new();
    let mut normals = Vec::new();
    let mut all_unit = true;
    let mut columns: Option<(usize, usize)> = None; // (count, line it was set on)
    let mut first_bad = FirstBad::default();
    for (no, raw) in Lines::new(bytes, 0, 1) {
        let data = match raw.iter().position(|&b| b == b'#') {
            Some(i) => &raw[..i],
            None => raw,
        };
        if data.trim_ascii().is_empty() {
            continue;
        }
        let line = utf8(F, no, data)?;
        let mut v = [0f32; 6];
        let mut n = 0;
        for t in line.split(|c: char| c.is_ascii_whitespace() || c == ',').filter(|t| !t.is_empty()) {
            let x: f32 = number(F, no, t)?;
            if n < 6 {
                v[n] = x;
            }
            n += 1;
        }
        match columns {
            None if n < 3 => {
                return Err(CloudError::parse(F, no, format!("{n} columns, at least 3 (x y z) needed")));
            }
            None => columns = Some((n, no)),
            Some((c, first)) if c != n => {
                let msg = format!("{n} columns, but line {first} has {c}");
                return Err(CloudError::parse(F, no, msg));
            }
            Some(_) => {}
        }
        if points.len() >= opts.max_points {
            let count = points.len() as u64 + 1;
            return Err(CloudError::TooLarge { what: "points", count, limit: opts.max_points });
        }
        let p = Point3::new(v[0], v[1], v[2]);
        first_bad.check(points.len(), Some(no), &p, None);
        points.push(p);
        if n == 6 && all_unit {
            let nv = Vector3::new(v[3], v[4], v[5]);
            all_unit = (nv.norm() - 1.0).abs() <= UNIT_TOLERANCE;
            normals.push(nv);
        }
    }
    let mut normals = (columns.map(|c| c.0) == Some(6) && all_unit).then_some(normals);
    finite::apply(F, first_bad, opts.non_finite, false, &mut points, &mut normals)?;
    Ok(PointCloud { points, normals })
}

/// Writes `x y z` (or `x y z nx ny nz`) lines; values are printed to round-trip exactly.
pub fn write<W: Write>(w: W, cloud: &PointCloud) -> io::Result<()> {
    check_normals(cloud.len(), cloud.normals.as_ref())?;
    let mut w = buffered(w);
    for (i, p) in cloud.points.iter().enumerate() {
        match &cloud.normals {
            Some(ns) => {
                let n = ns[i];
                writeln!(w, "{} {} {} {} {} {}", p.x, p.y, p.z, n.x, n.y, n.z)?
            }
            None => writeln!(w, "{} {} {}", p.x, p.y, p.z)?,
        }
    }
    finish(w)
}
