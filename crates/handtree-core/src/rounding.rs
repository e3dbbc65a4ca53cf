//! Rounding to whole units as `f32::round` does (halves away from zero), without its cost.

/// `x.round()` (halves away from zero) without the software `roundf` call that x86-64's
/// baseline instruction set leaves. Exact: below 1/2 the answer is a signed zero, and from 1/2
/// to 2^21 the sum `|x| + 1/2` is exact or rounds onto the integer that `round` gives.
#[inline]
pub fn round_half_away(x: f32) -> f32 {
    let a = x.abs();
    if a < 2_097_152.0 { (round_small(a) as f32).copysign(x) } else { x.round() }
}

/// `a.round()` as an integer for `0 <= a < 2^21` (a raw depth unit, say), exact as
/// [`round_half_away`] is, and without a branch, so that a row of pixels is rounded several
/// lanes at a time. Outside that range the answer is unspecified.
#[inline(always)]
pub fn round_small(a: f32) -> u32 {
    // Below 1/2, `a + 1/2` may round up to 1 (0.49999997 does): zero instead.
    if a < 0.5 { 0 } else { (a + 0.5) as i32 as u32 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::Rng;

    #[test]
    fn rounding_halves_away_from_zero_as_round_does() {
        let mut rng = Rng::new(5);
        let specials = [0.0f32, -0.0, 0.5, -0.5, 1.5, 2.5, 0.49999997, 1e-30, 2_097_151.5, 2_097_152.5, 1e9];
        for x in specials.into_iter().chain((0..200_000).map(|_| rng.uniform(-10_000.0, 10_000.0) as f32)) {
            assert_eq!(round_half_away(x).to_bits(), x.round().to_bits(), "{x}");
        }
        for x in specials
            .into_iter()
            .filter(|x| (0.0..2_097_152.0).contains(x))
            .chain((0..200_000).map(|_| rng.uniform(0.0, 70_000.0) as f32))
        {
            assert_eq!(round_small(x) as f32, x.round(), "{x}");
        }
        assert!(round_half_away(f32::NAN).is_nan());
        assert_eq!(round_half_away(f32::INFINITY), f32::INFINITY);
    }
}
