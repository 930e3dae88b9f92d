//! The dense-layer kernel of [`super::Mlp`]: a batch of inputs through one layer.
//!
//! It computes `y[b][o] = bias[o] + Σ_i w[o][i]·x[b][i]` as dot products
//! contiguous in both the weight row and the input row, each accumulated in
//! `LANES` = 8 independent f32 lanes (one AVX register), for blocks of `ROWS` = 4
//! batch rows × `OUTS` = 2 weight rows at once: each weight chunk loaded serves
//! four batch rows, each input chunk two outputs, and the eight accumulators stay
//! in registers. So that the loop has no bounds checks or tails, the weights are
//! kept in a copy whose rows are zero-padded to a multiple of `LANES` (and their
//! number to a multiple of `OUTS`), and each block of batch rows is packed
//! chunk-interleaved (`[chunk][row][lane]`, zero-padded) before its pass over the
//! weights. A 256 × 256 layer's weights (256 KiB) stay in L2 across the blocks.
//!
//! Two builds of that loop: plain Rust (`Lanes`), and on x86-64 with AVX the
//! same operations in AVX intrinsics, chosen at run time. Rust never fuses
//! `a * b + c` into an FMA and both sum the lanes in the same order, so they give
//! bit-identical results — and so does every batch size, since each output is
//! the same sum in the same order whichever block computes it.

use super::mlp::Activation;

/// f32 lanes per accumulator: one AVX register.
const LANES: usize = 8;
/// Batch rows per pass over the weights.
const ROWS: usize = 4;
/// Weight rows per pass over a block of batch rows.
const OUTS: usize = 2;

/// `n` rounded up to a multiple of `k`.
fn round_up(n: usize, k: usize) -> usize {
    n.div_ceil(k) * k
}

/// `act` applied in place.
#[inline(always)]
fn activate(act: Activation, xs: &mut [f32]) {
    match act {
        Activation::Tanh => xs.iter_mut().for_each(|x| *x = tanh(*x)),
        Activation::Relu => xs.iter_mut().for_each(|x| *x = x.max(0.0)),
        Activation::LeakyRelu => xs
            .iter_mut()
            .for_each(|x| *x = if *x > 0.0 { *x } else { 0.01 * *x }),
    }
}

/// tanh as Eigen's and XLA's f32 rational approximation (odd degree 13 over
/// even degree 6, clamped where tanh rounds to ±1): branch-free, so activation
/// loops vectorise, where libm's `tanhf` is a call per element (a third of the
/// forward time). At most 7 ulp (4.4e-7) from tanh over all f32 in [0, 20]
/// (libm's `tanhf`: 2 ulp) — far below the f32 rounding of a 256-term sum.
#[inline(always)]
fn tanh(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const P: [f32; 7] = [
        -2.760_768_5e-16,
        2.000_188e-13,
        -8.604_672e-11,
        5.122_297e-8,
        1.485_722_4e-5,
        6.372_619_3e-4,
        4.893_524_6e-3,
    ];
    const Q: [f32; 4] = [1.198_258_4e-6, 1.185_347_1e-4, 2.268_434_7e-3, 4.893_525e-3];
    let c = x.clamp(-CLAMP, CLAMP);
    let c2 = c * c;
    let p = P[1..].iter().fold(P[0], |acc, &k| acc * c2 + k) * c;
    let q = Q[1..].iter().fold(Q[0], |acc, &k| acc * c2 + k);
    // Below 4e-4, tanh(x) rounds to x.
    if x.abs() < 4e-4 {
        x
    } else {
        p / q
    }
}

