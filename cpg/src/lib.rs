//! The MLMP-CPG of the paper (section II, eqs. 1-6), as `shared/DESIGN.md` defines it: per joint two
//! Rowat-Selverston rhythm-generator (RG) neurons, extensor and flexor, each feeding a pattern-formation
//! (PF) neuron and a motor neuron (MN); the joint moves by `Δθ = K_j (MN_E - MN_F)` from `θ_init`.
//!
//! # How one plateau action works
//! * Rest: with the plateau preset (σs = 0.1, σf = 5, A_f = 5, E_s = 0, τs = 20 τm) the RG cell is
//!   bistable: `fast(V) + σs V = 0` has the stable roots `V = ±4.5444` and the saddle `V = 0`. Both neurons
//!   rest in the lower state, so `PF_E = PF_F`, `MN_E = MN_F` and `Δθ = 0` whatever α is.
//!   (DESIGN.md reads "rest" loosely; the paper does not say which state. `V = 0` cannot be the rest of
//!   this preset: it is a saddle and any perturbation flips the cell, so we rest in the lower stable state.)
//! * A short positive `i_inj` pulse on the extensor flips it onto its plateau (`V ≈ +4.54`), which holds
//!   after the pulse ends. The flexor stays down, so `PF_F = sigmoid(-α w V_up) = 1 - PF_E`, which makes
//!   `Δθ(α)` an odd, strictly increasing function of α: its sign sets the direction, its size the
//!   amplitude ([`plateau_delta`] gives the settled value).
//! * All joints of one [`CpgAction`] get the same pulse at the same time and share the same time
//!   constants, so they start and end together; only α (spatial coordination) differs per joint.
//! * After the plateau has settled (`motion_duration`, 150 τm by default, where the remaining drift of
//!   Δθ is below 1e-4 rad) `θ_init` takes the new angle and a negative pulse returns the extensor to rest.
//!   During that release phase the MN output is disconnected from the joint (the target is held), so the
//!   CPG returns to rest without moving the joint. This gating is our addition: the paper does not say how
//!   the CPG returns.
//!
//! Integration is classic RK4 on a fixed internal grid (`dt`, τm/10 by default); the pulse edges lie on the
//! grid, so the result does not depend on the period at which the caller asks for targets.
//!
//! Motion shape: with the paper's preset the flip itself takes about 2 τm (10 ms at the default τm of
//! 5 ms), and the small overshoot (~8% of the V swing, squashed by the PF sigmoid) decays with τs. The
//! target therefore behaves like a quick step whose speed the arm's speed-limit decorator bounds; τm (and
//! with it the whole action) is configurable.

use serde::{Deserialize, Serialize};

/// Parameters of one Rowat-Selverston RG neuron (eqs. 1-4). Times are given relative to τm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RgParams {
    /// σs: potassium (slow) conductance, eq. 4.
    pub sigma_s: f64,
    /// σf: calcium (fast) conductance, eq. 3.
    pub sigma_f: f64,
    /// A_f: width of the N-shaped current-voltage curve, eq. 3.
    pub a_f: f64,
    /// E_s: reversal potential, eq. 4.
    pub e_s: f64,
    /// τs / τm (eq. 2 needs τm < τs).
    pub tau_s_over_tau_m: f64,
}

impl RgParams {
    /// The plateau preset of DESIGN.md: bistable, a pulse flips it up and it stays up.
    pub const fn plateau() -> Self {
        RgParams {
            sigma_s: 0.1,
            sigma_f: 5.0,
            a_f: 5.0,
            e_s: 0.0,
            tau_s_over_tau_m: 20.0,
        }
    }

    /// A quiescent cell: `fast` is monotonic (σf < 1), so `V = E_s` is the only equilibrium and it is
    /// stable; after a pulse the cell returns to rest.
    pub const fn quiescent() -> Self {
        RgParams {
            sigma_s: 1.0,
            sigma_f: 0.5,
            a_f: 1.0,
            e_s: 0.0,
            tau_s_over_tau_m: 20.0,
        }
    }

    /// An oscillating cell: σs > σf - 1 leaves a single equilibrium, on the middle branch of the N curve,
    /// and σf - 1 > τm/τs makes it unstable, so the trajectory settles on a relaxation limit cycle.
    pub const fn oscillatory() -> Self {
        RgParams {
            sigma_s: 2.0,
            sigma_f: 2.0,
            a_f: 1.0,
            e_s: 0.0,
            tau_s_over_tau_m: 20.0,
        }
    }

    /// Eq. 3: `fast(V, σf) = V - A_f tanh((σf / A_f) V)`.
    pub fn fast(&self, v: f64) -> f64 {
        v - self.a_f * (self.sigma_f / self.a_f * v).tanh()
    }

    /// Eq. 4: `q∞(V) = σs (V - E_s)`.
    pub fn q_inf(&self, v: f64) -> f64 {
        self.sigma_s * (v - self.e_s)
    }

