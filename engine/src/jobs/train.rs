//! Training (`train modulation|ik [epochs=N]`): one epoch per step for every net still training, a
//! `training_epoch` event each.

use crate::dataset::ModulationSample;
use crate::error::EngineError;
use crate::event::Event;
use crate::job::{Job, JobCtx, JobStatus};
use crate::joints::LEARNED_JOINTS;
use crate::learned::{CurvePoint, IkNetSummary, Learned, ModulationNetSummary};
use crate::mlp::{ModelShape, TrainConfig, Trainer};
use crate::stats::joint_error;
use crate::summary::{
    IkTrainingSummary, JobSummary, JobView, ModulationNetTraining, ModulationTrainingSummary, NetTrainingView,
};

pub struct TrainJob {
    kind: crate::command::NetKind,
    /// One trainer (IK) or four times the restarts (modulation, chain order, joint-major).
    trainers: Vec<(String, Trainer, bool)>,
    samples: Vec<usize>,
}

fn train_config(base: &TrainConfig, epochs: Option<usize>) -> TrainConfig {
    let mut c = base.clone();
    if let Some(e) = epochs {
        c.max_epochs = e.max(1);
    }
    c
}

impl TrainJob {
    pub fn modulation(learned: &Learned, epochs: Option<usize>) -> Result<TrainJob, EngineError> {
        let mut trainers = Vec::new();
        let mut samples = Vec::new();
        for j in LEARNED_JOINTS {
            let data: Vec<&ModulationSample> =
                learned.modulation_data.iter().filter(|s| s.joint == j).collect();
            if data.len() < 10 {
                return Err(EngineError::NotReady(format!(
                    "train modulation: {j} has {} samples; babble modulation first (at least 10 per joint)",
                    data.len()
                )));
            }
            let inputs: Vec<[f64; 1]> = data.iter().map(|s| [s.delta]).collect();
            let targets: Vec<[f64; 1]> = data.iter().map(|s| [s.alpha]).collect();
            // Several restarts from other initial weights (the split stays the same, so their test
            // RMSEs compare); the best one is kept. A 1-25-1 net trains in milliseconds, and one
            // unlucky start can stall an optimiser at ten times the error of the others.
            let base = train_config(&learned.config.modulation_training, epochs);
            for r in 0..learned.config.modulation_restarts.max(1) {
                let mut config = base.clone();
                config.init_seed = Some(base.seed.wrapping_add(1 + r as u64));
                let t = Trainer::new(&ModelShape::modulation(), &inputs, &targets, config)
                    .map_err(|e| EngineError::Invalid(format!("train modulation {j}: {e}")))?;
                let name = match r {
                    0 => format!("modulation.{}", j.name()),
                    _ => format!("modulation.{}#{}", j.name(), r + 1),
                };
                trainers.push((name, t, false));
            }
            samples.push(data.len());
        }
        Ok(TrainJob {
            kind: crate::command::NetKind::Modulation,
            trainers,
            samples,
        })
    }

    pub fn ik(learned: &Learned, epochs: Option<usize>) -> Result<TrainJob, EngineError> {
        let n = learned.ik_data.len();
        if n < 50 {
            return Err(EngineError::NotReady(format!(
                "train ik: {n} samples; babble ik first (at least 50)"
            )));
        }
        let inputs: Vec<[f64; 6]> = learned.ik_data.iter().map(|s| s.pose.features()).collect();
        let targets: Vec<[f64; 4]> = learned.ik_data.iter().map(|s| s.joints).collect();
        let t = Trainer::new(
            &ModelShape::inverse_model(),
            &inputs,
            &targets,
            train_config(&learned.config.ik_training, epochs),
        )
        .map_err(|e| EngineError::Invalid(format!("train ik: {e}")))?;
        Ok(TrainJob {
            kind: crate::command::NetKind::Ik,
            trainers: vec![("ik".into(), t, false)],
            samples: vec![n],
        })
    }

