//! One top-down sweep over a horizontal strip of rows: block costs, the five paths, the winners and
//! the left-right check, row by row with one row of state (OpenCV's 3-way mode sweeps its strips the
//! same way).

use super::Sgbm;
use super::aggregate::Paths;
use super::cost::{BlockCost, MatchPlanes};
use super::disparity::INVALID;
use super::lrcheck::RightWinners;
use super::select::winner;

/// Rows above a strip that its downward paths run through before the strip's first row, so that a
/// strip seam hardly differs from the inside of a strip. OpenCV's 3-way mode runs its strips over an
/// overlap the same way.
pub const OVERLAP: usize = 24;

/// The fewest disparities a left-border pixel is matched over (columns left of it stay invalid):
/// chosen on the aloe pair, where the columns left of 16 were wrong more often than right.
pub const BORDER_RANGE: usize = 16;

/// Fills `out`, whole rows of the left image starting at row `y0`, with fixed-point disparities.
pub fn run(p: &Sgbm, left: &MatchPlanes, right: &MatchPlanes, y0: usize, out: &mut [i16]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512bw") {
            // SAFETY: the CPU has AVX-512 BW (and so F), as checked just above.
            unsafe { run_avx512(p, left, right, y0, out) };
            return;
        }
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, as checked just above.
            unsafe { run_avx2(p, left, right, y0, out) };
            return;
        }
    }
    sweep(p, left, right, y0, out);
}

/// The same code compiled with AVX-512 BW: 32 u16 or 64 u8 lanes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512bw")]
fn run_avx512(p: &Sgbm, left: &MatchPlanes, right: &MatchPlanes, y0: usize, out: &mut [i16]) {
    sweep(p, left, right, y0, out);
}

/// The same code compiled with AVX2: twice the u16 lanes of the x86-64 baseline (SSE2), and the
/// unsigned 16-bit minimum SSE2 lacks.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn run_avx2(p: &Sgbm, left: &MatchPlanes, right: &MatchPlanes, y0: usize, out: &mut [i16]) {
    sweep(p, left, right, y0, out);
}

#[inline(always)]
fn sweep(p: &Sgbm, left: &MatchPlanes, right: &MatchPlanes, y0: usize, out: &mut [i16]) {
    let (w, h, d) = (left.width(), left.height(), p.num_disparities);
    let rows = out.len() / w;
    let start = y0.saturating_sub(OVERLAP);
    let mut block = BlockCost::new(left, right, h, d, p.block_size);
    let mut paths = Paths::new(w, d, p.p1, p.p2);
    let mut right_winners = RightWinners::new(w);
    block.start(start);
    for y in start..y0 + rows {
        if y > start {
            block.advance(y);
        }
        paths.forward(block.row());
        if y < y0 {
            continue;
        }
        let row = &mut out[(y - y0) * w..][..w];
        right_winners.reset();
        paths.start_backward();
        for x in (0..w).rev() {
            let (s, min) = paths.backward(x, &block.row()[x * d..][..d]);
            // Left of column D only the disparities whose right pixel is in the image count.
            let n = (x + 1).min(d);
            let (s, min) = if n < d {
                let s = &s[..n];
                (s, s.iter().fold(u16::MAX, |a, &b| a.min(b)))
            } else {
                (s, min)
            };
            row[x] = match winner(s, min, p.uniqueness_ratio) {
                // Near the border: a winner at either end of the shortened range may really lie
                // beyond it, and over fewer than BORDER_RANGE disparities the uniqueness ratio
                // means little.
                Some(win) if n < d && (n < BORDER_RANGE || win.d == 0 || win.d + 1 == n) => INVALID,
                Some(win) => {
                    right_winners.offer(x, win.d, win.cost);
                    win.fixed
                }
                None => INVALID,
            };
        }
        if let Some(max_diff) = p.disp12_max_diff {
            right_winners.check(row, max_diff);
        }
    }
}