    /// Equilibria of eqs. 1-2 under a constant injected current: the roots of `fast(V) + q∞(V) = i_inj`,
    /// ascending. Found by scanning [-50, 50] in steps of 0.05 and bisecting each sign change.
    pub fn equilibria(&self, i_inj: f64) -> Vec<f64> {
        let g = |v: f64| self.fast(v) + self.q_inf(v) - i_inj;
        let mut roots = Vec::new();
        // A 0.05 step separates the roots of every preset here (they lie at least ~1 apart).
        let (lo_end, hi_end, n) = (-50.0_f64, 50.0_f64, 2_000);
        let step = (hi_end - lo_end) / n as f64;
        let mut a = lo_end;
        let mut ga = g(a);
        for k in 1..=n {
            let b = lo_end + k as f64 * step;
            let gb = g(b);
            if ga == 0.0 {
                roots.push(a);
            } else if ga * gb < 0.0 {
                let (mut lo, mut hi, mut glo) = (a, b, ga);
                for _ in 0..80 {
                    let mid = 0.5 * (lo + hi);
                    let gm = g(mid);
                    if glo * gm <= 0.0 {
                        hi = mid;
                    } else {
                        lo = mid;
                        glo = gm;
                    }
                }
                roots.push(0.5 * (lo + hi));
            }
            a = b;
            ga = gb;
        }
        roots
    }

    /// Whether the equilibrium at `v` is linearly stable (trace < 0 and det > 0 of the Jacobian).
    pub fn is_stable(&self, v: f64) -> bool {
        let s = (self.sigma_f / self.a_f * v).cosh().recip().powi(2);
        let dfast = 1.0 - self.sigma_f * s;
        // In units of τm: J = [[-dfast, -1], [σs/r, -1/r]] with r = τs/τm.
        let r = self.tau_s_over_tau_m;
        let trace = -dfast - 1.0 / r;
        let det = dfast / r + self.sigma_s / r;
        trace < 0.0 && det > 0.0
    }

    /// The rest state with no injected current: the lowest stable equilibrium, or the lowest equilibrium
    /// when none is stable (the oscillatory preset, whose "rest" is its unstable centre).
    pub fn rest(&self) -> RgNeuron {
        let eq = self.equilibria(0.0);
        let v = eq
            .iter()
            .copied()
            .find(|&v| self.is_stable(v))
            .or_else(|| eq.first().copied())
            .unwrap_or(self.e_s);
        RgNeuron { v, q: self.q_inf(v) }
    }
}

impl Default for RgParams {
    fn default() -> Self {
        RgParams::plateau()
    }
}

/// State of one RG neuron: membrane potential V and slow current q.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RgNeuron {
    pub v: f64,
    pub q: f64,
}

impl RgNeuron {
    /// (dV/dt, dq/dt) of eqs. 1-2 at injected current `i_inj`.
    pub fn derivative(&self, p: &RgParams, tau_m: f64, i_inj: f64) -> (f64, f64) {
        let dv = -(p.fast(self.v) + self.q - i_inj) / tau_m;
        let dq = (-self.q + p.q_inf(self.v)) / (p.tau_s_over_tau_m * tau_m);
        (dv, dq)
    }

    /// One classic RK4 step of length `h` seconds with `i_inj` constant over the step.
    pub fn rk4_step(&mut self, p: &RgParams, tau_m: f64, i_inj: f64, h: f64) {
        let at = |v: f64, q: f64| RgNeuron { v, q }.derivative(p, tau_m, i_inj);
        let (k1v, k1q) = at(self.v, self.q);
        let (k2v, k2q) = at(self.v + 0.5 * h * k1v, self.q + 0.5 * h * k1q);
        let (k3v, k3q) = at(self.v + 0.5 * h * k2v, self.q + 0.5 * h * k2q);
        let (k4v, k4q) = at(self.v + h * k3v, self.q + h * k3q);
        self.v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        self.q += h / 6.0 * (k1q + 2.0 * k2q + 2.0 * k3q + k4q);
    }
}

/// All constants of the CPG. Times in seconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CpgParams {
    /// RG neuron constants (plateau preset by default).
    pub rg: RgParams,
    /// τm, the membrane time constant (s). τs = `rg.tau_s_over_tau_m` · τm.
    pub tau_m: f64,
    /// RK4 integration step (s); should be well below τm (τm/10 by default).
    pub dt: f64,
    /// Injected current of the pulse that flips a neuron onto its plateau (the release pulse is its
    /// negative).
    pub pulse_amplitude: f64,
    /// Pulse length (s), rounded to whole integration steps (at least one).
    pub pulse_duration: f64,
    /// From the pulse's start until the plateau has settled and the action's targets are final (s).
    pub motion_duration: f64,
    /// Release phase after the motion: the CPG returns to rest while the joint is held (s); 0 skips it.
    pub release_duration: f64,
    /// α0, slope of the PF sigmoid (eq. 5).
    pub alpha0: f64,
    /// ψ0, centre of the PF sigmoid (eq. 5).
    pub psi0: f64,
    /// w_RG→PF (eq. 5). 0.5 keeps Δθ(α) well away from saturation over α ∈ [-1, 1].
    pub w_rg_pf: f64,
    /// ξ, slope of the MN sigmoid (eq. 6).
    pub xi: f64,
    /// β, threshold of the MN sigmoid (eq. 6).
    pub beta: f64,
    /// w_PF→MN (eq. 6).
    pub w_pf_mn: f64,
    /// w, weight of the sensory feedback S (eq. 6); 0 as in the paper.
    pub w_sensory: f64,
    /// K_j, the gain from `MN_E - MN_F` to Δθ (rad), per joint in the caller's joint order. A joint index
    /// past the end uses the last entry (a single entry is one gain for all joints).
    pub k_gain: Vec<f64>,
}

