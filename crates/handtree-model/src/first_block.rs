//! The tree's first block on the CPU in fp32, fused: the 3x3 conv of the one-channel depth crop
//! (padding 1), the 2x2 max-pool and the ReLU, computed in one pass without the full-size conv
//! map, and its weight gradient computed from the block output's gradient after the backward
//! pass.
//!
//! Why: libtorch's first block writes a `[B, C, S, S]` conv map (18.9 MB on the cpu preset:
//! batch 32, 96 px, 16 channels), pools it, fills a zeroed map of that size in the backward
//! pass, scatters the pool's gradient into it and hands it to oneDNN's weight-gradient kernel,
//! which runs poorly with one input channel. On the AVX2 EPYC of docs/training.md the block
//! took about 20 ms of a 104 ms cpu-preset step (PyTorch's the same). Here each pooled output
//! keeps which of its four conv positions won (one byte), and the weight gradient is the
//! products of the pooled gradients with the winning positions' input patches: the conv's
//! values and gradients up to float rounding (the sums run in another order).
//!
//! tch has no custom autograd, so the block's output is a leaf tensor that requires a gradient
//! ([`FirstBlock::forward`]); after the loss's backward pass [`FirstBlockTape::backward`] reads
//! that leaf's gradient and hands the weights theirs through a second, tiny backward pass
//! (`sum(w * dw) + sum(b * db)`), so that gradients accumulate as libtorch's own do.

use std::sync::Mutex;

use tch::{Device, Kind, Tensor, nn};

use crate::openmp;

/// Conv taps of the 3x3 kernel.
const TAPS: usize = 9;

/// The fused first block for a given output channel count (the kernels are written for the
/// counts [`FirstBlock::supports`] lists).
#[derive(Debug, Clone, Copy)]
pub struct FirstBlock {
    channels: usize,
}

/// One sample's padded input, output values and winners, written by one task.
type SampleSlices<'a> = (&'a mut [f32], &'a mut [f32], &'a mut [u8]);

/// What the backward pass needs of one fused forward pass: the input, which conv position won
/// each pooled output, the output leaf and the block's parameters.
#[derive(Debug)]
pub struct FirstBlockTape {
    channels: usize,
    size: usize,
    batch: usize,
    /// Zero-padded input, `[B, S + 2, S + 2]`.
    padded: Vec<f32>,
    /// Per pooled output (`[B, S/2, S/2, C]`), the winning position `2 dy + dx` in its window.
    winner: Vec<u8>,
    /// The block's output `[B, C, S/2, S/2]` (channels_last strides: `[B, S/2, S/2, C]` in
    /// memory), a leaf requiring a gradient.
    output: Tensor,
    weight: Tensor,
    bias: Tensor,
}

impl FirstBlock {
    /// The fused block for `channels` output channels, where its kernels cover that count.
    pub fn supports(channels: i64) -> Option<Self> {
        matches!(channels, 8 | 16 | 32 | 64).then_some(Self { channels: channels as usize })
    }

    /// The fused block for `conv`, a 3x3 conv of one input channel (a tree's first, padding 1),
    /// on inputs of `input_size` px, where the kernels can run it: weights on the CPU, a bias,
    /// an even size and a channel count they cover. Whether the pass computes in fp32 and
    /// channels_last is the caller's to check.
    pub fn for_conv(conv: &nn::Conv2D, input_size: usize) -> Option<Self> {
        let [channels, 1, 3, 3] = conv.ws.size()[..] else { return None };
        let fits = conv.ws.device() == Device::Cpu && conv.bs.is_some() && input_size.is_multiple_of(2);
        fits.then(|| Self::supports(channels)).flatten()
    }

    /// [`FirstBlock::forward`] with `conv`'s weight and bias (a block [`FirstBlock::for_conv`]
    /// gave for it).
    pub fn forward_conv(self, input: &Tensor, conv: &nn::Conv2D) -> (Tensor, FirstBlockTape) {
        self.forward(input, &conv.ws, conv.bs.as_ref().expect("for_conv checks the bias"))
    }

