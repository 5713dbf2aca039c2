//! The modules of the library form layers, each using only those below it (README, Source
//! layout). This test reads the sources and fails when a module's non-test code names a
//! module of its own layer's superiors through `crate::`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The layers, lowest first: what the data flow of a request goes through.
const LAYERS: &[&str] = &[
    "deadline", "stats", "memory", "cloud", "dataset", "geometry", "features", "model", "scene", "focus",
    "matching", "pose", "learned", "pipeline", "eval", "synth", "service",
];

fn rs_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            rs_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The non-test code of a file: everything before its `#[cfg(test)]` module (tests sit at
/// the end of each file), without comment lines; files that are test modules entirely
/// (declared under `#[cfg(test)]`) are skipped by their callers.
fn code_of(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap();
    let body = text.split("#[cfg(test)]\nmod tests").next().unwrap();
    body.lines().filter(|l| !l.trim_start().starts_with("//")).collect::<Vec<_>>().join("\n")
}

/// Files declared as test-only modules (`#[cfg(test)] mod name;`) in their parent.
fn test_only(src: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    rs_files(src, &mut files);
    let mut out = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        for w in lines.windows(2) {
            if w[0].trim() == "#[cfg(test)]"
                && let Some(name) = w[1].trim().strip_prefix("mod ").and_then(|s| s.strip_suffix(';'))
            {
                let dir = if f.file_name().is_some_and(|n| n == "mod.rs" || n == "lib.rs") {
                    f.parent().unwrap().to_path_buf()
                } else {
                    f.with_extension("")
                };
                out.push(dir.join(format!("{name}.rs")));
            }
        }
    }
    out
}

#[test]
fn no_module_uses_a_layer_above_it() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let rank: BTreeMap<&str, usize> = LAYERS.iter().enumerate().map(|(i, m)| (*m, i)).collect();
    // Every module of lib.rs has a layer.
    let lib = std::fs::read_to_string(src.join("lib.rs")).unwrap();
    for line in lib.lines().filter_map(|l| l.strip_prefix("pub mod ")) {
        let m = line.trim_end_matches(';');
        assert!(rank.contains_key(m), "module {m} of lib.rs has no layer in this test (and README)");
    }
    let skip = test_only(&src);
    let mut violations = Vec::new();
    for (module, &r) in &rank {
        let mut files = Vec::new();
        let dir = src.join(module);
        if dir.is_dir() {
            rs_files(&dir, &mut files);
        }
        let single = src.join(format!("{module}.rs"));
        if single.is_file() {
            files.push(single);
        }
        assert!(!files.is_empty(), "no source of module {module}");
        for f in files.iter().filter(|f| !skip.contains(f)) {
            let code = code_of(f);
            for (i, _) in code.match_indices("crate::") {
                let used: String =
                    code[i + 7..].chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
                if let Some(&u) = rank.get(used.as_str())
                    && u > r
                {
                    violations
                        .push(format!("{} uses crate::{used}", f.strip_prefix(&src).unwrap().display()));
                }
            }
        }
    }
    assert!(violations.is_empty(), "modules using a layer above them:\n{}", violations.join("\n"));
}