/// The default babbling spans (rad) of the five right-arm joints in chain order: the widest single move
/// each joint must make inside the default babbling ranges (ShoulderPitch -0.6..1.2, ShoulderRoll
/// -1.0..0.2, ElbowYaw -0.2..2.0, ElbowRoll 0.2..1.5; WristYaw is not learned, 1 rad).
pub const DEFAULT_JOINT_SPANS: [f64; 5] = [1.8, 1.2, 2.2, 1.3, 1.0];

/// α range that babbling uses; [`CpgParams::default`] sizes K_j so that α = ±1 reaches ±1.1 × the span.
pub const ALPHA_RANGE: f64 = 1.0;

impl Default for CpgParams {
    fn default() -> Self {
        let tau_m = 0.005;
        let mut p = CpgParams {
            rg: RgParams::plateau(),
            tau_m,
            dt: tau_m / 10.0,
            pulse_amplitude: 5.0,
            pulse_duration: 2.0 * tau_m,
            motion_duration: 150.0 * tau_m,
            release_duration: 20.0 * tau_m,
            alpha0: 1.0,
            psi0: 0.0,
            w_rg_pf: 0.5,
            xi: 5.0,
            beta: 0.5,
            w_pf_mn: 1.0,
            w_sensory: 0.0,
            k_gain: vec![1.0],
        };
        p.k_gain = p.gains_for_spans(&DEFAULT_JOINT_SPANS, 1.1);
        p
    }
}

impl CpgParams {
    /// Gains K_j such that α = ±[`ALPHA_RANGE`] settles at ±`margin` × `spans[j]`.
    pub fn gains_for_spans(&self, spans: &[f64], margin: f64) -> Vec<f64> {
        let unit = CpgParams {
            k_gain: vec![1.0],
            ..self.clone()
        };
        let d1 = plateau_delta_joint(ALPHA_RANGE, 0, &unit);
        spans.iter().map(|s| margin * s / d1).collect()
    }

    /// K_j for joint index `joint` (the last entry past the end; 1 when the list is empty).
    pub fn gain(&self, joint: usize) -> f64 {
        self.k_gain
            .get(joint)
            .or(self.k_gain.last())
            .copied()
            .unwrap_or(1.0)
    }

    /// τs in seconds.
    pub fn tau_s(&self) -> f64 {
        self.rg.tau_s_over_tau_m * self.tau_m
    }

    /// Eq. 5: PF = 1 / (1 + exp(α0 α (ψ0 - w_RG→PF V))).
    pub fn pf(&self, alpha: f64, v: f64) -> f64 {
        1.0 / (1.0 + (self.alpha0 * alpha * (self.psi0 - self.w_rg_pf * v)).exp())
    }

    /// Eq. 6 with S = 0: MN = 1 / (1 + exp(ξ (β - (w_PF→MN PF + w S) / 2))).
    pub fn mn(&self, pf: f64) -> f64 {
        1.0 / (1.0 + (self.xi * (self.beta - (self.w_pf_mn * pf + self.w_sensory * 0.0) / 2.0)).exp())
    }

    fn steps(&self, seconds: f64) -> usize {
        if seconds.is_nan() || seconds <= 0.0 || self.dt.is_nan() || self.dt <= 0.0 {
            return 0;
        }
        (seconds / self.dt).round() as usize
    }

