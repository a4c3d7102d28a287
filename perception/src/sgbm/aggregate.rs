//! The path costs of semi-global matching (Hirschmüller 2008, eq. 13), along three paths.
//!
//! `L_r(p, d) = C(p, d) + min(L_r(p - r, d), L_r(p - r, d ± 1) + P1, min_k L_r(p - r, k) + P2)
//! - min_k L_r(p - r, k)`: a step of one disparity between neighbours costs P1, a larger one P2, and
//! subtracting the previous minimum keeps the values bounded (`L_r <= C + P2`), so u16 lanes hold
//! them. Two paths, from the left and straight down from the row above, are computed in one
//! left-to-right pass ([`Paths::forward`]); the third arrives from the right ([`Paths::backward`], a
//! pixel at a time for the winner to be picked at once). These are the paths of OpenCV's
//! `MODE_SGBM_3WAY`. The two diagonals from the row above (OpenCV's `MODE_SGBM`) were tried and
//! left out: on aloe they cost a third of the time and raised bad-2.0 (3.15 -> 3.87 % at 224
//! disparities, full size, scored on `x >= 224`, with the median, the parabola and the border's
//! claims in the left-right check of that step) with fewer valid pixels (0.8797 -> 0.8780). Pixels with no
//! predecessor (first row of a sweep, image borders) start from `L_r = C`.
//!
//! Every per-pixel vector is `D + 2` entries long: disparity `k` at index `k + 1`, with padding at
//! both ends that never wins a minimum, so `d - 1` and `d + 1` are plain offset slices.

use super::cost::Step;

/// The padding of the `d = -1` and `d = D` entries.
const PAD: u16 = u16::MAX / 2;

/// The lanes of the running minimum in [`first_min`]: a whole AVX2 register of u16 (two for SSE2),
/// and a divisor of every range OpenCV accepts (multiples of 16), so that no tail is left over.
const LANES: usize = 16;

/// The path state of one sweep over rows `width` pixels wide with `d` disparities.
pub struct Paths {
    d: usize,
    p1: u16,
    p2: u16,
    /// Straight down: the previous row's vectors (`width` of them) and the current row's, written
    /// straight into the other buffer; the minima are updated in place (pixel `x` reads only its
    /// own).
    down: [Vec<u16>; 2],
    down_min: Vec<u16>,
    /// Along the row (left to right, then right to left): the previous pixel's vector.
    along: Vec<u16>,
    along_next: Vec<u16>,
    along_min: u16,
    /// `S(x, d)` of the two forward paths, `[x * d + k]`.
    sum: Vec<u16>,
    /// `S(x, .)` of the three paths at the pixel the backward pass is at: a vector that stays in
    /// the L1 cache rather than a write back into `sum`, which is not read again.
    total: Vec<u16>,
}

/// A vector of the state "no predecessor": zero costs, padded.
fn outside(v: &mut [u16]) {
    v.fill(0);
    v[0] = PAD;
    v[v.len() - 1] = PAD;
}

/// The winner of one pixel's summed costs, as [`Paths::backward`] finds it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Minimum {
    /// The least `S(d)`.
    pub cost: u16,
    /// The first disparity with that cost.
    pub d: usize,
}

impl Paths {
    pub fn new(width: usize, d: usize, p1: u16, p2: u16) -> Self {
        let dp = d + 2;
        let fresh = |n: usize| {
            let mut v = vec![0; n * dp];
            v.chunks_exact_mut(dp).for_each(outside);
            v
        };
        Self {
            d,
            p1,
            p2: p2.max(p1.saturating_add(1)),
            down: [fresh(width), fresh(width)],
            down_min: vec![0; width],
            along: fresh(1),
            along_next: fresh(1),
            along_min: 0,
            sum: vec![0; width * d],
            total: vec![0; d],
        }
    }

    /// The left-to-right pass over one row: applies the block sums' step to the row's block
    /// costs `C` (`[x * d + k]`, left in `step.sum`) as it goes, updates the downward path and
    /// sets `S` to the sum of the two forward paths.
    #[inline(always)]
    pub fn forward(&mut self, step: Step) {
        let (d, dp) = (self.d, self.d + 2);
        let (p1, p2) = (self.p1, self.p2);
        outside(&mut self.along);
        let mut along_min = 0u16;
        let [old, new] = &mut self.down;
        for (((((cx, (add, sub)), sx), up), down), down_min) in step
            .sum
            .chunks_exact_mut(d)
            .zip(step.add.chunks_exact(d).zip(step.sub.chunks_exact(d)))
            .zip(self.sum.chunks_exact_mut(d))
            .zip(old.chunks_exact(dp))
            .zip(new.chunks_exact_mut(dp))
            .zip(&mut self.down_min)
        {
            // Written out: a closure here would not be inlined into the AVX builds.
            for ((c, &a), &b) in cx.iter_mut().zip(add).zip(sub) {
                *c = c.wrapping_add(a).wrapping_sub(b);
            }
            let [ma, mb] = forward_step(
                cx,
                [&self.along, up],
                [along_min, *down_min],
                p1,
                p2,
                [&mut self.along_next, down],
                sx,
            );
            std::mem::swap(&mut self.along, &mut self.along_next);
            along_min = ma;
            *down_min = mb;
        }
        self.down.swap(0, 1);
    }

