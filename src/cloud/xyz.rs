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

#[cfg(test)]
pub(crate) fn read(bytes: &[u8], opts: &ReadOptions) -> Result<PointCloud, CloudError> {
    read_counted(bytes, opts).map(|(c, _)| c)
}

/// Reads an XYZ file.
pub(crate) fn read_counted(bytes: &[u8], opts: &ReadOptions) -> Result<(PointCloud, usize), CloudError> {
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
    let dropped = finite::apply(F, first_bad, opts.non_finite, false, &mut points, &mut normals)?;
    Ok((PointCloud { points, normals }, dropped))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::NonFinite;
    use crate::cloud::test_data::cloud;

    fn opts() -> ReadOptions {
        ReadOptions::default()
    }

    #[test]
    fn whitespace_commas_comments_and_column_counts() {
        let c = read(b"# header\n1 2 3\n\n4,5,6 # trailing\r\n 7\t8  9\n", &opts()).unwrap();
        assert_eq!(c.points.len(), 3);
        assert_eq!(c.points[1], Point3::new(4.0, 5.0, 6.0));
        assert_eq!(c.normals, None);
        // Six columns with unit last triples: normals.
        let c = read(b"1 2 3 0 0 1\n4 5 6 0.6 0.8 0\n", &opts()).unwrap();
        assert_eq!(c.normals, Some(vec![Vector3::z(), Vector3::new(0.6, 0.8, 0.0)]));
        // Six columns of colour: ignored.
        let c = read(b"1 2 3 0 0 1\n4 5 6 255 128 0\n", &opts()).unwrap();
        assert_eq!(c.normals, None);
        assert_eq!(c.points.len(), 2);
        // Four or seven columns keep xyz.
        let c = read(b"1 2 3 0.5\n4 5 6 0.25\n", &opts()).unwrap();
        assert_eq!(c.points, vec![Point3::new(1.0, 2.0, 3.0), Point3::new(4.0, 5.0, 6.0)]);
        let c = read(b"1,2,3,0,0,1,9\n", &opts()).unwrap();
        assert_eq!(c.normals, None);
        // A byte order mark from a Windows editor is skipped.
        assert_eq!(read(b"\xef\xbb\xbf1 2 3\n", &opts()).unwrap().len(), 1);
    }

    #[test]
    fn round_trips_with_and_without_normals() {
        for normals in [false, true] {
            let c = cloud(300, normals);
            let mut buf = Vec::new();
            write(&mut buf, &c).unwrap();
            assert_eq!(read(&buf, &opts()).unwrap(), c, "normals {normals}");
        }
    }

    #[test]
    fn non_finite_policy() {
        let text = b"1 2 3\n# nan\ninf 0 0\n";
        assert!(matches!(read(text, &opts()), Err(CloudError::NonFinite { index: 1, line: Some(3), .. })));
        let drop = ReadOptions { non_finite: NonFinite::Drop, ..opts() };
        assert_eq!(read(text, &drop).unwrap().len(), 1);
    }

    #[test]
    fn malformed_inputs_give_the_specific_error() {
        type Check = fn(&CloudError) -> bool;
        let cases: Vec<(&str, &[u8], ReadOptions, Check)> = vec![
            ("two columns", b"# c\n1 2\n", opts(), |e| matches!(e, CloudError::Parse { line: 2, .. })),
            (
                "inconsistent columns",
                b"1 2 3\n4 5 6\n7 8 9 10\n",
                opts(),
                |e| matches!(e, CloudError::Parse { line: 3, message, .. } if message.contains("line 1")),
            ),
            (
                "bad number",
                b"1 2 3\n4 five 6\n",
                opts(),
                |e| matches!(e, CloudError::Parse { line: 2, message, .. } if message.contains("five")),
            ),
            ("non-UTF-8", b"1 2 3\n4 \xff 6\n", opts(), |e| matches!(e, CloudError::Parse { line: 2, .. })),
            ("too many points", b"1 2 3\n4 5 6\n", ReadOptions { max_points: 1, ..opts() }, |e| {
                matches!(e, CloudError::TooLarge { what: "points", count: 2, limit: 1 })
            }),
        ];
        for (name, input, o, check) in cases {
            match read(input, &o) {
                Err(e) => assert!(check(&e), "{name}: unexpected error {e:?}"),
                Ok(c) => panic!("{name}: read {} points", c.len()),
            }
        }
        assert!(read(b"# only comments\n", &opts()).unwrap().is_empty());
    }
}
