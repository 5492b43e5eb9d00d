//! What has been learned so far: the babbling data sets and the trained networks, and the commands that
//! start learning and reaching jobs ([`job_for`]).
//!
//! # Session folder layout (models and data; the MCAP recording beside them is the sessions module's)
//!
//! ```text
//! DIR/models/ik.json                       the 6-25-25-4 inverse model (mlp::Model JSON, format + version)
//! DIR/models/modulation-RShoulderPitch.json  one 1-25-1 modulation net per learned joint
//! DIR/models/modulation-RShoulderRoll.json
//! DIR/models/modulation-RElbowYaw.json
//! DIR/models/modulation-RElbowRoll.json
//! DIR/models/learning.json                 LearningConfig (babbling ranges, CPG parameters, ...) the
//!                                          models were trained with
//! DIR/data/modulation.jsonl                modulation babbling samples, one JSON object a line
//! DIR/data/ik.jsonl                        inverse-model babbling samples, one JSON object a line
//! ```
//!
//! `save DIR` writes all of it (models atomically, data sets atomically) and from then on appends every
//! new babbling sample to `DIR/data/`; `load DIR` reads what is there (a missing model is simply not
//! loaded; a corrupt, wrong-shaped or other-version model is an error naming the file) and attaches
//! `DIR/data/` the same way, so babbling in a later session appends to the same data set.

use crate::cpg::{plateau_delta_joint, CpgParams, ALPHA_RANGE};
use crate::dataset::{self, Appender, IkSample, ModulationSample};
use crate::error::EngineError;

use crate::joints::{Joint, LEARNED_JOINTS};
use crate::mlp::{Model, Optimizer, TrainConfig};
use crate::stats::JointError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What to do when a reach target lies outside the trained workspace.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutOfWorkspace {
    /// Refuse the reach with an error naming the distance.
    Refuse,
    /// Reach anyway, with a warning event.
    Warn,
}

/// An IK babbling sample whose hand-cube detection is ambiguous. Measured through `--camera sim-render`
/// (OpenCV on rendered images; docs/PERFORMANCE.md "Ambiguous hand-cube views while babbling"): about
/// 40 % of the samples are ambiguous, so dropping them costs 1.74x the robot time for the same sample
/// count, and at equal robot time both keeping and resolving train a better model than dropping.
/// Resolving put 17 % of the detector's picks the other way and gave the lowest mean and median reach
/// error at equal robot time (one run each).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AmbiguousSamples {
    /// Take the pose the samples already taken agree with: the orientation nearer those of the
    /// nearest samples in joint space (the arm's own measured angles, no kinematics). With too few
    /// samples yet for neighbours to mean anything, the detector's pick.
    Resolve,
    /// The detector's pick.
    Keep,
    /// Drop the move.
    Drop,
}

