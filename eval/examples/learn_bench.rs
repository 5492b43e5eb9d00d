//! Babbling + training + 30 reaches on the simulator, timed, with the accuracy figures. The numbers in
//! docs/PERFORMANCE.md ("Learning and reaching") come from
//!
//! ```text
//! cargo run --release -p softgrasp-engine --example learn_bench -- [IK_SAMPLES] [MODULATION_ACTIONS] [SEED]
//! ```

use softgrasp_engine::event::Event;
use softgrasp_eval::{self as eval, ReachSpec, Shape, TrainPlan};
use softgrasp_sim::SimConfig;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let ik_samples = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(10_000);
    let modulation_actions = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(400);
    let seed = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let mut config = SimConfig::default();
    if std::env::var_os("BENCH_START_CENTRE").is_some() {
        config.arm.initial_joints = [0.3, -0.4, 0.9, 0.85, 0.0];
    }
    let (mut engine, handle) = eval::sim_engine(&config, seed);
    {
        use softgrasp_engine::mlp::Optimizer;
        let c = &mut engine.learned_mut().config;
        let opt = |v: &str| match v {
            "adam" => Optimizer::Adam,
            "lbfgs" => Optimizer::Lbfgs,
            _ => Optimizer::LevenbergMarquardt,
        };
        if let Ok(v) = std::env::var("BENCH_MOD_OPT") {
            c.modulation_training.optimizer = opt(&v);
        }
        if let Ok(v) = std::env::var("BENCH_MOD_EPOCHS") {
            c.modulation_training.max_epochs = v.parse()?;
            c.modulation_training.patience = c.modulation_training.max_epochs / 5;
        }
        if let Ok(v) = std::env::var("BENCH_IK_OPT") {
            c.ik_training.optimizer = opt(&v);
        }
        if let Ok(v) = std::env::var("BENCH_IK_EPOCHS") {
            c.ik_training.max_epochs = v.parse()?;
            c.ik_training.patience = c.ik_training.max_epochs / 5;
        }
        if std::env::var_os("BENCH_WARN_OUTSIDE").is_some() {
            c.out_of_workspace = softgrasp_engine::learned::OutOfWorkspace::Warn;
        }
    }
    let mut epochs = 0usize;
    let mut sink = |e: &Event| {
        if let Event::TrainingEpoch { .. } = e {
            epochs += 1;
        }
        if let Event::JobFinished { job, detail, .. } = e {
            if job.starts_with("train") || job.starts_with("babble") {
                println!("{job}: {detail}");
            }
        }
    };
    let total = Instant::now();
    let t = Instant::now();
    let plan = TrainPlan {
        modulation_actions,
        ik_samples,
        seed,
    };
    eval::babble_and_train(&mut engine, &plan, &mut sink)?;
    let learn_s = t.elapsed().as_secs_f64();
    if let Ok(dir) = std::env::var("BENCH_SAVE") {
        eval::run_command(&mut engine, softgrasp_engine::Command::Save { dir }, &mut |_| {})?;
    }
    let t = Instant::now();
    let spec = ReachSpec {
        trials: 30,
        seed,
        targets: None,
        refine: false,
    };
    let open = eval::eval_reach(&mut engine, &handle, &spec, &mut |_| {}, &mut |_| {})?;
    let reach_s = t.elapsed().as_secs_f64();
    let total_s = total.elapsed().as_secs_f64();
    let refined = eval::eval_reach(
        &mut engine,
        &handle,
        &ReachSpec {
            refine: true,
            ..spec.clone()
        },
        &mut |_| {},
        &mut |_| {},
    )?;
    let mut traj = Vec::new();
    for update in [false, true] {
        traj.push(eval::trajectory_run_on(
            &mut engine,
            &handle,
            Shape::Line,
            update,
            false,
            &mut |_| {},
        )?);
    }
    let m = eval::eval_modulation(&mut engine, &handle, 100, seed, &mut |_| {})?;
    println!("ik_samples {ik_samples}, modulation_actions {modulation_actions}, seed {seed}");
    println!(
        "time: babble+train {learn_s:.1} s, 30 reaches {reach_s:.2} s, total {total_s:.1} s (training epochs {epochs})"
    );
    let s = &open.summary;
    println!(
        "reach open loop: mean {:.3} cm, median {:.3} cm, max {:.3} cm",
        s.mean_cm, s.median_cm, s.max_cm
    );
    if let Some(w) = open
        .trials
        .iter()
        .max_by(|a, b| a.error_cm.total_cmp(&b.error_cm))
    {
        println!(
            "  worst open-loop trial {}: {:.3} cm, nearest sample {:.3}, refused {:?}",
            w.trial, w.error_cm, w.nearest_sample, w.refused
        );
    }
    let s = &refined.summary;
    println!(
        "reach refined:   mean {:.3} cm, median {:.3} cm, max {:.3} cm",
        s.mean_cm, s.median_cm, s.max_cm
    );
    for r in &traj {
        let e = r.end_error_yxz_cm;
        println!(
            "line {}: end error Y/X/Z {:.3} / {:.3} / {:.3} cm, mean {:.3} cm",
            r.variant, e[0], e[1], e[2], r.mean_error_cm
        );
    }
    println!(
        "modulation: mean |error| {:.6} rad ({})",
        m.modulation_mean_abs_rad,
        m.modulation
            .iter()
            .map(|j| format!("{} {:.6}", j.joint, j.mean_abs_rad))
            .collect::<Vec<_>>()
            .join(", ")
    );
    for j in &m.ik {
        println!("ik test {}: rmse {:.5} rad", j.joint, j.rmse_rad);
    }
    Ok(())
}