/// One layer as the kernel reads it.
#[derive(Clone, Debug)]
pub(super) struct Layer {
    pub(super) n_in: usize,
    pub(super) n_out: usize,
    /// `n_in` rounded up to a multiple of LANES: the padded row length.
    stride: usize,
    /// `[n_out rounded up to OUTS][stride]`, the padding zero.
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl Layer {
    /// A layer from `nn.Linear`'s weight (`[n_out][n_in]`, row-major) and bias.
    pub(super) fn new(n_in: usize, n_out: usize, weight: &[f32], bias: &[f32]) -> Layer {
        assert!(weight.len() == n_out * n_in && bias.len() == n_out);
        let stride = round_up(n_in, LANES);
        let mut padded = vec![0.0; round_up(n_out, OUTS) * stride];
        for (p, row) in padded
            .chunks_exact_mut(stride)
            .zip(weight.chunks_exact(n_in))
        {
            p[..n_in].copy_from_slice(row);
        }
        Layer {
            n_in,
            n_out,
            stride,
            weight: padded,
            bias: bias.to_vec(),
        }
    }
}

/// Length of the packing buffer for layers up to `width` inputs.
pub(super) fn packed_len(width: usize) -> usize {
    ROWS * round_up(width, LANES)
}

/// One layer with its activation (if any) over a batch: with the AVX kernel
/// where the CPU has AVX.
pub(super) fn dense(
    layer: &Layer,
    act: Option<Activation>,
    x: &[f32],
    y: &mut [f32],
    packed: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: the CPU supports AVX, checked just above.
        unsafe { dense_avx(layer, act, x, y, packed) };
        return;
    }
    dense_kernel(layer, act, x, y, packed, false);
}

/// [`dense_kernel`] compiled for AVX, so that its loops (packing, activation)
/// use 8-lane registers too.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn dense_avx(
    layer: &Layer,
    act: Option<Activation>,
    x: &[f32],
    y: &mut [f32],
    packed: &mut [f32],
) {
    dense_kernel(layer, act, x, y, packed, true)
}

/// Blocks of ROWS (= 4) batch rows, then blocks of 2 and 1 for the leftover
/// rows; then the activation over the whole output. `avx`: the CPU has AVX.
#[inline(always)]
fn dense_kernel(
    layer: &Layer,
    act: Option<Activation>,
    x: &[f32],
    y: &mut [f32],
    packed: &mut [f32],
    avx: bool,
) {
    let batch = x.len() / layer.n_in;
    assert!(x.len() == batch * layer.n_in && y.len() == batch * layer.n_out);
    let mut b = 0;
    while b < batch {
        let rows = (batch - b).min(ROWS);
        let rows = if rows == 3 { 2 } else { rows };
        let xp = &mut packed[..rows * layer.stride];
        pack(&x[b * layer.n_in..(b + rows) * layer.n_in], layer.n_in, xp);
        let yb = &mut y[b * layer.n_out..(b + rows) * layer.n_out];
        match rows {
            ROWS => rows_block::<ROWS>(layer, xp, yb, avx),
            2 => rows_block::<2>(layer, xp, yb, avx),
            _ => rows_block::<1>(layer, xp, yb, avx),
        }
        b += rows;
    }
    if let Some(act) = act {
        activate(act, y);
    }
}

/// Packs rows of length `n` (row-major in `x`) as `[chunk][row][lane]`, each row
/// zero-padded to `xp.len() / rows` (a multiple of LANES).
#[inline(always)]
fn pack(x: &[f32], n: usize, xp: &mut [f32]) {
    let rows = x.len() / n;
    for (r, row) in x.chunks_exact(n).enumerate() {
        let chunks = row.chunks_exact(LANES);
        let tail = chunks.remainder();
        let mut c = 0;
        for chunk in chunks {
            let at = (c * rows + r) * LANES;
            let dst: &mut [f32; LANES] = (&mut xp[at..at + LANES]).try_into().expect("a chunk");
            *dst = chunk.try_into().expect("a chunk");
            c += 1;
        }
        if !tail.is_empty() {
            let at = (c * rows + r) * LANES;
            let dst = &mut xp[at..at + LANES];
            dst.fill(0.0);
            dst[..tail.len()].copy_from_slice(tail);
        }
    }
}

