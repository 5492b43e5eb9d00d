//! A small multilayer-perceptron library on nalgebra, for the paper's two kinds of network: the per-joint
//! modulation net Δθ -> α (1-25-1, sigmoid hidden, tanh output; the paper's ReLU hidden layer stays
//! available as [`ModelShape::modulation_paper`]) and the inverse model (6-25-25-4, sigmoid).
//!
//! * [`Mlp`]: dense layers, [`Activation`] ReLU / tanh / sigmoid / identity; [`Mlp::forward_into`] runs
//!   without allocating (IK inference in the reaching loop).
//! * [`Normalizer`]: min-max input normalisation into [0, 1] (eq. 8), fitted on the training split only.
//! * [`OutputScaler`]: targets are mapped per output into a band inside the output activation's range
//!   (sigmoid: [0.05, 0.95], tanh: [-0.9, 0.9], others [0, 1]) so the net never has to reach the
//!   asymptotes, and predictions are mapped back. Errors are always reported in the targets' own units.
//! * [`Model`]: normaliser + net + output scaler, with [`Model::predict`] and JSON save/load carrying a
//!   `format` name and `version`; corrupt files, wrong shapes and other versions are typed errors.
//! * [`Trainer`]: seeded 80/20 split, RMSE loss (eq. 7), Adam, L-BFGS or Levenberg-Marquardt, early
//!   stopping on the test split keeping the best weights. It trains incrementally: one
//!   [`Trainer::epoch`] call is one epoch (Adam) or one iteration (L-BFGS, LM), so a job can emit the loss
//!   every epoch and stay responsive.
//!
//! Data layout inside: one sample per matrix column, so a layer is `Z = W A + b 1ᵀ` with W (out × in).

mod batched;
pub mod synthetic;

use nalgebra::{DMatrix, DVector};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Name written in every model file's `format` field.
pub const MODEL_FORMAT: &str = "softgrasp-mlp";
/// Version written in model files; files of any other version are refused.
pub const MODEL_VERSION: u32 = 1;

/// Why an MLP operation failed.
#[derive(Debug, thiserror::Error)]
pub enum MlpError {
    #[error("{path}: cannot read or write the model file: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a valid model file (corrupt JSON or missing fields): {reason}")]
    Corrupt { path: PathBuf, reason: String },
    #[error("{path}: format {found:?} is not a softgrasp model (expected {MODEL_FORMAT:?})")]
    WrongFormat { path: PathBuf, found: String },
    #[error("{path}: model format version {found} is {age}; this build reads version {supported} only")]
    Version {
        path: PathBuf,
        found: u32,
        supported: u32,
        age: &'static str,
    },
    #[error("{what}: wrong shape: {reason}")]
    Shape { what: String, reason: String },
    #[error("training data: {0}")]
    Data(String),
    #[error("training config: {0}")]
    Config(String),
}

/// Activation function of a layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    Identity,
    Relu,
    Tanh,
    Sigmoid,
}

impl Activation {
    /// f(x).
    #[inline]
    pub fn apply(self, x: f64) -> f64 {
        match self {
            Activation::Identity => x,
            Activation::Relu => x.max(0.0),
            Activation::Tanh => x.tanh(),
            Activation::Sigmoid => 1.0 / (1.0 + (-x).exp()),
        }
    }

    /// f'(x) expressed through y = f(x), which the backward pass has at hand.
    #[inline]
    pub fn derivative_from_output(self, y: f64) -> f64 {
        match self {
            Activation::Identity => 1.0,
            Activation::Relu => {
                if y > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
            Activation::Tanh => 1.0 - y * y,
            Activation::Sigmoid => y * (1.0 - y),
        }
    }

    /// The band targets are scaled into for this output activation (see [`OutputScaler`]).
    pub fn target_band(self) -> (f64, f64) {
        match self {
            Activation::Sigmoid => (0.05, 0.95),
            Activation::Tanh => (-0.9, 0.9),
            Activation::Identity | Activation::Relu => (0.0, 1.0),
        }
    }
}

/// One dense layer: `y = f(W x + b)`, W with one row per output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Layer {
    pub weights: DMatrix<f64>,
    pub bias: DVector<f64>,
}

impl Layer {
    pub fn inputs(&self) -> usize {
        self.weights.ncols()
    }
    pub fn outputs(&self) -> usize {
        self.weights.nrows()
    }
}

/// A multilayer perceptron: hidden layers share one activation, the last layer has its own.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    layers: Vec<Layer>,
    hidden: Activation,
    output: Activation,
}

/// Shape of a network, for building trainers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelShape {
    /// Widths from input to output, e.g. `[6, 25, 25, 4]`.
    pub layer_sizes: Vec<usize>,
    pub hidden: Activation,
    pub output: Activation,
}

impl ModelShape {
    pub fn new(layer_sizes: &[usize], hidden: Activation, output: Activation) -> Self {
        ModelShape {
            layer_sizes: layer_sizes.to_vec(),
            hidden,
            output,
        }
    }

    /// The paper's inverse model: 6-25-25-4, sigmoid everywhere.
    pub fn inverse_model() -> Self {
        ModelShape::new(&[6, 25, 25, 4], Activation::Sigmoid, Activation::Sigmoid)
    }

    /// The per-joint modulation net: the paper's size (1-25-1, tanh output) but a sigmoid hidden layer.
    /// Why not the paper's ReLU: 25 ReLUs make a piecewise-linear curve, and on the real Δθ -> α curve of
    /// our CPG every optimiser stalled at about 0.003 rad of Δθ error (LM, L-BFGS 2000 iterations, Adam),
    /// ten times the goal; the smooth hidden layer reaches 1e-4 rad with LM in 400 iterations
    /// (measured, see docs/PERFORMANCE.md). [`ModelShape::modulation_paper`] keeps the paper's choice.
    pub fn modulation() -> Self {
        ModelShape::new(&[1, 25, 1], Activation::Sigmoid, Activation::Tanh)
    }

    /// The paper's per-joint modulation net exactly: 1-25-1, ReLU hidden, tanh output.
    pub fn modulation_paper() -> Self {
        ModelShape::new(&[1, 25, 1], Activation::Relu, Activation::Tanh)
    }

    fn validate(&self) -> Result<(), MlpError> {
        if self.layer_sizes.len() < 2 || self.layer_sizes.contains(&0) {
            return Err(MlpError::Shape {
                what: "network".into(),
                reason: format!(
                    "layer sizes {:?}: need at least an input and an output layer, none of width 0",
                    self.layer_sizes
                ),
            });
        }
        Ok(())
    }
}

impl Mlp {
    /// A new net with seeded Glorot-uniform weights (He-uniform for ReLU layers) and zero biases.
    /// `layer_sizes` are the widths from input to output. Widths of 0 or fewer than two layers give a
    /// net with no layers that maps everything to an empty output; use [`Mlp::try_new`] to refuse them.
    pub fn new(layer_sizes: &[usize], hidden: Activation, output: Activation, seed: u64) -> Mlp {
        Self::try_new(layer_sizes, hidden, output, seed).unwrap_or(Mlp {
            layers: Vec::new(),
            hidden,
            output,
        })
    }

    /// [`Mlp::new`], refusing impossible shapes.
    pub fn try_new(
        layer_sizes: &[usize],
        hidden: Activation,
        output: Activation,
        seed: u64,
    ) -> Result<Mlp, MlpError> {
        ModelShape::new(layer_sizes, hidden, output).validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = layer_sizes.len() - 1;
        let layers = (0..n)
            .map(|l| {
                let (fan_in, fan_out) = (layer_sizes[l], layer_sizes[l + 1]);
                let act = if l + 1 == n { output } else { hidden };
                let limit = match act {
                    Activation::Relu => (6.0 / fan_in as f64).sqrt(),
                    Activation::Sigmoid => 4.0 * (6.0 / (fan_in + fan_out) as f64).sqrt(),
                    _ => (6.0 / (fan_in + fan_out) as f64).sqrt(),
                };
                let weights = DMatrix::from_fn(fan_out, fan_in, |_, _| rng.random_range(-limit..limit));
                // Biases place each unit's hyperplane through a point of where its inputs live, so no
                // unit starts dead (ReLU) or saturated (sigmoid) over the whole data: the first layer
                // sees inputs normalised into [0, 1], so a random point of the unit cube; later layers
                // the centre of the previous activation's range.
                let bias = DVector::from_fn(fan_out, |i, _| {
                    let row = weights.row(i);
                    -(0..fan_in)
                        .map(|j| {
                            let centre = if l == 0 {
                                rng.random_range(0.0..1.0)
                            } else {
                                match hidden {
                                    Activation::Sigmoid => 0.5,
                                    _ => 0.0,
                                }
                            };
                            row[j] * centre
                        })
                        .sum::<f64>()
                });
                Layer { weights, bias }
            })
            .collect();
        Ok(Mlp {
            layers,
            hidden,
            output,
        })
    }

    /// Build from explicit layers, checking that consecutive widths match.
    pub fn from_layers(layers: Vec<Layer>, hidden: Activation, output: Activation) -> Result<Mlp, MlpError> {
        if layers.is_empty() {
            return Err(MlpError::Shape {
                what: "network".into(),
                reason: "no layers".into(),
            });
        }
        for (l, layer) in layers.iter().enumerate() {
            if layer.bias.len() != layer.outputs() || layer.inputs() == 0 || layer.outputs() == 0 {
                return Err(MlpError::Shape {
                    what: format!("layer {l}"),
                    reason: format!(
                        "weights {}x{} with {} biases",
                        layer.outputs(),
                        layer.inputs(),
                        layer.bias.len()
                    ),
                });
            }
            if l > 0 && layers[l - 1].outputs() != layer.inputs() {
                return Err(MlpError::Shape {
                    what: format!("layer {l}"),
                    reason: format!(
                        "takes {} inputs but layer {} gives {}",
                        layer.inputs(),
                        l - 1,
                        layers[l - 1].outputs()
                    ),
                });
            }
            if layer
                .weights
                .iter()
                .chain(layer.bias.iter())
                .any(|w| !w.is_finite())
            {
                return Err(MlpError::Shape {
                    what: format!("layer {l}"),
                    reason: "a weight or bias is not finite".into(),
                });
            }
        }
        Ok(Mlp {
            layers,
            hidden,
            output,
        })
    }

