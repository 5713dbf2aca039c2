//! Focusing quality, the paper's Table 3 measure: a predicted center finds an instance when it
//! lies within `hit_radius` (0.1 x the instance radius) of that instance's true center.
//! Matching is one-to-one by decreasing score, with the same target / ignored rule as poses.

use nalgebra::Point3;

/// Center scores of one scene.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CenterScore {
    pub targets: usize,
    pub predictions: usize,
    pub tp: usize,
    pub ignored: usize,
    /// Sum of squared distances of the hits (for the RMSE over a set).
    pub sq_error_sum: f64,
}

impl CenterScore {
    pub fn recall(&self) -> f64 {
        if self.targets == 0 { 1.0 } else { self.tp as f64 / self.targets as f64 }
    }

    pub fn precision(&self) -> f64 {
        let counted = self.predictions - self.ignored;
        if counted == 0 { if self.targets == 0 { 1.0 } else { 0.0 } } else { self.tp as f64 / counted as f64 }
    }
}

/// Scores predicted centers (`(position, score)`) against true centers (`(position, is_target)`).
pub fn score_centers(
    pred: &[(Point3<f64>, f64)],
    truth: &[(Point3<f64>, bool)],
    hit_radius: f64,
) -> CenterScore {
    let mut order: Vec<usize> = (0..pred.len()).collect();
    order.sort_by(|&a, &b| pred[b].1.total_cmp(&pred[a].1));
    let mut used = vec![false; truth.len()];
    let mut s = CenterScore {
        targets: truth.iter().filter(|t| t.1).count(),
        predictions: pred.len(),
        ..Default::default()
    };
    for i in order {
        let best = (0..truth.len())
            .filter(|&g| !used[g])
            .map(|g| (g, (truth[g].0 - pred[i].0).norm()))
            .filter(|x| x.1 <= hit_radius)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((g, d)) = best {
            used[g] = true;
            if truth[g].1 {
                s.tp += 1;
                s.sq_error_sum += d * d;
            } else {
                s.ignored += 1;
            }
        }
    }
    s
}

/// Mean recall and precision over scenes, and the RMSE over all hits.
pub fn summarise(scores: &[CenterScore]) -> (f64, f64, f64) {
    if scores.is_empty() {
        return (0.0, 0.0, 0.0);
    }
    let n = scores.len() as f64;
    let mr = scores.iter().map(|s| s.recall()).sum::<f64>() / n;
    let mp = scores.iter().map(|s| s.precision()).sum::<f64>() / n;
    let hits: usize = scores.iter().map(|s| s.tp).sum();
    let rmse = if hits == 0 {
        0.0
    } else {
        (scores.iter().map(|s| s.sq_error_sum).sum::<f64>() / hits as f64).sqrt()
    };
    (mr, mp, rmse)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_to_one_with_ignored_instances() {
        let truth = [
            (Point3::new(0.0, 0.0, 0.0), true),
            (Point3::new(1.0, 0.0, 0.0), false),
            (Point3::new(2.0, 0.0, 0.0), true),
        ];
        let pred = [
            (Point3::new(0.01, 0.0, 0.0), 0.9), // hit
            (Point3::new(0.0, 0.02, 0.0), 0.8), // duplicate of the same instance: false positive
            (Point3::new(1.0, 0.01, 0.0), 0.7), // on an ignored instance: neutral
            (Point3::new(5.0, 0.0, 0.0), 0.6),  // nowhere: false positive
        ];
        let s = score_centers(&pred, &truth, 0.05);
        assert_eq!((s.targets, s.tp, s.ignored, s.predictions), (2, 1, 1, 4));
        assert!((s.recall() - 0.5).abs() < 1e-12);
        assert!((s.precision() - 1.0 / 3.0).abs() < 1e-12);
        let (mr, mp, rmse) = summarise(&[s]);
        assert!((mr - 0.5).abs() < 1e-12 && (mp - 1.0 / 3.0).abs() < 1e-12 && (rmse - 0.01).abs() < 1e-12);
    }
}
