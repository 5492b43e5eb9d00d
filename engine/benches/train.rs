//! Speed of the learning core (issue 3's speed goals):
//! * `ik_forward_into`: one inference of the 6-25-25-4 sigmoid net (goal < 5 µs);
//! * `ik_model_predict_into`: the same with input normalisation and output unscaling;
//! * `cpg_full_reach_4_joints`: one whole 4-joint CPG plateau action sampled at a 20 ms control period,
//!   to compare with the action's own duration (goal > 1000x faster than real time);
//! * `ik_epoch_*`: one training epoch / iteration on 8,000 training samples per optimiser.
//!
//! ```text
//! CARGO_TARGET_DIR=... cargo bench -p softgrasp-engine --bench train
//! ```

use criterion::{criterion_group, criterion_main, Criterion};
use softgrasp_engine::cpg::{CpgAction, CpgParams};
use softgrasp_engine::mlp::synthetic::inverse_model_samples;
use softgrasp_engine::mlp::{Activation, Mlp, ModelShape, Optimizer, TrainConfig, Trainer};
use std::hint::black_box;
use std::time::Duration;

fn inference(c: &mut Criterion) {
    let (xs, ys) = inverse_model_samples(2_000, 3);
    let mlp = Mlp::new(&[6, 25, 25, 4], Activation::Sigmoid, Activation::Sigmoid, 1);
    let mut out = [0.0; 4];
    c.bench_function("ik_forward_into", |b| {
        b.iter(|| {
            mlp.forward_into(black_box(&xs[7]), &mut out);
            black_box(out[0])
        })
    });
    let trainer = Trainer::new(&ModelShape::inverse_model(), &xs, &ys, TrainConfig::default());
    if let Ok(t) = trainer {
        let model = t.best_model();
        c.bench_function("ik_model_predict_into", |b| {
            b.iter(|| {
                model.predict_into(black_box(&xs[7]), &mut out);
                black_box(out[0])
            })
        });
    }
}

fn cpg_reach(c: &mut Criterion) {
    let params = CpgParams::default();
    let probe = CpgAction::new(&[0.0; 4], &[0.0; 4], &params);
    println!(
        "cpg action: {:.3} s of robot time ({:.3} s motion), RK4 step {} s",
        probe.duration(),
        probe.motion_duration(),
        params.dt
    );
    c.bench_function("cpg_full_reach_4_joints", |b| {
        b.iter(|| {
            let mut a = CpgAction::new(
                black_box(&[0.2, -0.4, 0.6, 0.9]),
                black_box(&[0.3, -0.7, 0.5, -0.2]),
                &params,
            );
            let mut last = 0.0;
            while !a.is_done() {
                last = a.advance(0.02)[0];
            }
            black_box(last)
        })
    });
}

fn epochs(c: &mut Criterion) {
    let (xs, ys) = inverse_model_samples(10_000, 1);
    let mut group = c.benchmark_group("ik_epoch");
    group.sample_size(10).measurement_time(Duration::from_secs(5));
    for (name, optimizer) in [("adam_bs64", Optimizer::Adam), ("lbfgs", Optimizer::Lbfgs)] {
        let cfg = TrainConfig {
            optimizer,
            max_epochs: 1_000_000,
            patience: 1_000_000,
            ..TrainConfig::default()
        };
        let Ok(mut t) = Trainer::new(&ModelShape::inverse_model(), &xs, &ys, cfg) else {
            continue;
        };
        group.bench_function(name, |b| b.iter(|| black_box(t.epoch().test_rmse)));
    }
    group.finish();
}

criterion_group!(benches, inference, cpg_reach, epochs);
criterion_main!(benches);