    pub fn layers(&self) -> &[Layer] {
        &self.layers
    }
    pub fn hidden_activation(&self) -> Activation {
        self.hidden
    }
    pub fn output_activation(&self) -> Activation {
        self.output
    }
    pub fn inputs(&self) -> usize {
        self.layers.first().map_or(0, Layer::inputs)
    }
    pub fn outputs(&self) -> usize {
        self.layers.last().map_or(0, Layer::outputs)
    }
    /// Widths from input to output.
    pub fn layer_sizes(&self) -> Vec<usize> {
        let mut s: Vec<usize> = self.layers.iter().map(Layer::inputs).collect();
        s.extend(self.layers.last().map(Layer::outputs));
        s
    }
    pub fn shape(&self) -> ModelShape {
        ModelShape::new(&self.layer_sizes(), self.hidden, self.output)
    }

    fn activation_of(&self, l: usize) -> Activation {
        if l + 1 == self.layers.len() {
            self.output
        } else {
            self.hidden
        }
    }

    /// Each layer's shape and place in the flat parameter vector of [`Mlp::params`].
    fn layer_shapes(&self) -> Vec<batched::LayerShape> {
        let mut offset = 0;
        self.layers
            .iter()
            .enumerate()
            .map(|(l, layer)| {
                let shape = batched::LayerShape {
                    inputs: layer.inputs(),
                    outputs: layer.outputs(),
                    offset,
                    activation: self.activation_of(l),
                };
                offset += layer.weights.len() + layer.bias.len();
                shape
            })
            .collect()
    }

    /// Number of trainable parameters.
    pub fn num_params(&self) -> usize {
        self.layers.iter().map(|l| l.weights.len() + l.bias.len()).sum()
    }

    /// All parameters flattened: per layer, W (column-major) then b.
    pub fn params(&self) -> Vec<f64> {
        let mut p = Vec::with_capacity(self.num_params());
        for l in &self.layers {
            p.extend_from_slice(l.weights.as_slice());
            p.extend_from_slice(l.bias.as_slice());
        }
        p
    }

    /// Set all parameters from the layout of [`Mlp::params`]. Extra values are ignored; missing values
    /// leave the remaining parameters unchanged.
    pub fn set_params(&mut self, p: &[f64]) {
        let mut at = 0;
        for l in &mut self.layers {
            for dst in l
                .weights
                .as_mut_slice()
                .iter_mut()
                .chain(l.bias.as_mut_slice().iter_mut())
            {
                if let Some(&v) = p.get(at) {
                    *dst = v;
                }
                at += 1;
            }
        }
    }

    /// One forward pass. A too-short input is padded with zeros, extra values are ignored.
    pub fn forward(&self, x: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.outputs()];
        self.forward_into(x, &mut out);
        out
    }

    /// One forward pass into `out` without allocating (after the first call on a thread, which sizes a
    /// thread-local scratch buffer). Writes `min(out.len(), outputs)` values; a too-short input is padded
    /// with zeros.
    pub fn forward_into(&self, x: &[f64], out: &mut [f64]) {
        thread_local! {
            static SCRATCH: std::cell::RefCell<(Vec<f64>, Vec<f64>)> =
                const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
        }
        SCRATCH.with(|s| {
            let mut guard = s.borrow_mut();
            let (a, b) = &mut *guard;
            self.forward_with(x, out, a, b);
        });
    }

    /// [`Mlp::forward_into`] with caller-owned scratch buffers (resized as needed).
    pub fn forward_with(&self, x: &[f64], out: &mut [f64], a: &mut Vec<f64>, b: &mut Vec<f64>) {
        let width = self
            .layers
            .iter()
            .map(Layer::outputs)
            .max()
            .unwrap_or(0)
            .max(self.inputs());
        if a.len() < width {
            a.resize(width, 0.0);
        }
        if b.len() < width {
            b.resize(width, 0.0);
        }
        let n_in = self.inputs();
        for (i, v) in a.iter_mut().take(n_in).enumerate() {
            *v = x.get(i).copied().unwrap_or(0.0);
        }
        let (mut cur, mut next) = (a, b);
        for (l, layer) in self.layers.iter().enumerate() {
            let (rows, cols) = layer.weights.shape();
            let w = layer.weights.as_slice();
            let y = &mut next[..rows];
            y.copy_from_slice(layer.bias.as_slice());
            // Column-major W: y += W[:, j] * x[j], a contiguous axpy per input.
            for (j, &xj) in cur[..cols].iter().enumerate() {
                let col = &w[j * rows..(j + 1) * rows];
                for (yi, &wij) in y.iter_mut().zip(col) {
                    *yi += wij * xj;
                }
            }
            let act = self.activation_of(l);
            for v in y.iter_mut() {
                *v = act.apply(*v);
            }
            std::mem::swap(&mut cur, &mut next);
        }
        let n_out = self.outputs().min(out.len());
        out[..n_out].copy_from_slice(&cur[..n_out]);
    }

    /// Forward a batch (one sample per column). Returns the activations of every layer, input first.
    pub fn forward_batch(&self, x: &DMatrix<f64>) -> Vec<DMatrix<f64>> {
        let mut acts = Vec::with_capacity(self.layers.len() + 1);
        acts.push(x.clone());
        for (l, layer) in self.layers.iter().enumerate() {
            let prev = &acts[l];
            let mut z = DMatrix::zeros(layer.outputs(), prev.ncols());
            z.gemm(1.0, &layer.weights, prev, 0.0);
            let act = self.activation_of(l);
            for (c, mut col) in z.column_iter_mut().enumerate() {
                let _ = c;
                for (v, b) in col.iter_mut().zip(layer.bias.iter()) {
                    *v = act.apply(*v + b);
                }
            }
            acts.push(z);
        }
        acts
    }

    /// Only the output of [`Mlp::forward_batch`].
    pub fn predict_batch(&self, x: &DMatrix<f64>) -> DMatrix<f64> {
        let mut cur = x.clone();
        for (l, layer) in self.layers.iter().enumerate() {
            let mut z = DMatrix::zeros(layer.outputs(), cur.ncols());
            z.gemm(1.0, &layer.weights, &cur, 0.0);
            let act = self.activation_of(l);
            for mut col in z.column_iter_mut() {
                for (v, b) in col.iter_mut().zip(layer.bias.iter()) {
                    *v = act.apply(*v + b);
                }
            }
            cur = z;
        }
        cur
    }

    /// Gradient of `0.5 Σ (o - d)² · scale` over the batch with respect to all parameters, in the layout
    /// of [`Mlp::params`], from the activations of [`Mlp::forward_batch`]. Returns the sum of squared
    /// errors too. The trainer uses the batched pass of `mlp::batched`; this one is the reference the
    /// tests check it against.
    #[cfg(test)]
    fn gradient(&self, acts: &[DMatrix<f64>], targets: &DMatrix<f64>, scale: f64, grad: &mut [f64]) -> f64 {
        let nl = self.layers.len();
        let out = &acts[nl];
        let mut delta = out - targets;
        let sse = delta.norm_squared();
        let act = self.output;
        for (d, &o) in delta.iter_mut().zip(out.iter()) {
            *d *= act.derivative_from_output(o) * scale;
        }
        // Parameter offsets per layer.
        let mut offsets = Vec::with_capacity(nl);
        let mut at = 0;
        for l in &self.layers {
            offsets.push(at);
            at += l.weights.len() + l.bias.len();
        }
        for l in (0..nl).rev() {
            let layer = &self.layers[l];
            let prev = &acts[l];
            let (rows, cols) = layer.weights.shape();
            let off = offsets[l];
            {
                let gw = &mut grad[off..off + rows * cols];
                let mut gw_m = nalgebra::DMatrixViewMut::from_slice(gw, rows, cols);
                gw_m.gemm(1.0, &delta, &prev.transpose(), 0.0);
            }
            let gb = &mut grad[off + rows * cols..off + rows * cols + rows];
            for (i, g) in gb.iter_mut().enumerate() {
                *g = delta.row(i).sum();
            }
            if l > 0 {
                let mut next = DMatrix::zeros(cols, delta.ncols());
                next.gemm_tr(1.0, &layer.weights, &delta, 0.0);
                let act = self.hidden;
                for (d, &a) in next.iter_mut().zip(prev.iter()) {
                    *d *= act.derivative_from_output(a);
                }
                delta = next;
            }
        }
        sse
    }

    /// Jacobian of the outputs with respect to the parameters, for Levenberg-Marquardt: column
    /// `s * outputs + k` of the returned (params × samples·outputs) matrix is ∂o_k(x_s)/∂p.
    fn jacobian_t(&self, acts: &[DMatrix<f64>]) -> DMatrix<f64> {
        let nl = self.layers.len();
        let n = acts[0].ncols();
        let m = self.outputs();
        let p = self.num_params();
        let mut jt = DMatrix::zeros(p, n * m);
        let mut offsets = Vec::with_capacity(nl);
        let mut at = 0;
        for l in &self.layers {
            offsets.push(at);
            at += l.weights.len() + l.bias.len();
        }
        let width = self.layers.iter().map(Layer::outputs).max().unwrap_or(0);
        let mut delta = vec![0.0; width];
        let mut next = vec![0.0; width.max(self.inputs())];
        for s in 0..n {
            for k in 0..m {
                let col_index = s * m + k;
                let mut col = jt.column_mut(col_index);
                let jcol = col.as_mut_slice();
                // Seed: only output k.
                let o = acts[nl][(k, s)];
                let rows_last = m;
                delta[..rows_last].iter_mut().for_each(|d| *d = 0.0);
                delta[k] = self.output.derivative_from_output(o);
                let mut rows = rows_last;
                for l in (0..nl).rev() {
                    let layer = &self.layers[l];
                    let cols = layer.inputs();
                    let off = offsets[l];
                    let prev = acts[l].column(s);
                    for j in 0..cols {
                        let a = prev[j];
                        let dst = &mut jcol[off + j * rows..off + (j + 1) * rows];
                        for (d, &dl) in dst.iter_mut().zip(&delta[..rows]) {
                            *d = dl * a;
                        }
                    }
                    jcol[off + rows * cols..off + rows * cols + rows].copy_from_slice(&delta[..rows]);
                    if l > 0 {
                        let w = layer.weights.as_slice();
                        for (j, nj) in next[..cols].iter_mut().enumerate() {
                            let wc = &w[j * rows..(j + 1) * rows];
                            let sum: f64 = wc.iter().zip(&delta[..rows]).map(|(a, b)| a * b).sum();
                            *nj = sum * self.hidden.derivative_from_output(prev[j]);
                        }
                        delta[..cols].copy_from_slice(&next[..cols]);
                        rows = cols;
                    }
                }
            }
        }
        jt
    }
}