/// How learning and reaching behave. Saved with the models (`models/learning.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearningConfig {
    /// Babbling ranges of the four learned joints, radians, chain order. They define the trained
    /// workspace: the region in front of the robot that the camera sees and where a grasp is useful.
    /// Defaults (ShoulderPitch -0.6..1.2, ShoulderRoll -1.0..0.2, ElbowYaw -0.2..2.0, ElbowRoll
    /// 0.2..1.5) keep every joint at least 5° inside its published limits, so no babbling move runs into
    /// a stop, and keep the hand cube in the simulated camera's view over the whole range.
    pub ranges: [(f64, f64); 4],
    /// RWristYaw, held fixed while babbling and reaching (radians).
    pub wrist_yaw: f64,
    /// IK babbling samples when `babble ik` names no count (the paper's 10,000).
    pub ik_samples: usize,
    /// Modulation babbling actions when `babble modulation` names no count; each action moves all four
    /// joints with their own random α and yields one sample per joint.
    pub modulation_samples: usize,
    /// A babbling sample whose joint ends within this distance of a published limit is dropped, rad.
    pub limit_guard: f64,
    /// Encoder readings averaged once the arm has settled (the encoders are noisy).
    pub settle_readings: usize,
    /// The arm has settled when every joint is this close to its command, rad.
    pub settle_tolerance: f64,
    /// Give up waiting for the arm to settle after this long, s.
    pub settle_timeout: f64,
    /// What IK babbling does with a hand-cube detection that is ambiguous (one face seen, the mirror
    /// orientation fitting about as well): see [`AmbiguousSamples`].
    pub ambiguous_samples: AmbiguousSamples,
    /// Progress events every this many samples.
    pub progress_every: usize,
    /// The CPG every action uses (modulation nets are only valid for the parameters they were babbled
    /// with, so these are saved with the models).
    pub cpg: CpgParams,
    /// Optimiser and limits for the modulation nets.
    pub modulation_training: TrainConfig,
    /// Each modulation net is trained this many times from different initial weights and the best
    /// on the test split is kept.
    pub modulation_restarts: usize,
    /// Optimiser and limits for the inverse model.
    pub ik_training: TrainConfig,
    /// Smallest radius of the trained workspace: a reach target whose nearest training sample lies
    /// farther than the radius, in the inverse model's normalised input space (each input scaled to 0..1
    /// over the training data), is outside it. The radius actually used is the larger of this and
    /// `workspace_spacing_factor` times the data set's own sample spacing (see [`WorkspaceIndex`]), so
    /// that a sparse data set (a few hundred samples, or a real arm's first hour) does not refuse
    /// targets that lie between its samples.
    pub workspace_radius: f64,
    /// Multiple of the data set's sample spacing (99th percentile of each sample's distance to its
    /// nearest neighbour) still counted as inside the trained workspace.
    pub workspace_spacing_factor: f64,
    pub out_of_workspace: OutOfWorkspace,
    /// Closed-loop refinement: at most this many corrections after the first move.
    pub refine_iterations: usize,
    /// Refinement stops once the camera sees the hand cube this close to the target, m.
    pub refine_tolerance: f64,
    /// Add every reach's observed (pose, joints) to the IK data set.
    pub keep_learning: bool,
}

impl Default for LearningConfig {
    fn default() -> Self {
        // Measured on the simulator's babbled data (examples/modulation_probe.rs, docs/PERFORMANCE.md
        // "Learning and reaching"): on the sigmoid-hidden 1-25-1 nets Levenberg-Marquardt reaches a
        // 3x smaller Δθ error through the CPG than L-BFGS with 2000 iterations (0.00012 vs 0.00042 rad)
        // in less time; it stalled only on the earlier ReLU-hidden nets. Early stopping ends most
        // restarts well before 400 iterations.
        let modulation_training = TrainConfig {
            optimizer: Optimizer::LevenbergMarquardt,
            max_epochs: 400,
            patience: 80,
            ..TrainConfig::default()
        };
        // Measured on 10,000 simulator samples (docs/PERFORMANCE.md, "Learning and reaching"): Adam's
        // test RMSE keeps falling for thousands of epochs (0.022 rad after 1,500, 0.015 after 4,000,
        // 0.013 after 8,000, with the learning-rate decay spread over the run, seed 1), and the open-loop
        // reach error with it (mean 0.155 -> 0.119 cm from 4,000 to 8,000). With the batched f32
        // minibatch pass an epoch costs ~2.3 ms, so 8,000 epochs (~18 s of one core) fit the 60 s
        // babble + train + reach budget.
        let ik_training = TrainConfig {
            optimizer: Optimizer::Adam,
            max_epochs: 8000,
            patience: 800,
            ..TrainConfig::default()
        };
        LearningConfig {
            ranges: [(-0.6, 1.2), (-1.0, 0.2), (-0.2, 2.0), (0.2, 1.5)],
            wrist_yaw: 0.0,
            ik_samples: 10_000,
            modulation_samples: 300,
            limit_guard: 3f64.to_radians(),
            settle_readings: 8,
            settle_tolerance: 0.006,
            settle_timeout: 2.0,
            ambiguous_samples: AmbiguousSamples::Resolve,
            progress_every: 100,
            cpg: CpgParams::default(),
            modulation_training,
            modulation_restarts: 3,
            ik_training,
            workspace_radius: 0.05,
            workspace_spacing_factor: 2.5,
            out_of_workspace: OutOfWorkspace::Refuse,
            refine_iterations: 4,
            refine_tolerance: 0.0003,
            keep_learning: false,
        }
    }
}

