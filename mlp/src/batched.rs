//! Minibatch forward and backward passes for training, written for the compiler's autovectoriser.
//!
//! Why not nalgebra's `gemm` (which [`super::Mlp::forward_batch`] and `Mlp::gradient` use): the
//! paper's nets are tiny (6-25-25-4), so a minibatch of 64 makes 25 × 64 matrices, where the generic
//! product's set-up, the temporary matrices of every step and the scalar `exp` of each sigmoid cost more
//! than the arithmetic. Here every activation of a layer is stored feature-major (one contiguous run of
//! `batch` values per unit), so each inner loop runs over the samples of the batch, contiguous and
//! independent, and the loops vectorise; the sigmoid uses [`Real::exp`], a branch-free exponential that
//! vectorises too (the libm call does not). The weight gradient takes four inputs' dot products at a
//! time in separate accumulator arrays ([`dot4`]): written as one array of arrays, the compiler kept
//! them on the stack and the pass ran at half the speed.
//!
//! The code is generic over the element type ([`Real`]): Adam's minibatches run in f32 (8 values a
//! vector instead of 4, a 7-term exponential instead of 13; why that is precise enough: the f32 impl),
//! full-batch losses and gradients (L-BFGS) and test RMSEs in f64. Parameters are read straight from the flat vector of
//! [`super::Mlp::params`] (per layer W column-major, then b), so an optimiser can update one slice.
//!
//! On x86-64 CPUs with AVX2 and FMA the same code is compiled a second time with those features enabled
//! and chosen at run time (`is_x86_feature_detected!`), so the build stays portable (no
//! `target-cpu=native`) and a modern CPU still gets 256-bit vectors and fused multiply-adds.

use super::Activation;
use std::ops::{Add, Mul, Sub};

/// The element type of a workspace: `f64`, or `f32` for Adam's minibatches (see [`Real`]'s impl for
/// `f32` for why that is precise enough), each with its own exponential and register-block widths.
pub(crate) trait Real:
    Copy + PartialOrd + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + std::fmt::Debug + 'static
{
    const ZERO: Self;
    const ONE: Self;
    fn from_f64(v: f64) -> Self;
    fn to_f64(self) -> f64;
    fn div(self, d: Self) -> Self;
    fn max(self, o: Self) -> Self;
    /// `acc + a * b`, fused when the caller was compiled with FMA (a plain `mul_add` would be a slow
    /// libm call without it).
    fn madd<const FMA: bool>(a: Self, b: Self, acc: Self) -> Self;
    /// e^x, branch-free so that a loop of it vectorises (the libm call does not).
    fn exp<const FMA: bool>(x: Self) -> Self;
    /// Runs the forward pass with this type's block widths and the best instruction set of this CPU.
    fn forward(ws: &mut Workspace<Self>, n: usize);
    /// Forward then backward, as [`Real::forward`]; returns the sum of squared errors.
    fn forward_backward(ws: &mut Workspace<Self>, targets: &[Self], n: usize, scale: Self) -> Self;
}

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

/// Which build of the kernels runs: the best this CPU has, or (tests) the portable one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kernel {
    Best,
    #[cfg_attr(not(test), allow(dead_code))]
    Portable,
}

/// Buffers for one minibatch size, reused across steps so a training step allocates nothing.
#[derive(Debug, Clone)]
pub(crate) struct Workspace<F: Real> {
    layers: Vec<LayerShape>,
    batch: usize,
    kernel: Kernel,
    /// The net's parameters in `F` (copied from the caller's f64 vector at each pass).
    params: Vec<F>,
    /// One pass's gradient in `F`, added into the caller's f64 gradient after the pass.
    grad: Vec<F>,
    /// `acts[0]` is the input, `acts[l + 1]` the output of layer l; feature-major, `batch` values per unit.
    acts: Vec<Vec<F>>,
    /// Back-propagated errors, two buffers swapped layer by layer.
    delta: Vec<F>,
    delta_prev: Vec<F>,
    /// One row of W, gathered for the forward pass.
    coef: Vec<F>,
}