/// Min-max input normalisation into [0, 1] (eq. 8), fitted on the training split only. A constant input
/// (max = min) maps to 0. Values outside the fitted range map outside [0, 1]: see
/// [`Normalizer::out_of_range`] to detect them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

impl Normalizer {
    /// Fit on samples (each a slice of the same length).
    pub fn fit<S: AsRef<[f64]>>(samples: &[S]) -> Normalizer {
        let dim = samples.first().map_or(0, |s| s.as_ref().len());
        let mut min = vec![f64::INFINITY; dim];
        let mut max = vec![f64::NEG_INFINITY; dim];
        for s in samples {
            for (i, &v) in s.as_ref().iter().enumerate().take(dim) {
                min[i] = min[i].min(v);
                max[i] = max[i].max(v);
            }
        }
        Normalizer { min, max }
    }

    pub fn dim(&self) -> usize {
        self.min.len()
    }

    /// Eq. 8: (x - min) / (max - min).
    #[inline]
    pub fn normalize_one(&self, i: usize, v: f64) -> f64 {
        let span = self.max[i] - self.min[i];
        if span > 0.0 {
            (v - self.min[i]) / span
        } else {
            0.0
        }
    }

    /// Normalise a whole sample into `out`.
    pub fn normalize_into(&self, x: &[f64], out: &mut [f64]) {
        for (i, (o, &v)) in out.iter_mut().zip(x).enumerate().take(self.dim()) {
            *o = self.normalize_one(i, v);
        }
    }

    /// The inputs that lie outside the fitted range: (index, value, min, max).
    pub fn out_of_range(&self, x: &[f64]) -> Vec<(usize, f64, f64, f64)> {
        x.iter()
            .enumerate()
            .take(self.dim())
            .filter(|&(i, &v)| v < self.min[i] || v > self.max[i])
            .map(|(i, &v)| (i, v, self.min[i], self.max[i]))
            .collect()
    }
}

/// Per-output affine map of targets into the output activation's band ([`Activation::target_band`]),
/// fitted on the training split, and its inverse for predictions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutputScaler {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    /// The band the net is trained to produce (lo, hi).
    pub band: (f64, f64),
}

impl OutputScaler {
    pub fn fit<S: AsRef<[f64]>>(targets: &[S], output: Activation) -> OutputScaler {
        let n = Normalizer::fit(targets);
        OutputScaler {
            min: n.min,
            max: n.max,
            band: output.target_band(),
        }
    }

    /// The identity map (no scaling) for `dim` outputs.
    pub fn identity(dim: usize) -> OutputScaler {
        OutputScaler {
            min: vec![0.0; dim],
            max: vec![1.0; dim],
            band: (0.0, 1.0),
        }
    }

    pub fn dim(&self) -> usize {
        self.min.len()
    }

    #[inline]
    fn span(&self, i: usize) -> f64 {
        let s = self.max[i] - self.min[i];
        if s > 0.0 {
            s
        } else {
            1.0
        }
    }

    /// Target units -> net units.
    #[inline]
    pub fn scale(&self, i: usize, v: f64) -> f64 {
        let (lo, hi) = self.band;
        lo + (v - self.min[i]) / self.span(i) * (hi - lo)
    }

    /// Net units -> target units.
    #[inline]
    pub fn unscale(&self, i: usize, v: f64) -> f64 {
        let (lo, hi) = self.band;
        self.min[i] + (v - lo) / (hi - lo) * self.span(i)
    }

    /// How much one net unit is in target units, per output (for converting errors).
    pub fn units_per_net_unit(&self, i: usize) -> f64 {
        let (lo, hi) = self.band;
        self.span(i) / (hi - lo)
    }
}

/// A trained model: normaliser, net and output scaler.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    pub normalizer: Normalizer,
    pub mlp: Mlp,
    pub output_scaler: OutputScaler,
}

#[derive(Serialize, Deserialize)]
struct LayerFile {
    inputs: usize,
    outputs: usize,
    /// Row-major: `weights[i * inputs + j]` is the weight from input j to output i.
    weights: Vec<f64>,
    bias: Vec<f64>,
}

#[derive(Serialize, Deserialize)]
struct ModelFile {
    format: String,
    version: u32,
    hidden: Activation,
    output: Activation,
    layers: Vec<LayerFile>,
    normalizer: Normalizer,
    output_scaler: OutputScaler,
}

/// Only the header, read first so that a file of another version is named as such even if its body
/// differs.
#[derive(Deserialize)]
struct ModelHeader {
    format: String,
    version: u32,
}

impl Model {
    /// Predict in target units.
    pub fn predict(&self, input: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.mlp.outputs()];
        self.predict_into(input, &mut out);
        out
    }

    /// [`Model::predict`] without allocating (after the first call on a thread). `out` should hold
    /// `outputs()` values; inputs longer than 64 values fall back to an allocation.
    pub fn predict_into(&self, input: &[f64], out: &mut [f64]) {
        let mut buf = [0.0; 64];
        let dim = self.normalizer.dim();
        if dim <= buf.len() {
            self.normalizer.normalize_into(input, &mut buf[..dim]);
            self.mlp.forward_into(&buf[..dim], out);
        } else {
            let mut v = vec![0.0; dim];
            self.normalizer.normalize_into(input, &mut v);
            self.mlp.forward_into(&v, out);
        }
        for (i, o) in out.iter_mut().enumerate().take(self.output_scaler.dim()) {
            *o = self.output_scaler.unscale(i, *o);
        }
    }

    pub fn inputs(&self) -> usize {
        self.mlp.inputs()
    }
    pub fn outputs(&self) -> usize {
        self.mlp.outputs()
    }

    fn check(&self) -> Result<(), MlpError> {
        if self.normalizer.dim() != self.mlp.inputs() || self.normalizer.max.len() != self.normalizer.dim() {
            return Err(MlpError::Shape {
                what: "normalizer".into(),
                reason: format!(
                    "{} mins / {} maxs for a net with {} inputs",
                    self.normalizer.min.len(),
                    self.normalizer.max.len(),
                    self.mlp.inputs()
                ),
            });
        }
        if self.output_scaler.dim() != self.mlp.outputs()
            || self.output_scaler.max.len() != self.output_scaler.dim()
        {
            return Err(MlpError::Shape {
                what: "output scaler".into(),
                reason: format!(
                    "{} mins / {} maxs for a net with {} outputs",
                    self.output_scaler.min.len(),
                    self.output_scaler.max.len(),
                    self.mlp.outputs()
                ),
            });
        }
        let (lo, hi) = self.output_scaler.band;
        let all = self
            .normalizer
            .min
            .iter()
            .chain(&self.normalizer.max)
            .chain(&self.output_scaler.min)
            .chain(&self.output_scaler.max)
            .chain([&lo, &hi]);
        if all.into_iter().any(|v| !v.is_finite()) || hi <= lo {
            return Err(MlpError::Shape {
                what: "scaling".into(),
                reason: "a min/max is not finite or the output band is empty".into(),
            });
        }
        Ok(())
    }

    /// Serialise to the JSON model format.
    pub fn to_json(&self) -> String {
        let file = ModelFile {
            format: MODEL_FORMAT.into(),
            version: MODEL_VERSION,
            hidden: self.mlp.hidden,
            output: self.mlp.output,
            layers: self
                .mlp
                .layers
                .iter()
                .map(|l| LayerFile {
                    inputs: l.inputs(),
                    outputs: l.outputs(),
                    weights: l.weights.transpose().as_slice().to_vec(),
                    bias: l.bias.as_slice().to_vec(),
                })
                .collect(),
            normalizer: self.normalizer.clone(),
            output_scaler: self.output_scaler.clone(),
        };
        // Serialising plain numbers, strings and vectors cannot fail (non-finite floats become null,
        // which `from_json` then reports as corrupt).
        serde_json::to_string_pretty(&file).unwrap_or_default()
    }

    /// Parse the JSON model format; `path` only names the source in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<Model, MlpError> {
        let p = || path.to_path_buf();
        let header: ModelHeader = serde_json::from_str(text).map_err(|e| MlpError::Corrupt {
            path: p(),
            reason: e.to_string(),
        })?;
        if header.format != MODEL_FORMAT {
            return Err(MlpError::WrongFormat {
                path: p(),
                found: header.format,
            });
        }
        if header.version != MODEL_VERSION {
            return Err(MlpError::Version {
                path: p(),
                found: header.version,
                supported: MODEL_VERSION,
                age: if header.version < MODEL_VERSION {
                    "older"
                } else {
                    "newer"
                },
            });
        }
        let file: ModelFile = serde_json::from_str(text).map_err(|e| MlpError::Corrupt {
            path: p(),
            reason: e.to_string(),
        })?;
        let mut layers = Vec::with_capacity(file.layers.len());
        for (l, lf) in file.layers.into_iter().enumerate() {
            if lf.weights.len() != lf.inputs * lf.outputs || lf.bias.len() != lf.outputs {
                return Err(MlpError::Shape {
                    what: format!("{}: layer {l}", path.display()),
                    reason: format!(
                        "{} weights and {} biases for {} inputs x {} outputs",
                        lf.weights.len(),
                        lf.bias.len(),
                        lf.inputs,
                        lf.outputs
                    ),
                });
            }
            layers.push(Layer {
                weights: DMatrix::from_row_slice(lf.outputs, lf.inputs, &lf.weights),
                bias: DVector::from_vec(lf.bias),
            });
        }
        let mlp = Mlp::from_layers(layers, file.hidden, file.output).map_err(|e| match e {
            MlpError::Shape { what, reason } => MlpError::Shape {
                what: format!("{}: {what}", path.display()),
                reason,
            },
            other => other,
        })?;
        let model = Model {
            normalizer: file.normalizer,
            mlp,
            output_scaler: file.output_scaler,
        };
        model.check().map_err(|e| match e {
            MlpError::Shape { what, reason } => MlpError::Shape {
                what: format!("{}: {what}", path.display()),
                reason,
            },
            other => other,
        })?;
        Ok(model)
    }

    /// Save as JSON. Written to a temporary file beside `path` and renamed, so a crash never leaves a
    /// partial file under the real name.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), MlpError> {
        let path = path.as_ref();
        let io = |source| MlpError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".partial");
        let tmp = PathBuf::from(tmp);
        std::fs::write(&tmp, self.to_json()).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Load a model saved by [`Model::save`].
    pub fn load(path: impl AsRef<Path>) -> Result<Model, MlpError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| MlpError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Model::from_json(&text, path)
    }

    /// Load and check that the model has the expected number of inputs and outputs.
    pub fn load_expecting(path: impl AsRef<Path>, inputs: usize, outputs: usize) -> Result<Model, MlpError> {
        let path = path.as_ref();
        let m = Model::load(path)?;
        if m.inputs() != inputs || m.outputs() != outputs {
            return Err(MlpError::Shape {
                what: path.display().to_string(),
                reason: format!(
                    "model has {} inputs and {} outputs, expected {inputs} and {outputs}",
                    m.inputs(),
                    m.outputs()
                ),
            });
        }
        Ok(m)
    }
}

