//! Scene request decoding as both APIs do it: packed float32 xyz or a scene file, validated
//! into a point cloud (finite, non-empty, within the point limit), with non-finite points
//! rejected or dropped. The first byte picks the encoding (bit 0) and the non-finite policy
//! (bit 1).
#![no_main]

use bytes::Bytes;
use focusreg::cloud::NonFinite;
use focusreg::service::scene_input::SceneInput;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&enc, rest)) = data.split_first() else { return };
    let body = Bytes::copy_from_slice(rest);
    let input = if enc % 2 == 0 { SceneInput::XyzF32(body) } else { SceneInput::File(body) };
    let policy = if enc & 2 == 0 { NonFinite::Reject } else { NonFinite::Drop };
    if let Ok(scene) = input.decode(100_000, policy) {
        let cloud = &scene.cloud;
        assert!(!cloud.is_empty() && cloud.len() <= 100_000);
        assert!(cloud.points.iter().all(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite()));
        if policy == NonFinite::Reject {
            assert_eq!(scene.dropped_points, 0);
        }
    }
});