    /// `relu(max_pool_2x2(conv3x3(input, weight, bias, padding 1)))` for `input` `[B, 1, S, S]`
    /// (fp32, CPU, S even), `weight` `[C, 1, 3, 3]` and `bias` `[C]`: the output `[B, C, S/2,
    /// S/2]` with channels_last strides, and the tape its gradient is computed from. The
    /// output is a leaf that requires a gradient where the weight does.
    pub fn forward(self, input: &Tensor, weight: &Tensor, bias: &Tensor) -> (Tensor, FirstBlockTape) {
        let [batch, one, size, width] = input.size()[..] else {
            panic!("the first block takes [B, 1, S, S]")
        };
        assert!(one == 1 && size == width && size % 2 == 0, "the first block takes [B, 1, S, S], S even");
        let (batch, size, c) = (batch as usize, size as usize, self.channels);
        let half = size / 2;
        let input = input.to_kind(Kind::Float).contiguous();
        let taps = tap_major(weight, c);
        let bias_values =
            Vec::<f32>::try_from(&bias.detach().to_kind(Kind::Float).contiguous()).expect("a bias");
        let padded_size = size + 2;
        let per_sample = half * half * c;
        let mut padded = vec![0.0f32; batch * padded_size * padded_size];
        let mut winner = vec![0u8; batch * per_sample];
        let mut nhwc =
            Tensor::empty([batch as i64, half as i64, half as i64, c as i64], (Kind::Float, Device::Cpu));
        let input = cpu_values(&input);
        // One task per sample, each with its own slices.
        let samples: Vec<Mutex<SampleSlices>> = padded
            .chunks_exact_mut(padded_size * padded_size)
            .zip(cpu_values_mut(&mut nhwc).chunks_exact_mut(per_sample))
            .zip(winner.chunks_exact_mut(per_sample))
            .map(|((x, out), winner)| Mutex::new((x, out, winner)))
            .collect();
        openmp::for_each_task(batch, &|n| {
            let mut sample = samples[n].lock().unwrap_or_else(|e| e.into_inner());
            let (x, out, winner) = &mut *sample;
            let rows = input[n * size * size..(n + 1) * size * size].chunks_exact(size);
            for (row, dst) in rows.zip(x.chunks_exact_mut(padded_size).skip(1)) {
                dst[1..=size].copy_from_slice(row);
            }
            forward_sample(c, x, size, &taps, &bias_values, out, winner)
        });
        drop(samples);
        let output = nhwc.permute([0, 3, 1, 2]).set_requires_grad(weight.requires_grad());
        let tape = FirstBlockTape {
            channels: c,
            size,
            batch,
            padded,
            winner,
            output: output.shallow_clone(),
            weight: weight.shallow_clone(),
            bias: bias.shallow_clone(),
        };
        (output, tape)
    }
}

impl FirstBlockTape {
    /// The weight and bias gradients of the block from its output's gradient (after the loss's
    /// backward pass), accumulated into the parameters' gradients. Does nothing where no
    /// gradient reached the output.
    pub fn backward(&self) {
        let grad = self.output.grad();
        if !grad.defined() {
            return;
        }
        let (dw, db) = self.weight_gradient(&grad);
        let c = self.channels as i64;
        let dw = Tensor::from_slice(&dw).view([c, 1, 3, 3]).to_kind(self.weight.kind());
        let db = Tensor::from_slice(&db).to_kind(self.bias.kind());
        ((&self.weight * dw).sum(Kind::Float) + (&self.bias * db).sum(Kind::Float)).backward();
    }