/// Which optimiser trains the net.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Optimizer {
    /// Adam on shuffled minibatches; one epoch = one pass over the training split.
    Adam,
    /// Full-batch L-BFGS with a backtracking (Armijo) line search; one epoch = one iteration.
    Lbfgs,
    /// Full-batch Levenberg-Marquardt (Gauss-Newton with adaptive damping); one epoch = one iteration.
    /// Best for small nets (its cost grows with parameters² × samples).
    LevenbergMarquardt,
}

/// Training settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainConfig {
    pub optimizer: Optimizer,
    /// Stop after this many epochs (iterations for L-BFGS / LM).
    pub max_epochs: usize,
    /// Adam minibatch size.
    pub batch_size: usize,
    /// Adam's initial learning rate.
    pub learning_rate: f64,
    /// Adam's learning rate decays exponentially to `learning_rate × lr_final_fraction` at `max_epochs`.
    pub lr_final_fraction: f64,
    /// Early stopping: stop after this many epochs without a new best test RMSE.
    pub patience: usize,
    /// Seeds the split, the initial weights and the minibatch order.
    pub seed: u64,
    /// Seeds the initial weights instead of `seed`, when given (restarts from other weights on the
    /// same split).
    pub init_seed: Option<u64>,
    /// Fraction of samples held out as the test split (0.2 = the paper's 80/20).
    pub test_fraction: f64,
    /// Stop as soon as the test RMSE (target units) reaches this value.
    pub target_test_rmse: Option<f64>,
    /// L-BFGS history length.
    pub lbfgs_memory: usize,
    /// LM's initial damping μ.
    pub lm_initial_damping: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            optimizer: Optimizer::Adam,
            max_epochs: 500,
            batch_size: 64,
            learning_rate: 0.003,
            lr_final_fraction: 0.05,
            patience: 100,
            seed: 1,
            init_seed: None,
            test_fraction: 0.2,
            target_test_rmse: None,
            lbfgs_memory: 20,
            lm_initial_damping: 1e-3,
        }
    }
}

impl TrainConfig {
    fn validate(&self) -> Result<(), MlpError> {
        let bad = |s: String| Err(MlpError::Config(s));
        if self.max_epochs == 0 {
            return bad("max_epochs must be at least 1".into());
        }
        if self.batch_size == 0 {
            return bad("batch_size must be at least 1".into());
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad(format!("learning_rate {} must be > 0", self.learning_rate));
        }
        if !(self.lr_final_fraction > 0.0 && self.lr_final_fraction <= 1.0) {
            return bad(format!(
                "lr_final_fraction {} must be in (0, 1]",
                self.lr_final_fraction
            ));
        }
        if !(self.test_fraction > 0.0 && self.test_fraction < 1.0) {
            return bad(format!("test_fraction {} must be in (0, 1)", self.test_fraction));
        }
        if self.lbfgs_memory == 0 {
            return bad("lbfgs_memory must be at least 1".into());
        }
        if !(self.lm_initial_damping > 0.0 && self.lm_initial_damping.is_finite()) {
            return bad(format!(
                "lm_initial_damping {} must be > 0",
                self.lm_initial_damping
            ));
        }
        Ok(())
    }
}

/// What one training epoch did. RMSEs are in the targets' own units (eq. 7 over all outputs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochReport {
    /// 1 for the first epoch.
    pub epoch: usize,
    /// Adam: the mean over the epoch's minibatches, each measured just before its step; L-BFGS and LM:
    /// the whole training split after the iteration.
    pub train_rmse: f64,
    pub test_rmse: f64,
    /// Best test RMSE so far (the weights [`Trainer::best_model`] returns).
    pub best_test_rmse: f64,
    /// True when this epoch set a new best.
    pub improved: bool,
}

enum OptState {
    Adam {
        m: Vec<f64>,
        v: Vec<f64>,
        t: u64,
    },
    Lbfgs {
        s: Vec<Vec<f64>>,
        y: Vec<Vec<f64>>,
        grad: Vec<f64>,
        loss: f64,
        stalled: bool,
    },
    Lm {
        mu: f64,
        loss: f64,
        stalled: bool,
    },
}

/// Incremental trainer: build it, call [`Trainer::epoch`] until [`Trainer::is_done`], take
/// [`Trainer::best_model`].
pub struct Trainer {
    config: TrainConfig,
    mlp: Mlp,
    normalizer: Normalizer,
    scaler: OutputScaler,
    x_train: DMatrix<f64>,
    y_train: DMatrix<f64>,
    x_test: DMatrix<f64>,
    y_test: DMatrix<f64>,
    /// Per output, target units per net unit (to report RMSE in target units).
    unit: Vec<f64>,
    train_index: Vec<usize>,
    test_index: Vec<usize>,
    rng: ChaCha8Rng,
    state: OptState,
    epoch: usize,
    best_params: Vec<f64>,
    best_test: f64,
    best_epoch: usize,
    last: Option<EpochReport>,
    /// Buffers of the batched passes (`mlp::batched`): one for Adam's minibatches, one for full-batch
    /// losses, gradients and RMSEs, evaluated [`EVAL_CHUNK`] samples at a time.
    /// Adam's minibatches run in f32 (see the `Real` impl for f32 in `mlp::batched` for why), the full
    /// passes in f64.
    train_ws: batched::Workspace<f32>,
    eval_ws: batched::Workspace<f64>,
    /// Targets of one minibatch / one evaluation chunk, feature-major like the workspaces' inputs.
    batch_targets: Vec<f32>,
    eval_targets: Vec<f64>,
}

/// Samples per pass when a whole split is evaluated (small enough to stay in the L2 cache).
const EVAL_CHUNK: usize = 256;

fn to_matrix<S: AsRef<[f64]>>(
    rows: &[S],
    idx: &[usize],
    dim: usize,
    f: impl Fn(usize, f64) -> f64,
) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(dim, idx.len());
    for (c, &i) in idx.iter().enumerate() {
        for (r, &v) in rows[i].as_ref().iter().enumerate().take(dim) {
            m[(r, c)] = f(r, v);
        }
    }
    m
}

fn check_data<S: AsRef<[f64]>>(what: &str, rows: &[S], dim: usize) -> Result<(), MlpError> {
    for (i, row) in rows.iter().enumerate() {
        let row = row.as_ref();
        if row.len() != dim {
            return Err(MlpError::Data(format!(
                "{what} sample {i} has {} values, the network expects {dim}",
                row.len()
            )));
        }
        if let Some((c, v)) = row.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(MlpError::Data(format!(
                "{what} sample {i}, column {c}: {v} is not finite"
            )));
        }
    }
    Ok(())
}

/// A fresh net of `shape` with the initial weights `config` seeds (`init_seed`, else `seed`).
fn fresh_net(shape: &ModelShape, config: &TrainConfig) -> Result<Mlp, MlpError> {
    Mlp::try_new(
        &shape.layer_sizes,
        shape.hidden,
        shape.output,
        config.init_seed.unwrap_or(config.seed),
    )
}

