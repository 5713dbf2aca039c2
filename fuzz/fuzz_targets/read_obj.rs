//! The OBJ reader on arbitrary bytes: `Ok` or a typed error, never a panic or a huge allocation.
#![no_main]

use focusreg::cloud::{Format, ReadOptions, read_format};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // Small limits: a header announcing more is refused before anything is allocated.
    let opts = ReadOptions { max_points: 1 << 20, max_faces: 1 << 20, ..ReadOptions::default() };
    let _ = read_format(data, Format::Obj, &opts);
});
