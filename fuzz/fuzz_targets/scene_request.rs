//! Scene request decoding as both APIs do it: packed float32 xyz or a scene file, validated
//! into a point cloud (finite, non-empty, within the point limit). The first byte picks the
//! encoding.
#![no_main]

use bytes::Bytes;
use focusreg::service::scene_input::SceneInput;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&enc, rest)) = data.split_first() else { return };
    let body = Bytes::copy_from_slice(rest);
    let input = if enc % 2 == 0 { SceneInput::XyzF32(body) } else { SceneInput::File(body) };
    if let Ok(cloud) = input.decode(100_000) {
        assert!(!cloud.is_empty() && cloud.len() <= 100_000);
    }
});
