//! Line splitting and number parsing shared by the text formats and the text headers of PLY and
//! PCD, so that every one of them reports the same 1-based line numbers.

use std::str::FromStr;

use super::{CloudError, Format};

/// The UTF-8 byte order mark.
pub(crate) const BOM: &[u8] = b"\xef\xbb\xbf";

/// Lines of a byte buffer (LF or CRLF endings), numbered from a given line, with the byte
/// offset just past the line (where a binary body would start).
pub(crate) struct Lines<'a> {
    bytes: &'a [u8],
    pos: usize,
    next_no: usize,
}

impl<'a> Lines<'a> {
    /// Lines of `bytes[start..]`, the first numbered `first_no`. A UTF-8 byte order mark at
    /// the start of the file (Windows editors write one) is skipped.
    pub(crate) fn new(bytes: &'a [u8], start: usize, first_no: usize) -> Self {
        let start = if start == 0 && bytes.starts_with(BOM) { BOM.len() } else { start };
        Self { bytes, pos: start.min(bytes.len()), next_no: first_no }
    }

    /// Byte offset of the next line.
    pub(crate) fn offset(&self) -> usize {
        self.pos
    }

    /// Number the next line will have (one past the last line returned).
    pub(crate) fn next_no(&self) -> usize {
        self.next_no
    }
}

impl<'a> Iterator for Lines<'a> {
    /// (1-based line number, the line without its ending).
    type Item = (usize, &'a [u8]);

    fn next(&mut self) -> Option<Self::Item> {
        if self.pos >= self.bytes.len() {
            return None;
        }
        let rest = &self.bytes[self.pos..];
        let (line, used) = match memchr_newline(rest) {
            Some(i) => (&rest[..i], i + 1),
            None => (rest, rest.len()),
        };
        self.pos += used;
        let no = self.next_no;
        self.next_no += 1;
        Some((no, line.strip_suffix(b"\r").unwrap_or(line)))
    }
}

fn memchr_newline(b: &[u8]) -> Option<usize> {
    b.iter().position(|&c| c == b'\n')
}

/// A line as text; non-UTF-8 bytes are a parse error at that line.
pub(crate) fn utf8(format: Format, line_no: usize, line: &[u8]) -> Result<&str, CloudError> {
    std::str::from_utf8(line).map_err(|_| CloudError::parse(format, line_no, "not UTF-8 text"))
}

/// Parses one token, naming it in the error.
pub(crate) fn number<T: FromStr>(format: Format, line_no: usize, token: &str) -> Result<T, CloudError> {
    token
        .parse::<T>()
        .map_err(|_| CloudError::parse(format, line_no, format!("'{}' is not a number", clip(token))))
}

/// Bounds on the text headers of PLY and PCD. Real headers are a few hundred bytes with a
/// handful of elements and properties (PCL, Open3D, CloudCompare, MeshLab write under 4 KiB);
/// these caps are far above that and keep a hostile header from costing more than a
/// millisecond of parsing.
#[derive(Debug, Clone, Copy)]
pub(crate) struct HeaderCaps {
    pub bytes: usize,
    pub elements: usize,
    /// Properties (PLY) or fields (PCD), over the whole header.
    pub properties: usize,
}

impl Default for HeaderCaps {
    fn default() -> Self {
        Self { bytes: 64 * 1024, elements: 64, properties: 1024 }
    }
}

impl HeaderCaps {
    /// The header has reached byte `offset` without ending.
    pub(crate) fn check_bytes(&self, format: Format, offset: usize) -> Result<(), CloudError> {
        cap(format, "bytes", offset, self.bytes)
    }

    pub(crate) fn check_elements(&self, format: Format, n: usize) -> Result<(), CloudError> {
        cap(format, "elements", n, self.elements)
    }

    pub(crate) fn check_properties(&self, format: Format, n: usize) -> Result<(), CloudError> {
        cap(format, "properties", n, self.properties)
    }
}

fn cap(format: Format, what: &'static str, n: usize, limit: usize) -> Result<(), CloudError> {
    if n > limit { Err(CloudError::HeaderLimit { format, what, limit }) } else { Ok(()) }
}

/// A token shortened for messages (garbage lines can be megabytes long).
pub(crate) fn clip(token: &str) -> String {
    if token.chars().count() <= 40 {
        token.to_string()
    } else {
        token.chars().take(40).collect::<String>() + "..."
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_number_from_the_given_line_and_strip_crlf() {
        let b = b"a\r\nb\n\nc";
        let v: Vec<_> = Lines::new(b, 0, 1).collect();
        assert_eq!(v, vec![(1, &b"a"[..]), (2, &b"b"[..]), (3, &b""[..]), (4, &b"c"[..])]);
        let mut l = Lines::new(b, 3, 2);
        assert_eq!(l.next(), Some((2, &b"b"[..])));
        assert_eq!(l.offset(), 5);
        assert_eq!(l.next_no(), 3);
        let v: Vec<_> = Lines::new(b"\xef\xbb\xbf1 2 3\n", 0, 1).collect();
        assert_eq!(v, vec![(1, &b"1 2 3"[..])]);
    }

    #[test]
    fn number_errors_name_the_line_and_token() {
        assert_eq!(number::<f32>(Format::Xyz, 1, "1.5").unwrap(), 1.5);
        match number::<f32>(Format::Xyz, 7, "1.5x") {
            Err(CloudError::Parse { line: 7, message, .. }) => assert!(message.contains("1.5x")),
            other => panic!("{other:?}"),
        }
        assert!(clip(&"x".repeat(100)).len() < 50);
    }

    #[test]
    fn non_utf8_is_a_parse_error() {
        assert!(matches!(utf8(Format::Obj, 3, &[0xff, 0x20]), Err(CloudError::Parse { line: 3, .. })));
    }
}