impl Trainer {
    /// A trainer for a fresh net of `shape` on `inputs` -> `targets` (one row per sample). Splits the
    /// samples 80/20 (seeded), fits the normaliser and the output scaler on the training split.
    pub fn new<I: AsRef<[f64]>, T: AsRef<[f64]>>(
        shape: &ModelShape,
        inputs: &[I],
        targets: &[T],
        config: TrainConfig,
    ) -> Result<Trainer, MlpError> {
        shape.validate()?;
        let mlp = fresh_net(shape, &config)?;
        Self::build(mlp, None, None, inputs, targets, config)
    }

    /// Like [`Trainer::new`] but with a given split instead of the seeded 80/20 one (to compare with
    /// another trainer on exactly the same data). `test_fraction` is ignored.
    pub fn with_split<I: AsRef<[f64]>, T: AsRef<[f64]>>(
        shape: &ModelShape,
        train: (&[I], &[T]),
        test: (&[I], &[T]),
        config: TrainConfig,
    ) -> Result<Trainer, MlpError> {
        shape.validate()?;
        let mlp = fresh_net(shape, &config)?;
        if train.0.len() != train.1.len() || test.0.len() != test.1.len() {
            return Err(MlpError::Data(format!(
                "train: {} inputs / {} targets, test: {} inputs / {} targets",
                train.0.len(),
                train.1.len(),
                test.0.len(),
                test.1.len()
            )));
        }
        let inputs: Vec<&[f64]> = train.0.iter().chain(test.0).map(|r| r.as_ref()).collect();
        let targets: Vec<&[f64]> = train.1.iter().chain(test.1).map(|r| r.as_ref()).collect();
        let n_train = train.0.len();
        let split = ((0..n_train).collect(), (n_train..inputs.len()).collect());
        Self::build(mlp, None, Some(split), &inputs, &targets, config)
    }

    /// Continue training an existing model on new data (for learning from every reach). The model's
    /// normaliser and output scaler are kept, so its predictions stay comparable.
    pub fn from_model<I: AsRef<[f64]>, T: AsRef<[f64]>>(
        model: &Model,
        inputs: &[I],
        targets: &[T],
        config: TrainConfig,
    ) -> Result<Trainer, MlpError> {
        Self::build(
            model.mlp.clone(),
            Some((model.normalizer.clone(), model.output_scaler.clone())),
            None,
            inputs,
            targets,
            config,
        )
    }

