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

/// Picks the disparity among `s` (`s[k]` = cost of disparity `k`, its first minimum `min`, found by
/// [`super::aggregate::Paths::backward`]). None when some disparity more than 1 px from the winner
/// costs less than `min * 100 / (100 - uniqueness)` (OpenCV's `uniquenessRatio`), or when the
/// costs saturate. The sub-pixel offset is where the two lines of equal and opposite slope through
/// the winner and its neighbours meet, rounded to the nearest 1/16 px:
/// `16 d + floor(((S(d-1) - S(d+1)) * 16 + den) / (2 den))`, `den = max(S(d-1), S(d+1)) - S(d)`
/// (at least 1), within half a pixel of `d`.
#[inline(always)]
pub fn winner(s: &[u16], min: Minimum, uniqueness: u8) -> Option<Winner> {
    let n = s.len();
    let (best, min) = (min.d, min.cost);
    // `S * (100 - ratio) < min * 100` is `S < bound` for integers, in u16 lanes.
    let k = 100 - uniqueness as u32;
    let Ok(bound) = u16::try_from((min as u32 * 100).div_ceil(k)) else {
        return None;
    };
    // Counted in u16 lanes too (at most 1024 disparities).
    let close = |s: &[u16]| s.iter().map(|&v| (v < bound) as u16).sum::<u16>();
    let rivals = close(s);
    let near = close(&s[best.saturating_sub(1)..(best + 2).min(n)]);
    if rivals > near {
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
        winner(s, Minimum { cost, d }, 10)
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
    fn a_winner_at_either_end_is_not_interpolated() {
        let mut s = vec![9u16; 70];
        s[69] = 1;
        assert_eq!(pick(&s).unwrap().fixed, 69 * 16);
        s[69] = 9;
        s[0] = 1;
        assert_eq!(pick(&s).unwrap().fixed, 0);
    }
}
