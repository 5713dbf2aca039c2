//! The one error type of every reader: each variant names one kind of problem, so callers (and
//! tests) can tell a truncated upload from a bad header or a NaN without parsing messages.

use super::Format;

/// Why a file could not be read. Text formats carry the 1-based line of the problem.
#[derive(Debug, thiserror::Error)]
pub enum CloudError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: no points", empty_what(format))]
    Empty { format: Option<Format> },
    #[error("unknown file format: the content is not PLY, PCD, STL, OBJ or XYZ{}", hint_note(hint))]
    UnknownFormat { hint: Option<Format> },
    #[error("{format} header, line {line}: {message}")]
    Header { format: Format, line: usize, message: String },
    /// A header beyond [`HeaderCaps`](super::text::HeaderCaps): no real file comes near them.
    #[error("{format} header: more than {limit} {what}; not a file any point cloud tool writes")]
    HeaderLimit { format: Format, what: &'static str, limit: usize },
    #[error("{format}, line {line}: {message}")]
    Parse { format: Format, line: usize, message: String },
    /// Binary data that is present but inconsistent (a lying size, a bad list length, LZF
    /// data that does not decompress); `offset` is the byte offset in the file.
    #[error("{format}: corrupt data at byte {offset}: {message}")]
    Corrupt { format: Format, offset: usize, message: String },
    #[error("{format}: truncated: expected at least {expected_bytes} bytes, the file has {got_bytes}")]
    Truncated { format: Format, expected_bytes: u64, got_bytes: u64 },
    #[error("{format}: the file declares {expected} {what} but holds {got}")]
    CountMismatch { format: Format, what: String, expected: u64, got: u64 },
    #[error(
        "{format}: point {index}{} has a NaN or infinite coordinate (organised clouds from depth \
         cameras and PCL mark missing pixels this way: register with non_finite=drop to drop such \
         points; a mesh cannot drop vertices)",
        line.map(|l| format!(" (line {l})")).unwrap_or_default()
    )]
    NonFinite { format: Format, index: usize, line: Option<usize> },
    #[error("{count} {what} exceed the limit of {limit} (ReadOptions.max_points / max_faces)")]
    TooLarge { what: &'static str, count: u64, limit: usize },
    #[error(
        "{format}: face {face}{} refers to vertex {index}, but there are {num_vertices} vertices",
        line.map(|l| format!(" (line {l})")).unwrap_or_default()
    )]
    BadFaceIndex { format: Format, face: usize, index: i64, num_vertices: usize, line: Option<usize> },
    #[error("{format}: unsupported: {what}")]
    Unsupported { format: Format, what: String },
    #[error("{path}: holds a point cloud, not a mesh (no faces)")]
    NotAMesh { path: String },
    /// A depth image that cannot be decoded or back-projected.
    #[error("depth image: {0}")]
    DepthImage(String),
}

fn empty_what(format: &Option<Format>) -> String {
    format.map_or_else(|| "empty file".to_string(), |f| format!("empty {f} file"))
}

fn hint_note(hint: &Option<Format>) -> String {
    hint.map(|h| format!(" (the file name suggests {h})")).unwrap_or_default()
}

impl CloudError {
    /// The common "text that does not parse" error.
    pub(crate) fn parse(format: Format, line: usize, message: impl Into<String>) -> Self {
        CloudError::Parse { format, line, message: message.into() }
    }

    pub(crate) fn header(format: Format, line: usize, message: impl Into<String>) -> Self {
        CloudError::Header { format, line, message: message.into() }
    }

    pub(crate) fn corrupt(format: Format, offset: usize, message: impl Into<String>) -> Self {
        CloudError::Corrupt { format, offset, message: message.into() }
    }

    pub(crate) fn truncated(format: Format, expected_bytes: usize, got_bytes: usize) -> Self {
        CloudError::Truncated { format, expected_bytes: expected_bytes as u64, got_bytes: got_bytes as u64 }
    }
}
