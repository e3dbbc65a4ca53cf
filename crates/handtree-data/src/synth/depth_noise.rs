//! The sensor's depth noise rounded to whole millimetres, fast and bit for bit the slow way.
//!
//! The default sensor adds Gaussian noise to nearly every pixel of a frame and stores whole mm
//! (NYU's PNGs): `round(max(z + sigma n, 1))` with `n` the Box-Muller draw of
//! [`Rng::normal`]. libm's `log` and `cos` for `n`, and the software `roundf`, were half of a
//! realistic scene's synthesis (`perf`, docs/real.md). The rounded millimetre only depends on
//! which side of a half millimetre the noisy depth falls, so [`NoiseBatch`] computes a row's
//! draws with polynomials, several at a time (AVX2 and FMA where the CPU has them), and takes
//! libm's value only where the noisy depth lies within [`MARGIN_MM`] of a half millimetre:
//! every frame stays what it was, pixel for pixel, for every seed.

use handtree_core::random::{Rng, box_muller};
use handtree_core::rounding::round_half_away;

/// Half-millimetre distance under which the exact draw decides (mm). It covers the fast draw's
/// error (under 1e-12, tested) times the noise a depth below [`FAST_BELOW_MM`] gets (under 1e3
/// mm), and the f32 rounding of such a depth (under 5e-4 mm), with room to spare; about 0.8 %
/// of the pixels take the exact path.
pub const MARGIN_MM: f64 = 4e-3;

/// Depths from which the exact path is always taken (mm): above it an f32's step nears the
/// margin.
pub const FAST_BELOW_MM: f64 = 8000.0;

/// The noise draws of one row's readings, gathered in pixel order and then computed together.
/// Reused from row to row and frame to frame (no allocation once grown).
#[derive(Debug, Default)]
pub struct NoiseBatch {
    /// Each reading's index in the frame.
    at: Vec<usize>,
    /// Its depth (mm).
    z: Vec<f32>,
    /// Its Box-Muller uniforms, as [`Rng::box_muller_uniforms`] draws them.
    u1: Vec<f64>,
    u2: Vec<f64>,
    /// Its rounded noisy depth by the fast draw (mm), or [`EXACT`] where the exact one decides.
    out: Vec<f32>,
}

/// The mark of a reading whose rounding the fast draw cannot decide (a rounded depth is >= 1).
const EXACT: f32 = -1.0;

impl NoiseBatch {
    /// Starts a new row.
    pub fn clear(&mut self) {
        self.at.clear();
        self.z.clear();
        self.u1.clear();
        self.u2.clear();
    }

    /// Draws the next normal's uniforms from `rng` for the reading `z` (mm) at index `i`: the
    /// draws a [`Rng::normal`] there would consume.
    #[inline]
    pub fn push(&mut self, i: usize, z: f32, rng: &mut Rng) {
        let (u1, u2) = rng.box_muller_uniforms();
        self.at.push(i);
        self.z.push(z);
        self.u1.push(u1);
        self.u2.push(u2);
    }

    /// Replaces each gathered reading `z` of `px` by `round(max(z + sigma n, 1))`, `sigma =
    /// noise_mm_at_1m (z / 1 m)^2` and `n` its draw: bit for bit
    /// `((z as f64 + sigma * n).max(1.0) as f32).round()` with `n` from [`Rng::normal`].
    pub fn apply(&mut self, px: &mut [f32], noise_mm_at_1m: f64) {
        self.out.resize(self.at.len(), 0.0);
        fast_rounded(&self.z, &self.u1, &self.u2, noise_mm_at_1m, &mut self.out);
        for (k, &i) in self.at.iter().enumerate() {
            px[i] = if self.out[k] != EXACT {
                self.out[k]
            } else {
                let (z, sigma) = (self.z[k], noise_sigma_mm(noise_mm_at_1m, self.z[k]));
                round_half_away((z as f64 + sigma * box_muller(self.u1[k], self.u2[k])).max(1.0) as f32)
            };
        }
    }
}

