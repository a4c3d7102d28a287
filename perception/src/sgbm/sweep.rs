//! One top-down sweep over a horizontal strip of rows: block costs, the three paths, the winners
//! and the left-right check, row by row with one row of state (OpenCV's 3-way mode sweeps its strips
//! the same way), and the SIMD paths it is compiled for.

use super::aggregate::Paths;
use super::cost::{BlockCost, MatchPlanes};
use super::disparity::INVALID;
use super::lrcheck::RightWinners;
use super::select::{Uniqueness, winner};
use super::{Sgbm, SgbmError};
use std::sync::OnceLock;

/// Rows above a strip that its downward paths run through before the strip's first row, so that a
/// strip seam hardly differs from the inside of a strip. OpenCV's 3-way mode runs its strips over an
/// overlap the same way.
pub const OVERLAP: usize = 24;

/// The fewest disparities a left-border pixel is matched over (columns left of it stay invalid):
/// chosen on the aloe pair, where the columns left of 16 were wrong more often than right.
pub const BORDER_RANGE: usize = 16;

/// The instruction sets the sweep is compiled for, each giving the same bits: the loops are integer
/// (u8/u16 lanes, saturating adds, minima), with no rounding that could differ between them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Simd {
    /// The x86-64 baseline (SSE2), or whatever the target has: 8 u16 lanes, and no unsigned 16-bit
    /// minimum on x86-64.
    Baseline,
    /// AVX2: 16 u16 or 32 u8 lanes and the unsigned minimum.
    Avx2,
    /// AVX-512 F/BW/VL: 32 u16 or 64 u8 lanes.
    Avx512,
}

/// The variable that forces a [`Simd`] path (`baseline`, `avx2` or `avx512`), read once per process:
/// to time or check one path on a CPU that has a wider one.
pub const SIMD_VAR: &str = "HARVESTER_SGBM_SIMD";

impl Simd {
    /// Every path, narrowest first.
    pub const ALL: [Simd; 3] = [Simd::Baseline, Simd::Avx2, Simd::Avx512];