    fn build<I: AsRef<[f64]>, T: AsRef<[f64]>>(
        mlp: Mlp,
        scaling: Option<(Normalizer, OutputScaler)>,
        split: Option<(Vec<usize>, Vec<usize>)>,
        inputs: &[I],
        targets: &[T],
        config: TrainConfig,
    ) -> Result<Trainer, MlpError> {
        config.validate()?;
        if inputs.len() != targets.len() {
            return Err(MlpError::Data(format!(
                "{} input samples but {} target samples",
                inputs.len(),
                targets.len()
            )));
        }
        let (n_in, n_out) = (mlp.inputs(), mlp.outputs());
        check_data("input", inputs, n_in)?;
        check_data("target", targets, n_out)?;
        let n = inputs.len();
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x5EED_5EED);
        let (train_index, test_index) = match split {
            Some(s) => s,
            None => {
                let n_test = ((n as f64) * config.test_fraction).round() as usize;
                if n < 3 || n_test == 0 || n_test >= n - 1 {
                    return Err(MlpError::Data(format!(
                        "{n} samples are too few for a {:.0}/{:.0} split",
                        100.0 * (1.0 - config.test_fraction),
                        100.0 * config.test_fraction
                    )));
                }
                let mut order: Vec<usize> = (0..n).collect();
                order.shuffle(&mut rng);
                (order[n_test..].to_vec(), order[..n_test].to_vec())
            }
        };
        if train_index.len() < 2 || test_index.is_empty() {
            return Err(MlpError::Data(format!(
                "{} training and {} test samples: need at least 2 and 1",
                train_index.len(),
                test_index.len()
            )));
        }
        let (normalizer, scaler) = match scaling {
            Some(s) => s,
            None => {
                let tr_in: Vec<&[f64]> = train_index.iter().map(|&i| inputs[i].as_ref()).collect();
                let tr_out: Vec<&[f64]> = train_index.iter().map(|&i| targets[i].as_ref()).collect();
                (Normalizer::fit(&tr_in), OutputScaler::fit(&tr_out, mlp.output))
            }
        };
        let x_train = to_matrix(inputs, &train_index, n_in, |r, v| normalizer.normalize_one(r, v));
        let x_test = to_matrix(inputs, &test_index, n_in, |r, v| normalizer.normalize_one(r, v));
        let y_train = to_matrix(targets, &train_index, n_out, |r, v| scaler.scale(r, v));
        let y_test = to_matrix(targets, &test_index, n_out, |r, v| scaler.scale(r, v));
        let unit = (0..n_out).map(|i| scaler.units_per_net_unit(i)).collect();
        let p = mlp.num_params();
        let state = match config.optimizer {
            Optimizer::Adam => OptState::Adam {
                m: vec![0.0; p],
                v: vec![0.0; p],
                t: 0,
            },
            Optimizer::Lbfgs => OptState::Lbfgs {
                s: Vec::new(),
                y: Vec::new(),
                grad: Vec::new(),
                loss: f64::NAN,
                stalled: false,
            },
            Optimizer::LevenbergMarquardt => OptState::Lm {
                mu: config.lm_initial_damping,
                loss: f64::NAN,
                stalled: false,
            },
        };
        let bs = config.batch_size.min(x_train.ncols()).max(1);
        let train_ws = batched::Workspace::new(mlp.layer_shapes(), bs);
        let eval_ws = batched::Workspace::new(mlp.layer_shapes(), EVAL_CHUNK);
        let mut t = Trainer {
            train_ws,
            eval_ws,
            batch_targets: vec![0.0; n_out * bs],
            eval_targets: vec![0.0; n_out * EVAL_CHUNK],
            best_params: mlp.params(),
            config,
            mlp,
            normalizer,
            scaler,
            x_train,
            y_train,
            x_test,
            y_test,
            unit,
            train_index,
            test_index,
            rng,
            state,
            epoch: 0,
            best_test: f64::INFINITY,
            best_epoch: 0,
            last: None,
        };
        let p0 = t.mlp.params();
        t.best_test = t.rmse_params(&p0, false);
        Ok(t)
    }

    pub fn config(&self) -> &TrainConfig {
        &self.config
    }
    /// Epochs done so far.
    pub fn epochs_done(&self) -> usize {
        self.epoch
    }
    /// The report of the last epoch.
    pub fn last_report(&self) -> Option<EpochReport> {
        self.last
    }
    /// Sizes of the training and test splits.
    pub fn split_sizes(&self) -> (usize, usize) {
        (self.train_index.len(), self.test_index.len())
    }
    /// Indices (into the data given to `new`) of the training and test samples.
    pub fn split_indices(&self) -> (&[usize], &[usize]) {
        (&self.train_index, &self.test_index)
    }
    pub fn best_test_rmse(&self) -> f64 {
        self.best_test
    }
    pub fn best_epoch(&self) -> usize {
        self.best_epoch
    }

    /// RMSE in target units, on the training (true) or test (false) split, of the net with parameters
    /// `params` (flat, [`Mlp::params`]), through the batched forward pass.
    fn rmse_params(&mut self, params: &[f64], train: bool) -> f64 {
        let (x, y) = if train {
            (&self.x_train, &self.y_train)
        } else {
            (&self.x_test, &self.y_test)
        };
        let ws = &mut self.eval_ws;
        let (n_out, bs) = (y.nrows(), ws.batch());
        let mut sse = 0.0;
        let mut start = 0;
        while start < x.ncols() {
            let n = (x.ncols() - start).min(bs);
            gather_feature_major(x, start..start + n, bs, ws.input_mut());
            ws.forward(params, n);
            let out = ws.output();
            for k in 0..n_out {
                let unit = self.unit[k];
                for c in 0..n {
                    let e = (out[k * bs + c] - y[(k, start + c)]) * unit;
                    sse += e * e;
                }
            }
            start += n;
        }
        (sse / y.len().max(1) as f64).sqrt()
    }

    /// True when max epochs, early stopping (patience), the target RMSE or a stalled full-batch
    /// optimiser ends training.
    pub fn is_done(&self) -> bool {
        if self.epoch >= self.config.max_epochs {
            return true;
        }
        if self.epoch - self.best_epoch >= self.config.patience && self.epoch > 0 {
            return true;
        }
        if let Some(target) = self.config.target_test_rmse {
            if self.best_test <= target {
                return true;
            }
        }
        matches!(
            self.state,
            OptState::Lbfgs { stalled: true, .. } | OptState::Lm { stalled: true, .. }
        )
    }

    /// Run one epoch (Adam) or one iteration (L-BFGS, LM) and report the losses.
    pub fn epoch(&mut self) -> EpochReport {
        let running_train_rmse = match self.config.optimizer {
            Optimizer::Adam => self.adam_epoch(),
            Optimizer::Lbfgs => {
                self.lbfgs_iteration();
                None
            }
            Optimizer::LevenbergMarquardt => {
                self.lm_iteration();
                None
            }
        };
        self.epoch += 1;
        let params = self.mlp.params();
        let train_rmse = match running_train_rmse {
            Some(r) => r,
            None => self.rmse_params(&params, true),
        };
        let test_rmse = self.rmse_params(&params, false);
        let improved = test_rmse < self.best_test;
        if improved {
            self.best_test = test_rmse;
            self.best_epoch = self.epoch;
            self.best_params = params;
        }
        let r = EpochReport {
            epoch: self.epoch,
            train_rmse,
            test_rmse,
            best_test_rmse: self.best_test,
            improved,
        };
        self.last = Some(r);
        r
    }

    /// Train until done; returns the last report.
    pub fn run(&mut self) -> Option<EpochReport> {
        while !self.is_done() {
            self.epoch();
        }
        self.last
    }

    /// The model with the best test RMSE so far.
    pub fn best_model(&self) -> Model {
        let mut mlp = self.mlp.clone();
        mlp.set_params(&self.best_params);
        Model {
            normalizer: self.normalizer.clone(),
            mlp,
            output_scaler: self.scaler.clone(),
        }
    }

    /// Per output, the errors (prediction - target, target units) of the best model on every test
    /// sample: `test_errors()[k][s]` for output k, test sample s (the per-joint histograms of Fig. 3).
    pub fn test_errors(&self) -> Vec<Vec<f64>> {
        let mut mlp = self.mlp.clone();
        mlp.set_params(&self.best_params);
        let out = mlp.predict_batch(&self.x_test);
        (0..out.nrows())
            .map(|k| {
                out.row(k)
                    .iter()
                    .zip(self.y_test.row(k).iter())
                    .map(|(o, d)| (o - d) * self.unit[k])
                    .collect()
            })
            .collect()
    }

    /// Per output RMSE of the best model on the test split (target units).
    pub fn test_rmse_per_output(&self) -> Vec<f64> {
        self.test_errors()
            .iter()
            .map(|e| (e.iter().map(|v| v * v).sum::<f64>() / e.len().max(1) as f64).sqrt())
            .collect()
    }

    /// One Adam epoch; returns the training RMSE as the mean over the epoch's minibatches, each
    /// measured just before its step (as scikit-learn's `loss_curve_` and Keras report it), which
    /// spares a second pass over the training split every epoch.
    fn adam_epoch(&mut self) -> Option<f64> {
        let n = self.x_train.ncols();
        let bs = self.train_ws.batch();
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut self.rng);
        let frac = self.epoch as f64 / self.config.max_epochs.max(1) as f64;
        let lr = self.config.learning_rate * self.config.lr_final_fraction.powf(frac);
        let (b1, b2, eps): (f64, f64, f64) = (0.9, 0.999, 1e-8);
        let p = self.mlp.num_params();
        let mut grad = vec![0.0; p];
        let mut params = self.mlp.params();
        let n_out = self.y_train.nrows();
        let OptState::Adam { m, v, t } = &mut self.state else {
            return None;
        };
        // Squared errors of every minibatch before its step, target units: the epoch's training RMSE.
        let mut sse_units = 0.0;
        for chunk in order.chunks(bs) {
            gather_feature_major(
                &self.x_train,
                chunk.iter().copied(),
                bs,
                self.train_ws.input_mut(),
            );
            gather_feature_major(&self.y_train, chunk.iter().copied(), bs, &mut self.batch_targets);
            let scale = 1.0 / (chunk.len() * n_out) as f64;
            grad.fill(0.0);
            self.train_ws
                .forward_backward(&params, &self.batch_targets, chunk.len(), scale, &mut grad);
            let out = self.train_ws.output();
            for (k, unit) in self.unit.iter().enumerate() {
                let rows = k * bs..k * bs + chunk.len();
                for (o, y) in out[rows.clone()].iter().zip(&self.batch_targets[rows]) {
                    let e = (o - y) as f64 * unit;
                    sse_units += e * e;
                }
            }
            *t += 1;
            let bc1 = 1.0 - b1.powi(*t as i32);
            let bc2 = 1.0 - b2.powi(*t as i32);
            let (step, inv_bc2) = (lr / bc1, 1.0 / bc2);
            for (((pk, mk), vk), &g) in params.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(&grad) {
                *mk = b1 * *mk + (1.0 - b1) * g;
                *vk = b2 * *vk + (1.0 - b2) * g * g;
                *pk -= step * *mk / ((*vk * inv_bc2).sqrt() + eps);
            }
        }
        self.mlp.set_params(&params);
        Some((sse_units / (n * n_out).max(1) as f64).sqrt())
    }

    /// Full-batch loss 0.5 · mean squared error (net units) and its gradient at `params`.
    fn loss_grad(&mut self, params: &[f64], grad: &mut [f64]) -> f64 {
        let x = &self.x_train;
        let y = &self.y_train;
        let ws = &mut self.eval_ws;
        let bs = ws.batch();
        let scale = 1.0 / y.len() as f64;
        grad.fill(0.0);
        let mut sse = 0.0;
        let mut start = 0;
        while start < x.ncols() {
            let n = (x.ncols() - start).min(bs);
            gather_feature_major(x, start..start + n, bs, ws.input_mut());
            gather_feature_major(y, start..start + n, bs, &mut self.eval_targets);
            sse += ws.forward_backward(params, &self.eval_targets, n, scale, grad);
            start += n;
        }
        0.5 * sse * scale
    }

    fn loss_only(&self, mlp: &mut Mlp, params: &[f64]) -> f64 {
        mlp.set_params(params);
        let out = mlp.predict_batch(&self.x_train);
        0.5 * (out - &self.y_train).norm_squared() / self.y_train.len() as f64
    }

    fn lbfgs_iteration(&mut self) {
        let p = self.mlp.num_params();
        let memory = self.config.lbfgs_memory;
        let x = self.mlp.params();
        let mut state = std::mem::replace(
            &mut self.state,
            OptState::Lm {
                mu: 0.0,
                loss: 0.0,
                stalled: false,
            },
        );
        if let OptState::Lbfgs {
            s,
            y,
            grad,
            loss,
            stalled,
        } = &mut state
        {
            if grad.len() != p {
                *grad = vec![0.0; p];
                *loss = self.loss_grad(&x, grad);
            }
            // Two-loop recursion: d = -H g.
            let mut q = grad.clone();
            let k = s.len();
            let mut alphas = vec![0.0; k];
            for i in (0..k).rev() {
                let rho = 1.0 / dot(&y[i], &s[i]);
                alphas[i] = rho * dot(&s[i], &q);
                axpy(-alphas[i], &y[i], &mut q);
            }
            let gamma = if k > 0 {
                dot(&s[k - 1], &y[k - 1]) / dot(&y[k - 1], &y[k - 1])
            } else {
                // First step: a small step along the gradient.
                1e-2 / norm(grad).max(1e-12)
            };
            q.iter_mut().for_each(|v| *v *= gamma);
            for i in 0..k {
                let rho = 1.0 / dot(&y[i], &s[i]);
                let beta = rho * dot(&y[i], &q);
                axpy(alphas[i] - beta, &s[i], &mut q);
            }
            let mut d: Vec<f64> = q.iter().map(|v| -v).collect();
            let mut gd = dot(grad, &d);
            if gd >= 0.0 {
                // Not a descent direction: reset the history and use steepest descent.
                s.clear();
                y.clear();
                d = grad.iter().map(|g| -g * 1e-2 / norm(grad).max(1e-12)).collect();
                gd = dot(grad, &d);
            }
            // Backtracking Armijo line search from step 1.
            let mut step = 1.0;
            let mut new_grad = vec![0.0; p];
            let mut accepted = None;
            for _ in 0..30 {
                let xn: Vec<f64> = x.iter().zip(&d).map(|(a, b)| a + step * b).collect();
                let ln = self.loss_grad(&xn, &mut new_grad);
                if ln.is_finite() && ln <= *loss + 1e-4 * step * gd {
                    accepted = Some((xn, ln));
                    break;
                }
                step *= 0.5;
            }
            match accepted {
                Some((xn, ln)) => {
                    let sv: Vec<f64> = xn.iter().zip(&x).map(|(a, b)| a - b).collect();
                    let yv: Vec<f64> = new_grad.iter().zip(grad.iter()).map(|(a, b)| a - b).collect();
                    if dot(&sv, &yv) > 1e-12 * norm(&sv) * norm(&yv) {
                        s.push(sv);
                        y.push(yv);
                        if s.len() > memory {
                            s.remove(0);
                            y.remove(0);
                        }
                    }
                    *grad = new_grad;
                    *loss = ln;
                    self.mlp.set_params(&xn);
                }
                None => {
                    if s.is_empty() {
                        *stalled = true;
                    }
                    s.clear();
                    y.clear();
                }
            }
        }
        self.state = state;
    }

    fn lm_iteration(&mut self) {
        let OptState::Lm { mu, loss, .. } = self.state else {
            return;
        };
        let (mut mu_v, mut loss_v) = (mu, loss);
        let mut mlp = self.mlp.clone();
        let x = self.mlp.params();
        let p = x.len();
        let n = self.x_train.ncols();
        let m = self.y_train.nrows();
        // H = Jᵀ J and g = Jᵀ r, accumulated over chunks of samples to bound memory.
        let mut h = DMatrix::<f64>::zeros(p, p);
        let mut g = DVector::<f64>::zeros(p);
        let chunk = (4096 / m.max(1)).max(1);
        let mut sse = 0.0;
        let mut start = 0;
        while start < n {
            let end = (start + chunk).min(n);
            let xb = self.x_train.columns(start, end - start).into_owned();
            let acts = mlp.forward_batch(&xb);
            let jt = mlp.jacobian_t(&acts);
            let out = &acts[acts.len() - 1];
            let yb = self.y_train.columns(start, end - start);
            let r = DVector::from_iterator(out.len(), out.iter().zip(yb.iter()).map(|(o, d)| o - d));
            sse += r.norm_squared();
            h.gemm(1.0, &jt, &jt.transpose(), 1.0);
            g.gemv(1.0, &jt, &r, 1.0);
            start = end;
        }
        if !loss_v.is_finite() {
            loss_v = sse;
        }
        let _ = m;
        let mut accepted = false;
        for _ in 0..12 {
            let mut a = h.clone();
            for i in 0..p {
                a[(i, i)] += mu_v * (1.0 + h[(i, i)]);
            }
            let Some(chol) = a.cholesky() else {
                mu_v *= 10.0;
                continue;
            };
            let delta = chol.solve(&g);
            let xn: Vec<f64> = x.iter().zip(delta.iter()).map(|(a, b)| a - b).collect();
            let ln = 2.0 * self.loss_only(&mut mlp, &xn) * self.y_train.len() as f64;
            if ln.is_finite() && ln < sse {
                self.mlp.set_params(&xn);
                loss_v = ln;
                mu_v = (mu_v / 3.0).max(1e-12);
                accepted = true;
                break;
            }
            mu_v *= 4.0;
        }
        self.state = OptState::Lm {
            mu: mu_v.min(1e12),
            loss: loss_v,
            stalled: !accepted && mu_v > 1e10,
        };
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += alpha * xi;
    }
}