    /// `(dL/dweight [C][3][3] as C x 9, dL/dbias [C])` for the output's gradient `grad`: per
    /// sample, on libtorch's OpenMP threads, then summed in sample order (the same sums
    /// whatever the threads).
    fn weight_gradient(&self, grad: &Tensor) -> (Vec<f32>, Vec<f32>) {
        let (c, half) = (self.channels, self.size / 2);
        // The gradient in the output's NHWC order; the ReLU passes it where the output is > 0.
        let grad = grad.permute([0, 2, 3, 1]).to_kind(Kind::Float).contiguous();
        let out = self.output.detach().permute([0, 2, 3, 1]); // contiguous: its own memory order
        let (grad, out) = (cpu_values(&grad), cpu_values(&out));
        let per_sample = half * half * c;
        let padded_size = self.size + 2;
        let (size, padded, winner) = (self.size, &self.padded, &self.winner);
        let row = TAPS * c + c;
        let mut partial = vec![0.0f32; self.batch * row];
        let sums: Vec<Mutex<&mut [f32]>> = partial.chunks_exact_mut(row).map(Mutex::new).collect();
        openmp::for_each_task(self.batch, &|n| {
            let range = n * per_sample..(n + 1) * per_sample;
            let x = &padded[n * padded_size * padded_size..(n + 1) * padded_size * padded_size];
            let mut sums = sums[n].lock().unwrap_or_else(|e| e.into_inner());
            backward_sample(c, x, size, &grad[range.clone()], &out[range.clone()], &winner[range], &mut sums);
        });
        drop(sums);
        let mut total = vec![0.0f32; row];
        for p in partial.chunks_exact(row) {
            for (t, v) in total.iter_mut().zip(p) {
                *t += v;
            }
        }
        // Tap-major [9][C] to the weight's [C][9].
        let dw = (0..c * TAPS).map(|i| total[(i % TAPS) * c + i / TAPS]).collect();
        (dw, total[TAPS * c..].to_vec())
    }
}

/// The values of `t`, a contiguous fp32 tensor on the CPU, borrowed.
fn cpu_values(t: &Tensor) -> &[f32] {
    assert!(t.kind() == Kind::Float && t.device() == Device::Cpu && t.is_contiguous());
    // SAFETY: a contiguous CPU float tensor holds `numel` floats from its data pointer, and
    // its storage lives as long as the handle borrowed here.
    unsafe { std::slice::from_raw_parts(t.data_ptr() as *const f32, t.numel()) }
}

/// The values of `t`, a contiguous fp32 tensor on the CPU, borrowed mutably.
fn cpu_values_mut(t: &mut Tensor) -> &mut [f32] {
    assert!(t.kind() == Kind::Float && t.device() == Device::Cpu && t.is_contiguous());
    // SAFETY: as in `cpu_values`; the exclusive borrow of the handle keeps this code from
    // reading the tensor meanwhile (the tensor is new and shared with no one).
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, t.numel()) }
}

/// The weight `[C, 1, 3, 3]` as tap-major `[9][C]` values.
fn tap_major(weight: &Tensor, c: usize) -> Vec<f32> {
    let w = Vec::<f32>::try_from(&weight.detach().to_kind(Kind::Float).contiguous().view([-1]))
        .expect("a weight");
    (0..TAPS * c).map(|i| w[(i % c) * TAPS + i / c]).collect()
}

/// Calls `$avx2(c, args)` where the CPU has AVX2 and FMA, else the portable kernel
/// `$portable::<C>(args)` compiled for the channel count `c` (one of [`FirstBlock::supports`]'s).
macro_rules! dispatch {
    ($c:expr, $avx2:path, $portable:ident, ($($arg:expr),*)) => {{
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            return unsafe { $avx2($c, $($arg),*) };
        }
        match $c {
            8 => $portable::<8>($($arg),*),
            16 => $portable::<16>($($arg),*),
            32 => $portable::<32>($($arg),*),
            64 => $portable::<64>($($arg),*),
            _ => unreachable!("FirstBlock::supports lists the channel counts"),
        }
    }};
}

/// One sample's forward pass, on the AVX2+FMA kernel where the CPU has it.
fn forward_sample(
    c: usize,
    x: &[f32],
    size: usize,
    taps: &[f32],
    bias: &[f32],
    out: &mut [f32],
    winner: &mut [u8],
) {
    dispatch!(c, avx2::forward, forward_kernel, (x, size, taps, bias, out, winner))
}

