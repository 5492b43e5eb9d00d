//! Minibatch forward and backward passes for training, written for the compiler's autovectoriser.
//!
//! Why not nalgebra's `gemm` (which [`super::Mlp::forward_batch`] and [`super::Mlp::gradient`] use): the
//! paper's nets are tiny (6-25-25-4), so a minibatch of 64 makes 25 × 64 matrices, where the generic
//! product's set-up, the temporary matrices of every step and the scalar `exp` of each sigmoid cost more
//! than the arithmetic. Here every activation of a layer is stored feature-major (one contiguous run of
//! `batch` values per unit), so each inner loop runs over the samples of the batch, contiguous and
//! independent, and the loops vectorise; the sigmoid uses [`exp`], a branch-free exponential that
//! vectorises too (the libm call does not). Parameters are read straight from the flat vector of
//! [`super::Mlp::params`] (per layer W column-major, then b), so an optimiser can update one slice.
//!
//! On x86-64 CPUs with AVX2 and FMA the same code is compiled a second time with those features enabled
//! and chosen at run time (`is_x86_feature_detected!`), so the build stays portable (no
//! `target-cpu=native`) and a modern CPU still gets 4-wide vectors and fused multiply-adds.

use super::Activation;

/// One layer's place in the flat parameter vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct LayerShape {
    pub inputs: usize,
    pub outputs: usize,
    /// Index of W[0, 0] in the flat vector; the biases follow W.
    pub offset: usize,
    pub activation: Activation,
}

impl LayerShape {
    fn bias_offset(&self) -> usize {
        self.offset + self.inputs * self.outputs
    }
}

/// Buffers for one minibatch size, reused across steps so a training step allocates nothing.
#[derive(Debug, Clone)]
pub(crate) struct Workspace {
    layers: Vec<LayerShape>,
    batch: usize,
    /// acts[0] is the input, acts[l + 1] the output of layer l; feature-major, `batch` values per unit.
    acts: Vec<Vec<f64>>,
    /// Back-propagated errors, two buffers swapped layer by layer.
    delta: Vec<f64>,
    delta_prev: Vec<f64>,
    /// One row of W, gathered for the forward pass.
    coef: Vec<f64>,
}

impl Workspace {
    pub fn new(layers: Vec<LayerShape>, batch: usize) -> Workspace {
        let batch = batch.max(1);
        let widest = layers.iter().map(|l| l.outputs.max(l.inputs)).max().unwrap_or(0);
        let mut acts = Vec::with_capacity(layers.len() + 1);
        acts.push(vec![0.0; layers.first().map_or(0, |l| l.inputs) * batch]);
        for l in &layers {
            acts.push(vec![0.0; l.outputs * batch]);
        }
        Workspace {
            layers,
            batch,
            acts,
            delta: vec![0.0; widest * batch],
            delta_prev: vec![0.0; widest * batch],
            coef: vec![0.0; widest],
        }
    }

    pub fn batch(&self) -> usize {
        self.batch
    }

    /// The input buffer: input `j` of sample `s` goes to `[j * batch() + s]`.
    pub fn input_mut(&mut self) -> &mut [f64] {
        &mut self.acts[0]
    }

    /// Output `k` of sample `s` of the last forward pass is `[k * batch() + s]`.
    pub fn output(&self) -> &[f64] {
        self.acts.last().map_or(&[], |a| a.as_slice())
    }

    /// Forward the first `n` (<= batch) samples of the input buffer through the net `params`.
    pub fn forward(&mut self, params: &[f64], n: usize) {
        dispatch_forward(self, params, n.min(self.batch));
    }

    /// Forward, then the gradient of `0.5 · scale · Σ (o - y)²` over the first `n` samples, added into
    /// `grad` (the layout of `params`; zero it first for one batch's gradient). `targets[k * batch() + s]` is target k of sample s. Returns
    /// the sum of squared errors (unscaled).
    pub fn forward_backward(
        &mut self,
        params: &[f64],
        targets: &[f64],
        n: usize,
        scale: f64,
        grad: &mut [f64],
    ) -> f64 {
        dispatch_forward_backward(self, params, targets, n.min(self.batch), scale, grad)
    }
}

#[cfg(target_arch = "x86_64")]
fn has_avx2_fma() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

fn dispatch_forward(ws: &mut Workspace, params: &[f64], n: usize) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: `forward_avx2` only requires the CPU to support AVX2 and FMA, checked just above.
        unsafe { forward_avx2(ws, params, n) };
        return;
    }
    forward_generic::<false>(ws, params, n);
}