/// The default sensor's noise at depth `z` (mm): its standard deviation at 1 m times the square
/// of the depth in metres, as a structured-light sensor's grows.
#[inline]
pub fn noise_sigma_mm(noise_mm_at_1m: f64, z: f32) -> f64 {
    noise_mm_at_1m * (z as f64 / 1000.0).powi(2)
}

/// Each reading's rounded noisy depth by [`fast_box_muller`], or [`EXACT`] where the noisy
/// depth lies within [`MARGIN_MM`] of a half millimetre (or beyond [`FAST_BELOW_MM`], or under
/// noise too large for the margin). In AVX2 and FMA where the CPU has them: the polynomials'
/// last bits then differ, well inside the margin, and the rest is the same IEEE arithmetic.
fn fast_rounded(z: &[f32], u1: &[f64], u2: &[f64], noise_mm_at_1m: f64, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has the features the function is compiled for.
        unsafe { fast_rounded_avx2(z, u1, u2, noise_mm_at_1m, out) };
        return;
    }
    fast_rounded_in(z, u1, u2, noise_mm_at_1m, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fast_rounded_avx2(z: &[f32], u1: &[f64], u2: &[f64], noise_mm_at_1m: f64, out: &mut [f32]) {
    fast_rounded_in(z, u1, u2, noise_mm_at_1m, out);
}

/// Branch-free, so that several readings are computed at once.
#[inline(always)]
fn fast_rounded_in(z: &[f32], u1: &[f64], u2: &[f64], noise_mm_at_1m: f64, out: &mut [f32]) {
    for (((out, &z), &a), &b) in out.iter_mut().zip(z).zip(u1).zip(u2) {
        let sigma = noise_sigma_mm(noise_mm_at_1m, z);
        // At least 1 (a NaN too, as `max` gives); below FAST_BELOW_MM `trunc` is the integer
        // part, and `x + 1/2` truncated is the rounded millimetre.
        let x = (z as f64 + sigma * fast_box_muller(a, b)).max(1.0);
        let decided = (x < FAST_BELOW_MM) & ((x - x.trunc() - 0.5).abs() > MARGIN_MM) & (sigma.abs() < 1e3);
        *out = if decided { (x + 0.5).trunc() as f32 } else { EXACT };
    }
}

/// The Box-Muller draw `sqrt(-2 ln u1) cos(2 pi u2)` for `u1` in (0, 1] and `u2` in [0, 1), with
/// the logarithm and cosine as polynomials (absolute error below 1e-12 over that domain), free of
/// branches and integer-to-float conversions that would keep it from running several lanes at once.
#[inline(always)]
pub fn fast_box_muller(u1: f64, u2: f64) -> f64 {
    (-2.0 * ln_unit(u1)).max(0.0).sqrt() * cos_turns(u2)
}

/// `ln x` for a positive, finite, normal `x`: `x = 2^e m` with `m` in [sqrt(1/2), sqrt(2)), and
/// `ln m = 2 atanh(s)`, `s = (m - 1)/(m + 1)`, |s| < 0.172, by its series to s^13. Branch-free
/// (the halving is a select), so random draws cost no mispredictions.
#[inline(always)]
fn ln_unit(x: f64) -> f64 {
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    let bits = x.to_bits();
    let m = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
    let big = m > std::f64::consts::SQRT_2;
    // The biased exponent as a float by the 2^52 trick (no integer conversion).
    let biased = f64::from_bits(0x4330_0000_0000_0000 | ((bits >> 52) & 0x7ff)) - TWO_52;
    let e = biased - 1023.0 + if big { 1.0 } else { 0.0 };
    let m = if big { 0.5 * m } else { m };
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let series = 1.0
        + s2 * (1.0 / 3.0
            + s2 * (1.0 / 5.0 + s2 * (1.0 / 7.0 + s2 * (1.0 / 9.0 + s2 * (1.0 / 11.0 + s2 * (1.0 / 13.0))))));
    e * std::f64::consts::LN_2 + 2.0 * s * series
}

/// Taylor coefficients of sin(a)/a and cos(a) in powers of a^2 (1/3!, 1/5!, ... with signs).
const SIN: [f64; 6] =
    [-1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362_880.0, -1.0 / 39_916_800.0, 1.0 / 6_227_020_800.0];
const COS: [f64; 7] = [
    -1.0 / 2.0,
    1.0 / 24.0,
    -1.0 / 720.0,
    1.0 / 40_320.0,
    -1.0 / 3_628_800.0,
    1.0 / 479_001_600.0,
    -1.0 / 87_178_291_200.0,
];

/// `cos(2 pi t)` for `t` in [0, 1): quarter turns by symmetry (4t is exact), folded onto an
/// angle `a` in [0, pi/4], where sin and cos are their Taylor series to a^13 and a^14; both are
/// computed and one is selected, so that random turns cost no mispredicted branches.
#[inline(always)]
fn cos_turns(t: f64) -> f64 {
    let y = 4.0 * t;
    let quarter = y as i32 as f64; // 0..=3: t is non-negative, below 1 (a 32-bit lane conversion)
    let r = y - quarter; // [0, 1): the angle (pi/2) r past the quarter turn
    // cos(2 pi t) is cos(a), -sin(a), -cos(a), sin(a) over the quarters 0-3; past half a quarter
    // it is the other function of pi/2 - a.
    let fold = r > 0.5;
    let r = if fold { 1.0 - r } else { r };
    let a = std::f64::consts::FRAC_PI_2 * r;
    let a2 = a * a;
    let sin = a * (1.0 + a2 * SIN.iter().rev().fold(0.0, |acc, &c| c + a2 * acc));
    let cos = 1.0 + a2 * COS.iter().rev().fold(0.0, |acc, &c| c + a2 * acc);
    let odd = quarter == 1.0 || quarter == 3.0;
    let v = if odd != fold { sin } else { cos };
    if quarter == 1.0 || quarter == 2.0 { -v } else { v }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The polynomials against libm over the whole domain: dense grids, the ends (the smallest
    /// u1 a draw gives, 2^-53; quarter-turn boundaries) and a million draws.
    #[test]
    fn the_fast_draw_is_within_1e_12_of_libm() {
        let mut worst = 0.0f64;
        let mut check = |u1: f64, u2: f64| {
            let (a, b) = (fast_box_muller(u1, u2), box_muller(u1, u2));
            worst = worst.max((a - b).abs());
        };
        let ends = [2f64.powi(-53), 2f64.powi(-30), 0.25, 0.5, 1.0 - 2f64.powi(-53), 1.0];
        let turns = [0.0, 0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875, 1.0 - 2f64.powi(-53)];
        for &u1 in &ends {
            for &u2 in &turns {
                check(u1, u2);
                check(u1, (u2 + 1e-17f64).min(1.0 - 2f64.powi(-53)));
            }
        }
        for i in 1..=4000 {
            for j in 0..250 {
                check(i as f64 / 4000.0, j as f64 / 250.0);
            }
        }
        let mut rng = Rng::new(7);
        let (u1, u2): (Vec<f64>, Vec<f64>) = (0..1_000_000).map(|_| rng.box_muller_uniforms()).unzip();
        for (&a, &b) in u1.iter().zip(&u2) {
            check(a, b);
        }
        assert!(worst < 1e-12, "worst {worst:e}");
        // The same compiled as the batch's path is where this CPU has AVX2 and FMA.
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            #[target_feature(enable = "avx2,fma")]
            fn normals_avx2(u1: &[f64], u2: &[f64]) -> Vec<f64> {
                u1.iter().zip(u2).map(|(&a, &b)| fast_box_muller(a, b)).collect()
            }
            // SAFETY: the CPU has the features the function is compiled for.
            let n = unsafe { normals_avx2(&u1, &u2) };
            let worst = n.iter().zip(u1.iter().zip(&u2)).map(|(n, (&a, &b))| (n - box_muller(a, b)).abs());
            let worst = worst.fold(0.0f64, f64::max);
            assert!(worst < 1e-12, "AVX2: worst {worst:e}");
        }
    }

    /// Both compiled paths of the fast rounding (the baseline's, which CPUs without AVX2 run,
    /// and the one this CPU dispatches to) give the exact rounded depth wherever they decide,
    /// and leave to the exact draw under 2 % of the readings they could decide.
    #[test]
    fn every_compiled_path_decides_only_exact_roundings() {
        let mut rng = Rng::new(19);
        let n = 200_000;
        let z: Vec<f32> = (0..n).map(|_| rng.uniform(150.0, 9000.0) as f32).collect();
        let (u1, u2): (Vec<f64>, Vec<f64>) = (0..n).map(|_| rng.box_muller_uniforms()).unzip();
        for noise in [0.0, 1.5, 30.0] {
            let (mut baseline, mut dispatched) = (vec![0.0; n], vec![0.0; n]);
            fast_rounded_in(&z, &u1, &u2, noise, &mut baseline);
            fast_rounded(&z, &u1, &u2, noise, &mut dispatched);
            for out in [&baseline, &dispatched] {
                let mut left = 0;
                for k in 0..n {
                    let sigma = noise_sigma_mm(noise, z[k]);
                    let exact =
                        round_half_away((z[k] as f64 + sigma * box_muller(u1[k], u2[k])).max(1.0) as f32);
                    if out[k] == EXACT {
                        left += 1;
                    } else {
                        assert_eq!(out[k].to_bits(), exact.to_bits(), "z {}, noise {noise}", z[k]);
                    }
                }
                // Depths beyond FAST_BELOW_MM, or with noise beyond what the margin covers (1 m
                // of sigma), always take the exact draw.
                let beyond = z
                    .iter()
                    .filter(|&&z| z as f64 >= FAST_BELOW_MM - 100.0 || noise_sigma_mm(noise, z) >= 900.0)
                    .count();
                assert!(left < beyond + n / 50, "noise {noise}: {left} left to the exact draw");
            }
        }
    }

    /// The batch's rounded depths equal the slow ones bit for bit, and consume the same draws,
    /// over depths and noise levels of every sensor (to 9 m, sigma to 100 mm), including depths
    /// placed just off a half millimetre, where the exact path decides; rows of every length.
    #[test]
    fn rounded_noisy_depths_equal_the_slow_ones() {
        let mut params = Rng::new(3);
        let (mut fast, mut slow) = (Rng::new(11), Rng::new(11));
        let mut batch = NoiseBatch::default();
        let (mut near_half, mut total) = (0usize, 0usize);
        for row in 0..3000 {
            let len = row % 700;
            let noise = if row % 7 == 0 { params.uniform(0.0, 12.0) } else { params.uniform(0.0, 4.0) };
            let zs: Vec<f32> = (0..len)
                .map(|k| match k % 3 {
                    0 => params.uniform(1.0, 9000.0) as f32,
                    1 => (params.below(5000) as f64 + 0.5 + params.uniform(-1e-3, 1e-3)) as f32,
                    _ => params.uniform(300.0, 1500.0) as f32,
                })
                .collect();
            let mut px = zs.clone();
            batch.clear();
            for (i, &z) in zs.iter().enumerate() {
                batch.push(i, z, &mut fast);
            }
            batch.apply(&mut px, noise);
            for (&z, &got) in zs.iter().zip(&px) {
                let sigma = noise * (z as f64 / 1000.0).powi(2);
                let x = (z as f64 + sigma * slow.normal()).max(1.0);
                let want = (x as f32).round();
                assert_eq!(got.to_bits(), want.to_bits(), "z {z}, sigma {sigma}");
                near_half += usize::from((x - x.floor() - 0.5).abs() <= MARGIN_MM);
                total += 1;
            }
        }
        assert_eq!(fast, slow, "the same draws consumed");
        // The depths placed near a half millimetre reach the exact path; most others do not.
        assert!(near_half > total / 100 && near_half < total / 2, "{near_half} of {total}");
    }
}
