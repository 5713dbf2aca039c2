//! The prediction file of a scene, `PRED/<scene>.json`:
//!
//! ```text
//! {"instances": [{"pose": [16 floats, row-major 4x4, model -> scene],
//!                 "confidence": float,
//!                 "center": [x, y, z], "inlier_ratio": float, ...}, ...],
//!  "timing_ms": {"total": float, ...}}
//! ```
//!
//! The file is the pipeline's output type ([`PredictionFile`], serde); writers use it. The evaluator reads files with
//! [`read_for_scoring`], which follows evaluate.py's reading rules instead of serde's:
//! a missing `confidence` is 0, numeric strings and booleans count as numbers (Python's
//! `float()`), a pose may be 16 numbers or a 4x4 nested list, and anything else makes the
//! whole scene *failed*.

use std::path::Path;

use serde_json::Value;

use super::arith::Mat4;
pub use crate::pipeline::output::{Prediction, PredictionFile};

/// A prediction as the scorer sees it: the raw 16 numbers and the confidence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredPrediction {
    pub pose: Mat4,
    pub confidence: f64,
}

impl From<&Prediction> for ScoredPrediction {
    fn from(p: &Prediction) -> Self {
        Self { pose: p.pose, confidence: p.confidence }
    }
}

/// Why a prediction file cannot be scored (the scene then counts as failed).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PredictionFault {
    #[error("no prediction file: {0}")]
    Unreadable(String),
    #[error("not UTF-8")]
    NotUtf8,
    /// Not JSON (a `NaN` or `Infinity` literal included: JSON has none, and a prediction
    /// with a non-finite number is a faulty prediction, whatever Python's reader accepts).
    #[error("invalid JSON: {0}")]
    Json(String),
    #[error("the top level is not an object")]
    TopNotObject,
    #[error("\"instances\" is not a list")]
    InstancesNotList,
    #[error("instance {0} is not an object (evaluate.py stops with an exception here)")]
    InstanceNotObject(usize),
    #[error("instance {0}: confidence is not a number")]
    BadConfidence(usize),
    #[error("instance {0}: no pose")]
    MissingPose(usize),
    #[error("instance {0}: pose holds something that is not a number")]
    PoseNotNumeric(usize),
    #[error("instance {0}: pose has {1} numbers, not 16")]
    PoseLength(usize, usize),
}

/// Reads `path` the way evaluate.py does; `Err` means the scene is failed.
pub fn read_for_scoring(path: &Path) -> Result<Vec<ScoredPrediction>, PredictionFault> {
    let bytes =
        std::fs::read(path).map_err(|e| PredictionFault::Unreadable(format!("{}: {e}", path.display())))?;
    parse_for_scoring(&bytes)
}

/// Parses the bytes of a prediction file the way evaluate.py does.
pub fn parse_for_scoring(bytes: &[u8]) -> Result<Vec<ScoredPrediction>, PredictionFault> {
    let text = std::str::from_utf8(bytes).map_err(|_| PredictionFault::NotUtf8)?;
    let top: Value = serde_json::from_str(text).map_err(|e| PredictionFault::Json(e.to_string()))?;
    if !matches!(top, Value::Object(_)) {
        return Err(PredictionFault::TopNotObject);
    }
    // `.get("instances", [])` then `sorted(...)`: an empty string or object sorts to [] too;
    // a non-empty one yields strings, on which `.get` raises.
    let items: &[Value] = match top.get("instances") {
        None => &[],
        Some(Value::Array(a)) => a,
        Some(Value::String(s)) if s.is_empty() => &[],
        Some(Value::Object(m)) if m.is_empty() => &[],
        Some(Value::String(_) | Value::Object(_)) => return Err(PredictionFault::InstanceNotObject(0)),
        Some(_) => return Err(PredictionFault::InstancesNotList),
    };
    let mut out = Vec::with_capacity(items.len());
    for (i, p) in items.iter().enumerate() {
        if !matches!(p, Value::Object(_)) {
            return Err(PredictionFault::InstanceNotObject(i));
        }
        let confidence = match p.get("confidence") {
            None => 0.0,
            Some(v) => py_float(v).ok_or(PredictionFault::BadConfidence(i))?,
        };
        let pose = flatten_pose(p.get("pose").ok_or(PredictionFault::MissingPose(i))?, i)?;
        out.push(ScoredPrediction { pose, confidence });
    }
    Ok(out)
}