impl<F: Real> Workspace<F> {
    pub fn new(layers: Vec<LayerShape>, batch: usize) -> Workspace<F> {
        let batch = batch.max(1);
        let widest = layers.iter().map(|l| l.outputs.max(l.inputs)).max().unwrap_or(0);
        let n_params = layers.last().map_or(0, |l| l.bias_offset() + l.outputs);
        let mut acts = Vec::with_capacity(layers.len() + 1);
        acts.push(vec![F::ZERO; layers.first().map_or(0, |l| l.inputs) * batch]);
        for l in &layers {
            acts.push(vec![F::ZERO; l.outputs * batch]);
        }
        Workspace {
            layers,
            batch,
            kernel: Kernel::Best,
            params: vec![F::ZERO; n_params],
            grad: vec![F::ZERO; n_params],
            acts,
            delta: vec![F::ZERO; widest * batch],
            delta_prev: vec![F::ZERO; widest * batch],
            coef: vec![F::ZERO; widest],
        }
    }

    /// Picks the kernels' build (tests compare the portable build with the vectorised one).
    #[cfg(test)]
    pub fn with_kernel(mut self, kernel: Kernel) -> Workspace<F> {
        self.kernel = kernel;
        self
    }

    pub fn batch(&self) -> usize {
        self.batch
    }

    /// The input buffer: input `j` of sample `s` goes to `[j * batch() + s]`.
    pub fn input_mut(&mut self) -> &mut [F] {
        &mut self.acts[0]
    }

    /// Output `k` of sample `s` of the last forward pass is `[k * batch() + s]`.
    pub fn output(&self) -> &[F] {
        self.acts.last().map_or(&[], |a| a.as_slice())
    }

    fn load(&mut self, params: &[f64]) {
        for (p, &v) in self.params.iter_mut().zip(params) {
            *p = F::from_f64(v);
        }
    }

    /// Forward the first `n` (<= batch) samples of the input buffer through the net `params`.
    pub fn forward(&mut self, params: &[f64], n: usize) {
        self.load(params);
        F::forward(self, n.min(self.batch));
    }

    /// Forward, then the gradient of `0.5 · scale · Σ (o - y)²` over the first `n` samples, added into
    /// `grad` (the layout of `params`; zero it first for one batch's gradient). `targets[k * batch() + s]`
    /// is target k of sample s. Returns the sum of squared errors (unscaled).
    pub fn forward_backward(
        &mut self,
        params: &[f64],
        targets: &[F],
        n: usize,
        scale: f64,
        grad: &mut [f64],
    ) -> f64 {
        self.load(params);
        self.grad.iter_mut().for_each(|g| *g = F::ZERO);
        let sse = F::forward_backward(self, targets, n.min(self.batch), F::from_f64(scale));
        for (g, &d) in grad.iter_mut().zip(&self.grad) {
            *g += d.to_f64();
        }
        sse.to_f64()
    }
}

#[cfg(target_arch = "x86_64")]
fn has_avx2_fma() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

/// The kernels of one element type, with its samples per register block `B` of [`weighted_sum`] (four
/// AVX2 vectors: enough independent chains to keep both FMA units busy) and partial sums `L` of
/// [`dot`] and [`dot4`] (two vectors), compiled portably and, on x86-64, a second time with AVX2 and FMA enabled
/// and chosen at run time (`is_x86_feature_detected!`): the build stays portable (no
/// `target-cpu=native`) and a modern CPU still gets its vectors and fused multiply-adds.
macro_rules! kernels {
    ($t:ty, $block:expr, $lanes:expr, $fwd_avx2:ident, $fb_avx2:ident) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        fn $fwd_avx2(ws: &mut Workspace<$t>, n: usize) {
            forward_generic::<$t, true, $block>(ws, n);
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        fn $fb_avx2(ws: &mut Workspace<$t>, targets: &[$t], n: usize, scale: $t) -> $t {
            forward_generic::<$t, true, $block>(ws, n);
            backward_generic::<$t, true, $block, $lanes>(ws, targets, n, scale)
        }

        impl KernelsOf for $t {
            fn forward_best(ws: &mut Workspace<$t>, n: usize) {
                #[cfg(target_arch = "x86_64")]
                if ws.kernel == Kernel::Best && has_avx2_fma() {
                    // SAFETY: the function only requires AVX2 and FMA, checked just above.
                    unsafe { $fwd_avx2(ws, n) };
                    return;
                }
                forward_generic::<$t, false, $block>(ws, n);
            }

            fn forward_backward_best(ws: &mut Workspace<$t>, targets: &[$t], n: usize, scale: $t) -> $t {
                #[cfg(target_arch = "x86_64")]
                if ws.kernel == Kernel::Best && has_avx2_fma() {
                    // SAFETY: the function only requires AVX2 and FMA, checked just above.
                    return unsafe { $fb_avx2(ws, targets, n, scale) };
                }
                forward_generic::<$t, false, $block>(ws, n);
                backward_generic::<$t, false, $block, $lanes>(ws, targets, n, scale)
            }
        }
    };
}

