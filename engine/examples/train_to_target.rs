//! Trains the 6-25-25-4 sigmoid inverse-model net on `OUTDIR/train.csv` (written by
//! `export_bench_data`) until its RMSE on `OUTDIR/test.csv` reaches `TARGET` rad, or `MAX_SECONDS` pass,
//! and prints one line of JSON per optimiser: seconds to target (training only, the per-epoch RMSE
//! evaluation included), epochs, best test RMSE. Used by `bench/run_train_bench.sh`. `adam:BATCH:LR:identity`
//! trains the net with an identity output layer instead, which is exactly scikit-learn's MLPRegressor
//! architecture (logistic hidden layers, identity output).
//!
//! ```text
//! cargo run --release -p softgrasp-engine --example train_to_target -- OUTDIR TARGET [MAX_SECONDS=120] [OPTIMIZERS=lbfgs,adam,lm; adam:BATCH:LR]
//! ```

use softgrasp_engine::mlp::{ModelShape, Optimizer, TrainConfig, Trainer};
use std::time::Instant;

/// Inputs (ωx, ωy, ωz, Px, Py, Pz) and targets (4 joint angles).
type Samples = (Vec<[f64; 6]>, Vec<[f64; 4]>);

fn read_csv(path: &std::path::Path) -> Result<Samples, Box<dyn std::error::Error>> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    for (line_no, line) in text.lines().enumerate().skip(1) {
        let v: Vec<f64> = line
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("{}:{}: {e}", path.display(), line_no + 1))?;
        if v.len() != 10 {
            return Err(format!(
                "{}:{}: {} columns, expected 10",
                path.display(),
                line_no + 1,
                v.len()
            )
            .into());
        }
        xs.push([v[0], v[1], v[2], v[3], v[4], v[5]]);
        ys.push([v[6], v[7], v[8], v[9]]);
    }
    Ok((xs, ys))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: train_to_target OUTDIR TARGET [MAX_SECONDS] [OPTIMIZERS]";
    let dir = std::path::PathBuf::from(args.get(1).ok_or(usage)?);
    let target: f64 = args.get(2).ok_or(usage)?.parse()?;
    let max_seconds: f64 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(120.0);
    let which = args.get(4).cloned().unwrap_or_else(|| "lbfgs,adam".into());
    let (xtr, ytr) = read_csv(&dir.join("train.csv"))?;
    let (xte, yte) = read_csv(&dir.join("test.csv"))?;
    for spec in which.split(',') {
        // `adam:BATCH:LEARNING_RATE` sets Adam's minibatch and (constant) learning rate.
        let mut parts = spec.split(':');
        let mut config = TrainConfig {
            max_epochs: 1_000_000,
            patience: 1_000_000,
            target_test_rmse: Some(target),
            ..TrainConfig::default()
        };
        config.optimizer = match parts.next().unwrap_or_default() {
            "adam" => Optimizer::Adam,
            "lbfgs" => Optimizer::Lbfgs,
            "lm" => Optimizer::LevenbergMarquardt,
            other => return Err(format!("unknown optimiser {other:?} (adam[:BATCH:LR], lbfgs, lm)").into()),
        };
        if let Some(b) = parts.next() {
            config.batch_size = b.parse()?;
        }
        if let Some(lr) = parts.next() {
            config.learning_rate = lr.parse()?;
        }
        let mut shape = ModelShape::inverse_model();
        let mut name = match config.optimizer {
            Optimizer::Adam => format!("adam (bs {}, lr {})", config.batch_size, config.learning_rate),
            _ => spec.to_string(),
        };
        if parts.next() == Some("identity") {
            shape.output = softgrasp_engine::mlp::Activation::Identity;
            name.push_str(" id. out");
        }
        let start = Instant::now();
        let mut t = Trainer::with_split(&shape, (&xtr, &ytr), (&xte, &yte), config)?;
        while !t.is_done() && start.elapsed().as_secs_f64() < max_seconds {
            t.epoch();
        }
        let secs = start.elapsed().as_secs_f64();
        let reached = t.best_test_rmse() <= target;
        println!(
            "{{\"impl\":\"softgrasp\",\"optimizer\":\"{name}\",\"seconds\":{secs:.3},\"epochs\":{},\"best_test_rmse\":{:.6},\"reached\":{reached}}}",
            t.epochs_done(),
            t.best_test_rmse()
        );
    }
    Ok(())
}