impl LearningConfig {
    /// Check the ranges lie inside the published limits and the numbers make sense.
    pub fn validate(&self) -> Result<(), String> {
        for (j, (lo, hi)) in LEARNED_JOINTS.iter().zip(self.ranges) {
            let s = j.spec();
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(format!("babbling range of {j}: {lo}..{hi} is not a range"));
            }
            if lo < s.min || hi > s.max {
                return Err(format!(
                    "babbling range of {j}: {lo:.3}..{hi:.3} rad leaves the joint's limits {:.3}..{:.3}",
                    s.min, s.max
                ));
            }
        }
        let w = Joint::RWristYaw.spec();
        if !(self.wrist_yaw > w.min && self.wrist_yaw < w.max) {
            return Err(format!(
                "wrist_yaw {} is outside RWristYaw's limits",
                self.wrist_yaw
            ));
        }
        if self.settle_readings == 0
            || self.settle_tolerance.is_nan()
            || self.settle_tolerance <= 0.0
            || self.settle_timeout.is_nan()
            || self.settle_timeout <= 0.0
        {
            return Err("settle_readings, settle_tolerance and settle_timeout must be > 0".into());
        }
        self.cpg.validate().map_err(|e| e.to_string())
    }
}

/// One point of a modulation curve (Fig. 2): Δθ and the α the net gives for it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub delta: f64,
    pub alpha: f64,
}

/// What training one modulation net produced, for the TUI and `expect`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModulationNetSummary {
    pub joint: Joint,
    pub samples: usize,
    pub epochs: usize,
    /// Test RMSE in α units.
    pub test_rmse: f64,
    /// Δθ error (rad) on the test split: plateau_delta(net(Δθ)) - Δθ, the joint-space effect of the
    /// net's error.
    pub delta_error: JointError,
    /// The net's α(Δθ) over the babbled Δθ range (Fig. 2).
    pub curve: Vec<CurvePoint>,
}

/// What training the inverse model produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IkNetSummary {
    pub samples: usize,
    pub epochs: usize,
    pub train_rmse: f64,
    /// Test RMSE over the four joints, rad.
    pub test_rmse: f64,
    /// Per-joint error on the test split with histograms (Fig. 3, bottom).
    pub joints: Vec<JointError>,
}

/// A snapshot for the state and for script `expect learned.xxx`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LearnedSummary {
    pub modulation_samples: usize,
    pub ik_samples: usize,
    pub modulation_trained: bool,
    pub ik_trained: bool,
    /// Where new babbling samples are appended, if a folder is attached.
    pub data_dir: Option<String>,
    pub modulation: Vec<ModulationNetSummary>,
    pub ik: Option<IkNetSummary>,
}

/// Normalised IK inputs of the training data, for the nearest-sample (trained workspace) check. Brute
/// force: 10,000 samples × 6 inputs take a few tens of microseconds, far below one control period.
///
/// Its `spacing` is how far apart the training samples lie: the 99th percentile, over (up to
/// [`SPACING_PROBES`] evenly picked) samples, of the distance to the nearest other sample. 10,000
/// samples of a 4-joint arm fill a 4-dimensional sheet in the 6-dimensional input space, about ten
/// samples along each of its directions, so a target midway between samples can lie 0.1 from the
/// nearest one; a fixed radius cannot suit both that and a few hundred samples.
#[derive(Debug, Clone, Default)]
pub struct WorkspaceIndex {
    points: Vec<[f64; 6]>,
    spacing: f64,
}

