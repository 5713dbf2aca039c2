//! Scene request decoding as both APIs do it: packed float32 xyz, a scene file, a 16-bit depth
//! PNG or raw float32 depths, validated into a point cloud (finite, non-empty, within the point
//! limit), with non-finite points rejected or dropped. The first byte picks the encoding (bits
//! 0-1: xyz, file, depth PNG, depth f32), the non-finite policy (bit 2) and, for raw depths,
//! the image width (bits 3-7, plus one); the height is what the bytes hold.
#![no_main]

use bytes::Bytes;
use focusreg::cloud::{DepthCamera, DepthEncoding, Intrinsics, NonFinite};
use focusreg::service::scene_input::SceneInput;
use libfuzzer_sys::fuzz_target;

const LIMIT: usize = 100_000;

fuzz_target!(|data: &[u8]| {
    let Some((&enc, rest)) = data.split_first() else { return };
    let body = Bytes::copy_from_slice(rest);
    let camera = DepthCamera {
        intrinsics: Intrinsics { fx: 500.0, fy: 500.0, cx: 16.0, cy: 12.0 },
        depth_scale: 0.001,
    };
    let width = (enc >> 3) as u32 + 1;
    let input = match enc % 4 {
        0 => SceneInput::XyzF32(body),
        1 => SceneInput::File(body),
        2 => SceneInput::Depth { bytes: body, encoding: DepthEncoding::Png16, camera },
        _ => {
            let height = (rest.len() / 4) as u32 / width;
            SceneInput::Depth { bytes: body, encoding: DepthEncoding::F32 { width, height }, camera }
        }
    };
    let policy = if enc & 4 == 0 { NonFinite::Reject } else { NonFinite::Drop };
    if let Ok(scene) = input.decode(LIMIT, policy) {
        let cloud = &scene.cloud;
        assert!(!cloud.is_empty() && cloud.len() <= LIMIT);
        assert!(cloud.points.iter().all(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite()));
        if policy == NonFinite::Reject {
            assert_eq!(scene.dropped_points, 0);
        }
    }
});