/// The per-type dispatch [`kernels!`] writes, which [`Real`]'s methods call.
trait KernelsOf: Real {
    fn forward_best(ws: &mut Workspace<Self>, n: usize);
    fn forward_backward_best(ws: &mut Workspace<Self>, targets: &[Self], n: usize, scale: Self) -> Self;
}

kernels!(f64, 16, 8, forward_f64_avx2, forward_backward_f64_avx2);
kernels!(f32, 32, 16, forward_f32_avx2, forward_backward_f32_avx2);

/// The parts of [`Real`] that read the same for f64 and f32 (only the conversions differ, and `as`
/// covers both).
macro_rules! real_common {
    ($t:ty) => {
        const ZERO: $t = 0.0;
        const ONE: $t = 1.0;
        #[inline(always)]
        fn from_f64(v: f64) -> $t {
            v as $t
        }
        #[inline(always)]
        fn to_f64(self) -> f64 {
            self as f64
        }
        #[inline(always)]
        fn div(self, d: $t) -> $t {
            self / d
        }
        #[inline(always)]
        fn max(self, o: $t) -> $t {
            <$t>::max(self, o)
        }
        #[inline(always)]
        fn madd<const FMA: bool>(a: $t, b: $t, acc: $t) -> $t {
            if FMA {
                a.mul_add(b, acc)
            } else {
                acc + a * b
            }
        }
        fn forward(ws: &mut Workspace<$t>, n: usize) {
            Self::forward_best(ws, n)
        }
        fn forward_backward(ws: &mut Workspace<$t>, targets: &[$t], n: usize, scale: $t) -> $t {
            Self::forward_backward_best(ws, targets, n, scale)
        }
    };
}

impl Real for f64 {
    real_common!(f64);
    /// e^x for any finite x to within about 2 ulp, without branches or table lookups: x = n ln2 + r with
    /// |r| <= ln2/2 (n by the 1.5·2⁵² rounding trick, whose bits also hold n as an integer), e^r by its
    /// Taylor series to r¹² (truncation below 2e-16 there), and 2ⁿ built from the exponent bits.
    /// Arguments are clamped to ±700 (e^±700 is still a normal f64; a sigmoid is exactly 0 or 1 there).
    #[inline(always)]
    fn exp<const FMA: bool>(x: f64) -> f64 {
        // 1.5 · 2⁵²; ln 2 split in two (fdlibm's constants): the high part has trailing zero bits, so
        // n · LN2_HI is exact.
        const MAGIC: f64 = 6_755_399_441_055_744.0;
        const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
        const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
        let m = Self::madd::<FMA>;
        let x = x.clamp(-700.0, 700.0);
        let t = m(x, std::f64::consts::LOG2_E, MAGIC);
        let n = t - MAGIC;
        let r = m(-n, LN2_LO, m(-n, LN2_HI, x));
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
            p = m(p, r, C[k]);
        }
        // |n| <= 1010 here, so t's low bits are n in two's complement and n + 1023 is a valid exponent.
        let n_int = (t.to_bits() as i64).wrapping_sub(MAGIC.to_bits() as i64);
        let scale = f64::from_bits((n_int.wrapping_add(1023) as u64) << 52);
        p * scale
    }
}

