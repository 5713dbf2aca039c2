//! Every file of the fuzz seed corpora (`fuzz/corpus/<target>/`, plus any crash input kept in
//! `fuzz/regressions/`) through every reader, the format sniffer, scene request decoding and
//! model upload decoding, in a plain `cargo test`: a reader that panics on a known input is
//! caught even where libFuzzer is not run. Files are tried whole and without their first
//! byte (the targets that take a selector byte).

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use bytes::Bytes;
use focusreg::cloud::{
    DepthCamera, DepthEncoding, Format, Intrinsics, ReadOptions, detect_format, read_bytes, read_format,
};
use focusreg::service::registry::{RegistryLimits, decode_upload};
use focusreg::service::scene_input::SceneInput;

const FORMATS: [Format; 5] = [Format::Ply, Format::Stl, Format::Obj, Format::Pcd, Format::Xyz];

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else { return out };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(files(&p));
        } else {
            out.push(p);
        }
    }
    out.sort();
    out
}

/// Runs every decoder on `data`; the names of those that panicked.
fn panics(data: &[u8]) -> Vec<String> {
    let opts = ReadOptions { max_points: 1 << 20, max_faces: 1 << 20, ..ReadOptions::default() };
    let limits = RegistryLimits {
        max_models: 1,
        max_upload_bytes: 1 << 20,
        max_vertices: 100_000,
        max_faces: 100_000,
    };
    let mut failed = Vec::new();
    let mut check = |name: String, f: &mut dyn FnMut()| {
        if catch_unwind(AssertUnwindSafe(f)).is_err() {
            failed.push(name);
        }
    };
    for format in FORMATS {
        check(format!("read_format {format:?}"), &mut || drop(read_format(data, format, &opts)));
        check(format!("read_bytes hint {format:?}"), &mut || drop(read_bytes(data, Some(format), &opts)));
        check(format!("decode_upload hint {format:?}"), &mut || {
            drop(decode_upload(data, Some(format), &limits))
        });
    }
    check("detect_format".into(), &mut || drop(detect_format(data, None)));
    check("read_bytes".into(), &mut || drop(read_bytes(data, None, &opts)));
    check("decode_upload".into(), &mut || drop(decode_upload(data, None, &limits)));
    let body = Bytes::copy_from_slice(data);
    check("scene xyz-f32".into(), &mut || {
        drop(SceneInput::XyzF32(body.clone()).decode(100_000, focusreg::cloud::NonFinite::Drop))
    });
    check("scene file".into(), &mut || {
        drop(SceneInput::File(body.clone()).decode(100_000, focusreg::cloud::NonFinite::Drop))
    });
    let camera = DepthCamera {
        intrinsics: Intrinsics { fx: 500.0, fy: 500.0, cx: 16.0, cy: 12.0 },
        depth_scale: 1e-3,
    };
    for encoding in [DepthEncoding::Png16, DepthEncoding::F32 { width: 8, height: (data.len() / 32) as u32 }]
    {
        check(format!("scene depth {encoding:?}"), &mut || {
            let input = SceneInput::Depth { bytes: body.clone(), encoding, camera };
            drop(input.decode(100_000, focusreg::cloud::NonFinite::Drop))
        });
    }
    failed
}

#[test]
fn every_corpus_file_through_every_decoder_without_a_panic() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let targets = [
        "read_ply",
        "read_stl",
        "read_obj",
        "read_pcd",
        "read_xyz",
        "read_any",
        "scene_request",
        "model_upload",
    ];
    let mut all = Vec::new();
    for t in targets {
        let f = files(&root.join("corpus").join(t));
        assert!(f.len() >= 3, "the seed corpus of {t} has {} files", f.len());
        all.extend(f);
    }
    all.extend(files(&root.join("regressions")));
    // Quiet the default hook: a panic is reported below with its file and decoder.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut failures = Vec::new();
    for path in &all {
        let data = std::fs::read(path).unwrap();
        for (what, bytes) in [("whole", &data[..]), ("without the first byte", data.get(1..).unwrap_or(&[]))]
        {
            for decoder in panics(bytes) {
                failures.push(format!("{} ({what}): {decoder} panicked", path.display()));
            }
        }
    }
    std::panic::set_hook(hook);
    assert!(failures.is_empty(), "{} panics:\n{}", failures.len(), failures.join("\n"));
    eprintln!("{} corpus files through every decoder, no panic", all.len());
}

/// The valid seeds really are valid: the corpus exercises the readers' success paths too.
#[test]
fn the_valid_seeds_read() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus");
    let opts = ReadOptions::default();
    for (target, format, valid) in [
        ("read_ply", Format::Ply, 3),
        ("read_stl", Format::Stl, 2),
        ("read_obj", Format::Obj, 1),
        ("read_pcd", Format::Pcd, 2),
        ("read_xyz", Format::Xyz, 1),
    ] {
        for i in 0..valid {
            let data = std::fs::read(root.join(target).join(format!("seed-{i:02}"))).unwrap();
            let shape =
                read_format(&data, format, &opts).unwrap_or_else(|e| panic!("{target} seed {i}: {e}"));
            assert!(shape.num_points() >= 4, "{target} seed {i}");
        }
    }
}
