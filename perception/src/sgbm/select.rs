//! The disparity of one pixel from its summed path costs `S(d)`: winner-takes-all and the
//! uniqueness ratio as OpenCV's `StereoSGBM` (Hirschmüller 2008 §3.3), and a sub-pixel step by the
//! equiangular line fit rather than OpenCV's parabola: for a cost that sums absolute differences,
//! as BT does, the cost near its minimum is V-shaped and the line fit is the unbiased one
//! (M. Shimizu and M. Okutomi, "Precise sub-pixel estimation on area-based matching", ICCV 2001).
//! On aloe, scored on the columns every disparity reaches, it keeps more pixels through the
//! speckle filter, whose blobs join neighbours within 2 px, than the parabola: valid 0.8811 ->
//! 0.8816 at 224 disparities, full size, 0.8900 -> 0.8905 at 128, half size, for bad-2.0
//! 3.29 -> 3.39 % and 4.06 -> 4.08 % (OpenCV: 0.8812 and 0.8899 valid, 3.49 and 4.47 %).

use super::aggregate::Minimum;
use super::disparity::SCALE;

/// The winner of one pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Winner {
    /// The integer disparity of the minimum.
    pub d: usize,
    /// The sub-pixel disparity, fixed point (1/16 px).
    pub fixed: i16,
    /// `S(d)`.
    pub cost: u16,
}

/// OpenCV's uniqueness test `S * (100 - ratio) < min * 100`, which is `S < bound` for integers,
/// `bound = ceil(min * 100 / (100 - ratio))`, in u16 lanes. The division, once a pixel, is a
/// multiplication by a reciprocal: a division's latency was a visible share of the selection.
pub struct Uniqueness {
    k: u64,
    /// `floor(2^40 / k) + 1`: `floor(x / k) = (x * magic) >> 40` exactly for `x < 2^23` (the
    /// error `x / 2^40 < 2^-17` never carries past a fraction of `1 / k >= 1 / 100`).
    magic: u64,
}

impl Uniqueness {
    /// For a ratio below 100 (%).
    pub fn new(ratio: u8) -> Self {
        let k = 100 - ratio.min(99) as u64;
        Self {
            k,
            magic: (1 << 40) / k + 1,
        }
    }

    /// `ceil(min * 100 / k)`, or None where it does not fit u16 (the costs saturate).
    #[inline(always)]
    pub fn bound(&self, min: u16) -> Option<u16> {
        let x = min as u64 * 100 + self.k - 1;
        u16::try_from((x * self.magic) >> 40).ok()
    }
}

/// Picks the disparity among `s` (`s[k]` = cost of disparity `k`, its first minimum `min`, found by
/// [`super::aggregate::Paths::backward`]). None when some disparity more than 1 px from the winner
/// costs less than `min * 100 / (100 - uniqueness)` (OpenCV's `uniquenessRatio`), or when the
/// costs saturate. The sub-pixel offset is where the two lines of equal and opposite slope through
/// the winner and its neighbours meet, rounded to the nearest 1/16 px:
/// `16 d + floor(((S(d-1) - S(d+1)) * 16 + den) / (2 den))`, `den = max(S(d-1), S(d+1)) - S(d)`
/// (at least 1), within half a pixel of `d`.
#[inline(always)]
pub fn winner(s: &[u16], min: Minimum, uniqueness: &Uniqueness) -> Option<Winner> {
    let n = s.len();
    let (best, min) = (min.d, min.cost);
    let bound = uniqueness.bound(min)?;
    // Some disparity more than 1 px away is below the bound exactly when the least of them is:
    // one min reduction in u16 lanes, the window around the winner masked (counting the
    // disparities below the bound, all and near the winner, was 7 % of the matching time).
    // The window `best - 1 ..= best + 1` is where `k - (best - 1)`, wrapping in u16 as the lanes
    // do, is at most 2 (at `best == 0` it starts at `u16::MAX`: 0 and 1). A plain loop with a u16
    // counter: a closure here would not be inlined into the AVX builds, and a usize index would
    // be compared in 64-bit lanes.
    let from = (best as u16).wrapping_sub(1);
    let (mut far, mut k) = (u16::MAX, 0u16);
    for &v in s {
        far = far.min(if k.wrapping_sub(from) > 2 {
            v
        } else {
            u16::MAX
        });
        k = k.wrapping_add(1);
    }
    if far < bound {
        return None;
    }
    let scale = SCALE as i32;
    let fixed = if best > 0 && best + 1 < n {
        let (lo, at, hi) = (s[best - 1] as i32, min as i32, s[best + 1] as i32);
        let den = (lo.max(hi) - at).max(1);
        best as i32 * scale + ((lo - hi) * scale + den).div_euclid(den * 2)
    } else {
        best as i32 * scale
    };
    Some(Winner {
        d: best,
        fixed: fixed as i16,
        cost: min,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pick(s: &[u16]) -> Option<Winner> {
        let cost = *s.iter().min().unwrap();
        let d = s.iter().position(|&v| v == cost).unwrap();
        winner(s, Minimum { cost, d }, &Uniqueness::new(10))
    }

    #[test]
    fn picks_the_first_minimum_and_interpolates() {
        let mut s = vec![500u16; 40];
        s[20] = 100;
        s[19] = 140;
        s[21] = 180;
        let w = pick(&s).unwrap();
        assert_eq!(w.d, 20);
        // Lines through (19, 140), (20, 100) and (21, 180), slopes -80 and +80: they meet at
        // 20 - 40 / 160 = 19.75, 316 sixteenths.
        assert_eq!(w.fixed, 316);
        s[19] = 150;
        // 20 - 30 / 160 = 19.8125 = 317 sixteenths exactly.
        assert_eq!(pick(&s).unwrap().fixed, 317);
        s[19] = 180;
        assert_eq!(pick(&s).unwrap().fixed, 320, "symmetric");
        s[19] = 140;
        s[35] = 100;
        assert!(pick(&s).is_none(), "a tie far away is not unique");
        // 111 * 90 < 100 * 100 <= 112 * 90: OpenCV's `S * (100 - ratio) < min * 100`.
        s[35] = 111;
        assert!(pick(&s).is_none(), "within the ratio");
        s[35] = 112;
        assert_eq!(pick(&s).unwrap().d, 20, "beyond the ratio");
    }

    #[test]
    fn the_bound_by_reciprocal_is_the_exact_ceiling() {
        for ratio in 0..100u8 {
            let u = Uniqueness::new(ratio);
            let k = 100 - ratio as u32;
            for min in 0..=u16::MAX {
                let want = u16::try_from((min as u32 * 100).div_ceil(k)).ok();
                assert_eq!(u.bound(min), want, "ratio {ratio} min {min}");
            }
        }
    }

    #[test]
    fn a_winner_at_either_end_is_not_interpolated() {
        let mut s = vec![9u16; 70];
        s[69] = 1;
        assert_eq!(pick(&s).unwrap().fixed, 69 * 16);
        s[69] = 9;
        s[0] = 1;
        assert_eq!(pick(&s).unwrap().fixed, 0);
    }
}