fn dispatch_forward_backward(
    ws: &mut Workspace,
    params: &[f64],
    targets: &[f64],
    n: usize,
    scale: f64,
    grad: &mut [f64],
) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: `forward_backward_avx2` only requires AVX2 and FMA, checked just above.
        return unsafe { forward_backward_avx2(ws, params, targets, n, scale, grad) };
    }
    forward_generic::<false>(ws, params, n);
    backward_generic::<false>(ws, params, targets, n, scale, grad)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn forward_avx2(ws: &mut Workspace, params: &[f64], n: usize) {
    forward_generic::<true>(ws, params, n);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn forward_backward_avx2(
    ws: &mut Workspace,
    params: &[f64],
    targets: &[f64],
    n: usize,
    scale: f64,
    grad: &mut [f64],
) -> f64 {
    forward_generic::<true>(ws, params, n);
    backward_generic::<true>(ws, params, targets, n, scale, grad)
}

/// `acc + a * b`, fused when the caller was compiled with FMA (a plain `mul_add` would be a slow libm
/// call without it).
#[inline(always)]
fn madd<const FMA: bool>(a: f64, b: f64, acc: f64) -> f64 {
    if FMA {
        a.mul_add(b, acc)
    } else {
        acc + a * b
    }
}

/// e^x for any finite x to within about 2 ulp, without branches or table lookups so that a loop of it
/// vectorises: x = n ln2 + r with |r| <= ln2/2 (n by the 1.5·2⁵² rounding trick, whose bits also hold
/// n as an integer), e^r by its Taylor series to r¹² (truncation below 2e-16 there), and 2ⁿ built
/// from the exponent bits. Arguments are clamped to ±700 (e^±700 is still a normal f64; a sigmoid is
/// exactly 0 or 1 there anyway).
#[inline(always)]
pub(crate) fn exp<const FMA: bool>(x: f64) -> f64 {
    const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5 · 2⁵²
                                                // ln 2 split in two (fdlibm's constants): the high part has trailing zero bits, so n · LN2_HI is exact.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    let x = x.clamp(-700.0, 700.0);
    let t = madd::<FMA>(x, std::f64::consts::LOG2_E, MAGIC);
    let n = t - MAGIC;
    let r = madd::<FMA>(-n, LN2_LO, madd::<FMA>(-n, LN2_HI, x));
    // Horner, 1/k! coefficients.
    const C: [f64; 13] = [
        1.0,
        1.0,
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5040.0,
        1.0 / 40320.0,
        1.0 / 362880.0,
        1.0 / 3628800.0,
        1.0 / 39916800.0,
        1.0 / 479001600.0,
    ];
    let mut p = C[12];
    for k in (0..12).rev() {
        p = madd::<FMA>(p, r, C[k]);
    }
    // |n| <= 1010 here, so t's low bits are n in two's complement and n + 1023 is a valid exponent.
    let n_int = (t.to_bits() as i64).wrapping_sub(MAGIC.to_bits() as i64);
    let scale = f64::from_bits((n_int.wrapping_add(1023) as u64) << 52);
    p * scale
}

#[inline(always)]
fn activate<const FMA: bool>(act: Activation, v: &mut [f64]) {
    match act {
        Activation::Identity => {}
        Activation::Relu => v.iter_mut().for_each(|x| *x = x.max(0.0)),
        Activation::Sigmoid => v.iter_mut().for_each(|x| *x = 1.0 / (1.0 + exp::<FMA>(-*x))),
        // tanh(x) = 1 - 2 / (e^{2x} + 1); the exp clamp keeps it finite and exact at ±1 far out.
        Activation::Tanh => v
            .iter_mut()
            .for_each(|x| *x = 1.0 - 2.0 / (exp::<FMA>(2.0 * *x) + 1.0)),
    }
}

/// f'(x) from y = f(x), multiplied into `d`.
#[inline(always)]
fn times_derivative(act: Activation, d: &mut [f64], y: &[f64]) {
    match act {
        Activation::Identity => {}
        Activation::Relu => d
            .iter_mut()
            .zip(y)
            .for_each(|(d, &y)| *d = if y > 0.0 { *d } else { 0.0 }),
        Activation::Sigmoid => d.iter_mut().zip(y).for_each(|(d, &y)| *d *= y * (1.0 - y)),
        Activation::Tanh => d.iter_mut().zip(y).for_each(|(d, &y)| *d *= 1.0 - y * y),
    }
}

/// Σ a[s] b[s] with eight independent partial sums (a strict left-to-right sum cannot vectorise).
#[inline(always)]
fn dot<const FMA: bool>(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let (ac, bc) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ar, br) = (ac.remainder(), bc.remainder());
    for (x, y) in ac.zip(bc) {
        for k in 0..8 {
            acc[k] = madd::<FMA>(x[k], y[k], acc[k]);
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for (x, y) in ar.iter().zip(br) {
        s = madd::<FMA>(*x, *y, s);
    }
    s
}

#[inline(always)]
fn sum(a: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let ch = a.chunks_exact(8);
    let rem = ch.remainder();
    for x in ch {
        for k in 0..8 {
            acc[k] += x[k];
        }
    }
    acc.iter().sum::<f64>() + rem.iter().sum::<f64>()
}

/// Samples per register block of [`weighted_sum`]: four AVX2 vectors, enough independent chains to
/// keep both FMA units busy.
const BLOCK: usize = 16;

/// `z[s] = bias + Σ_k coef[k] · src[k · stride + s]` for s < z.len(), one block of samples at a time
/// so the partial sums stay in registers.
#[inline(always)]
fn weighted_sum<const FMA: bool>(z: &mut [f64], bias: f64, coef: &[f64], src: &[f64], stride: usize) {
    let n = z.len();
    let mut s = 0;
    while s + BLOCK <= n {
        let mut acc = [bias; BLOCK];
        for (k, &c) in coef.iter().enumerate() {
            // In bounds: k < coef.len() source rows of `stride` >= n values each were allocated.
            let at = k * stride + s;
            let x = &src[at..at + BLOCK];
            for q in 0..BLOCK {
                acc[q] = madd::<FMA>(c, x[q], acc[q]);
            }
        }
        z[s..s + BLOCK].copy_from_slice(&acc);
        s += BLOCK;
    }
    for (q, zs) in z.iter_mut().enumerate().skip(s) {
        let mut acc = bias;
        for (k, &c) in coef.iter().enumerate() {
            acc = madd::<FMA>(c, src[k * stride + q], acc);
        }
        *zs = acc;
    }
}

#[inline(always)]
fn forward_generic<const FMA: bool>(ws: &mut Workspace, params: &[f64], n: usize) {
    let bs = ws.batch;
    for (l, shape) in ws.layers.iter().enumerate() {
        let (before, after) = ws.acts.split_at_mut(l + 1);
        let input = &before[l];
        let out = &mut after[0];
        let w = &params[shape.offset..shape.offset + shape.inputs * shape.outputs];
        let b = &params[shape.bias_offset()..shape.bias_offset() + shape.outputs];
        let coef = &mut ws.coef[..shape.inputs];
        for i in 0..shape.outputs {
            // Row i of W (column-major storage: W[i, j] at j * outputs + i).
            for (j, c) in coef.iter_mut().enumerate() {
                *c = w[j * shape.outputs + i];
            }
            let z = &mut out[i * bs..i * bs + n];
            weighted_sum::<FMA>(z, b[i], coef, input, bs);
            activate::<FMA>(shape.activation, z);
        }
    }
}

#[inline(always)]
fn backward_generic<const FMA: bool>(
    ws: &mut Workspace,
    params: &[f64],
    targets: &[f64],
    n: usize,
    scale: f64,
    grad: &mut [f64],
) -> f64 {
    let bs = ws.batch;
    let nl = ws.layers.len();
    let Some(last) = ws.layers.last().copied() else {
        return 0.0;
    };
    let mut sse = 0.0;
    {
        let out = &ws.acts[nl];
        for k in 0..last.outputs {
            let o = &out[k * bs..k * bs + n];
            let y = &targets[k * bs..k * bs + n];
            let d = &mut ws.delta[k * bs..k * bs + n];
            for ((d, &o), &y) in d.iter_mut().zip(o).zip(y) {
                *d = o - y;
            }
            sse += dot::<FMA>(d, d);
            times_derivative(last.activation, d, o);
            d.iter_mut().for_each(|v| *v *= scale);
        }
    }
    for l in (0..nl).rev() {
        let shape = ws.layers[l];
        let input = &ws.acts[l];
        let w = &params[shape.offset..shape.offset + shape.inputs * shape.outputs];
        {
            let (gw, rest) = grad[shape.offset..].split_at_mut(shape.inputs * shape.outputs);
            let gb = &mut rest[..shape.outputs];
            for i in 0..shape.outputs {
                let d = &ws.delta[i * bs..i * bs + n];
                for j in 0..shape.inputs {
                    gw[j * shape.outputs + i] += dot::<FMA>(d, &input[j * bs..j * bs + n]);
                }
                gb[i] += sum(d);
            }
        }
        if l > 0 {
            let prev_act = ws.layers[l - 1].activation;
            for j in 0..shape.inputs {
                let dp = &mut ws.delta_prev[j * bs..j * bs + n];
                // Column j of W is contiguous.
                let col = &w[j * shape.outputs..(j + 1) * shape.outputs];
                weighted_sum::<FMA>(dp, 0.0, col, &ws.delta, bs);
                times_derivative(prev_act, dp, &input[j * bs..j * bs + n]);
            }
            std::mem::swap(&mut ws.delta, &mut ws.delta_prev);
        }
    }
    sse
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_matches_libm() {
        let mut worst = 0.0f64;
        let mut x = -60.0;
        while x < 60.0 {
            for e in [exp::<false>(x), exp::<true>(x)] {
                let rel = (e - x.exp()).abs() / x.exp();
                worst = worst.max(rel);
            }
            x += 0.001_37;
        }
        assert!(worst < 1e-15, "worst relative error {worst:e}");
        assert_eq!(exp::<false>(0.0), 1.0);
        assert!(exp::<false>(-1e6) > 0.0 && exp::<false>(1e6).is_finite());
    }
}