/// All outputs of the R packed batch rows `xp` (R × stride) into `y` (R × n_out):
/// per pair of weight rows, R × OUTS accumulators of LANES lanes.
#[inline(always)]
fn rows_block<const R: usize>(layer: &Layer, xp: &[f32], y: &mut [f32], avx: bool) {
    assert!(xp.len() == R * layer.stride && y.len() == R * layer.n_out);
    let s = layer.stride;
    for (pair, w) in layer.weight.chunks_exact(OUTS * s).enumerate() {
        #[cfg(target_arch = "x86_64")]
        if avx {
            // SAFETY: `avx` is true only where the CPU has AVX (see `dense`); the
            // lengths are as `avx::dots` requires (asserted above, and `w` is
            // OUTS rows of `s`).
            let sums = unsafe { avx::dots::<R>(w, xp, s) };
            store(layer, pair, sums, y);
            continue;
        }
        let _ = avx;
        let (w0, w1) = w.split_at(s);
        let mut acc = [[Lanes::ZERO; OUTS]; R];
        for ((w0, w1), xc) in w0
            .chunks_exact(LANES)
            .zip(w1.chunks_exact(LANES))
            .zip(xp.chunks_exact(R * LANES))
        {
            let (w0, w1) = (Lanes::load(w0), Lanes::load(w1));
            for (r, acc) in acc.iter_mut().enumerate() {
                let x = Lanes::load(&xc[r * LANES..]);
                acc[0] = acc[0].mul_add(w0, x);
                acc[1] = acc[1].mul_add(w1, x);
            }
        }
        store(layer, pair, acc.map(|a| a.map(Lanes::sum)), y);
    }
}

/// `y[r][o] = bias[o] + Σ lanes` for the outputs `o` of weight-row pair `pair`.
#[inline(always)]
fn store<const R: usize>(layer: &Layer, pair: usize, sums: [[f32; OUTS]; R], y: &mut [f32]) {
    for (r, sums) in sums.iter().enumerate() {
        for (j, sum) in sums.iter().enumerate() {
            let o = pair * OUTS + j;
            if o < layer.n_out {
                y[r * layer.n_out + o] = layer.bias[o] + sum;
            }
        }
    }
}

/// LANES f32 lanes, one AVX register's worth, in plain Rust: the portable
/// kernel's arithmetic, which the AVX one repeats exactly.
#[derive(Clone, Copy)]
struct Lanes([f32; LANES]);

impl Lanes {
    const ZERO: Lanes = Lanes([0.0; LANES]);

    #[inline(always)]
    fn load(s: &[f32]) -> Lanes {
        Lanes(s[..LANES].try_into().expect("LANES elements"))
    }

    /// `self + a·b`, lane by lane (two roundings, not an FMA).
    #[inline(always)]
    fn mul_add(self, a: Lanes, b: Lanes) -> Lanes {
        let mut out = self.0;
        for ((o, a), b) in out.iter_mut().zip(a.0).zip(b.0) {
            *o += a * b;
        }
        Lanes(out)
    }

    /// The lanes' sum, in a fixed order.
    #[inline(always)]
    fn sum(self) -> f32 {
        let a = self.0;
        ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]))
    }
}

/// The inner loop in AVX intrinsics. (From the plain-Rust loop, LLVM's SLP
/// vectoriser packs the R × OUTS = 8 accumulators' same lane into one register
/// instead of each accumulator's 8 lanes, and spends the loop shuffling its
/// loads: 3× slower.)
#[cfg(target_arch = "x86_64")]
mod avx {
    use super::{LANES, OUTS};
    use std::arch::x86_64::*;