    /// Check that every constant is finite and the times make sense.
    pub fn validate(&self) -> Result<(), CpgError> {
        let named = [
            ("tau_m", self.tau_m),
            ("dt", self.dt),
            ("pulse_amplitude", self.pulse_amplitude),
            ("pulse_duration", self.pulse_duration),
            ("motion_duration", self.motion_duration),
            ("release_duration", self.release_duration),
            ("alpha0", self.alpha0),
            ("psi0", self.psi0),
            ("w_rg_pf", self.w_rg_pf),
            ("xi", self.xi),
            ("beta", self.beta),
            ("w_pf_mn", self.w_pf_mn),
            ("w_sensory", self.w_sensory),
            ("rg.sigma_s", self.rg.sigma_s),
            ("rg.sigma_f", self.rg.sigma_f),
            ("rg.a_f", self.rg.a_f),
            ("rg.e_s", self.rg.e_s),
            ("rg.tau_s_over_tau_m", self.rg.tau_s_over_tau_m),
        ];
        for (name, value) in named {
            if !value.is_finite() {
                return Err(CpgError::Param {
                    name,
                    reason: format!("{value} is not finite"),
                });
            }
        }
        let positive = [
            ("tau_m", self.tau_m),
            ("dt", self.dt),
            ("rg.a_f", self.rg.a_f),
            ("rg.tau_s_over_tau_m", self.rg.tau_s_over_tau_m),
        ];
        for (name, value) in positive {
            if value <= 0.0 {
                return Err(CpgError::Param {
                    name,
                    reason: format!("{value} must be > 0"),
                });
            }
        }
        if self.dt > 0.5 * self.tau_m {
            return Err(CpgError::Param {
                name: "dt",
                reason: format!(
                    "{} s must be well below tau_m = {} s (at most tau_m/2)",
                    self.dt, self.tau_m
                ),
            });
        }
        if self.motion_duration < self.pulse_duration || self.motion_duration <= 0.0 {
            return Err(CpgError::Param {
                name: "motion_duration",
                reason: format!(
                    "{} s must be > 0 and at least the pulse ({} s)",
                    self.motion_duration, self.pulse_duration
                ),
            });
        }
        if self.release_duration < 0.0 || self.pulse_duration < 0.0 {
            return Err(CpgError::Param {
                name: "release_duration",
                reason: "durations must be >= 0".into(),
            });
        }
        if let Some((j, k)) = self.k_gain.iter().enumerate().find(|(_, k)| !k.is_finite()) {
            return Err(CpgError::Param {
                name: "k_gain",
                reason: format!("entry {j} = {k} is not finite"),
            });
        }
        Ok(())
    }
}

/// Why a CPG action could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CpgError {
    #[error("CPG parameter {name}: {reason}")]
    Param { name: &'static str, reason: String },
    #[error("CPG action: {theta} initial angles but {alpha} alphas (one per joint expected)")]
    Lengths { theta: usize, alpha: usize },
    #[error("CPG action: joint {joint}: {what} = {value} is not finite")]
    NotFinite {
        joint: usize,
        what: &'static str,
        value: f64,
    },
}

/// The settled Δθ (rad) that α produces on a joint whose gain is K = `params.gain(0)`: the pure
/// steady-state of the plateau, `K (MN(PF(α, V_up)) - MN(PF(α, V_rest)))`. Odd and strictly increasing
/// in α.
pub fn plateau_delta(alpha: f64, params: &CpgParams) -> f64 {
    plateau_delta_joint(alpha, 0, params)
}

/// [`plateau_delta`] for joint index `joint` (its own K_j).
pub fn plateau_delta_joint(alpha: f64, joint: usize, params: &CpgParams) -> f64 {
    let eq = params.rg.equilibria(0.0);
    let rest = params.rg.rest().v;
    // The plateau level: the highest stable equilibrium (the preset's upper state).
    let up = eq
        .iter()
        .rev()
        .copied()
        .find(|&v| params.rg.is_stable(v))
        .unwrap_or(rest);
    params.gain(joint) * (params.mn(params.pf(alpha, up)) - params.mn(params.pf(alpha, rest)))
}

/// Which phase of an action the CPG is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CpgPhase {
    /// The pulse is on the extensor.
    Pulse,
    /// Plateau holding, Δθ settling.
    Plateau,
    /// θ_init has taken the new angle; the CPG is returning to rest with the joint held.
    Release,
    Done,
}

/// PF and MN outputs of one side (extensor or flexor) of a joint's CPG.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NeuronState {
    pub v: f64,
    pub q: f64,
    pub pf: f64,
    pub mn: f64,
}

/// One joint's CPG as recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointCpgState {
    pub theta_init: f64,
    pub alpha: f64,
    pub k_gain: f64,
    pub extensor: NeuronState,
    pub flexor: NeuronState,
    /// K (MN_E - MN_F) right now (while released, the joint no longer follows it).
    pub delta_theta: f64,
    /// The joint target published now.
    pub target: f64,
}

/// Snapshot of a whole action, for recording and plots.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CpgState {
    /// Seconds since the action started.
    pub time: f64,
    pub phase: CpgPhase,
    pub joints: Vec<JointCpgState>,
}

/// The CPG of one joint: extensor and flexor RG neurons and their PF/MN layers.
#[derive(Debug, Clone, PartialEq)]
pub struct JointCpg {
    pub extensor: RgNeuron,
    pub flexor: RgNeuron,
    pub alpha: f64,
    pub k_gain: f64,
    pub theta_init: f64,
}

impl JointCpg {
    /// A joint CPG at rest at `theta_init`, modulated by `alpha`, with gain `k_gain`.
    pub fn at_rest(theta_init: f64, alpha: f64, k_gain: f64, params: &CpgParams) -> Self {
        let rest = params.rg.rest();
        JointCpg {
            extensor: rest,
            flexor: rest,
            alpha,
            k_gain,
            theta_init,
        }
    }

