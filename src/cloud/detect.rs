//! Telling formats apart by content. Uploads arrive with arbitrary or wrong names, so the
//! extension is only a tie-breaker: magic words and structure decide first.

use std::fmt;
use std::path::Path;

use super::{CloudError, stl, text};

/// The supported file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Format {
    Ply,
    Stl,
    Obj,
    Pcd,
    Xyz,
}

impl Format {
    /// The format a file name suggests (case-insensitive extension); `None` if it suggests none.
    pub fn from_path(path: &Path) -> Option<Format> {
        Self::from_extension(path.extension()?.to_str()?)
    }

    /// The format an extension or format name (`stl`, `PLY`, ...) names, `None` for others.
    pub fn from_extension(ext: &str) -> Option<Format> {
        match ext.to_ascii_lowercase().as_str() {
            "ply" => Some(Format::Ply),
            "stl" => Some(Format::Stl),
            "obj" => Some(Format::Obj),
            "pcd" => Some(Format::Pcd),
            "xyz" | "xyzn" | "txt" | "csv" | "asc" => Some(Format::Xyz),
            _ => None,
        }
    }

    /// The usual file extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            Format::Ply => "ply",
            Format::Stl => "stl",
            Format::Obj => "obj",
            Format::Pcd => "pcd",
            Format::Xyz => "xyz",
        }
    }
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Format::Ply => "PLY",
            Format::Stl => "STL",
            Format::Obj => "OBJ",
            Format::Pcd => "PCD",
            Format::Xyz => "XYZ",
        })
    }
}

/// How much of a text file is looked at to tell OBJ from XYZ.
const SNIFF_BYTES: usize = 64 * 1024;

/// Keywords that start a PCD header line.
const PCD_KEYS: [&str; 10] =
    ["VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA"];

/// Keywords that only OBJ lines start with.
const OBJ_KEYS: [&str; 14] =
    ["v", "vn", "vt", "vp", "f", "o", "g", "s", "l", "p", "usemtl", "mtllib", "cstype", "curv"];

/// The format of `bytes`, decided by content; `hint` is used only when the content matches no
/// signature (or is ambiguous, like a text file of comments only).
pub fn detect_format(bytes: &[u8], hint: Option<Format>) -> Result<Format, CloudError> {
    if bytes.is_empty() {
        return Err(CloudError::Empty { format: hint });
    }
    // The size rule first: a binary STL header may start with anything, "solid" included, and
    // no text file can satisfy it (bytes 80..84 of text give a count of ~10^9 triangles).
    if stl::binary_size_matches(bytes) {
        return Ok(Format::Stl);
    }
    if bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n") {
        return Ok(Format::Ply);
    }
    let sample = &bytes[..bytes.len().min(SNIFF_BYTES)];
    let sample = sample.strip_prefix(text::BOM).unwrap_or(sample);
    if looks_like_pcd(sample) {
        return Ok(Format::Pcd);
    }
    if sample.trim_ascii_start().starts_with(b"solid") {
        // Ascii STL, or a binary one with a "solid" header whose size is wrong: the STL reader
        // reports which. Nothing else starts with that word.
        return Ok(Format::Stl);
    }
    match sniff_text(sample, sample.len() < bytes.len()) {
        Sniff::Obj => Ok(Format::Obj),
        Sniff::Numbers => Ok(Format::Xyz),
        Sniff::Ambiguous => hint.ok_or(CloudError::UnknownFormat { hint }),
        Sniff::Binary => match hint {
            // A damaged file of a text format stays unknown; a binary one goes to its reader,
            // which names what is wrong (truncated STL, bad PLY magic, ...).
            Some(h) => Ok(h),
            None => Err(CloudError::UnknownFormat { hint }),
        },
    }
}

fn looks_like_pcd(sample: &[u8]) -> bool {
    if sample.starts_with(b"# .PCD") {
        return true;
    }
    for line in sample.split(|&b| b == b'\n') {
        let line = line.trim_ascii();
        if line.is_empty() || line.starts_with(b"#") {
            continue;
        }
        let key = line.split(|b| b.is_ascii_whitespace()).next().unwrap_or_default();
        return PCD_KEYS.iter().any(|k| k.as_bytes() == key);
    }
    false
}

enum Sniff {
    Obj,
    Numbers,
    /// Text, but nothing that tells: only comments or blank lines.
    Ambiguous,
    Binary,
}

/// OBJ if a line starts with an OBJ keyword; numbers if the first data line is three or more
/// numbers (a later bad line is then the XYZ reader's error to report, with its line).
fn sniff_text(sample: &[u8], cut: bool) -> Sniff {
    let mut lines: Vec<&[u8]> = sample.split(|&b| b == b'\n').collect();
    if cut {
        // The last line may be cut in the middle (even in a UTF-8 sequence).
        lines.pop();
    }
    let mut first = true;
    for line in lines {
        let line = line.trim_ascii();
        // Comments may be in any encoding (Latin-1 exporter names); only data must be UTF-8.
        if line.is_empty() || line.starts_with(b"#") {
            continue;
        }
        let Ok(line) = std::str::from_utf8(line) else { return Sniff::Binary };
        if line.chars().any(|c| c.is_control() && c != '\t' && c != '\r') {
            return Sniff::Binary;
        }
        let key = line.split_ascii_whitespace().next().unwrap_or_default();
        if OBJ_KEYS.contains(&key) {
            return Sniff::Obj;
        }
        if std::mem::take(&mut first) {
            let mut fields =
                line.split(|c: char| c.is_ascii_whitespace() || c == ',').filter(|t| !t.is_empty());
            let numeric = fields.clone().all(|t| t.parse::<f64>().is_ok());
            if numeric && fields.nth(2).is_some() {
                return Sniff::Numbers;
            }
        }
    }
    Sniff::Ambiguous
}

