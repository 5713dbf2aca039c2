//! The measurement behind README's "File formats" decision: focusreg's own STL and OBJ
//! readers against the crates that would replace them (stl_io, tobj), on the same inputs:
//! read time of large valid files, and what each does with hostile ones (a lying triangle
//! count, an out-of-range face index, NaN vertices).
//!
//!   cargo run --release --example reader_comparison

use std::io::Cursor;
use std::time::Instant;

use focusreg::cloud::{Format, ReadOptions, StlEncoding, read_format, write};
use focusreg::synth::shapes::builtin;

fn ms(f: impl FnOnce()) -> f64 {
    let t = Instant::now();
    f();
    t.elapsed().as_secs_f64() * 1e3
}

/// Runs `f`, telling a panic from an answer.
fn outcome<T>(f: impl FnOnce() -> Result<T, String> + std::panic::UnwindSafe) -> String {
    match std::panic::catch_unwind(f) {
        Ok(Ok(_)) => "accepted".into(),
        Ok(Err(e)) => format!("error: {}", e.chars().take(70).collect::<String>()),
        Err(_) => "PANIC".into(),
    }
}

/// The process's peak resident memory so far (Linux), MB.
fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find_map(|l| {
                l.strip_prefix("VmHWM:").map(|v| v.trim().trim_end_matches(" kB").trim().to_string())
            })
        })
        .and_then(|v| v.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() {
    std::panic::set_hook(Box::new(|_| {}));
    // A large valid mesh: the nut's triangles repeated to ~1M triangles.
    let nut = builtin("nut").unwrap();
    let mut big = focusreg::cloud::Mesh::default();
    for k in 0..5000u32 {
        let off = big.vertices.len() as u32;
        big.vertices
            .extend(nut.vertices.iter().map(|v| v + nalgebra::Vector3::new(k as f32 * 1e-3, 0.0, 0.0)));
        big.faces.extend(nut.faces.iter().map(|f| [f[0] + off, f[1] + off, f[2] + off]));
    }
    let mut stl = Vec::new();
    write::stl(&mut stl, &big, StlEncoding::Binary).unwrap();
    let mut obj = Vec::new();
    write::obj(&mut obj, &big).unwrap();
    let opts = ReadOptions::default();
    println!(
        "valid: {} triangles, STL {:.1} MB, OBJ {:.1} MB",
        big.faces.len(),
        stl.len() as f64 / 1e6,
        obj.len() as f64 / 1e6
    );
    let ours_stl = ms(|| drop(read_format(&stl, Format::Stl, &opts).unwrap()));
    let theirs_stl = ms(|| drop(stl_io::read_stl(&mut Cursor::new(&stl)).unwrap()));
    let ours_obj = ms(|| drop(read_format(&obj, Format::Obj, &opts).unwrap()));
    let theirs_obj = ms(|| {
        drop(
            tobj::load_obj_buf(&mut Cursor::new(&obj), &tobj::LoadOptions::default(), |_| {
                Ok(Default::default())
            })
            .unwrap(),
        )
    });
    println!("| input | focusreg | crate |");
    println!("|---|---|---|");
    println!("| binary STL, read time | {ours_stl:.0} ms | stl_io {theirs_stl:.0} ms |");
    println!("| OBJ, read time | {ours_obj:.0} ms | tobj {theirs_obj:.0} ms |");

    // A binary STL whose header announces 100 million triangles, 50 bytes of body (allowed
    // up to the reader's limit: what does each allocate before finding out?).
    let mut lying = stl[..80].to_vec();
    lying.extend_from_slice(&100_000_000u32.to_le_bytes());
    lying.extend_from_slice(&stl[84..134]);
    let l2 = lying.clone();
    let big_limits = ReadOptions { max_faces: usize::MAX, max_points: usize::MAX, ..opts };
    let (r0, ours) = (
        peak_rss_mb(),
        outcome(move || read_format(&lying, Format::Stl, &big_limits).map_err(|e| e.to_string())),
    );
    let r1 = peak_rss_mb();
    let theirs = outcome(move || stl_io::read_stl(&mut Cursor::new(&l2)).map_err(|e| e.to_string()));
    let r2 = peak_rss_mb();
    println!(
        "| STL announcing 1e8 triangles, 50 body bytes (no face limit) | {ours}, peak RSS +{:.0} MB | stl_io {theirs}, peak RSS +{:.0} MB |",
        r1 - r0,
        r2 - r1
    );
    // An OBJ face with an index past the vertices, and one with index 0 (OBJ is 1-based).
    for (what, text) in [
        ("OBJ face index past the vertices", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n"),
        ("OBJ face index 0", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n"),
        ("OBJ vertex with NaN", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n"),
    ] {
        let (a, b) = (text.as_bytes().to_vec(), text.as_bytes().to_vec());
        println!(
            "| {what} | {} | tobj {} |",
            outcome(move || read_format(&a, Format::Obj, &opts).map_err(|e| e.to_string())),
            outcome(move || {
                tobj::load_obj_buf(
                    &mut Cursor::new(&b),
                    &tobj::LoadOptions { triangulate: true, ..Default::default() },
                    |_| Ok(Default::default()),
                )
                .map_err(|e| e.to_string())
                .map(|(models, _)| {
                    // What a caller would do next: index the positions by the faces.
                    let m = &models[0].mesh;
                    m.indices.iter().map(|&i| m.positions[3 * i as usize]).sum::<f32>()
                })
            }),
        );
    }
}