/// Adam's minibatch passes run in f32: twice the values per vector and a much shorter exponential, for
/// half the time of an epoch. It costs no accuracy that training can see: a minibatch gradient in f32 is
/// within 4e-7 (relative) of the f64 one (`mlp::tests::batched_gradient_equals_the_per_sample_sum`), three
/// orders below the minibatch noise Adam already averages; the parameters, Adam's moments and every
/// test-split RMSE (which early stopping compares) stay f64.
impl Real for f32 {
    real_common!(f32);
    /// e^x within about 1 ulp of f32, as the f64 version: x = n ln2 + r, |r| <= ln2/2 (1.5·2²³ rounding),
    /// e^r by its Taylor series to r⁷ (truncation below 6e-9 there), arguments clamped to ±87 (e^88
    /// overflows f32).
    #[inline(always)]
    fn exp<const FMA: bool>(x: f32) -> f32 {
        // 1.5 · 2²³; ln 2 in two parts (Cephes' split): the high part has 9 trailing zero bits, so
        // n · LN2_HI is exact for |n| <= 127.
        const MAGIC: f32 = 12_582_912.0;
        const LN2_HI: f32 = 0.693_359_4;
        const LN2_LO: f32 = -2.121_944_4e-4;
        let m = Self::madd::<FMA>;
        let x = x.clamp(-87.0, 87.0);
        let t = m(x, std::f32::consts::LOG2_E, MAGIC);
        let n = t - MAGIC;
        let r = m(-n, LN2_LO, m(-n, LN2_HI, x));
        const C: [f32; 8] = [
            1.0,
            1.0,
            1.0 / 2.0,
            1.0 / 6.0,
            1.0 / 24.0,
            1.0 / 120.0,
            1.0 / 720.0,
            1.0 / 5040.0,
        ];
        let mut p = C[7];
        for k in (0..7).rev() {
            p = m(p, r, C[k]);
        }
        // |n| <= 126 here, so t's low bits are n in two's complement and n + 127 a valid exponent.
        let n_int = (t.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
        let scale = f32::from_bits((n_int.wrapping_add(127) as u32) << 23);
        p * scale
    }
}

#[inline(always)]
fn activate<F: Real, const FMA: bool>(act: Activation, v: &mut [F]) {
    let two = F::ONE + F::ONE;
    match act {
        Activation::Identity => {}
        Activation::Relu => v.iter_mut().for_each(|x| *x = x.max(F::ZERO)),
        Activation::Sigmoid => v
            .iter_mut()
            .for_each(|x| *x = F::ONE.div(F::ONE + F::exp::<FMA>(F::ZERO - *x))),
        // tanh(x) = 1 - 2 / (e^{2x} + 1); the exp clamp keeps it finite and exact at ±1 far out.
        Activation::Tanh => v
            .iter_mut()
            .for_each(|x| *x = F::ONE - two.div(F::exp::<FMA>(two * *x) + F::ONE)),
    }
}

/// f'(x) from y = f(x), multiplied into `d`.
#[inline(always)]
fn times_derivative<F: Real>(act: Activation, d: &mut [F], y: &[F]) {
    match act {
        Activation::Identity => {}
        Activation::Relu => d
            .iter_mut()
            .zip(y)
            .for_each(|(d, &y)| *d = if y > F::ZERO { *d } else { F::ZERO }),
        Activation::Sigmoid => d
            .iter_mut()
            .zip(y)
            .for_each(|(d, &y)| *d = *d * (y * (F::ONE - y))),
        Activation::Tanh => d.iter_mut().zip(y).for_each(|(d, &y)| *d = *d * (F::ONE - y * y)),
    }
}

/// `Σ a[s] b[s]` with `L` independent partial sums (a strict left-to-right sum cannot vectorise).
#[inline(always)]
fn dot<F: Real, const FMA: bool, const L: usize>(a: &[F], b: &[F]) -> F {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [F::ZERO; L];
    for (x, y) in a.chunks_exact(L).zip(b.chunks_exact(L)) {
        for q in 0..L {
            acc[q] = F::madd::<FMA>(x[q], y[q], acc[q]);
        }
    }
    let done = n - n % L;
    let tail = a[done..]
        .iter()
        .zip(&b[done..])
        .fold(F::ZERO, |t, (&x, &y)| F::madd::<FMA>(x, y, t));
    horizontal_sum(acc) + tail
}

/// Four dot products of `a` with `b0` .. `b3`, sharing the loads of `a`: [`dot`] four times over.
#[inline(always)]
fn dot4<F: Real, const FMA: bool, const L: usize>(a: &[F], b: [&[F]; 4]) -> [F; 4] {
    let n = b.iter().fold(a.len(), |n, r| n.min(r.len()));
    let (a, b0, b1, b2, b3) = (&a[..n], &b[0][..n], &b[1][..n], &b[2][..n], &b[3][..n]);
    // Four separate arrays (not one array of arrays), so each stays in vector registers.
    let (mut c0, mut c1, mut c2, mut c3) = ([F::ZERO; L], [F::ZERO; L], [F::ZERO; L], [F::ZERO; L]);
    let chunks = a
        .chunks_exact(L)
        .zip(b0.chunks_exact(L))
        .zip(b1.chunks_exact(L))
        .zip(b2.chunks_exact(L))
        .zip(b3.chunks_exact(L));
    for ((((x, y0), y1), y2), y3) in chunks {
        for q in 0..L {
            c0[q] = F::madd::<FMA>(x[q], y0[q], c0[q]);
            c1[q] = F::madd::<FMA>(x[q], y1[q], c1[q]);
            c2[q] = F::madd::<FMA>(x[q], y2[q], c2[q]);
            c3[q] = F::madd::<FMA>(x[q], y3[q], c3[q]);
        }
    }
    let done = n - n % L;
    let tail = |y: &[F]| {
        a[done..]
            .iter()
            .zip(&y[done..])
            .fold(F::ZERO, |t, (&x, &y)| F::madd::<FMA>(x, y, t))
    };
    [
        horizontal_sum(c0) + tail(b0),
        horizontal_sum(c1) + tail(b1),
        horizontal_sum(c2) + tail(b2),
        horizontal_sum(c3) + tail(b3),
    ]
}

/// The sum of `L` (a power of two) partial sums, pairwise so that whole vector registers add first.
#[inline(always)]
fn horizontal_sum<F: Real, const L: usize>(mut v: [F; L]) -> F {
    let mut w = L;
    while w > 1 {
        w /= 2;
        for q in 0..w {
            v[q] = v[q] + v[q + w];
        }
    }
    v[0]
}

#[inline(always)]
fn sum<F: Real, const L: usize>(a: &[F]) -> F {
    let mut acc = [F::ZERO; L];
    let ch = a.chunks_exact(L);
    let rem = ch.remainder();
    for x in ch {
        for k in 0..L {
            acc[k] = acc[k] + x[k];
        }
    }
    acc.iter().chain(rem).fold(F::ZERO, |s, &v| s + v)
}

/// `z[s] = bias + Σ_k coef[k] · src[k · stride + s]` for s < z.len(), one block of `B` samples at a time
/// so the partial sums stay in registers (then half blocks, then single samples).
#[inline(always)]
fn weighted_sum<F: Real, const FMA: bool, const B: usize>(
    z: &mut [F],
    bias: F,
    coef: &[F],
    src: &[F],
    stride: usize,
) {
    let n = z.len();
    let s = block_sums::<F, FMA, B>(z, 0, bias, coef, src, stride);
    let s = match B / 2 {
        // A batch of 16 in f32 (or a tail of 8 in f64) still fills whole vectors.
        8 => block_sums::<F, FMA, 8>(z, s, bias, coef, src, stride),
        16 => block_sums::<F, FMA, 16>(z, s, bias, coef, src, stride),
        _ => s,
    };
    for (q, zs) in z.iter_mut().enumerate().take(n).skip(s) {
        let mut acc = bias;
        for (k, &c) in coef.iter().enumerate() {
            acc = F::madd::<FMA>(c, src[k * stride + q], acc);
        }
        *zs = acc;
    }
}

/// [`weighted_sum`]'s blocks of `B` samples from sample `s` on; returns the first sample not done.
#[inline(always)]
fn block_sums<F: Real, const FMA: bool, const B: usize>(
    z: &mut [F],
    mut s: usize,
    bias: F,
    coef: &[F],
    src: &[F],
    stride: usize,
) -> usize {
    let n = z.len();
    while s + B <= n {
        let mut acc = [bias; B];
        for (k, &c) in coef.iter().enumerate() {
            // In bounds: k < coef.len() source rows of `stride` >= n values each were allocated.
            let at = k * stride + s;
            let x = &src[at..at + B];
            for q in 0..B {
                acc[q] = F::madd::<FMA>(c, x[q], acc[q]);
            }
        }
        z[s..s + B].copy_from_slice(&acc);
        s += B;
    }
    s
}

#[inline(always)]
fn forward_generic<F: Real, const FMA: bool, const B: usize>(ws: &mut Workspace<F>, n: usize) {
    let bs = ws.batch;
    let params = &ws.params;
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
            weighted_sum::<F, FMA, B>(z, b[i], coef, input, bs);
            activate::<F, FMA>(shape.activation, z);
        }
    }
}