    /// Starts the right-to-left pass over the row [`Paths::forward`] went over.
    pub fn start_backward(&mut self) {
        outside(&mut self.along);
        self.along_min = 0;
    }

    /// The right-to-left step at column `x` (from the last column to the first), `c` its block
    /// costs: adds the third path to `S(x, .)` and returns `S(x, .)` with its minimum over the
    /// first `n` disparities (the ones whose right pixel lies in the image).
    #[inline(always)]
    pub fn backward(&mut self, x: usize, c: &[u16], n: usize) -> (&[u16], Minimum) {
        let d = self.d;
        let sx = &self.sum[x * d..][..d];
        let (m, best) = backward_step(
            c,
            &self.along,
            self.along_min,
            self.p1,
            self.p2,
            &mut self.along_next,
            sx,
            &mut self.total,
            n,
        );
        std::mem::swap(&mut self.along, &mut self.along_next);
        self.along_min = m;
        (&self.total, best)
    }
}

/// Eq. 13 for one disparity.
#[inline(always)]
fn lr(c: u16, below: u16, at: u16, above: u16, prev_min: u16, jump: u16, p1: u16) -> u16 {
    let v = at.min(below.min(above).saturating_add(p1)).min(jump);
    c.saturating_add(v - prev_min)
}

/// Two paths at one pixel: `prev[i]` and `prev_min[i]` are path i's predecessor, `out[i]` its new
/// vector; `s = the sum of the two`. Returns the two new minima.
#[inline(always)]
fn forward_step(
    c: &[u16],
    prev: [&[u16]; 2],
    prev_min: [u16; 2],
    p1: u16,
    p2: u16,
    out: [&mut [u16]; 2],
    s: &mut [u16],
) -> [u16; 2] {
    let n = c.len();
    let s = &mut s[..n];
    let [a, b] = prev;
    let (a_lo, a_at, a_hi) = (&a[..n], &a[1..n + 1], &a[2..n + 2]);
    let (b_lo, b_at, b_hi) = (&b[..n], &b[1..n + 1], &b[2..n + 2]);
    let [oa, ob] = out;
    let (oa, ob) = (&mut oa[1..n + 1], &mut ob[1..n + 1]);
    let [ma, mb] = prev_min;
    let (ja, jb) = (ma.saturating_add(p2), mb.saturating_add(p2));
    let (mut na, mut nb) = (u16::MAX, u16::MAX);
    for k in 0..n {
        let ck = c[k];
        let va = lr(ck, a_lo[k], a_at[k], a_hi[k], ma, ja, p1);
        let vb = lr(ck, b_lo[k], b_at[k], b_hi[k], mb, jb, p1);
        oa[k] = va;
        ob[k] = vb;
        na = na.min(va);
        nb = nb.min(vb);
        s[k] = va.saturating_add(vb);
    }
    [na, nb]
}

/// One path at one pixel, added to the forward paths' `s` in `total`; returns the path's new
/// minimum and the first minimum of `total[..m]`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn backward_step(
    c: &[u16],
    prev: &[u16],
    prev_min: u16,
    p1: u16,
    p2: u16,
    out: &mut [u16],
    s: &[u16],
    total: &mut [u16],
    m: usize,
) -> (u16, Minimum) {
    let n = c.len();
    let (s, total) = (&s[..n], &mut total[..n]);
    let (lo, at, hi) = (&prev[..n], &prev[1..n + 1], &prev[2..n + 2]);
    let o = &mut out[1..n + 1];
    let jump = prev_min.saturating_add(p2);
    let mut path_min = u16::MAX;
    for k in 0..n {
        let v = lr(c[k], lo[k], at[k], hi[k], prev_min, jump, p1);
        o[k] = v;
        path_min = path_min.min(v);
        total[k] = s[k].saturating_add(v);
    }
    (path_min, first_min(&total[..m]))
}