#[cfg(test)]
mod tests {
    use super::*;

    fn binary_stl(header: &[u8], triangles: u32) -> Vec<u8> {
        let mut b = vec![b' '; 80];
        b[..header.len()].copy_from_slice(header);
        b.extend_from_slice(&triangles.to_le_bytes());
        b.extend(std::iter::repeat_n(0u8, 50 * triangles as usize));
        b
    }

    #[test]
    fn extension_hints() {
        assert_eq!(Format::from_path(Path::new("a/b/Scene.PLY")), Some(Format::Ply));
        assert_eq!(Format::from_path(Path::new("m.stl")), Some(Format::Stl));
        assert_eq!(Format::from_path(Path::new("m.obj")), Some(Format::Obj));
        assert_eq!(Format::from_path(Path::new("c.pcd")), Some(Format::Pcd));
        assert_eq!(Format::from_path(Path::new("c.csv")), Some(Format::Xyz));
        assert_eq!(Format::from_path(Path::new("c.bin")), None);
        assert_eq!(Format::from_path(Path::new("noext")), None);
    }

    #[test]
    fn every_format_from_content_with_a_wrong_or_missing_hint() {
        let cases: Vec<(Vec<u8>, Format)> = vec![
            (b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n".to_vec(), Format::Ply),
            (b"ply\r\nformat ascii 1.0\r\n".to_vec(), Format::Ply),
            (b"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\n".to_vec(), Format::Pcd),
            (b"VERSION .7\nFIELDS x y z\n".to_vec(), Format::Pcd),
            (b"# a comment\nFIELDS x y z\n".to_vec(), Format::Pcd),
            (binary_stl(b"exported", 2), Format::Stl),
            (b"solid cube\n facet normal 0 0 1\n".to_vec(), Format::Stl),
            (b"  solid\nendsolid\n".to_vec(), Format::Stl),
            (b"# blender\nmtllib a.mtl\no Cube\nv 1 2 3\n".to_vec(), Format::Obj),
            (b"v 1 2 3\nv 1 2 4\nf 1 2 3\n".to_vec(), Format::Obj),
            (b"vn 0 0 1\n".to_vec(), Format::Obj),
            (b"# xyz\n1 2 3\n4.5 5 6\n".to_vec(), Format::Xyz),
            (b"1,2,3,0,0,1\r\n".to_vec(), Format::Xyz),
            (b"\xef\xbb\xbf1 2 3\n".to_vec(), Format::Xyz),
            (b"\xef\xbb\xbfv 1 2 3\n".to_vec(), Format::Obj),
            // A later bad line is the XYZ reader's to report.
            (b"1 2 3\n4 five 6\n".to_vec(), Format::Xyz),
        ];
        for (bytes, want) in cases {
            for hint in [None, Some(Format::Ply), Some(Format::Xyz), Some(Format::Obj), Some(Format::Stl)] {
                assert_eq!(
                    detect_format(&bytes, hint).unwrap(),
                    want,
                    "{:?} hint {hint:?}",
                    bytes_head(&bytes)
                );
            }
        }
    }

    fn bytes_head(b: &[u8]) -> String {
        String::from_utf8_lossy(&b[..b.len().min(40)]).into_owned()
    }

    #[test]
    fn binary_stl_with_solid_header_is_binary() {
        let b = binary_stl(b"solid this is binary", 3);
        assert_eq!(detect_format(&b, None).unwrap(), Format::Stl);
        assert_eq!(detect_format(&b, Some(Format::Obj)).unwrap(), Format::Stl);
        assert!(stl::binary_size_matches(&b));
    }

    #[test]
    fn hint_breaks_ties_only() {
        let comments = b"# nothing but a comment\n\n";
        assert_eq!(detect_format(comments, Some(Format::Obj)).unwrap(), Format::Obj);
        assert_eq!(detect_format(comments, Some(Format::Xyz)).unwrap(), Format::Xyz);
        assert!(matches!(detect_format(comments, None), Err(CloudError::UnknownFormat { hint: None })));
        // Unrecognisable binary goes to the hinted reader (which names the problem) ...
        let garbage = [0xffu8, 0xfe, 0x00, 0x17, 0x80];
        assert_eq!(detect_format(&garbage, Some(Format::Stl)).unwrap(), Format::Stl);
        // ... and without a hint it is unknown.
        assert!(matches!(detect_format(&garbage, None), Err(CloudError::UnknownFormat { .. })));
        assert!(matches!(detect_format(b"hello world", None), Err(CloudError::UnknownFormat { .. })));
        assert!(matches!(
            detect_format(b"", Some(Format::Ply)),
            Err(CloudError::Empty { format: Some(Format::Ply) })
        ));
    }

    #[test]
    fn long_obj_preamble_and_cut_sample() {
        let mut b = Vec::new();
        for i in 0..10_000 {
            b.extend_from_slice(format!("{}.5 {} {}\n", i, i + 1, i + 2).as_bytes());
        }
        assert!(b.len() > SNIFF_BYTES);
        assert_eq!(detect_format(&b, None).unwrap(), Format::Xyz);
    }
}
