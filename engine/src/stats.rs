//! Small statistics of measured errors: mean, median, max and min, histograms, per-joint error. The
//! training jobs report with them, and the evaluations (softgrasp-eval) build their reports on them.

use crate::joints::Joint;
use serde::{Deserialize, Serialize};

/// Mean, median, max and min of a list; zeros for an empty list.
pub fn stats(values: &[f64]) -> (f64, f64, f64, f64) {
    if values.is_empty() {
        return (0.0, 0.0, 0.0, 0.0);
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let mean = v.iter().sum::<f64>() / n as f64;
    let median = if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    };
    (mean, median, v[n - 1], v[0])
}

/// A histogram over `[lo, hi)` with `bins` equal bins; values outside land in the end bins' overflow
/// counters so nothing is silently lost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Histogram {
    pub lo: f64,
    pub hi: f64,
    pub counts: Vec<u64>,
    pub below: u64,
    pub above: u64,
}

pub fn histogram(values: &[f64], lo: f64, hi: f64, bins: usize) -> Histogram {
    let bins = bins.max(1);
    let mut counts = vec![0u64; bins];
    let (mut below, mut above) = (0, 0);
    let width = (hi - lo) / bins as f64;
    for &v in values {
        if v < lo {
            below += 1;
        } else if v >= hi || width <= 0.0 {
            above += 1;
        } else {
            let i = (((v - lo) / width) as usize).min(bins - 1);
            counts[i] += 1;
        }
    }
    Histogram {
        lo,
        hi,
        counts,
        below,
        above,
    }
}

/// Per-joint error of a network's output on held-out samples (radians).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointError {
    pub joint: Joint,
    pub samples: usize,
    pub mean_abs_rad: f64,
    pub rmse_rad: f64,
    pub max_abs_rad: f64,
    /// Histogram of the signed error, symmetric around 0.
    pub histogram: Histogram,
}

pub fn joint_error(joint: Joint, errors: &[f64], bins: usize) -> JointError {
    let n = errors.len();
    let abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
    let (mean_abs, _, max_abs, _) = stats(&abs);
    let rmse = if n == 0 {
        0.0
    } else {
        (errors.iter().map(|e| e * e).sum::<f64>() / n as f64).sqrt()
    };
    // Symmetric range covering all but outliers: 3 RMSE, at least a milliradian.
    let half = (3.0 * rmse).max(1e-3);
    JointError {
        joint,
        samples: n,
        mean_abs_rad: mean_abs,
        rmse_rad: rmse,
        max_abs_rad: max_abs,
        histogram: histogram(errors, -half, half, bins),
    }
}