/// evaluate.py's `mat()`: `[float(v) for row in pose for v in (row if list else [row])]`.
fn flatten_pose(pose: &Value, i: usize) -> Result<Mat4, PredictionFault> {
    let bad = PredictionFault::PoseNotNumeric(i);
    let mut flat = Vec::with_capacity(16);
    match pose {
        Value::Array(rows) => {
            for row in rows {
                match row {
                    Value::Array(vs) => {
                        for v in vs {
                            flat.push(py_float(v).ok_or(bad.clone())?);
                        }
                    }
                    v => flat.push(py_float(v).ok_or(bad.clone())?),
                }
            }
        }
        // Iterating a str yields its characters, a dict its keys; each goes through float().
        Value::String(s) => {
            for c in s.chars() {
                flat.push(py_float_str(c.encode_utf8(&mut [0; 4])).ok_or(bad.clone())?);
            }
        }
        Value::Object(m) => {
            for k in m.keys() {
                flat.push(py_float_str(k).ok_or(bad.clone())?);
            }
        }
        _ => return Err(bad),
    }
    flat.try_into().map_err(|v: Vec<f64>| PredictionFault::PoseLength(i, v.len()))
}

/// Python's `float(v)` of a JSON value; `None` where Python raises. (Numbers are read
/// correctly rounded: serde_json's `float_roundtrip`.)
pub fn py_float(v: &Value) -> Option<f64> {
    match v {
        Value::Number(n) => n.as_f64(),
        Value::Bool(b) => Some(if *b { 1.0 } else { 0.0 }),
        Value::String(s) => py_float_str(s),
        Value::Null | Value::Array(_) | Value::Object(_) => None,
    }
}