/// Copies the samples `cols` (columns of `m`, one sample per column) into `dst` feature-major, the
/// layout of [`batched::Workspace`]: feature `r` of the `c`-th sample goes to `dst[r * batch + c]`.
fn gather_feature_major<F: batched::Real>(
    m: &DMatrix<f64>,
    cols: impl IntoIterator<Item = usize>,
    batch: usize,
    dst: &mut [F],
) {
    for (c, col) in cols.into_iter().enumerate() {
        for (r, v) in m.column(col).iter().enumerate() {
            dst[r * batch + c] = F::from_f64(*v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use softgrasp_cpg::{plateau_delta_joint, CpgParams};

    fn rows(n: usize, dim: usize, seed: u64) -> Vec<Vec<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect())
            .collect()
    }

    #[test]
    fn forward_matches_batch_and_gradient_matches_finite_differences() {
        for (hidden, output) in [
            (Activation::Sigmoid, Activation::Sigmoid),
            (Activation::Relu, Activation::Tanh),
            (Activation::Tanh, Activation::Identity),
        ] {
            let mut mlp = Mlp::new(&[3, 7, 6, 2], hidden, output, 3);
            let xs = rows(9, 3, 4);
            let ys = rows(9, 2, 5);
            let x = to_matrix(&xs, &(0..9).collect::<Vec<_>>(), 3, |_, v| v);
            let y = to_matrix(&ys, &(0..9).collect::<Vec<_>>(), 2, |_, v| 0.4 * v);
            let batch = mlp.predict_batch(&x);
            for (s, xv) in xs.iter().enumerate() {
                let single = mlp.forward(xv);
                for k in 0..2 {
                    assert!((single[k] - batch[(k, s)]).abs() < 1e-12);
                }
            }
            let acts = mlp.forward_batch(&x);
            let mut grad = vec![0.0; mlp.num_params()];
            mlp.gradient(&acts, &y, 1.0, &mut grad);
            let p0 = mlp.params();
            let loss = |m: &Mlp| 0.5 * (m.predict_batch(&x) - &y).norm_squared();
            for i in (0..p0.len()).step_by(5) {
                let mut p = p0.clone();
                p[i] += 1e-6;
                mlp.set_params(&p);
                let up = loss(&mlp);
                p[i] -= 2e-6;
                mlp.set_params(&p);
                let down = loss(&mlp);
                let fd = (up - down) / 2e-6;
                assert!(
                    (fd - grad[i]).abs() < 1e-5 * (1.0 + fd.abs()),
                    "{hidden:?} p{i}: {fd} vs {}",
                    grad[i]
                );
            }
            mlp.set_params(&p0);
            // The Jacobian's column for (sample 0, output 1) is the gradient of that one output.
            let jt = mlp.jacobian_t(&acts);
            let single = mlp.clone();
            let o = |m: &Mlp| m.forward(&xs[0])[1];
            for i in (0..p0.len()).step_by(7) {
                let mut m = single.clone();
                let mut p = p0.clone();
                p[i] += 1e-6;
                m.set_params(&p);
                let up = o(&m);
                p[i] -= 2e-6;
                m.set_params(&p);
                let fd = (up - o(&m)) / 2e-6;
                assert!((fd - jt[(i, 1)]).abs() < 1e-6 * (1.0 + fd.abs()), "J p{i}");
            }
        }
    }

    /// The batched trainer's pass (feature-major minibatch, vectorised exp), in f64 and in f32 (Adam's
    /// minibatches), each in the build this CPU picks and in the portable build, against the plain
    /// per-sample f64 forward and nalgebra gradient: on batches that fill whole register blocks, half
    /// blocks and single samples, in workspaces wider than the batch.
    #[test]
    fn batched_gradient_equals_the_per_sample_sum() {
        // f64 to rounding; f32 within 2e-6 of the output and 1e-5 (relative) of each gradient value, far
        // below the minibatch noise Adam averages.
        let mut worst_f32 = 0.0f64;
        for kernel in [batched::Kernel::Best, batched::Kernel::Portable] {
            check_batched::<f64>(kernel, 1e-13, 1e-12);
            worst_f32 = worst_f32.max(check_batched::<f32>(kernel, 2e-6, 1e-5));
        }
        eprintln!("f32 gradient: worst relative error {worst_f32:e}");
    }

    /// [`batched_gradient_equals_the_per_sample_sum`] for one element type and build; returns the worst
    /// relative gradient error.
    fn check_batched<F: batched::Real>(kernel: batched::Kernel, tol_out: f64, tol_grad: f64) -> f64 {
        let mut worst = 0.0f64;
        for (hidden, output) in [
            (Activation::Sigmoid, Activation::Sigmoid),
            (Activation::Relu, Activation::Tanh),
            (Activation::Tanh, Activation::Identity),
        ] {
            for (n, width) in [(37, 40), (27, 27)] {
                let mlp = Mlp::new(&[3, 7, 6, 2], hidden, output, 3);
                let xs = rows(n, 3, 4);
                let ys = rows(n, 2, 5);
                let params = mlp.params();
                let p = params.len();
                let mut ws = batched::Workspace::<F>::new(mlp.layer_shapes(), width).with_kernel(kernel);
                let bs = ws.batch();
                let mut targets = vec![F::ZERO; 2 * bs];
                for (s, (x, y)) in xs.iter().zip(&ys).enumerate() {
                    for (r, v) in x.iter().enumerate() {
                        ws.input_mut()[r * bs + s] = F::from_f64(*v);
                    }
                    for (k, v) in y.iter().enumerate() {
                        targets[k * bs + s] = F::from_f64(0.4 * v);
                    }
                }
                let mut grad = vec![1.0; p];
                let sse = ws.forward_backward(&params, &targets, n, 0.5, &mut grad);
                grad.iter_mut().for_each(|g| *g -= 1.0); // it adds into the given gradient
                let mut want = vec![0.0; p];
                let mut want_sse = 0.0;
                let what = format!(
                    "{kernel:?} {} {hidden:?}/{output:?} n {n}",
                    std::any::type_name::<F>()
                );
                for s in 0..n {
                    // The per-sample reference sees the same (rounded) inputs and targets.
                    let x: Vec<f64> = xs[s].iter().map(|&v| F::from_f64(v).to_f64()).collect();
                    let single = mlp.forward(&x);
                    for (k, want_out) in single.iter().enumerate() {
                        let got = ws.output()[k * bs + s].to_f64();
                        assert!(
                            (got - want_out).abs() < tol_out,
                            "{what}: forward {got} vs {want_out}"
                        );
                    }
                    let x = DMatrix::from_column_slice(3, 1, &x);
                    let y = DMatrix::from_fn(2, 1, |k, _| F::from_f64(0.4 * ys[s][k]).to_f64());
                    let mut g = vec![0.0; p];
                    want_sse += mlp.gradient(&mlp.forward_batch(&x), &y, 0.5, &mut g);
                    want.iter_mut().zip(&g).for_each(|(w, g)| *w += g);
                }
                assert!(
                    (sse - want_sse).abs() < tol_grad * (1.0 + want_sse),
                    "{what}: sse {sse} vs {want_sse}"
                );
                for (i, (g, w)) in grad.iter().zip(&want).enumerate() {
                    let rel = (g - w).abs() / (1.0 + w.abs());
                    worst = worst.max(rel);
                    assert!(rel < tol_grad, "{what}: p{i}: {g} vs {w}");
                }
            }
        }
        worst
    }

    #[test]
    fn split_is_seeded_80_20_and_normaliser_sees_only_the_training_split() {
        let mut xs = rows(100, 2, 1);
        let ys = rows(100, 1, 2);
        let cfg = TrainConfig::default();
        let t = Trainer::new(
            &ModelShape::new(&[2, 4, 1], Activation::Tanh, Activation::Tanh),
            &xs,
            &ys,
            cfg.clone(),
        )
        .unwrap();
        assert_eq!(t.split_sizes(), (80, 20));
        let (_, test) = t.split_indices();
        // Put an extreme value into one test sample: the fitted normaliser must not see it.
        let outlier = test[0];
        xs[outlier][0] = 50.0;
        let t2 = Trainer::new(
            &ModelShape::new(&[2, 4, 1], Activation::Tanh, Activation::Tanh),
            &xs,
            &ys,
            cfg.clone(),
        )
        .unwrap();
        assert_eq!(t2.split_indices(), t.split_indices(), "same seed, same split");
        let m = t2.best_model();
        assert!(
            m.normalizer.max[0] < 1.0,
            "fitted on training split only: {:?}",
            m.normalizer
        );
        let (train, _) = t2.split_indices();
        let max_train = train.iter().map(|&i| xs[i][0]).fold(f64::MIN, f64::max);
        assert_eq!(m.normalizer.max[0], max_train);
        assert_eq!(m.normalizer.out_of_range(&xs[outlier]).len(), 1);
        let other = Trainer::new(
            &ModelShape::new(&[2, 4, 1], Activation::Tanh, Activation::Tanh),
            &xs,
            &ys,
            TrainConfig { seed: 2, ..cfg },
        )
        .unwrap();
        assert_ne!(other.split_indices(), t.split_indices());
    }

    #[test]
    fn bad_training_data_is_refused_with_a_reason() {
        let shape = ModelShape::new(&[2, 3, 1], Activation::Relu, Activation::Tanh);
        let cfg = TrainConfig::default();
        let xs = rows(10, 2, 1);
        let ys = rows(10, 1, 1);
        let err = |r: Result<Trainer, MlpError>| r.err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err(Trainer::new(&shape, &xs, &ys[..9], cfg.clone())).contains("10 input samples but 9"));
        let mut bad = xs.clone();
        bad[3][1] = f64::NAN;
        assert!(err(Trainer::new(&shape, &bad, &ys, cfg.clone())).contains("input sample 3, column 1"));
        let short: Vec<Vec<f64>> = xs.iter().map(|r| r[..1].to_vec()).collect();
        assert!(err(Trainer::new(&shape, &short, &ys, cfg.clone())).contains("expects 2"));
        assert!(err(Trainer::new(&shape, &xs[..2], &ys[..2], cfg.clone())).contains("too few"));
        let zero = TrainConfig {
            max_epochs: 0,
            ..cfg.clone()
        };
        assert!(matches!(
            Trainer::new(&shape, &xs, &ys, zero),
            Err(MlpError::Config(_))
        ));
        let arrays: Vec<[f64; 2]> = xs.iter().map(|r| [r[0], r[1]]).collect();
        assert!(
            Trainer::new(&shape, &arrays, &ys, cfg).is_ok(),
            "fixed-size arrays work too"
        );
    }

    /// The modulation net of one joint, trained on what the CPG really produces: inputs Δθ (rad), targets
    /// α; the error that matters is in Δθ, through the CPG: |Δθ(α_pred) - Δθ|.
    fn modulation_error(opt: Optimizer, epochs: usize) -> (f64, f64) {
        let p = CpgParams::default();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let alphas: Vec<f64> = (0..600).map(|_| rng.random_range(-1.0..1.0)).collect();
        let xs: Vec<[f64; 1]> = alphas.iter().map(|&a| [plateau_delta_joint(a, 0, &p)]).collect();
        let ys: Vec<[f64; 1]> = alphas.iter().map(|&a| [a]).collect();
        let cfg = TrainConfig {
            optimizer: opt,
            max_epochs: epochs,
            patience: epochs,
            ..TrainConfig::default()
        };
        let mut t = Trainer::new(&ModelShape::modulation(), &xs, &ys, cfg).unwrap();
        while !t.is_done() {
            let r = t.epoch();
            if std::env::var("MLP_DEBUG").is_ok() {
                eprintln!("{opt:?} {r:?}");
            }
        }
        let m = t.best_model();
        let (_, test) = t.split_indices();
        let mut sse = 0.0;
        for &i in test {
            let a = m.predict(&xs[i])[0];
            let e = plateau_delta_joint(a, 0, &p) - xs[i][0];
            sse += e * e;
        }
        ((sse / test.len() as f64).sqrt(), t.best_test_rmse())
    }

    #[test]
    fn levenberg_marquardt_meets_the_modulation_goal() {
        let (err_rad, _) = modulation_error(Optimizer::LevenbergMarquardt, 400);
        assert!(
            err_rad <= 0.0003,
            "modulation error through the CPG: {err_rad} rad"
        );
    }

    #[test]
    fn adam_and_lbfgs_learn_the_modulation_curve() {
        let (adam, _) = modulation_error(Optimizer::Adam, 300);
        let (lbfgs, _) = modulation_error(Optimizer::Lbfgs, 300);
        // Adam learns (the untrained net is off by about 1 rad) but is far behind the full-batch
        // optimisers on this tiny smooth problem, which is why LM is the default for it.
        assert!(adam < 0.3, "adam {adam}");
        assert!(lbfgs < 0.03 && lbfgs < adam, "lbfgs {lbfgs}, adam {adam}");
    }

    #[test]
    fn early_stopping_keeps_the_best_weights() {
        // Few noisy samples and a big net: the test error turns up, patience stops it.
        let xs = rows(40, 1, 3);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let ys: Vec<Vec<f64>> = xs
            .iter()
            .map(|x| vec![x[0] + rng.random_range(-0.3..0.3)])
            .collect();
        let cfg = TrainConfig {
            optimizer: Optimizer::LevenbergMarquardt,
            max_epochs: 500,
            patience: 10,
            ..TrainConfig::default()
        };
        let mut t = Trainer::new(
            &ModelShape::new(&[1, 30, 1], Activation::Tanh, Activation::Identity),
            &xs,
            &ys,
            cfg,
        )
        .unwrap();
        let mut last = None;
        while !t.is_done() {
            last = Some(t.epoch());
        }
        let last = last.unwrap();
        assert!(last.epoch < 500, "patience stopped it at {}", last.epoch);
        assert!(last.test_rmse > t.best_test_rmse());
        assert_eq!(t.epochs_done() - t.best_epoch(), 10);
        // best_model has exactly the best test RMSE.
        let m = t.best_model();
        let (_, test) = t.split_indices();
        let sse: f64 = test
            .iter()
            .map(|&i| (m.predict(&xs[i])[0] - ys[i][0]).powi(2))
            .sum();
        let rmse = (sse / test.len() as f64).sqrt();
        assert!(
            (rmse - t.best_test_rmse()).abs() < 1e-9,
            "{rmse} vs {}",
            t.best_test_rmse()
        );
        let errs = t.test_errors();
        assert_eq!(errs.len(), 1);
        assert_eq!(errs[0].len(), test.len());
    }

    #[test]
    fn sigmoid_outputs_are_scaled_into_the_band_and_back() {
        let xs = rows(50, 2, 5);
        let ys: Vec<Vec<f64>> = xs.iter().map(|x| vec![3.0 * x[0] + 10.0, -2.0 * x[1]]).collect();
        let t = Trainer::new(
            &ModelShape::new(&[2, 5, 2], Activation::Sigmoid, Activation::Sigmoid),
            &xs,
            &ys,
            TrainConfig::default(),
        )
        .unwrap();
        let sc = t.best_model().output_scaler;
        assert_eq!(sc.band, (0.05, 0.95));
        for k in 0..2 {
            assert!((sc.scale(k, sc.min[k]) - 0.05).abs() < 1e-12);
            assert!((sc.scale(k, sc.max[k]) - 0.95).abs() < 1e-12);
            assert!((sc.unscale(k, sc.scale(k, 7.3)) - 7.3).abs() < 1e-12);
        }
    }

    #[test]
    fn save_load_round_trip_and_typed_errors() {
        let dir = tempfile::tempdir().unwrap();
        let xs = rows(30, 6, 1);
        let ys = rows(30, 4, 2);
        let t = Trainer::new(&ModelShape::inverse_model(), &xs, &ys, TrainConfig::default()).unwrap();
        let m = t.best_model();
        let path = dir.path().join("ik.json");
        m.save(&path).unwrap();
        let back = Model::load(&path).unwrap();
        assert_eq!(back.mlp.layer_sizes(), m.mlp.layer_sizes());
        let (a, b) = (back.mlp.params(), m.mlp.params());
        assert!(a
            .iter()
            .zip(&b)
            .all(|(x, y)| (x - y).abs() <= 1e-15 * (1.0 + y.abs())));
        for (p, q) in back.predict(&xs[0]).iter().zip(m.predict(&xs[0])) {
            assert!((p - q).abs() < 1e-12);
        }
        assert!(Model::load_expecting(&path, 6, 4).is_ok());
        assert!(matches!(
            Model::load_expecting(&path, 1, 1),
            Err(MlpError::Shape { .. })
        ));

        let json = std::fs::read_to_string(&path).unwrap();
        let write = |name: &str, text: &str| {
            let p = dir.path().join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        let corrupt = write("corrupt.json", &json[..json.len() / 2]);
        assert!(matches!(Model::load(&corrupt), Err(MlpError::Corrupt { .. })));
        let garbage = write("garbage.json", "\u{0}\u{1}not json");
        assert!(matches!(Model::load(&garbage), Err(MlpError::Corrupt { .. })));
        let other = write("other.json", &json.replace(MODEL_FORMAT, "keras"));
        assert!(matches!(Model::load(&other), Err(MlpError::WrongFormat { .. })));
        let older = write("older.json", &json.replace("\"version\": 1", "\"version\": 0"));
        let e = Model::load(&older).unwrap_err();
        assert!(
            matches!(
                e,
                MlpError::Version {
                    found: 0,
                    age: "older",
                    ..
                }
            ),
            "{e}"
        );
        let newer = write("newer.json", &json.replace("\"version\": 1", "\"version\": 2"));
        let e = Model::load(&newer).unwrap_err();
        assert!(e.to_string().contains("newer"), "{e}");
        // Wrong shape: drop one weight of the first layer.
        let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
        v["layers"][0]["weights"].as_array_mut().unwrap().pop();
        let shape = write("shape.json", &v.to_string());
        let e = Model::load(&shape).unwrap_err();
        assert!(
            matches!(e, MlpError::Shape { .. }) && e.to_string().contains("layer 0"),
            "{e}"
        );
        // Layers that do not chain.
        let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
        v["layers"][1] = v["layers"][0].clone();
        let chain = write("chain.json", &v.to_string());
        assert!(matches!(Model::load(&chain), Err(MlpError::Shape { .. })));
        // Normaliser of the wrong width.
        let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
        v["normalizer"]["min"].as_array_mut().unwrap().pop();
        let norm = write("norm.json", &v.to_string());
        assert!(Model::load(&norm).unwrap_err().to_string().contains("normalizer"));
        assert!(matches!(
            Model::load(dir.path().join("missing.json")),
            Err(MlpError::Io { .. })
        ));
        assert!(!dir.path().join("ik.json.partial").exists());
    }
}