    /// Δθ = K (MN_E - MN_F) for the current neuron states.
    pub fn delta_theta(&self, params: &CpgParams) -> f64 {
        let e = params.mn(params.pf(self.alpha, self.extensor.v));
        let f = params.mn(params.pf(self.alpha, self.flexor.v));
        self.k_gain * (e - f)
    }

    /// One RK4 step of both neurons; `i_extensor` is the current injected into the extensor.
    pub fn step(&mut self, params: &CpgParams, i_extensor: f64, h: f64) {
        self.extensor.rk4_step(&params.rg, params.tau_m, i_extensor, h);
        self.flexor.rk4_step(&params.rg, params.tau_m, 0.0, h);
    }

    fn neuron_state(&self, n: &RgNeuron, params: &CpgParams) -> NeuronState {
        let pf = params.pf(self.alpha, n.v);
        NeuronState {
            v: n.v,
            q: n.q,
            pf,
            mn: params.mn(pf),
        }
    }
}

/// One plateau action for N joints, all starting and ending together.
///
/// ```
/// use softgrasp_engine::cpg::{CpgAction, CpgParams};
/// let params = CpgParams::default();
/// let mut action = CpgAction::new(&[0.1, -0.3, 0.5, 0.8], &[0.4, -0.2, 0.0, 0.9], &params);
/// while !action.is_done() {
///     let _targets = action.advance(0.02); // one control period
/// }
/// ```
#[derive(Debug, Clone)]
pub struct CpgAction {
    params: CpgParams,
    joints: Vec<JointCpg>,
    /// Whole integration steps done so far.
    step: usize,
    pulse_steps: usize,
    motion_steps: usize,
    release_steps: usize,
    /// Time requested by the caller (s); may lie between grid points.
    time: f64,
    /// Final targets, set when the motion ends.
    final_targets: Option<Vec<f64>>,
    targets: Vec<f64>,
}

impl CpgAction {
    /// Build an action. Lenient: a missing α is 0 (no motion), extra αs are ignored, and parameters that
    /// fail [`CpgParams::validate`] are replaced by the defaults (with a tracing warning). Use
    /// [`CpgAction::try_new`] to get those as errors instead.
    pub fn new(theta_init: &[f64], alpha: &[f64], params: &CpgParams) -> CpgAction {
        let params = match params.validate() {
            Ok(()) => params.clone(),
            Err(e) => {
                tracing::warn!("{e}; using the default CPG parameters");
                CpgParams::default()
            }
        };
        let alphas: Vec<f64> = (0..theta_init.len())
            .map(|j| alpha.get(j).copied().filter(|a| a.is_finite()).unwrap_or(0.0))
            .collect();
        Self::build(theta_init, &alphas, params)
    }

    /// Build an action, refusing bad parameters, mismatched lengths or non-finite inputs.
    pub fn try_new(theta_init: &[f64], alpha: &[f64], params: &CpgParams) -> Result<CpgAction, CpgError> {
        params.validate()?;
        if theta_init.len() != alpha.len() {
            return Err(CpgError::Lengths {
                theta: theta_init.len(),
                alpha: alpha.len(),
            });
        }
        for (joint, (&t, &a)) in theta_init.iter().zip(alpha).enumerate() {
            if !t.is_finite() {
                return Err(CpgError::NotFinite {
                    joint,
                    what: "theta_init",
                    value: t,
                });
            }
            if !a.is_finite() {
                return Err(CpgError::NotFinite {
                    joint,
                    what: "alpha",
                    value: a,
                });
            }
        }
        Ok(Self::build(theta_init, alpha, params.clone()))
    }

    fn build(theta_init: &[f64], alpha: &[f64], params: CpgParams) -> CpgAction {
        // The rest state is the same for every joint: find it once.
        let rest = params.rg.rest();
        let joints: Vec<JointCpg> = theta_init
            .iter()
            .zip(alpha)
            .enumerate()
            .map(|(j, (&t, &a))| JointCpg {
                extensor: rest,
                flexor: rest,
                alpha: a,
                k_gain: params.gain(j),
                theta_init: t,
            })
            .collect();
        let pulse_steps = params.steps(params.pulse_duration).max(1);
        let motion_steps = params.steps(params.motion_duration).max(pulse_steps);
        let release_steps = if params.release_duration > 0.0 {
            params.steps(params.release_duration).max(pulse_steps)
        } else {
            0
        };
        CpgAction {
            targets: theta_init.to_vec(),
            params,
            joints,
            step: 0,
            pulse_steps,
            motion_steps,
            release_steps,
            time: 0.0,
            final_targets: None,
        }
    }

    /// The parameters in use.
    pub fn params(&self) -> &CpgParams {
        &self.params
    }

    /// Whole action length (s): motion plus release.
    pub fn duration(&self) -> f64 {
        (self.motion_steps + self.release_steps) as f64 * self.params.dt
    }

    /// When the targets become final (s): the end of the motion phase.
    pub fn motion_duration(&self) -> f64 {
        self.motion_steps as f64 * self.params.dt
    }

    /// Seconds since the action started.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Number of joints.
    pub fn len(&self) -> usize {
        self.joints.len()
    }