/// Python's `float(str)`: surrounding whitespace, `_` between digits, `inf`/`nan` in any case.
/// (Non-ASCII digits, which Python also accepts, are not.)
pub fn py_float_str(s: &str) -> Option<f64> {
    let is_space = |c: char| c.is_whitespace() || ('\u{1c}'..='\u{1f}').contains(&c);
    let s = s.trim_matches(is_space);
    let cleaned;
    let s = if s.contains('_') {
        let b = s.as_bytes();
        for (k, &c) in b.iter().enumerate() {
            if c == b'_'
                && !(k > 0 && b[k - 1].is_ascii_digit() && b.get(k + 1).is_some_and(u8::is_ascii_digit))
            {
                return None;
            }
        }
        cleaned = s.replace('_', "");
        cleaned.as_str()
    } else {
        s
    };
    // Rust's grammar is Python's: [sign] (digits [. digits] | . digits) [e [sign] digits],
    // or [sign] inf / infinity / nan, case-insensitive.
    s.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose;

    fn one(text: &str) -> Result<Vec<ScoredPrediction>, PredictionFault> {
        parse_for_scoring(text.as_bytes())
    }

    const FLAT: &str = "[1,0,0,0.1, 0,1,0,0.2, 0,0,1,0.3, 0,0,0,1]";

    #[test]
    fn reads_flat_and_nested_poses() {
        let a =
            one(&format!(r#"{{"instances": [{{"pose": {FLAT}, "confidence": 0.5, "center": [0,0,0]}}]}}"#))
                .unwrap();
        let b = one(r#"{"instances": [{"pose": [[1,0,0,0.1],[0,1,0,0.2],[0,0,1,0.3],[0,0,0,1]], "confidence": "0.5"}]}"#)
            .unwrap();
        assert_eq!(a, b);
        assert_eq!(a[0].pose[3], 0.1);
        assert_eq!(a[0].confidence, 0.5);
    }

    #[test]
    fn python_leniencies() {
        // Missing confidence is 0; booleans and numeric strings are numbers.
        let v = one(&format!(r#"{{"instances": [{{"pose": {FLAT}}}, {{"pose": {FLAT}, "confidence": true}},
                                 {{"pose": {FLAT}, "confidence": " 1_0.5 "}}, {{"pose": {FLAT}, "confidence": "nan"}}]}}"#))
        .unwrap();
        assert_eq!(v[0].confidence, 0.0);
        assert_eq!(v[1].confidence, 1.0);
        assert_eq!(v[2].confidence, 10.5);
        assert!(v[3].confidence.is_nan());
        // A NaN literal is not JSON: the prediction is faulty.
        let nan = one(&format!(r#"{{"instances": [{{"pose": {FLAT}, "confidence": NaN}}]}}"#));
        assert!(matches!(nan, Err(PredictionFault::Json(_))), "{nan:?}");
        // 17-digit numbers are read exactly (what Python's reader gives).
        let x = 0.1f64 + 7.0 * 1.2345678901234567e-4;
        let v = one(&format!(r#"{{"instances": [{{"pose": {FLAT}, "confidence": {x:?}}}]}}"#)).unwrap();
        assert_eq!(v[0].confidence, x);
        assert!(one("{}").unwrap().is_empty());
        assert!(one(r#"{"instances": []}"#).unwrap().is_empty());
        assert!(one(r#"{"instances": ""}"#).unwrap().is_empty());
        // A pose given as a string of 16 digits is what Python's iteration makes of it.
        let s = one(r#"{"instances": [{"pose": "1000010000100001"}]}"#).unwrap();
        assert_eq!(s[0].pose, super::super::arith::IDENTITY);
    }

    #[test]
    fn faults() {
        assert_eq!(parse_for_scoring(b"\xff"), Err(PredictionFault::NotUtf8));
        assert!(matches!(one("{"), Err(PredictionFault::Json(_))));
        assert_eq!(one("[]"), Err(PredictionFault::TopNotObject));
        assert_eq!(one(r#"{"instances": null}"#), Err(PredictionFault::InstancesNotList));
        assert_eq!(one(r#"{"instances": 3}"#), Err(PredictionFault::InstancesNotList));
        assert_eq!(one(r#"{"instances": [3]}"#), Err(PredictionFault::InstanceNotObject(0)));
        assert_eq!(one(r#"{"instances": [{"confidence": 1}]}"#), Err(PredictionFault::MissingPose(0)));
        let p15 = "[1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0]";
        assert_eq!(
            one(&format!(r#"{{"instances": [{{"pose": {FLAT}}}, {{"pose": {p15}}}]}}"#)),
            Err(PredictionFault::PoseLength(1, 15))
        );
        assert_eq!(
            one(&format!(r#"{{"instances": [{{"pose": {FLAT}, "confidence": null}}]}}"#)),
            Err(PredictionFault::BadConfidence(0))
        );
        assert_eq!(
            one(&format!(r#"{{"instances": [{{"pose": {FLAT}, "confidence": "high"}}]}}"#)),
            Err(PredictionFault::BadConfidence(0))
        );
        assert_eq!(one(r#"{"instances": [{"pose": [[1,[0]],0]}]}"#), Err(PredictionFault::PoseNotNumeric(0)));
        assert_eq!(one(r#"{"instances": [{"pose": null}]}"#), Err(PredictionFault::PoseNotNumeric(0)));
        assert!(matches!(
            read_for_scoring(Path::new("/nonexistent/x.json")),
            Err(PredictionFault::Unreadable(_))
        ));
    }

    #[test]
    fn py_float_str_grammar() {
        for (s, v) in
            [("1", 1.0), (" -2.5e1\n", -25.0), ("1_000", 1000.0), (".5", 0.5), ("5.", 5.0), ("+1E-2", 0.01)]
        {
            assert_eq!(py_float_str(s), Some(v), "{s:?}");
        }
        assert_eq!(py_float_str("-Infinity"), Some(f64::NEG_INFINITY));
        assert!(py_float_str("nan").unwrap().is_nan());
        for s in ["", ".", "1__0", "_1", "1_", "1_.5", "0x10", "1e", "e5", "1 2"] {
            assert_eq!(py_float_str(s), None, "{s:?}");
        }
    }

    #[test]
    fn file_round_trip_keeps_optional_fields() {
        let mut p = Prediction::new(&Pose::identity(), 0.75);
        p.center = Some([0.1, 0.2, 0.3]);
        p.inlier_ratio = Some(0.4);
        let mut f = PredictionFile { instances: vec![p], ..Default::default() };
        f.timing_ms.insert("total".into(), 12.5);
        let dir = tempfile::tempdir().unwrap();
        let path = PredictionFile::path_for(dir.path(), "s");
        f.write(&path).unwrap();
        assert_eq!(PredictionFile::read(&path).unwrap(), f);
        let scored = read_for_scoring(&path).unwrap();
        assert_eq!(scored, vec![ScoredPrediction::from(&f.instances[0])]);
        assert!(f.instances[0].rigid_pose().is_ok());
    }
}
