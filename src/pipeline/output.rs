//! The JSON result of a registration, shared by the CLI, the bench predictions and the HTTP
//! API: `{"instances": [{"pose", "confidence", "center", "inlier_ratio"}], "timing_ms": {...}}`.

use std::collections::BTreeMap;

use super::{Registration, Timing};
use crate::eval::{Prediction, PredictionFile};

impl Timing {
    /// Stage name -> milliseconds, as written in `timing_ms`.
    pub fn as_map(&self) -> BTreeMap<String, f64> {
        [
            ("queue", self.queue),
            ("preprocess", self.preprocess),
            ("focus", self.focus),
            ("match", self.matching),
            ("refine", self.refine),
            ("total", self.total),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), (v * 1000.0).round() / 1000.0))
        .collect()
    }
}

impl Registration {
    /// The result in the prediction-file format the evaluator reads.
    pub fn to_prediction_file(&self) -> PredictionFile {
        PredictionFile {
            instances: self
                .instances
                .iter()
                .map(|i| {
                    let mut p = Prediction::new(&i.pose, i.confidence);
                    p.center = Some([i.center.x, i.center.y, i.center.z]);
                    p.inlier_ratio = Some(i.inlier_ratio);
                    p
                })
                .collect(),
            timing_ms: self.timing.as_map(),
            extra: Default::default(),
        }
    }
}
