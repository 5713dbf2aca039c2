//! Random mutations and truncations of valid files of every format and encoding: readers must
//! return `Ok` or `Err`, never panic, loop or allocate wildly. Deterministic seed, fast.

use std::panic::{AssertUnwindSafe, catch_unwind};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::test_data::{cloud, cube};
use super::{Format, PcdEncoding, PlyEncoding, ReadOptions, StlEncoding, read_bytes, write};

/// One valid file per format/encoding/content kind, with the format it is.
fn corpus() -> Vec<(String, Format, Vec<u8>)> {
    let mut out = Vec::new();
    let c = cloud(12, false);
    let cn = cloud(12, true);
    let m = cube(true);
    for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian, PlyEncoding::BinaryBigEndian] {
        let mut b = Vec::new();
        write::ply_cloud(&mut b, &cn, enc).unwrap();
        out.push((format!("ply cloud {enc:?}"), Format::Ply, b));
        let mut b = Vec::new();
        write::ply_mesh(&mut b, &m, enc).unwrap();
        out.push((format!("ply mesh {enc:?}"), Format::Ply, b));
    }
    for enc in [StlEncoding::Binary, StlEncoding::Ascii] {
        let mut b = Vec::new();
        write::stl(&mut b, &m, enc).unwrap();
        out.push((format!("stl {enc:?}"), Format::Stl, b));
    }
    let mut b = Vec::new();
    write::obj(&mut b, &m).unwrap();
    out.push(("obj mesh".into(), Format::Obj, b));
    let mut b = Vec::new();
    write::obj(&mut b, &cn).unwrap();
    out.push(("obj cloud".into(), Format::Obj, b));
    for enc in [PcdEncoding::Ascii, PcdEncoding::Binary, PcdEncoding::BinaryCompressed] {
        for (name, cl) in [("plain", &c), ("normals", &cn)] {
            let mut b = Vec::new();
            write::pcd(&mut b, cl, enc).unwrap();
            out.push((format!("pcd {name} {enc:?}"), Format::Pcd, b));
        }
    }
    let mut b = Vec::new();
    write::xyz(&mut b, &cn).unwrap();
    out.push(("xyz".into(), Format::Xyz, b));
    out
}

/// Values that make header counts and sizes lie in interesting ways.
const NASTY: [&[u8]; 10] =
    [b"0", b"-1", b"4294967295", b"18446744073709551615", b"99999999999", b"nan", b" ", b"\n", b"\xff", b"3"];

fn mutate(rng: &mut ChaCha8Rng, input: &[u8]) -> Vec<u8> {
    let mut b = input.to_vec();
    for _ in 0..rng.random_range(1..=3) {
        if b.is_empty() {
            break;
        }
        let at = rng.random_range(0..b.len());
        match rng.random_range(0..7) {
            0 => b.truncate(at),
            1 => b[at] ^= 1 << rng.random_range(0..8),
            2 => b[at] = rng.random(),
            3 => {
                // Overwrite a 4-byte binary count/size with an extreme value.
                let v: u32 =
                    [0, 1, 0x7fff_ffff, 0xffff_ffff, 0x8000_0000, rng.random()][rng.random_range(0..6)];
                for (k, x) in v.to_le_bytes().iter().enumerate() {
                    if let Some(slot) = b.get_mut(at + k) {
                        *slot = *x;
                    }
                }
            }
            4 => {
                let nasty = NASTY[rng.random_range(0..NASTY.len())];
                let end = (at + rng.random_range(0..4)).min(b.len());
                b.splice(at..end, nasty.iter().copied());
            }
            5 => {
                let end = (at + rng.random_range(1..64)).min(b.len());
                b.drain(at..end);
            }
            _ => {
                let end = (at + rng.random_range(1..64)).min(b.len());
                let chunk = b[at..end].to_vec();
                b.splice(at..at, chunk);
            }
        }
    }
    b
}

#[test]
fn mutated_and_truncated_files_never_panic() {
    let corpus = corpus();
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_c10d);
    // Small limits keep a lying-but-accepted header from costing time.
    let opts = ReadOptions { max_points: 100_000, max_faces: 100_000, ..ReadOptions::default() };
    let mut outcomes = [0usize; 2];
    for (name, format, valid) in &corpus {
        assert!(read_bytes(valid, None, &opts).is_ok(), "{name}: the unmutated file must read");
        for case in 0..150 {
            let input = mutate(&mut rng, valid);
            for hint in [Some(*format), None] {
                let r = catch_unwind(AssertUnwindSafe(|| read_bytes(&input, hint, &opts)));
                match r {
                    Ok(r) => outcomes[r.is_ok() as usize] += 1,
                    Err(_) => panic!(
                        "{name}, case {case}, hint {hint:?}: reader panicked on {:?}",
                        String::from_utf8_lossy(&input[..input.len().min(300)])
                    ),
                }
            }
        }
        // Every truncation point of small files.
        if valid.len() < 2000 {
            for cut in 0..valid.len() {
                let r = catch_unwind(AssertUnwindSafe(|| read_bytes(&valid[..cut], Some(*format), &opts)));
                assert!(r.is_ok(), "{name}: panicked when cut at {cut}");
            }
        }
    }
    // Both outcomes occur: mutations are neither all harmless nor all fatal.
    assert!(outcomes[0] > 100 && outcomes[1] > 100, "{outcomes:?}");
}

#[test]
fn random_bytes_never_panic() {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let opts = ReadOptions::default();
    for _ in 0..500 {
        let len = rng.random_range(0..300);
        let mut b: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        // Half of them behind a real magic word, to get past detection.
        let magic: [&[u8]; 6] = [b"", b"ply\n", b"solid ", b"VERSION .7\n", b"v ", b"1 2 3\n"];
        b.splice(0..0, magic[rng.random_range(0..magic.len())].iter().copied());
        for hint in [None, Some(Format::Ply), Some(Format::Stl), Some(Format::Pcd)] {
            let _ = read_bytes(&b, hint, &opts);
        }
    }
}