    /// True for an action with no joint.
    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    /// The joints' CPGs.
    pub fn joints(&self) -> &[JointCpg] {
        &self.joints
    }

    /// Current phase.
    pub fn phase(&self) -> CpgPhase {
        let total = self.motion_steps + self.release_steps;
        if self.step >= total {
            CpgPhase::Done
        } else if self.step >= self.motion_steps {
            CpgPhase::Release
        } else if self.step < self.pulse_steps {
            CpgPhase::Pulse
        } else {
            CpgPhase::Plateau
        }
    }

    /// True once motion and release are over.
    pub fn is_done(&self) -> bool {
        self.step >= self.motion_steps + self.release_steps
    }

    /// True once the targets are final (the joint will not move again in this action).
    pub fn motion_done(&self) -> bool {
        self.step >= self.motion_steps
    }

    /// The current joint targets (θ_init + Δθ; held during release).
    pub fn targets(&self) -> &[f64] {
        &self.targets
    }

    /// The targets the action ends on, once the motion is over.
    pub fn final_targets(&self) -> Option<&[f64]> {
        self.final_targets.as_deref()
    }

    /// Current injected into the extensor during grid step `k`.
    fn i_extensor(&self, k: usize) -> f64 {
        if k < self.pulse_steps {
            self.params.pulse_amplitude
        } else if k >= self.motion_steps && k < self.motion_steps + self.pulse_steps {
            -self.params.pulse_amplitude
        } else {
            0.0
        }
    }

    fn grid_step(&mut self) {
        let i = self.i_extensor(self.step);
        let h = self.params.dt;
        // Every joint's RG pair gets the same pulse with the same constants, so their states are
        // identical (only α, in PF, differs): integrate one extensor and share it. The flexors get no
        // input and sit on their equilibrium, where the derivative is zero, so they need no step.
        if let Some((first, others)) = self.joints.split_first_mut() {
            first.extensor.rk4_step(&self.params.rg, self.params.tau_m, i, h);
            for j in others {
                j.extensor = first.extensor;
            }
        }
        self.step += 1;
        if self.step == self.motion_steps {
            // θ_init takes the new angle; from here on the joint is held while the CPG returns to rest.
            let fin: Vec<f64> = self
                .joints
                .iter()
                .map(|j| j.theta_init + j.delta_theta(&self.params))
                .collect();
            for (j, &t) in self.joints.iter_mut().zip(&fin) {
                j.theta_init = t;
            }
            self.final_targets = Some(fin);
        }
    }

    /// Advance by `dt` seconds (any length; not tied to the integration step) and return the joint
    /// targets at the new time. Past the end the final targets are returned.
    pub fn advance(&mut self, dt: f64) -> &[f64] {
        let dt = if dt.is_finite() && dt > 0.0 { dt } else { 0.0 };
        let total = self.motion_steps + self.release_steps;
        self.time = (self.time + dt).min(total as f64 * self.params.dt);
        let h = self.params.dt;
        // Whole grid steps up to the requested time (1e-9 s tolerance for rounding).
        let want = (((self.time + 1e-9) / h).floor() as usize).min(total);
        while self.step < want {
            self.grid_step();
        }
        if let Some(fin) = &self.final_targets {
            self.targets.clone_from(fin);
            return &self.targets;
        }
        let rem = self.time - self.step as f64 * h;
        if rem > 1e-12 {
            // A partial RK4 step from the last grid state, not committed, so the grid stays the same
            // whatever period the caller uses.
            let i = self.i_extensor(self.step);
            let mut ext = self.joints.first().map(|j| j.extensor).unwrap_or_default();
            ext.rk4_step(&self.params.rg, self.params.tau_m, i, rem);
            for (j, t) in self.joints.iter().zip(self.targets.iter_mut()) {
                let tmp = JointCpg {
                    extensor: ext,
                    ..j.clone()
                };
                *t = tmp.theta_init + tmp.delta_theta(&self.params);
            }
        } else {
            for (j, t) in self.joints.iter().zip(self.targets.iter_mut()) {
                *t = j.theta_init + j.delta_theta(&self.params);
            }
        }
        &self.targets
    }

    /// Run to the end and return the final targets.
    pub fn run_to_end(&mut self) -> Vec<f64> {
        let rest = self.duration() - self.time;
        self.advance(rest + self.params.dt).to_vec()
    }