/// Samples whose nearest-neighbour distance estimates the spacing (each probe costs one scan).
pub const SPACING_PROBES: usize = 1000;

fn squared_distance(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

impl WorkspaceIndex {
    pub fn build(model: &Model, samples: &[IkSample]) -> WorkspaceIndex {
        let points = samples
            .iter()
            .map(|s| {
                let mut p = [0.0; 6];
                model.normalizer.normalize_into(&s.pose.features(), &mut p);
                p
            })
            .collect::<Vec<[f64; 6]>>();
        let stride = points.len().div_ceil(SPACING_PROBES).max(1);
        let mut nn: Vec<f64> = (0..points.len())
            .step_by(stride)
            .map(|i| {
                points
                    .iter()
                    .enumerate()
                    .filter(|(k, _)| *k != i)
                    .map(|(_, p)| squared_distance(p, &points[i]))
                    .fold(f64::INFINITY, f64::min)
                    .sqrt()
            })
            .filter(|d| d.is_finite())
            .collect();
        nn.sort_by(f64::total_cmp);
        let spacing = match nn.len() {
            0 => 0.0,
            n => nn[((n - 1) as f64 * 0.99).round() as usize],
        };
        WorkspaceIndex { points, spacing }
    }

    /// Indices of the `k` training samples nearest to `features` (normalised input space), nearest first.
    pub fn k_nearest(&self, model: &Model, features: &[f64; 6], k: usize) -> Vec<usize> {
        let mut q = [0.0; 6];
        model.normalizer.normalize_into(features, &mut q);
        let mut d: Vec<(f64, usize)> = self
            .points
            .iter()
            .enumerate()
            .map(|(i, p)| (squared_distance(p, &q), i))
            .collect();
        let k = k.min(d.len());
        if k == 0 {
            return Vec::new();
        }
        d.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
        d.truncate(k);
        d.sort_by(|a, b| a.0.total_cmp(&b.0));
        d.into_iter().map(|(_, i)| i).collect()
    }

    /// The training samples' spacing (see the type's docs), normalised input units.
    pub fn spacing(&self) -> f64 {
        self.spacing
    }

    /// The radius of the trained workspace under `config` (see `LearningConfig::workspace_radius`).
    pub fn radius(&self, config: &LearningConfig) -> f64 {
        config
            .workspace_radius
            .max(config.workspace_spacing_factor * self.spacing)
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Distance (normalised input units) from `features` to the nearest training sample, and that
    /// sample's index in the data set (infinity and None for an empty index).
    pub fn nearest(&self, model: &Model, features: &[f64; 6]) -> (f64, Option<usize>) {
        let mut q = [0.0; 6];
        model.normalizer.normalize_into(features, &mut q);
        let mut best = (f64::INFINITY, None);
        for (i, p) in self.points.iter().enumerate() {
            let d = squared_distance(p, &q);
            if d < best.0 {
                best = (d, Some(i));
            }
        }
        (best.0.sqrt(), best.1)
    }
}

/// Data sets, models and the folder new samples go to.
#[derive(Default)]
pub struct Learned {
    pub config: LearningConfig,
    pub modulation_data: Vec<ModulationSample>,
    pub ik_data: Vec<IkSample>,
    pub modulation_nets: [Option<Model>; 4],
    pub ik_net: Option<Model>,
    pub workspace: WorkspaceIndex,
    pub modulation_summaries: Vec<ModulationNetSummary>,
    pub ik_summary: Option<IkNetSummary>,
    data_dir: Option<PathBuf>,
    modulation_writer: Option<Appender>,
    ik_writer: Option<Appender>,
}

/// File name of a joint's modulation net inside `DIR/models/`.
pub fn modulation_file(joint: Joint) -> String {
    format!("modulation-{}.json", joint.name())
}
pub const IK_MODEL_FILE: &str = "ik.json";
pub const CONFIG_FILE: &str = "learning.json";

fn file_err(what: &'static str, path: &Path, reason: impl ToString) -> EngineError {
    EngineError::File {
        what,
        path: path.display().to_string(),
        reason: reason.to_string(),
    }
}

fn data_err(e: dataset::DataError) -> EngineError {
    EngineError::Invalid(e.to_string())
}

impl Learned {
    pub fn summary(&self) -> LearnedSummary {
        LearnedSummary {
            modulation_samples: self.modulation_data.len(),
            ik_samples: self.ik_data.len(),
            modulation_trained: self.modulation_nets.iter().all(Option::is_some),
            ik_trained: self.ik_net.is_some(),
            data_dir: self.data_dir.as_ref().map(|d| d.display().to_string()),
            modulation: self.modulation_summaries.clone(),
            ik: self.ik_summary.clone(),
        }
    }

    pub fn data_dir(&self) -> Option<&Path> {
        self.data_dir.as_deref()
    }

    /// All four modulation nets, when trained.
    pub fn modulation_models(&self) -> Option<[&Model; 4]> {
        let [a, b, c, d] = &self.modulation_nets;
        Some([a.as_ref()?, b.as_ref()?, c.as_ref()?, d.as_ref()?])
    }

    /// Both kinds of net are trained (or loaded); otherwise a not-ready error for `who` ("reach",
    /// "grasp") saying what to do first.
    pub fn require_models(&self, who: &str) -> Result<(), EngineError> {
        if self.ik_net.is_none() {
            return Err(EngineError::NotReady(format!(
                "{who}: no inverse model; `babble ik` and `train ik` (or `load DIR`) first"
            )));
        }
        if self.modulation_models().is_none() {
            return Err(EngineError::NotReady(format!(
                "{who}: no modulation nets; `babble modulation` and `train modulation` (or `load DIR`) first"
            )));
        }
        Ok(())
    }

    /// α for a wanted Δθ on learned joint `i`: the modulation net when trained, else the CPG's own
    /// plateau curve inverted (the "direct CPG" that babbling starts from). Clamped to the α range.
    pub fn alpha_for(&self, i: usize, delta: f64) -> f64 {
        let a = match &self.modulation_nets[i] {
            Some(m) => m.predict(&[delta])[0],
            None => invert_plateau(delta, i, &self.config.cpg),
        };
        if a.is_finite() {
            a.clamp(-ALPHA_RANGE, ALPHA_RANGE)
        } else {
            0.0
        }
    }

    /// Attach a folder: new samples are appended to `dir/modulation.jsonl` and `dir/ik.jsonl`. Returns
    /// warnings (a torn last line cut off).
    pub fn attach_data_dir(&mut self, dir: &Path) -> Result<Vec<String>, EngineError> {
        let (m, w1) = Appender::open(&dir.join(dataset::MODULATION_FILE)).map_err(data_err)?;
        let (i, w2) = Appender::open(&dir.join(dataset::IK_FILE)).map_err(data_err)?;
        self.modulation_writer = Some(m);
        self.ik_writer = Some(i);
        self.data_dir = Some(dir.to_path_buf());
        Ok(w1.into_iter().chain(w2).collect())
    }

    /// Keep a modulation sample: in memory and, with a folder attached, on disk at once.
    pub fn add_modulation_sample(&mut self, s: ModulationSample) -> Result<(), EngineError> {
        if let Some(w) = self.modulation_writer.as_mut() {
            w.append(&s).map_err(data_err)?;
        }
        self.modulation_data.push(s);
        Ok(())
    }

    pub fn add_ik_sample(&mut self, s: IkSample) -> Result<(), EngineError> {
        if let Some(w) = self.ik_writer.as_mut() {
            w.append(&s).map_err(data_err)?;
        }
        self.ik_data.push(s);
        Ok(())
    }

    /// Store a trained inverse model and index its training data for the workspace check.
    pub fn set_ik_model(&mut self, model: Model) {
        self.workspace = WorkspaceIndex::build(&model, &self.ik_data);
        self.ik_net = Some(model);
    }

    /// Write models, config and data sets to `dir` (see the module docs), then append there.
    pub fn save(&mut self, dir: &Path) -> Result<Vec<String>, EngineError> {
        self.write_models(dir)?;
        let data = dir.join("data");
        let same = self
            .data_dir
            .as_ref()
            .is_some_and(|d| d.canonicalize().ok() == data.canonicalize().ok() && data.exists());
        if !same {
            self.write_data(&data)?;
        }
        self.attach_data_dir(&data)
    }

    /// A copy of models, config and data sets in `dir`, the same files [`Learned::save`] writes, with
    /// new samples still going where they went: a recording keeps what was learned before it started,
    /// so a rerun starts from it.
    pub fn save_copy(&self, dir: &Path) -> Result<(), EngineError> {
        self.write_models(dir)?;
        self.write_data(&dir.join("data"))
    }

    /// New samples stay in memory only (a replay's engine must not append to a session's data sets).
    pub fn detach_data_dir(&mut self) {
        self.modulation_writer = None;
        self.ik_writer = None;
        self.data_dir = None;
    }

    fn write_data(&self, data: &Path) -> Result<(), EngineError> {
        dataset::write_all(&data.join(dataset::MODULATION_FILE), &self.modulation_data).map_err(data_err)?;
        dataset::write_all(&data.join(dataset::IK_FILE), &self.ik_data).map_err(data_err)
    }

    fn write_models(&self, dir: &Path) -> Result<(), EngineError> {
        let models = dir.join("models");
        std::fs::create_dir_all(&models).map_err(|e| file_err("model folder", &models, e))?;
        if let Some(m) = &self.ik_net {
            let p = models.join(IK_MODEL_FILE);
            m.save(&p).map_err(|e| file_err("model", &p, e))?;
        }
        for (j, m) in LEARNED_JOINTS.iter().zip(&self.modulation_nets) {
            if let Some(m) = m {
                let p = models.join(modulation_file(*j));
                m.save(&p).map_err(|e| file_err("model", &p, e))?;
            }
        }
        let p = models.join(CONFIG_FILE);
        let text = serde_json::to_string_pretty(&self.config).map_err(|e| file_err("config", &p, e))?;
        let tmp = p.with_extension("json.partial");
        std::fs::write(&tmp, text).map_err(|e| file_err("config", &p, e))?;
        std::fs::rename(&tmp, &p).map_err(|e| file_err("config", &p, e))
    }

    /// Read models, config and data sets from `dir` and append new samples there.
    pub fn load(&mut self, dir: &Path) -> Result<Vec<String>, EngineError> {
        if !dir.is_dir() {
            return Err(file_err("session folder", dir, "not a folder"));
        }
        let models = dir.join("models");
        let mut config = self.config.clone();
        let p = models.join(CONFIG_FILE);
        if p.exists() {
            let text = std::fs::read_to_string(&p).map_err(|e| file_err("config", &p, e))?;
            config = serde_json::from_str(&text).map_err(|e| file_err("config", &p, e))?;
            config.validate().map_err(|e| file_err("config", &p, e))?;
        }
        let p = models.join(IK_MODEL_FILE);
        let ik = if p.exists() {
            Some(Model::load_expecting(&p, 6, 4).map_err(|e| file_err("model", &p, e))?)
        } else {
            None
        };
        let mut nets: [Option<Model>; 4] = Default::default();
        for (j, slot) in LEARNED_JOINTS.iter().zip(nets.iter_mut()) {
            let p = models.join(modulation_file(*j));
            if p.exists() {
                *slot = Some(Model::load_expecting(&p, 1, 1).map_err(|e| file_err("model", &p, e))?);
            }
        }
        let data = dir.join("data");
        let mut warnings = Vec::new();
        let m = dataset::load::<ModulationSample>(&data.join(dataset::MODULATION_FILE)).map_err(data_err)?;
        let i = dataset::load::<IkSample>(&data.join(dataset::IK_FILE)).map_err(data_err)?;
        warnings.extend(m.torn_tail);
        warnings.extend(i.torn_tail);
        // Everything read fine: only now replace what we had.
        self.config = config;
        self.modulation_data = m.samples;
        self.ik_data = i.samples;
        self.modulation_nets = nets;
        self.modulation_summaries.clear();
        self.ik_summary = None;
        self.ik_net = None;
        self.workspace = WorkspaceIndex::default();
        if let Some(model) = ik {
            self.set_ik_model(model);
        }
        warnings.extend(self.attach_data_dir(&data)?);
        Ok(warnings)
    }
}

/// α with `plateau_delta_joint(α) = delta` (bisection; the curve is odd and strictly increasing),
/// clamped to the α range when delta is beyond what the CPG can do.
pub fn invert_plateau(delta: f64, joint: usize, params: &CpgParams) -> f64 {
    let (mut lo, mut hi) = (-ALPHA_RANGE, ALPHA_RANGE);
    if delta <= plateau_delta_joint(lo, joint, params) {
        return lo;
    }
    if delta >= plateau_delta_joint(hi, joint, params) {
        return hi;
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if plateau_delta_joint(mid, joint, params) < delta {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_ambiguity_policy_in_learning_json_names_the_file_and_the_choices() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("models")).unwrap();
        let mut json = serde_json::to_value(LearningConfig::default()).unwrap();
        json["ambiguous_samples"] = "maybe".into();
        let file = dir.path().join("models").join(CONFIG_FILE);
        std::fs::write(&file, serde_json::to_string_pretty(&json).unwrap()).unwrap();
        let err = Learned::default().load(dir.path()).unwrap_err().to_string();
        assert!(err.contains(&file.display().to_string()), "{err}");
        assert!(err.contains("unknown variant `maybe`"), "{err}");
        assert!(err.contains("`resolve`, `keep`, `drop`"), "{err}");
        // A file from before the policy existed loads with the default.
        json.as_object_mut().unwrap().remove("ambiguous_samples");
        std::fs::write(&file, serde_json::to_string_pretty(&json).unwrap()).unwrap();
        let mut learned = Learned::default();
        learned.load(dir.path()).unwrap();
        assert_eq!(learned.config.ambiguous_samples, AmbiguousSamples::Resolve);
    }

    #[test]
    fn plateau_inverse_round_trips() {
        let p = CpgParams::default();
        for j in 0..4 {
            for &a in &[-0.9, -0.3, 0.0, 0.2, 0.77] {
                let d = plateau_delta_joint(a, j, &p);
                assert!((invert_plateau(d, j, &p) - a).abs() < 1e-9);
            }
        }
        assert_eq!(invert_plateau(100.0, 0, &p), ALPHA_RANGE);
    }

    #[test]
    fn workspace_radius_follows_the_data_sets_spacing() {
        use crate::mlp::ModelShape;
        use crate::pose::Pose;
        // Samples on a regular 4-D grid of positions/orientations; after normalisation to 0..1 their
        // nearest neighbours lie 1/(k-1) apart.
        let k = 5;
        let mut samples = Vec::new();
        for a in 0..k {
            for b in 0..k {
                for c in 0..k {
                    for d in 0..k {
                        let f = |i: usize| i as f64 / (k - 1) as f64;
                        samples.push(IkSample {
                            pose: Pose::new([f(a), f(b), f(c)], [f(d), 0.0, 0.0]),
                            joints: [0.0; 4],
                        });
                    }
                }
            }
        }
        let inputs: Vec<[f64; 6]> = samples.iter().map(|s| s.pose.features()).collect();
        let targets: Vec<[f64; 4]> = samples.iter().map(|s| s.joints).collect();
        let trainer = crate::mlp::Trainer::with_split(
            &ModelShape::inverse_model(),
            (&inputs, &targets),
            (&inputs[..4], &targets[..4]),
            TrainConfig::default(),
        )
        .unwrap();
        let model = trainer.best_model();
        let index = WorkspaceIndex::build(&model, &samples);
        assert!((index.spacing() - 0.25).abs() < 1e-9, "{}", index.spacing());
        let config = LearningConfig::default();
        assert!((index.radius(&config) - config.workspace_spacing_factor * 0.25).abs() < 1e-9);
        // A point between grid nodes is inside; one far off the grid is not.
        let (near, _) = index.nearest(&model, &Pose::new([0.1, 0.1, 0.1], [0.1, 0.0, 0.0]).features());
        assert!(near < index.radius(&config));
        let (far, _) = index.nearest(&model, &Pose::new([3.0, 0.5, 0.5], [0.5, 0.0, 0.0]).features());
        assert!(far > index.radius(&config), "{far}");
        // An empty data set has no spacing and falls back to the configured floor.
        let empty = WorkspaceIndex::build(&model, &[]);
        assert_eq!(empty.radius(&config), config.workspace_radius);
    }

    /// The default modulation training (optimiser, iterations, restarts) on data like the simulator's
    /// babbling gives: α uniform in [-1, 1], Δθ from the CPG plus Gaussian noise of 0.0005 rad (the
    /// difference of two 8-reading means of σ = 0.001 encoders; the simulator's babbled Δθ lie
    /// 0.00046-0.00051 rad RMS off the CPG curve). The error that matters is the Δθ the CPG makes with the
    /// net's α minus the wanted one, on a noise-free grid over the inner 90% of the babbled range.
    #[test]
    fn default_modulation_training_meets_the_goal_on_noisy_babbling_data() {
        use crate::mlp::{ModelShape, Trainer};
        use rand::{Rng, SeedableRng};
        use rand_distr::{Distribution, Normal};
        let config = LearningConfig::default();
        let p = &config.cpg;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let noise = Normal::new(0.0, 0.0005).unwrap();
        for joint in [0, 2] {
            let alphas: Vec<f64> = (0..350).map(|_| rng.random_range(-1.0..1.0)).collect();
            let xs: Vec<[f64; 1]> = alphas
                .iter()
                .map(|&a| [plateau_delta_joint(a, joint, p) + noise.sample(&mut rng)])
                .collect();
            let ys: Vec<[f64; 1]> = alphas.iter().map(|&a| [a]).collect();
            let best = (0..config.modulation_restarts)
                .map(|r| {
                    let tc = TrainConfig {
                        init_seed: Some(config.modulation_training.seed + 1 + r as u64),
                        ..config.modulation_training.clone()
                    };
                    let mut t = Trainer::new(&ModelShape::modulation(), &xs, &ys, tc).unwrap();
                    t.run();
                    t
                })
                .min_by(|a, b| a.best_test_rmse().total_cmp(&b.best_test_rmse()))
                .unwrap();
            let model = best.best_model();
            let (lo, hi) = (
                plateau_delta_joint(-0.9, joint, p),
                plateau_delta_joint(0.9, joint, p),
            );
            let errors: Vec<f64> = (0..=400)
                .map(|k| {
                    let wanted = lo + (hi - lo) * k as f64 / 400.0;
                    let a = model.predict(&[wanted])[0].clamp(-ALPHA_RANGE, ALPHA_RANGE);
                    (plateau_delta_joint(a, joint, p) - wanted).abs()
                })
                .collect();
            let mean = errors.iter().sum::<f64>() / errors.len() as f64;
            assert!(mean <= 0.0003, "joint {joint}: mean modulation error {mean} rad");
        }
    }

    #[test]
    fn default_config_is_valid_and_bad_ranges_are_named() {
        assert!(LearningConfig::default().validate().is_ok());
        let mut c = LearningConfig::default();
        c.ranges[1] = (-1.0, 0.5);
        let e = c.validate().unwrap_err();
        assert!(e.contains("RShoulderRoll"), "{e}");
    }
}
