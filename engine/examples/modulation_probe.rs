//! Where the modulation error comes from: trains the per-joint 1-25-1 nets on a saved session's babbled
//! modulation data (`DIR/data/modulation.jsonl`) with a given optimiser and prints, per joint, the error
//! the net makes through the CPG on a noise-free grid of wanted Δθ (|Δθ_CPG(net(Δθ)) - Δθ|, rad; the CPG
//! is deterministic, so this is the error a move would have) beside the residual spread of the babbled
//! Δθ around the CPG curve (the encoder noise the net learned from).
//!
//! ```text
//! cargo run --release -p softgrasp-engine --example modulation_probe -- DIR [adam|lbfgs|lm] [EPOCHS] [RESTARTS] [SAMPLES_PER_JOINT]
//! ```

use softgrasp_engine::cpg::plateau_delta_joint;
use softgrasp_engine::dataset::{self, ModulationSample};
use softgrasp_engine::joints::LEARNED_JOINTS;
use softgrasp_engine::learned::LearningConfig;
use softgrasp_engine::mlp::{ModelShape, Optimizer, TrainConfig, Trainer};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let dir = std::path::PathBuf::from(args.get(1).ok_or("usage: modulation_probe DIR [OPT] [EPOCHS]")?);
    let optimizer = match args.get(2).map(String::as_str).unwrap_or("lbfgs") {
        "adam" => Optimizer::Adam,
        "lm" => Optimizer::LevenbergMarquardt,
        _ => Optimizer::Lbfgs,
    };
    let epochs: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(2000);
    let restarts: usize = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let limit: usize = args.get(5).map(|s| s.parse()).transpose()?.unwrap_or(usize::MAX);
    let config: LearningConfig = std::fs::read_to_string(dir.join("models/learning.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    let data = dataset::load::<ModulationSample>(&dir.join("data/modulation.jsonl"))?.samples;
    let mut means = Vec::new();
    for (i, joint) in LEARNED_JOINTS.iter().enumerate() {
        let d: Vec<&ModulationSample> = data.iter().filter(|s| s.joint == *joint).take(limit).collect();
        let xs: Vec<[f64; 1]> = d.iter().map(|s| [s.delta]).collect();
        let ys: Vec<[f64; 1]> = d.iter().map(|s| [s.alpha]).collect();
        let noise: f64 = (d
            .iter()
            .map(|s| (s.delta - plateau_delta_joint(s.alpha, i, &config.cpg)).powi(2))
            .sum::<f64>()
            / d.len().max(1) as f64)
            .sqrt();
        let mut best: Option<(f64, Trainer)> = None;
        for r in 0..restarts.max(1) {
            let tc = TrainConfig {
                optimizer,
                max_epochs: epochs,
                patience: (epochs / 5).max(1),
                init_seed: Some(2 + r as u64),
                ..config.modulation_training.clone()
            };
            let mut t = Trainer::new(&ModelShape::modulation(), &xs, &ys, tc)?;
            t.run();
            let rmse = t.best_test_rmse();
            if best.as_ref().is_none_or(|(b, _)| rmse < *b) {
                best = Some((rmse, t));
            }
        }
        let Some((_, t)) = best else { continue };
        let model = t.best_model();
        let (lo, hi) = d.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), s| {
            (l.min(s.delta), h.max(s.delta))
        });
        // The inner 90% of the babbled range, where eval targets lie.
        let (lo, hi) = (lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo));
        let grid: Vec<f64> = (0..=2000).map(|k| lo + (hi - lo) * k as f64 / 2000.0).collect();
        let errs: Vec<f64> = grid
            .iter()
            .map(|&w| {
                let a = model.predict(&[w])[0].clamp(-1.0, 1.0);
                (plateau_delta_joint(a, i, &config.cpg) - w).abs()
            })
            .collect();
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        let max = errs.iter().copied().fold(0.0, f64::max);
        means.push(mean);
        let bins: Vec<String> = errs
            .chunks(errs.len().div_ceil(10))
            .enumerate()
            .map(|(b, c)| {
                let at = lo + (hi - lo) * (b as f64 + 0.5) / 10.0;
                format!("{at:+.2}:{:.5}", c.iter().sum::<f64>() / c.len() as f64)
            })
            .collect();
        println!("  mean error by tenth of the range (Δθ:error) {}", bins.join(" "));
        println!(
            "{joint}: {} samples, babbled Δθ off the CPG curve by {noise:.6} rad RMS; net epochs {}, \
             test RMSE α {:.6}; error through the CPG on a grid: mean {mean:.6} rad, max {max:.6}",
            d.len(),
            t.epochs_done(),
            t.best_test_rmse()
        );
    }
    println!(
        "mean over joints: {:.6} rad",
        means.iter().sum::<f64>() / means.len().max(1) as f64
    );
    Ok(())
}