    /// The name [`SIMD_VAR`] takes.
    pub fn name(self) -> &'static str {
        match self {
            Simd::Baseline => "baseline",
            Simd::Avx2 => "avx2",
            Simd::Avx512 => "avx512",
        }
    }

    /// Whether this CPU runs the path.
    pub fn supported(self) -> bool {
        match self {
            Simd::Baseline => true,
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => std::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => {
                std::is_x86_feature_detected!("avx2")
                    && std::is_x86_feature_detected!("avx512f")
                    && std::is_x86_feature_detected!("avx512bw")
                    && std::is_x86_feature_detected!("avx512vl")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The widest path this CPU runs.
    pub fn best() -> Simd {
        *Simd::ALL
            .iter()
            .rev()
            .find(|s| s.supported())
            .unwrap_or(&Simd::Baseline)
    }

    /// The path named `name` (`baseline`, `avx2` or `avx512`).
    pub fn parse(name: &str) -> Result<Simd, SgbmError> {
        Simd::ALL
            .into_iter()
            .find(|s| s.name() == name)
            .ok_or_else(|| SgbmError::Param {
                name: SIMD_VAR,
                value: name.to_string(),
                why: "must be baseline, avx2 or avx512",
            })
    }

    /// The path [`SIMD_VAR`] names, or the best one where it is unset; read once per process (the
    /// variable is for a run, not for switching within one). An unknown name, or a path this CPU
    /// lacks, is an error naming the variable and its value.
    pub fn selected() -> Result<Simd, SgbmError> {
        static CHOICE: OnceLock<Option<String>> = OnceLock::new();
        match CHOICE.get_or_init(|| std::env::var(SIMD_VAR).ok()) {
            None => Ok(Simd::best()),
            Some(name) => match Simd::parse(name)? {
                simd if simd.supported() => Ok(simd),
                _ => Err(SgbmError::Param {
                    name: SIMD_VAR,
                    value: name.clone(),
                    why: "this CPU lacks the instructions",
                }),
            },
        }
    }
}

/// Fills `out`, whole rows of the left image starting at row `y0`, with fixed-point disparities,
/// on the path `simd` (which the caller checked this CPU supports).
pub fn run(
    simd: Simd,
    p: &Sgbm,
    left: &MatchPlanes,
    right: &MatchPlanes,
    y0: usize,
    out: &mut [i16],
) {
    assert!(simd.supported(), "{} is not supported here", simd.name());
    match simd {
        Simd::Baseline => sweep(p, left, right, y0, out),
        // SAFETY: the CPU has the path's features, as asserted above.
        #[cfg(target_arch = "x86_64")]
        Simd::Avx2 => unsafe { sweep_avx2(p, left, right, y0, out) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Simd::Avx512 => unsafe { sweep_avx512(p, left, right, y0, out) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => unreachable!("only the baseline is supported off x86-64"),
    }
}

/// The sweep compiled with AVX-512: 32 u16 or 64 u8 lanes.
#[multiversion::target("x86_64+avx2+avx512f+avx512bw+avx512vl")]
fn sweep_avx512(p: &Sgbm, left: &MatchPlanes, right: &MatchPlanes, y0: usize, out: &mut [i16]) {
    sweep(p, left, right, y0, out);
}

/// The sweep compiled with AVX2: twice the u16 lanes of the x86-64 baseline (SSE2), and the
/// unsigned 16-bit minimum SSE2 lacks.
#[multiversion::target("x86_64+avx2")]
fn sweep_avx2(p: &Sgbm, left: &MatchPlanes, right: &MatchPlanes, y0: usize, out: &mut [i16]) {
    sweep(p, left, right, y0, out);
}

#[inline(always)]
fn sweep(p: &Sgbm, left: &MatchPlanes, right: &MatchPlanes, y0: usize, out: &mut [i16]) {
    let (w, h, d) = (left.width(), left.height(), p.num_disparities);
    let rows = out.len() / w;
    let start = y0.saturating_sub(OVERLAP);
    let mut block = BlockCost::new(left, right, h, d, p.block_size);
    let mut paths = Paths::new(w, d, p.p1, p.p2);
    // The right image's winners as the full-range columns claim them, which decide for those
    // columns, and as every column claims them, which decide for the border.
    let (mut right_full, mut right_all) = (RightWinners::new(w), RightWinners::new(w));
    let uniqueness = Uniqueness::new(p.uniqueness_ratio);
    block.start(start);
    for y in start..y0 + rows {
        paths.forward(block.step(y));
        if y < y0 {
            continue;
        }
        let row = &mut out[(y - y0) * w..][..w];
        right_full.reset();
        right_all.reset();
        paths.start_backward();
        for x in (0..w).rev() {
            // Left of column D only the disparities whose right pixel is in the image count.
            let n = (x + 1).min(d);
            let (s, min) = paths.backward(x, &block.row()[x * d..][..d], n);
            row[x] = match winner(&s[..n], min, &uniqueness) {
                // Near the border: a winner at either end of the shortened range may really lie
                // beyond it, and over fewer than BORDER_RANGE disparities the uniqueness ratio
                // means little.
                Some(win) if n < d && (n < BORDER_RANGE || win.d == 0 || win.d + 1 == n) => INVALID,
                Some(win) => {
                    // A border pixel's claim on a right pixel, over a range it could not search in
                    // full, does not overrule the full-range columns' claims.
                    if n == d {
                        right_full.offer(x, win.d, win.cost);
                    }
                    right_all.offer(x, win.d, win.cost);
                    win.fixed
                }
                None => INVALID,
            };
        }
        if let Some(max_diff) = p.disp12_max_diff {
            right_full.check(row, max_diff, d.min(w)..w);
            right_all.check(row, max_diff, 0..d.min(w));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_are_named_and_an_unknown_name_is_an_error() {
        for simd in Simd::ALL {
            assert_eq!(Simd::parse(simd.name()).unwrap(), simd);
        }
        let e = Simd::parse("sse9").unwrap_err().to_string();
        assert!(e.contains(SIMD_VAR) && e.contains("sse9"), "{e}");
        assert!(Simd::Baseline.supported());
        assert!(Simd::best().supported());
    }
}