    /// Snapshot for recording and plots (at the last grid step).
    pub fn state(&self) -> CpgState {
        CpgState {
            time: self.time,
            phase: self.phase(),
            joints: self
                .joints
                .iter()
                .zip(&self.targets)
                .map(|(j, &target)| JointCpgState {
                    theta_init: j.theta_init,
                    alpha: j.alpha,
                    k_gain: j.k_gain,
                    extensor: j.neuron_state(&j.extensor, &self.params),
                    flexor: j.neuron_state(&j.flexor, &self.params),
                    delta_theta: j.delta_theta(&self.params),
                    target,
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> CpgParams {
        CpgParams::default()
    }

    /// Integrate a lone neuron with a pulse of `amp` for `pulse` τm, then free for `total` τm; returns V
    /// sampled every step (time in units of τm, τm = 1).
    fn run_neuron(rg: RgParams, start: RgNeuron, amp: f64, pulse: f64, total: f64) -> Vec<f64> {
        let h = 0.05;
        let mut n = start;
        let steps = (total / h).round() as usize;
        let pulse_steps = (pulse / h).round() as usize;
        (0..steps)
            .map(|k| {
                let i = if k < pulse_steps { amp } else { 0.0 };
                n.rk4_step(&rg, 1.0, i, h);
                n.v
            })
            .collect()
    }

    #[test]
    fn plateau_preset_is_bistable_and_rests_low() {
        let rg = RgParams::plateau();
        let eq = rg.equilibria(0.0);
        assert_eq!(eq.len(), 3, "{eq:?}");
        assert!((eq[0] + 4.5444).abs() < 1e-3 && eq[1].abs() < 1e-9 && (eq[2] - 4.5444).abs() < 1e-3);
        assert!(rg.is_stable(eq[0]) && rg.is_stable(eq[2]) && !rg.is_stable(eq[1]));
        assert!((rg.rest().v - eq[0]).abs() < 1e-12);
    }

    #[test]
    fn plateau_holds_its_level_after_a_pulse() {
        let rg = RgParams::plateau();
        let v = run_neuron(rg, rg.rest(), 5.0, 2.0, 400.0);
        // Long after the 2 τm pulse the neuron sits on its upper plateau and stays there.
        let late = &v[v.len() / 2..];
        assert!(
            late.iter().all(|&x| (x - 4.5444).abs() < 0.05),
            "min {:?}",
            late.first()
        );
        assert!((v[v.len() - 1] - 4.5444).abs() < 1e-3);
        // Without a pulse it never leaves rest.
        let rest = rg.rest();
        let still = run_neuron(rg, rest, 0.0, 0.0, 200.0);
        assert!(still.iter().all(|&x| (x - rest.v).abs() < 1e-9));
        // A pulse too weak to cross the fold does not flip it.
        let weak = run_neuron(rg, rg.rest(), 2.0, 2.0, 200.0);
        assert!(weak.iter().all(|&x| x < -1.0));
    }

    #[test]
    fn quiescent_returns_to_rest_after_a_pulse() {
        let rg = RgParams::quiescent();
        assert_eq!(rg.equilibria(0.0).len(), 1);
        let v = run_neuron(rg, rg.rest(), 5.0, 2.0, 300.0);
        let peak = v.iter().copied().fold(f64::MIN, f64::max);
        assert!(peak > 1.0, "the pulse moves it: peak {peak}");
        assert!(v[v.len() - 1].abs() < 1e-3, "back to rest: {}", v[v.len() - 1]);
    }

    #[test]
    fn oscillatory_oscillates() {
        let rg = RgParams::oscillatory();
        assert!(!rg.is_stable(0.0));
        let v = run_neuron(rg, RgNeuron { v: 0.01, q: 0.0 }, 0.0, 0.0, 600.0);
        let tail = &v[v.len() / 3..];
        let crossings = tail.windows(2).filter(|w| w[0] < 0.0 && w[1] >= 0.0).count();
        let amp = tail.iter().copied().fold(f64::MIN, f64::max);
        assert!(crossings >= 5, "{crossings} upward zero crossings");
        assert!(amp > 0.5, "amplitude {amp}");
        // Sustained: the last third swings as far as the middle third.
        let n = tail.len() / 2;
        let a1 = tail[..n].iter().copied().fold(f64::MIN, f64::max);
        let a2 = tail[n..].iter().copied().fold(f64::MIN, f64::max);
        assert!((a1 - a2).abs() < 0.05 * a1, "{a1} vs {a2}");
    }

    #[test]
    fn plateau_delta_is_odd_monotonic_and_covers_the_spans() {
        let p = params();
        let mut prev = f64::NEG_INFINITY;
        for k in -100..=100 {
            let a = k as f64 / 100.0;
            let d = plateau_delta(a, &p);
            assert!(d > prev, "strictly increasing at α = {a}");
            assert!((d + plateau_delta(-a, &p)).abs() < 1e-12, "odd at α = {a}");
            prev = d;
        }
        assert_eq!(plateau_delta(0.0, &p), 0.0);
        for (j, span) in DEFAULT_JOINT_SPANS.iter().enumerate() {
            let d = plateau_delta_joint(1.0, j, &p);
            assert!((d - 1.1 * span).abs() < 1e-9, "joint {j}: {d}");
        }
    }

    #[test]
    fn action_settles_on_plateau_delta_with_sign_and_amplitude_from_alpha() {
        let p = params();
        let theta = [0.2, -0.4, 0.5, 0.9];
        let alphas = [-0.9, -0.3, 0.3, 0.9];
        let mut a = CpgAction::new(&theta, &alphas, &p);
        let fin = a.run_to_end();
        for j in 0..4 {
            let d = fin[j] - theta[j];
            let want = plateau_delta_joint(alphas[j], j, &p);
            assert!((d - want).abs() < 1e-4, "joint {j}: {d} vs {want}");
            assert_eq!(d.signum(), alphas[j].signum());
        }
        // Amplitude grows with |α| on one joint.
        let moves: Vec<f64> = [0.1, 0.3, 0.6, 1.0]
            .iter()
            .map(|&al| CpgAction::new(&[0.0], &[al], &p).run_to_end()[0])
            .collect();
        assert!(moves.windows(2).all(|w| w[1] > w[0]), "{moves:?}");
    }

    #[test]
    fn all_joints_start_and_end_together() {
        let p = params();
        let theta = [0.0, 0.0, 0.0, 0.0];
        let alphas = [0.05, -0.4, 0.7, -1.0];
        let mut a = CpgAction::new(&theta, &alphas, &p);
        let period = 0.01;
        let mut first_move = [f64::NAN; 4];
        let mut t90 = [f64::NAN; 4];
        let mut prev = theta.to_vec();
        let mut moved_after_motion = false;
        while !a.is_done() {
            let was_done = a.motion_done();
            let t = a.time() + period;
            let now = a.advance(period).to_vec();
            for j in 0..4 {
                // Relative to this joint's own move, so small and large moves are compared alike.
                let total = plateau_delta_joint(alphas[j], j, &p);
                if (now[j] - prev[j]).abs() > 1e-3 * total.abs() && first_move[j].is_nan() {
                    first_move[j] = t;
                }
                if t90[j].is_nan() && (now[j] - theta[j]) / total >= 0.9 {
                    t90[j] = t;
                }
                moved_after_motion |= was_done && now[j] != prev[j];
            }
            prev = now;
        }
        for j in 1..4 {
            assert_eq!(first_move[j], first_move[0], "start, joint {j}: {first_move:?}");
            assert!((t90[j] - t90[0]).abs() <= 2.0 * period, "90% rise {t90:?}");
        }
        assert!(first_move[0] <= period + 1e-9);
        assert!(
            !moved_after_motion,
            "every joint's target is final at the same instant"
        );
        assert!(a.duration() > 0.5 && a.duration() < 1.0, "{}", a.duration());
    }

    #[test]
    fn returns_to_rest_without_moving_the_joint() {
        let p = params();
        let mut a = CpgAction::new(&[0.3], &[0.8], &p);
        a.advance(a.motion_duration());
        assert!(a.motion_done());
        let held = a.targets()[0];
        assert_eq!(a.final_targets(), Some(&[held][..]));
        assert!(
            a.state().joints[0].extensor.v > 4.0,
            "plateau up at the end of the motion"
        );
        let mut max_dev: f64 = 0.0;
        while !a.is_done() {
            let t = a.advance(0.003)[0];
            max_dev = max_dev.max((t - held).abs());
        }
        assert_eq!(max_dev, 0.0, "the joint is held while the CPG returns to rest");
        let st = a.state();
        assert_eq!(st.phase, CpgPhase::Done);
        let rest = p.rg.rest().v;
        assert!(
            st.joints[0].extensor.v < -3.5,
            "extensor back down: {}",
            st.joints[0].extensor.v
        );
        assert!((st.joints[0].flexor.v - rest).abs() < 1e-9);
        assert!(
            (st.joints[0].theta_init - held).abs() < 1e-15,
            "θ_init took the new angle"
        );
    }

    #[test]
    fn result_does_not_depend_on_the_callers_period() {
        let p = params();
        let run = |period: f64| {
            let mut a = CpgAction::new(&[0.0, 1.0], &[0.5, -0.2], &p);
            while !a.is_done() {
                a.advance(period);
            }
            a.targets().to_vec()
        };
        let a = run(0.02);
        let b = run(0.0123);
        assert!(
            a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-12),
            "{a:?} {b:?}"
        );
    }

    #[test]
    fn bad_inputs_are_refused_by_try_new_and_tolerated_by_new() {
        let p = params();
        assert!(matches!(
            CpgAction::try_new(&[0.0, 0.0], &[0.1], &p),
            Err(CpgError::Lengths { theta: 2, alpha: 1 })
        ));
        assert!(matches!(
            CpgAction::try_new(&[0.0], &[f64::NAN], &p),
            Err(CpgError::NotFinite {
                joint: 0,
                what: "alpha",
                ..
            })
        ));
        let bad = CpgParams {
            dt: p.tau_m,
            ..p.clone()
        };
        assert!(matches!(
            CpgAction::try_new(&[0.0], &[0.1], &bad),
            Err(CpgError::Param { name: "dt", .. })
        ));
        let mut a = CpgAction::new(&[0.0, 0.0], &[0.5], &p);
        let fin = a.run_to_end();
        assert_eq!(fin[1], 0.0, "missing α means no motion");
        let json = serde_json::to_string(&a.state()).unwrap();
        assert!(json.contains("\"phase\":\"done\""));
        let back: CpgParams = serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
        assert_eq!(back, p);
    }
}