/// For each pooled output, the four conv values of its window (from the window's 4x4 input
/// patch); the first maximum wins (as in libtorch's pool, a NaN included), then the ReLU. The
/// portable kernel; [`avx2::forward`] computes the same with 8 channels to a register.
fn forward_kernel<const C: usize>(
    x: &[f32],
    size: usize,
    taps: &[f32],
    bias: &[f32],
    out: &mut [f32],
    winner: &mut [u8],
) {
    let p = size + 2;
    let half = size / 2;
    let taps: &[[f32; C]] = as_rows(taps);
    let bias: [f32; C] = bias.try_into().expect("C biases");
    for i in 0..half {
        for j in 0..half {
            let patch = patch4(x, p, i, j);
            let mut acc = [bias; 4];
            for (k, w) in taps.iter().enumerate() {
                let (kh, kw) = (k / 3, k % 3);
                for (pos, a) in acc.iter_mut().enumerate() {
                    let v = patch[(pos / 2 + kh) * 4 + pos % 2 + kw];
                    for o in 0..C {
                        a[o] += v * w[o];
                    }
                }
            }
            let mut best = acc[0];
            let mut won = [0.0f32; C];
            for (pos, a) in acc.iter().enumerate().skip(1) {
                for o in 0..C {
                    let take = a[o] > best[o] || a[o].is_nan();
                    best[o] = if take { a[o] } else { best[o] };
                    won[o] = if take { pos as f32 } else { won[o] };
                }
            }
            let at = (i * half + j) * C;
            for o in 0..C {
                out[at + o] = if best[o] > 0.0 || best[o].is_nan() { best[o] } else { 0.0 };
                winner[at + o] = won[o] as u8;
            }
        }
    }
}

/// The 4x4 input patch under pooled output `(i, j)`'s window of 3x3 convs (row-major), from the
/// padded sample `x` of row length `p`.
#[inline(always)]
fn patch4(x: &[f32], p: usize, i: usize, j: usize) -> [f32; 16] {
    let mut patch = [0.0f32; 16];
    for r in 0..4 {
        let at = (2 * i + r) * p + 2 * j;
        patch[r * 4..r * 4 + 4].copy_from_slice(&x[at..at + 4]);
    }
    patch
}

/// One sample's weight and bias gradients, added into `sums` (`[9][C]` then `[C]`).
fn backward_sample(
    c: usize,
    x: &[f32],
    size: usize,
    grad: &[f32],
    out: &[f32],
    winner: &[u8],
    sums: &mut [f32],
) {
    dispatch!(c, avx2::backward, backward_kernel, (x, size, grad, out, winner, sums))
}

/// For each pooled output whose ReLU passes (output > 0), its gradient goes to the winning
/// conv position: the bias takes it, and each tap's weight takes it times that position's
/// input under the tap. The portable kernel; [`avx2::backward`] computes the same with 8
/// channels to a register.
fn backward_kernel<const C: usize>(
    x: &[f32],
    size: usize,
    grad: &[f32],
    out: &[f32],
    winner: &[u8],
    sums: &mut [f32],
) {
    let p = size + 2;
    let half = size / 2;
    let mut dw = [[0.0f32; C]; TAPS];
    let mut db = [0.0f32; C];
    for i in 0..half {
        for j in 0..half {
            let at = (i * half + j) * C;
            let mut g = [0.0f32; C];
            let mut won = [0.0f32; C];
            for o in 0..C {
                g[o] = if out[at + o] > 0.0 { grad[at + o] } else { 0.0 };
                won[o] = winner[at + o] as f32;
                db[o] += g[o];
            }
            if g.iter().all(|&v| v == 0.0) {
                continue;
            }
            let mut gp = [[0.0f32; C]; 4];
            for (pos, gp) in gp.iter_mut().enumerate() {
                for o in 0..C {
                    gp[o] = if won[o] == pos as f32 { g[o] } else { 0.0 };
                }
            }
            let patch = patch4(x, p, i, j);
            for (k, w) in dw.iter_mut().enumerate() {
                let (kh, kw) = (k / 3, k % 3);
                for (pos, gp) in gp.iter().enumerate() {
                    let v = patch[(pos / 2 + kh) * 4 + pos % 2 + kw];
                    for o in 0..C {
                        w[o] += v * gp[o];
                    }
                }
            }
        }
    }
    for (s, v) in sums.iter_mut().zip(dw.iter().flatten().chain(&db)) {
        *s += v;
    }
}