/// The least value of `s` and its first index, by lanes: lane `l` keeps the least of `s[l],
/// s[l + LANES], ...` and the index where it first appeared (a strict `<`: compare, minimum and
/// blend, no branch), the lanes are reduced to the least value and, among the lanes that hold it,
/// the least index; the tail is scanned one at a time.
#[inline(always)]
fn first_min(s: &[u16]) -> Minimum {
    let chunks = s.chunks_exact(LANES);
    let tail = chunks.remainder();
    let mut val = [u16::MAX; LANES];
    let mut idx = [0u16; LANES];
    let mut at: [u16; LANES] = std::array::from_fn(|l| l as u16);
    for chunk in chunks {
        let chunk: &[u16; LANES] = chunk.try_into().expect("a whole chunk");
        for l in 0..LANES {
            let better = chunk[l] < val[l];
            val[l] = val[l].min(chunk[l]);
            idx[l] = if better { at[l] } else { idx[l] };
            at[l] += LANES as u16;
        }
    }
    // The least value and, among the lanes that hold it, the least index: the least of the keys
    // `value << 16 | index`, a vector reduction (a lane-by-lane scan with a branch or a select was
    // 7 % of the whole matching time, perf on aloe at 128 disparities). Plain loops: an
    // iterator's closures here would not be inlined into the AVX builds.
    let mut key = [0u32; LANES];
    for l in 0..LANES {
        key[l] = (val[l] as u32) << 16 | idx[l] as u32;
    }
    let mut least = u32::MAX;
    for &k in &key {
        least = least.min(k);
    }
    let mut best = Minimum {
        cost: (least >> 16) as u16,
        d: (least & 0xffff) as usize,
    };
    let from = s.len() - tail.len();
    for (k, &v) in tail.iter().enumerate() {
        if v < best.cost {
            best = Minimum {
                cost: v,
                d: from + k,
            };
        }
    }
    if best.d >= s.len() {
        best.d = 0;
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Eq. 13 written out for one path along a row, to check the fused passes against.
    fn reference_row(c: &[u16], d: usize, p1: u16, p2: u16, rev: bool) -> Vec<u16> {
        let w = c.len() / d;
        let mut out = vec![0u16; w * d];
        let xs: Vec<usize> = if rev {
            (0..w).rev().collect()
        } else {
            (0..w).collect()
        };
        let mut prev: Option<Vec<u16>> = None;
        for x in xs {
            let cur: Vec<u16> = match &prev {
                None => c[x * d..][..d].to_vec(),
                Some(p) => {
                    let m = *p.iter().min().unwrap();
                    (0..d)
                        .map(|k| {
                            let mut v = p[k].min(m + p2);
                            if k > 0 {
                                v = v.min(p[k - 1] + p1);
                            }
                            if k + 1 < d {
                                v = v.min(p[k + 1] + p1);
                            }
                            c[x * d + k] + v - m
                        })
                        .collect()
                }
            };
            out[x * d..][..d].copy_from_slice(&cur);
            prev = Some(cur);
        }
        out
    }

    /// The forward pass over a row of block costs `c`, given as a step from a row of zeros.
    fn forward(paths: &mut Paths, c: &[u16]) {
        let (mut sum, zero) = (vec![0; c.len()], vec![0; c.len()]);
        paths.forward(Step {
            sum: &mut sum,
            add: c,
            sub: &zero,
        });
        assert_eq!(sum, c, "the step applied");
    }

    #[test]
    fn one_row_sums_the_row_paths_and_a_fresh_downward_path() {
        let (w, d, p1, p2) = (12, 7, 5, 40);
        let c: Vec<u16> = (0..w * d).map(|i| ((i * 7919) % 97) as u16).collect();
        let mut paths = Paths::new(w, d, p1, p2);
        forward(&mut paths, &c);
        let mut seen = vec![0u16; w * d];
        paths.start_backward();
        for x in (0..w).rev() {
            let (s, m) = paths.backward(x, &c[x * d..][..d], d);
            assert_eq!(m.cost, *s.iter().min().unwrap());
            assert_eq!(m.d, s.iter().position(|&v| v == m.cost).unwrap());
            seen[x * d..][..d].copy_from_slice(s);
        }
        let ltr = reference_row(&c, d, p1, p2, false);
        let rtl = reference_row(&c, d, p1, p2, true);
        for i in 0..w * d {
            // On the first row the downward path has no predecessor: it is C.
            assert_eq!(seen[i], ltr[i] + rtl[i] + c[i], "at {i}");
        }
    }

    #[test]
    fn the_downward_path_follows_eq_13_down_a_column() {
        let (w, d, p1, p2) = (3, 5, 3, 20);
        let rows: Vec<Vec<u16>> = (0..4)
            .map(|y| {
                (0..w * d)
                    .map(|i| ((i * 31 + y * 17) % 23) as u16)
                    .collect()
            })
            .collect();
        let mut paths = Paths::new(w, d, p1, p2);
        for r in &rows {
            forward(&mut paths, r);
        }
        // The straight-down path at column 1 is a one-dimensional SGM over the column's costs.
        let column: Vec<u16> = rows.iter().flat_map(|r| r[d..2 * d].to_vec()).collect();
        let want = reference_row(&column, d, p1, p2, false);
        let dp = d + 2;
        // The row written last is the "previous" row now.
        assert_eq!(&paths.down[0][dp + 1..][..d], &want[3 * d..]);
    }

    #[test]
    fn the_first_minimum_is_found_across_lanes_and_the_tail() {
        let mut s = vec![9u16; 2 * LANES + 5];
        s[LANES + 3] = 2;
        assert_eq!(
            first_min(&s),
            Minimum {
                cost: 2,
                d: LANES + 3
            }
        );
        s[LANES + 2] = 2;
        s[3] = 2;
        assert_eq!(first_min(&s), Minimum { cost: 2, d: 3 });
        s[2 * LANES + 4] = 1;
        assert_eq!(
            first_min(&s),
            Minimum {
                cost: 1,
                d: 2 * LANES + 4
            }
        );
        assert_eq!(first_min(&s[..3]), Minimum { cost: 9, d: 0 });
        assert_eq!(first_min(&[u16::MAX; LANES]).d, 0);
    }
}