#[inline(always)]
fn backward_generic<F: Real, const FMA: bool, const B: usize, const L: usize>(
    ws: &mut Workspace<F>,
    targets: &[F],
    n: usize,
    scale: F,
) -> F {
    let bs = ws.batch;
    let nl = ws.layers.len();
    let Some(last) = ws.layers.last().copied() else {
        return F::ZERO;
    };
    let mut sse = F::ZERO;
    {
        let out = &ws.acts[nl];
        for k in 0..last.outputs {
            let o = &out[k * bs..k * bs + n];
            let y = &targets[k * bs..k * bs + n];
            let d = &mut ws.delta[k * bs..k * bs + n];
            for ((d, &o), &y) in d.iter_mut().zip(o).zip(y) {
                *d = o - y;
            }
            sse = sse + dot::<F, FMA, L>(d, d);
            times_derivative(last.activation, d, o);
            d.iter_mut().for_each(|v| *v = *v * scale);
        }
    }
    for l in (0..nl).rev() {
        let shape = ws.layers[l];
        let input = &ws.acts[l];
        let w = &ws.params[shape.offset..shape.offset + shape.inputs * shape.outputs];
        {
            let (gw, rest) = ws.grad[shape.offset..].split_at_mut(shape.inputs * shape.outputs);
            let gb = &mut rest[..shape.outputs];
            let row = |j: usize| &input[j * bs..j * bs + n];
            for (i, gb) in gb.iter_mut().enumerate() {
                let d = &ws.delta[i * bs..i * bs + n];
                // Four inputs at a time share the loads of the unit's errors.
                let mut j = 0;
                while j + 4 <= shape.inputs {
                    let g = dot4::<F, FMA, L>(d, [row(j), row(j + 1), row(j + 2), row(j + 3)]);
                    for (q, g) in g.into_iter().enumerate() {
                        let at = (j + q) * shape.outputs + i;
                        gw[at] = gw[at] + g;
                    }
                    j += 4;
                }
                for j in j..shape.inputs {
                    let at = j * shape.outputs + i;
                    gw[at] = gw[at] + dot::<F, FMA, L>(d, row(j));
                }
                *gb = *gb + sum::<F, L>(d);
            }
        }
        if l > 0 {
            let prev_act = ws.layers[l - 1].activation;
            for j in 0..shape.inputs {
                let dp = &mut ws.delta_prev[j * bs..j * bs + n];
                // Column j of W is contiguous.
                let col = &w[j * shape.outputs..(j + 1) * shape.outputs];
                weighted_sum::<F, FMA, B>(dp, F::ZERO, col, &ws.delta, bs);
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
        let (mut worst, mut worst32) = (0.0f64, 0.0f64);
        let mut x = -60.0;
        while x < 60.0 {
            for e in [<f64 as Real>::exp::<false>(x), <f64 as Real>::exp::<true>(x)] {
                worst = worst.max((e - x.exp()).abs() / x.exp());
            }
            let x32 = x as f32;
            let want = (x32 as f64).exp();
            for e in [<f32 as Real>::exp::<false>(x32), <f32 as Real>::exp::<true>(x32)] {
                worst32 = worst32.max((e as f64 - want).abs() / want);
            }
            x += 0.001_37;
        }
        assert!(worst < 1e-15, "f64: worst relative error {worst:e}");
        // f32's machine epsilon is 1.2e-7: within about 1 ulp.
        assert!(worst32 < 2.4e-7, "f32: worst relative error {worst32:e}");
        assert_eq!(<f64 as Real>::exp::<false>(0.0), 1.0);
        assert_eq!(<f32 as Real>::exp::<false>(0.0), 1.0);
        assert!(<f64 as Real>::exp::<false>(-1e6) > 0.0 && <f64 as Real>::exp::<false>(1e6).is_finite());
        assert!(<f32 as Real>::exp::<false>(-1e6) > 0.0 && <f32 as Real>::exp::<false>(1e6).is_finite());
    }
}
