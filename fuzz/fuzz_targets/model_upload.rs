//! Model upload decoding (size limit, format detection, parsing within the vertex and face
//! limits), the part of an upload before anything is stored. The first byte picks the
//! `format` hint an upload may carry.
#![no_main]

use focusreg::cloud::Format;
use focusreg::service::registry::{RegistryLimits, decode_upload};
use libfuzzer_sys::fuzz_target;

const HINTS: [Option<Format>; 6] =
    [None, Some(Format::Ply), Some(Format::Stl), Some(Format::Obj), Some(Format::Pcd), Some(Format::Xyz)];

fuzz_target!(|data: &[u8]| {
    let Some((&h, rest)) = data.split_first() else { return };
    let limits = RegistryLimits {
        max_models: 1,
        max_upload_bytes: 1 << 20,
        max_vertices: 100_000,
        max_faces: 100_000,
    };
    let _ = decode_upload(rest, HINTS[h as usize % HINTS.len()], &limits);
});