    /// The R × OUTS dot products of packed batch rows `xp` (`[chunk][R][LANES]`,
    /// R × `s` floats) with the OUTS weight rows in `w` (OUTS × `s`, `s` a
    /// multiple of LANES), exactly as [`super::rows_block`]'s portable loop and
    /// `Lanes::sum` compute them.
    ///
    /// # Safety
    /// The CPU must support AVX; `w.len() == OUTS * s` and `xp.len() == R * s`.
    #[inline]
    #[target_feature(enable = "avx")]
    pub(super) unsafe fn dots<const R: usize>(w: &[f32], xp: &[f32], s: usize) -> [[f32; OUTS]; R] {
        debug_assert!(w.len() == OUTS * s && xp.len() == R * s && s.is_multiple_of(LANES));
        let (w0, w1, x) = (w.as_ptr(), w.as_ptr().add(s), xp.as_ptr());
        let mut acc = [[_mm256_setzero_ps(); OUTS]; R];
        for c in 0..s / LANES {
            let a = _mm256_loadu_ps(w0.add(c * LANES));
            let b = _mm256_loadu_ps(w1.add(c * LANES));
            for (r, acc) in acc.iter_mut().enumerate() {
                let xv = _mm256_loadu_ps(x.add((c * R + r) * LANES));
                acc[0] = _mm256_add_ps(acc[0], _mm256_mul_ps(a, xv));
                acc[1] = _mm256_add_ps(acc[1], _mm256_mul_ps(b, xv));
            }
        }
        // Two rows' accumulators (four registers) at a time.
        let mut out = [[0.0; OUTS]; R];
        for r in (0..R).step_by(2) {
            let next = if r + 1 < R {
                acc[r + 1]
            } else {
                [_mm256_setzero_ps(); OUTS]
            };
            let mut sums = [0.0f32; 4];
            _mm_storeu_ps(
                sums.as_mut_ptr(),
                sum4(acc[r][0], acc[r][1], next[0], next[1]),
            );
            out[r] = [sums[0], sums[1]];
            if r + 1 < R {
                out[r + 1] = [sums[2], sums[3]];
            }
        }
        out
    }

    /// The lane sums of four registers, each `((a0 + a1) + (a2 + a3)) + ((a4 +
    /// a5) + (a6 + a7))` as `Lanes::sum` adds them.
    #[inline]
    #[target_feature(enable = "avx")]
    unsafe fn sum4(a: __m256, b: __m256, c: __m256, d: __m256) -> __m128 {
        // [a01 a23 b01 b23 | a45 a67 b45 b67], then [a0123 b0123 c0123 d0123 | a4567 ..]
        let h = _mm256_hadd_ps(_mm256_hadd_ps(a, b), _mm256_hadd_ps(c, d));
        _mm_add_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps::<1>(h))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mlrl_shared::seeding::{rng, Purpose};
    use rand::Rng;

    fn random(n: usize, seed: u64) -> Vec<f32> {
        let mut r = rng(seed, Purpose::Actions(0));
        (0..n).map(|_| r.gen_range(-1.0..1.0)).collect()
    }

    #[test]
    fn portable_and_avx_kernels_agree_bit_for_bit() {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        // Inputs and outputs not multiples of 8 or 2, batches around the blocks.
        for (n_in, n_out) in [(78, 256), (256, 13), (24, 6), (5, 1)] {
            let layer = Layer::new(n_in, n_out, &random(n_out * n_in, 1), &random(n_out, 2));
            let mut packed = vec![0.0; packed_len(n_in)];
            for batch in [1, 2, 3, 4, 5, 7, 16] {
                let x = random(batch * n_in, 3);
                let mut dispatched = vec![0.0; batch * n_out];
                let mut portable = dispatched.clone();
                dense(
                    &layer,
                    Some(Activation::Tanh),
                    &x,
                    &mut dispatched,
                    &mut packed,
                );
                dense_kernel(
                    &layer,
                    Some(Activation::Tanh),
                    &x,
                    &mut portable,
                    &mut packed,
                    false,
                );
                assert_eq!(
                    bits(&dispatched),
                    bits(&portable),
                    "{n_in} → {n_out}, batch {batch}"
                );
            }
        }
    }

    #[test]
    fn tanh_is_within_7_ulp() {
        let ulps = |a: f32, b: f32| (a.to_bits() as i64 - b.to_bits() as i64).abs();
        let mut bits = 0;
        while bits <= 20.0f32.to_bits() {
            let x = f32::from_bits(bits);
            let exact = (x as f64).tanh() as f32;
            assert!(
                ulps(tanh(x), exact) <= 7,
                "tanh({x:e}) = {} vs {exact}",
                tanh(x)
            );
            assert_eq!(tanh(-x), -tanh(x));
            bits += 1009;
        }
        assert_eq!((tanh(0.0), tanh(30.0), tanh(-1e30)), (0.0, 1.0, -1.0));
        assert!(tanh(f32::NAN).is_nan());
    }
}
