//! Format sniffing plus whichever reader it picks, with and without an extension hint.
#![no_main]

use focusreg::cloud::{Format, ReadOptions, detect_format, read_bytes};
use libfuzzer_sys::fuzz_target;

const HINTS: [Option<Format>; 6] =
    [None, Some(Format::Ply), Some(Format::Stl), Some(Format::Obj), Some(Format::Pcd), Some(Format::Xyz)];

fuzz_target!(|data: &[u8]| {
    let Some((&h, rest)) = data.split_first() else { return };
    let hint = HINTS[h as usize % HINTS.len()];
    let opts = ReadOptions { max_points: 1 << 20, max_faces: 1 << 20, ..ReadOptions::default() };
    let _ = detect_format(rest, hint);
    let _ = read_bytes(rest, hint, &opts);
});