    fn finish(&mut self, learned: &mut Learned) -> JobSummary {
        match self.kind {
            crate::command::NetKind::Modulation => {
                let mut summaries = Vec::new();
                let restarts = self.trainers.len() / self.samples.len().max(1);
                for (i, n) in self.samples.iter().enumerate() {
                    // The restart with the best test RMSE (the trainers are joint-major).
                    let Some((_, t, _)) = self.trainers[i * restarts..(i + 1) * restarts]
                        .iter()
                        .min_by(|a, b| a.1.best_test_rmse().total_cmp(&b.1.best_test_rmse()))
                    else {
                        continue;
                    };
                    let model = t.best_model();
                    let joint = LEARNED_JOINTS[i];
                    let data: Vec<&ModulationSample> = learned
                        .modulation_data
                        .iter()
                        .filter(|s| s.joint == joint)
                        .collect();
                    let (_, test_idx) = t.split_indices();
                    // Joint-space effect of the net's error: the Δθ the CPG makes with the net's α.
                    let delta_errors: Vec<f64> = test_idx
                        .iter()
                        .filter_map(|&k| data.get(k))
                        .map(|s| {
                            let a = model.predict(&[s.delta])[0].clamp(-1.0, 1.0);
                            crate::cpg::plateau_delta_joint(a, i, &learned.config.cpg) - s.delta
                        })
                        .collect();
                    let (lo, hi) = data.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), s| {
                        (l.min(s.delta), h.max(s.delta))
                    });
                    let curve = (0..=40)
                        .map(|k| {
                            let delta = lo + (hi - lo) * k as f64 / 40.0;
                            CurvePoint {
                                delta,
                                alpha: model.predict(&[delta])[0],
                            }
                        })
                        .collect();
                    summaries.push(ModulationNetSummary {
                        joint,
                        samples: *n,
                        epochs: t.epochs_done(),
                        test_rmse: t.best_test_rmse(),
                        delta_error: joint_error(joint, &delta_errors, 21),
                        curve,
                    });
                    learned.modulation_nets[i] = Some(model);
                }
                let out = JobSummary::ModulationTraining(ModulationTrainingSummary {
                    net: "modulation".into(),
                    joints: summaries
                        .iter()
                        .map(|s| ModulationNetTraining {
                            joint: s.joint,
                            samples: s.samples,
                            epochs: s.epochs,
                            test_rmse_alpha: s.test_rmse,
                            delta_mean_abs_rad: s.delta_error.mean_abs_rad,
                        })
                        .collect(),
                    delta_mean_abs_rad: crate::stats::stats(
                        &summaries
                            .iter()
                            .map(|s| s.delta_error.mean_abs_rad)
                            .collect::<Vec<_>>(),
                    )
                    .0,
                });
                learned.modulation_summaries = summaries;
                out
            }
            crate::command::NetKind::Ik => {
                let (_, t, _) = &self.trainers[0];
                let model = t.best_model();
                let errors = t.test_errors();
                let joints: Vec<_> = LEARNED_JOINTS
                    .iter()
                    .zip(&errors)
                    .map(|(j, e)| joint_error(*j, e, 21))
                    .collect();
                let last = t.last_report();
                let summary = IkNetSummary {
                    samples: self.samples[0],
                    epochs: t.epochs_done(),
                    train_rmse: last.map(|r| r.train_rmse).unwrap_or(f64::NAN),
                    test_rmse: t.best_test_rmse(),
                    joints,
                };
                let out = JobSummary::IkTraining(IkTrainingSummary {
                    net: "ik".into(),
                    samples: summary.samples,
                    epochs: summary.epochs,
                    test_rmse: summary.test_rmse,
                    joint_rmse: summary.joints.iter().map(|j| j.rmse_rad).collect(),
                });
                learned.ik_summary = Some(summary);
                learned.set_ik_model(model);
                out
            }
        }
    }
}

impl Job for TrainJob {
    fn name(&self) -> String {
        match self.kind {
            crate::command::NetKind::Modulation => "train modulation".into(),
            crate::command::NetKind::Ik => "train ik".into(),
        }
    }
    fn moves_arm(&self) -> bool {
        false
    }
    fn progress(&self) -> (u64, u64) {
        let done = self.trainers.iter().map(|(_, t, _)| t.epochs_done() as u64).sum();
        let total = self
            .trainers
            .iter()
            .map(|(_, t, _)| t.config().max_epochs as u64)
            .sum();
        (done, total)
    }
    fn snapshot(&self) -> JobView {
        JobView::Training(
            self.trainers
                .iter()
                .map(|(n, t, _)| NetTrainingView {
                    net: n.clone(),
                    epoch: t.epochs_done(),
                    best_test_rmse: t.best_test_rmse(),
                    last: t.last_report(),
                })
                .collect(),
        )
    }
    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError> {
        let mut all_done = true;
        for (name, t, finished) in self.trainers.iter_mut() {
            if *finished {
                continue;
            }
            if t.is_done() {
                *finished = true;
                continue;
            }
            let r = t.epoch();
            all_done = false;
            let time = ctx.now();
            ctx.emit(Event::TrainingEpoch {
                time,
                net: name.clone(),
                epoch: r.epoch,
                train_rmse: r.train_rmse,
                test_rmse: r.test_rmse,
            });
        }
        if all_done {
            return Ok(JobStatus::Done(self.finish(ctx.learned)));
        }
        Ok(JobStatus::Running)
    }
}