/// `values` (a multiple of `C` long) as rows of `C`.
fn as_rows<const C: usize>(values: &[f32]) -> &[[f32; C]] {
    let (rows, rest) = values.as_chunks::<C>();
    assert!(rest.is_empty(), "a multiple of {C} values");
    rows
}

/// The kernels with AVX2 and FMA intrinsics, 8 channels to a register: per block of 8
/// channels, the forward pass keeps the window's four conv sums in registers, and the backward
/// pass keeps the block's nine tap gradients and its bias gradient in registers over the
/// whole sample.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{TAPS, patch4};
    use std::arch::x86_64::*;

    /// [`super::forward_kernel`] for `c` a multiple of 8.
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn forward(
        c: usize,
        x: &[f32],
        size: usize,
        taps: &[f32],
        bias: &[f32],
        out: &mut [f32],
        winner: &mut [u8],
    ) {
        let (p, half) = (size + 2, size / 2);
        assert!(c.is_multiple_of(8) && taps.len() == TAPS * c && bias.len() == c);
        assert!(x.len() >= p * p && out.len() == half * half * c && winner.len() == out.len());
        let zero = _mm256_setzero_ps();
        for cb in (0..c).step_by(8) {
            // SAFETY (every load and store below): the asserts above bound each index.
            let w: [__m256; TAPS] =
                std::array::from_fn(|k| unsafe { _mm256_loadu_ps(taps.as_ptr().add(k * c + cb)) });
            let b = unsafe { _mm256_loadu_ps(bias.as_ptr().add(cb)) };
            for i in 0..half {
                for j in 0..half {
                    let patch = patch4(x, p, i, j);
                    let mut acc = [b; 4];
                    for (k, wk) in w.iter().enumerate() {
                        let (kh, kw) = (k / 3, k % 3);
                        for (pos, a) in acc.iter_mut().enumerate() {
                            let v = _mm256_set1_ps(patch[(pos / 2 + kh) * 4 + pos % 2 + kw]);
                            *a = _mm256_fmadd_ps(v, *wk, *a);
                        }
                    }
                    // The first maximum wins; a NaN (unordered) wins too, as in libtorch's pool.
                    let mut best = acc[0];
                    let mut won = _mm256_setzero_si256();
                    for (pos, a) in acc.iter().enumerate().skip(1) {
                        let take = _mm256_or_ps(
                            _mm256_cmp_ps::<_CMP_GT_OQ>(*a, best),
                            _mm256_cmp_ps::<_CMP_UNORD_Q>(*a, *a),
                        );
                        best = _mm256_blendv_ps(best, *a, take);
                        won =
                            _mm256_blendv_epi8(won, _mm256_set1_epi32(pos as i32), _mm256_castps_si256(take));
                    }
                    // ReLU: zero where not above 0, a NaN kept.
                    let keep = _mm256_cmp_ps::<_CMP_NLE_UQ>(best, zero);
                    let y = _mm256_and_ps(best, keep);
                    let at = (i * half + j) * c + cb;
                    let mut won_lanes = [0i32; 8];
                    unsafe {
                        _mm256_storeu_ps(out.as_mut_ptr().add(at), y);
                        _mm256_storeu_si256(won_lanes.as_mut_ptr().cast(), won);
                    }
                    for (dst, &v) in winner[at..at + 8].iter_mut().zip(&won_lanes) {
                        *dst = v as u8;
                    }
                }
            }
        }
    }

    /// [`super::backward_kernel`] for `c` a multiple of 8.
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn backward(
        c: usize,
        x: &[f32],
        size: usize,
        grad: &[f32],
        out: &[f32],
        winner: &[u8],
        sums: &mut [f32],
    ) {
        let (p, half) = (size + 2, size / 2);
        assert!(c.is_multiple_of(8) && x.len() >= p * p && sums.len() == TAPS * c + c);
        assert!(grad.len() == half * half * c && out.len() == grad.len() && winner.len() == grad.len());
        let zero = _mm256_setzero_ps();
        for cb in (0..c).step_by(8) {
            let mut dw = [zero; TAPS];
            let mut db = zero;
            for i in 0..half {
                for j in 0..half {
                    let at = (i * half + j) * c + cb;
                    // SAFETY (every load and store below): the asserts above bound each index.
                    let (g, y) = unsafe {
                        (_mm256_loadu_ps(grad.as_ptr().add(at)), _mm256_loadu_ps(out.as_ptr().add(at)))
                    };
                    let g = _mm256_and_ps(g, _mm256_cmp_ps::<_CMP_GT_OQ>(y, zero));
                    if _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_NEQ_UQ>(g, zero)) == 0 {
                        continue;
                    }
                    db = _mm256_add_ps(db, g);
                    let won =
                        unsafe { _mm256_cvtepu8_epi32(_mm_loadl_epi64(winner.as_ptr().add(at).cast())) };
                    let gp: [__m256; 4] = std::array::from_fn(|pos| {
                        let is = _mm256_castsi256_ps(_mm256_cmpeq_epi32(won, _mm256_set1_epi32(pos as i32)));
                        _mm256_and_ps(g, is)
                    });
                    let patch = patch4(x, p, i, j);
                    for (k, d) in dw.iter_mut().enumerate() {
                        let (kh, kw) = (k / 3, k % 3);
                        for (pos, gp) in gp.iter().enumerate() {
                            let v = _mm256_set1_ps(patch[(pos / 2 + kh) * 4 + pos % 2 + kw]);
                            *d = _mm256_fmadd_ps(v, *gp, *d);
                        }
                    }
                }
            }
            for (k, d) in dw.iter().enumerate() {
                let mut lanes = [0.0f32; 8];
                // SAFETY: eight floats into an eight-float array.
                unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), *d) };
                for (s, v) in sums[k * c + cb..k * c + cb + 8].iter_mut().zip(lanes) {
                    *s += v;
                }
            }
            let mut lanes = [0.0f32; 8];
            // SAFETY: eight floats into an eight-float array.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), db) };
            for (s, v) in sums[TAPS * c + cb..TAPS * c + cb + 8].iter_mut().zip(lanes) {
                *s += v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// libtorch's block on the same values: conv, pool, ReLU, and the gradients autograd gives.
    fn reference(input: &Tensor, w: &Tensor, b: &Tensor, upstream: &Tensor) -> (Tensor, Tensor, Tensor) {
        let w = w.detach().set_requires_grad(true);
        let b = b.detach().set_requires_grad(true);
        let y = input.conv2d(&w, Some(&b), [1, 1], [1, 1], [1, 1], 1).max_pool2d_default(2).relu();
        (&y * upstream).sum(Kind::Double).backward();
        (y.detach(), w.grad(), b.grad())
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    /// The fused block's output and gradients are libtorch's, up to float rounding, for each
    /// supported channel count, with flat regions (ties within a pool window) in the input.
    #[test]
    fn the_fused_block_computes_what_libtorch_does() {
        tch::manual_seed(7);
        for c in [8i64, 16, 32, 64] {
            let input = Tensor::randn([3, 1, 12, 12], (Kind::Float, tch::Device::Cpu));
            // A flat background, as a crop's: every window of it ties.
            let _ = input.narrow(3, 0, 5).fill_(1.0);
            let w = Tensor::randn([c, 1, 3, 3], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
            let b = (Tensor::randn([c], (Kind::Float, tch::Device::Cpu)) * 0.1).set_requires_grad(true);
            let upstream = Tensor::randn([3, c, 6, 6], (Kind::Float, tch::Device::Cpu));
            let (y_ref, dw_ref, db_ref) = reference(&input, &w, &b, &upstream);
            let (y, tape) = FirstBlock::supports(c).unwrap().forward(&input, &w, &b);
            assert_eq!(y.size(), [3, c, 6, 6]);
            assert_eq!(y.stride(), [36 * c, 1, 6 * c, c], "channels_last strides");
            assert!(max_diff(&y, &y_ref) < 1e-5, "output off by {}", max_diff(&y, &y_ref));
            (&y * &upstream).sum(Kind::Double).backward();
            tape.backward();
            let (dw, db) = (w.grad(), b.grad());
            assert!(max_diff(&dw, &dw_ref) < 1e-4, "weight gradient off by {}", max_diff(&dw, &dw_ref));
            assert!(max_diff(&db, &db_ref) < 1e-4, "bias gradient off by {}", max_diff(&db, &db_ref));
            // A second pass accumulates, as autograd does.
            let (y, tape) = FirstBlock::supports(c).unwrap().forward(&input, &w, &b);
            (&y * &upstream).sum(Kind::Double).backward();
            tape.backward();
            assert!(max_diff(&w.grad(), &(&dw_ref * 2.0)) < 2e-4);
        }
        assert!(FirstBlock::supports(12).is_none());
    }

    /// The portable kernels (for CPUs without AVX2 and FMA) compute what the dispatched ones
    /// do, which the tests above hold to libtorch's.
    #[test]
    fn the_portable_kernels_match_the_dispatched_ones() {
        let (size, c) = (10usize, 16usize);
        let p = size + 2;
        let mut x = vec![0.0f32; p * p];
        let wave = |i: usize| ((i * 7919) % 101) as f32 / 50.0 - 1.0;
        for r in 1..=size {
            for col in 1..=size {
                x[r * p + col] = if col < 4 { 0.5 } else { wave(r * 31 + col) };
            }
        }
        let taps: Vec<f32> = (0..TAPS * c).map(|i| wave(i + 5)).collect();
        let bias: Vec<f32> = (0..c).map(|i| wave(i + 300) * 0.1).collect();
        let n = (size / 2) * (size / 2) * c;
        let (mut out, mut winner) = (vec![0.0f32; n], vec![0u8; n]);
        let (mut out_p, mut winner_p) = (vec![0.0f32; n], vec![0u8; n]);
        forward_sample(c, &x, size, &taps, &bias, &mut out, &mut winner);
        forward_kernel::<16>(&x, size, &taps, &bias, &mut out_p, &mut winner_p);
        assert_eq!(winner, winner_p);
        assert!(out.iter().zip(&out_p).all(|(a, b)| (a - b).abs() < 1e-5));
        assert!(out.iter().any(|&v| v > 0.0) && out.contains(&0.0), "the ReLU both passes and stops");
        let grad: Vec<f32> = (0..n).map(|i| wave(i + 17)).collect();
        let (mut sums, mut sums_p) = (vec![0.0f32; TAPS * c + c], vec![0.0f32; TAPS * c + c]);
        backward_sample(c, &x, size, &grad, &out, &winner, &mut sums);
        backward_kernel::<16>(&x, size, &grad, &out, &winner, &mut sums_p);
        assert!(sums.iter().zip(&sums_p).all(|(a, b)| (a - b).abs() < 1e-4), "{sums:?} {sums_p:?}");
    }

    /// Where no gradient reaches the output, the tape adds none.
    #[test]
    fn no_gradient_reaches_no_parameter() {
        let input = Tensor::randn([1, 1, 8, 8], (Kind::Float, tch::Device::Cpu));
        let w = Tensor::randn([8, 1, 3, 3], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
        let b = Tensor::zeros([8], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
        let (_, tape) = FirstBlock::supports(8).unwrap().forward(&input, &w, &b);
        tape.backward();
        assert!(!w.grad().defined());
    }
}
