//! The path costs of semi-global matching (Hirschmüller 2008, eq. 13), along five paths.
//!
//! `L_r(p, d) = C(p, d) + min(L_r(p - r, d), L_r(p - r, d ± 1) + P1, min_k L_r(p - r, k) + P2)
//! - min_k L_r(p - r, k)`: a step of one disparity between neighbours costs P1, a larger one P2, and
//! subtracting the previous minimum keeps the values bounded (`L_r <= C + P2`), so u16 lanes hold
//! them. Four paths arrive from the left and from the row above (straight down and both diagonals)
//! and are computed in one left-to-right pass ([`Paths::forward`]); the fifth arrives from the right
//! ([`Paths::backward`], a pixel at a time for the winner to be picked at once). Two rows of state
//! per downward path are kept, as OpenCV's `MODE_SGBM` does with its five directions. Pixels with no
//! predecessor (first row of a sweep, image borders) start from `L_r = C`.
//!
//! Every per-pixel vector is `D + 2` entries long: disparity `k` at index `k + 1`, with padding at
//! both ends that never wins a minimum, so `d - 1` and `d + 1` are plain offset slices.

/// The padding of the `d = -1` and `d = D` entries.
const PAD: u16 = u16::MAX / 2;

/// The path state of one sweep over rows `width` pixels wide with `d` disparities.
///
/// Each downward path keeps the previous row and the current one, `width + 2` vectors each: pixel
/// `x` at slot `x + 1`, and the slots `0` and `width + 1` hold the "outside the image" state.
pub struct Paths {
    d: usize,
    p1: u16,
    p2: u16,
    /// Straight down, from (x, y - 1).
    t: [Vec<u16>; 2],
    t_min: [Vec<u16>; 2],
    /// From (x - 1, y - 1).
    tl: [Vec<u16>; 2],
    tl_min: [Vec<u16>; 2],
    /// From (x + 1, y - 1).
    tr: [Vec<u16>; 2],
    tr_min: [Vec<u16>; 2],
    /// Along the row (left to right, then right to left): the previous pixel's vector.
    along: Vec<u16>,
    along_next: Vec<u16>,
    along_min: u16,
    /// `S(x, d)`, the sum over paths, `[x * d + k]`.
    sum: Vec<u16>,
}

/// A vector of the state "no predecessor": zero costs, padded.
fn outside(v: &mut [u16]) {
    v.fill(0);
    v[0] = PAD;
    v[v.len() - 1] = PAD;
}

impl Paths {
    pub fn new(width: usize, d: usize, p1: u16, p2: u16) -> Self {
        let dp = d + 2;
        let fresh = |n: usize| {
            let mut v = vec![0; n * dp];
            v.chunks_exact_mut(dp).for_each(outside);
            v
        };
        let row = || [fresh(width + 2), fresh(width + 2)];
        let mins = || [vec![0; width + 2], vec![0; width + 2]];
        Self {
            d,
            p1,
            p2: p2.max(p1.saturating_add(1)),
            t: row(),
            t_min: mins(),
            tl: row(),
            tl_min: mins(),
            tr: row(),
            tr_min: mins(),
            along: fresh(1),
            along_next: fresh(1),
            along_min: 0,
            sum: vec![0; width * d],
        }
    }

    /// The left-to-right pass over one row of block costs `c` (`[x * d + k]`): updates the three
    /// downward paths and sets `S` to the sum of the four forward paths.
    #[inline(always)]
    pub fn forward(&mut self, c: &[u16]) {
        let (d, dp) = (self.d, self.d + 2);
        let (p1, p2) = (self.p1, self.p2);
        outside(&mut self.along);
        let mut along_min = 0u16;
        let [t_old, t_new] = &mut self.t;
        let [tl_old, tl_new] = &mut self.tl;
        let [tr_old, tr_new] = &mut self.tr;
        let [tm_old, tm_new] = &mut self.t_min;
        let [tlm_old, tlm_new] = &mut self.tl_min;
        let [trm_old, trm_new] = &mut self.tr_min;
        // Pixel x reads slots x (TL), x + 1 (T), x + 2 (TR) of the old row and writes slot x + 1.
        let old = tl_old
            .chunks_exact(dp)
            .zip(t_old.chunks_exact(dp).skip(1))
            .zip(tr_old.chunks_exact(dp).skip(2));
        let old_min = tlm_old.iter().zip(&tm_old[1..]).zip(&trm_old[2..]);
        let new = tl_new
            .chunks_exact_mut(dp)
            .skip(1)
            .zip(t_new.chunks_exact_mut(dp).skip(1))
            .zip(tr_new.chunks_exact_mut(dp).skip(1));
        let new_min = tlm_new[1..]
            .iter_mut()
            .zip(&mut tm_new[1..])
            .zip(&mut trm_new[1..]);
        for (
            (((cx, sx), ((tl, t), tr)), ((ntl, nt), ntr)),
            (((&mtl, &mt), &mtr), ((wtl, wt), wtr)),
        ) in c
            .chunks_exact(d)
            .zip(self.sum.chunks_exact_mut(d))
            .zip(old)
            .zip(new)
            .zip(old_min.zip(new_min))
        {
            let new = forward_step(
                cx,
                [&self.along, tl, t, tr],
                [along_min, mtl, mt, mtr],
                p1,
                p2,
                [&mut self.along_next, ntl, nt, ntr],
                sx,
            );
            std::mem::swap(&mut self.along, &mut self.along_next);
            along_min = new[0];
            *wtl = new[1];
            *wt = new[2];
            *wtr = new[3];
        }
        for pair in [
            &mut self.t,
            &mut self.tl,
            &mut self.tr,
            &mut self.t_min,
            &mut self.tl_min,
            &mut self.tr_min,
        ] {
            pair.swap(0, 1);
        }
    }

    /// Starts the right-to-left pass over the row [`Paths::forward`] went over.
    pub fn start_backward(&mut self) {
        outside(&mut self.along);
        self.along_min = 0;
    }

    /// The right-to-left step at column `x` (from the last column to the first), `c` its block
    /// costs: adds the fifth path to `S(x, .)` and returns `S(x, .)` with its minimum.
    #[inline(always)]
    pub fn backward(&mut self, x: usize, c: &[u16]) -> (&[u16], u16) {
        let d = self.d;
        let sx = &mut self.sum[x * d..][..d];
        let (m, s_min) = backward_step(
            c,
            &self.along,
            self.along_min,
            self.p1,
            self.p2,
            &mut self.along_next,
            sx,
        );
        std::mem::swap(&mut self.along, &mut self.along_next);
        self.along_min = m;
        (&self.sum[x * d..][..d], s_min)
    }
}

/// Eq. 13 for one disparity.
#[inline(always)]
fn lr(c: u16, below: u16, at: u16, above: u16, prev_min: u16, jump: u16, p1: u16) -> u16 {
    let v = at.min(below.min(above).saturating_add(p1)).min(jump);
    c.saturating_add(v - prev_min)
}

/// Four paths at one pixel: `prev[i]` and `prev_min[i]` are path i's predecessor, `out[i]` its new
/// vector; `s = sum of the four`. Returns the four new minima.
#[inline(always)]
fn forward_step(
    c: &[u16],
    prev: [&[u16]; 4],
    prev_min: [u16; 4],
    p1: u16,
    p2: u16,
    out: [&mut [u16]; 4],
    s: &mut [u16],
) -> [u16; 4] {
    let n = c.len();
    let s = &mut s[..n];
    let [a, b, e, f] = prev;
    let (a_lo, a_at, a_hi) = (&a[..n], &a[1..n + 1], &a[2..n + 2]);
    let (b_lo, b_at, b_hi) = (&b[..n], &b[1..n + 1], &b[2..n + 2]);
    let (e_lo, e_at, e_hi) = (&e[..n], &e[1..n + 1], &e[2..n + 2]);
    let (f_lo, f_at, f_hi) = (&f[..n], &f[1..n + 1], &f[2..n + 2]);
    let [oa, ob, oe, of] = out;
    let (oa, ob, oe, of) = (
        &mut oa[1..n + 1],
        &mut ob[1..n + 1],
        &mut oe[1..n + 1],
        &mut of[1..n + 1],
    );
    let [ma, mb, me, mf] = prev_min;
    let (ja, jb, je, jf) = (
        ma.saturating_add(p2),
        mb.saturating_add(p2),
        me.saturating_add(p2),
        mf.saturating_add(p2),
    );
    let (mut na, mut nb, mut ne, mut nf) = (u16::MAX, u16::MAX, u16::MAX, u16::MAX);
    for k in 0..n {
        let ck = c[k];
        let va = lr(ck, a_lo[k], a_at[k], a_hi[k], ma, ja, p1);
        let vb = lr(ck, b_lo[k], b_at[k], b_hi[k], mb, jb, p1);
        let ve = lr(ck, e_lo[k], e_at[k], e_hi[k], me, je, p1);
        let vf = lr(ck, f_lo[k], f_at[k], f_hi[k], mf, jf, p1);
        oa[k] = va;
        ob[k] = vb;
        oe[k] = ve;
        of[k] = vf;
        na = na.min(va);
        nb = nb.min(vb);
        ne = ne.min(ve);
        nf = nf.min(vf);
        s[k] = va.saturating_add(vb).saturating_add(ve).saturating_add(vf);
    }
    [na, nb, ne, nf]
}

/// One path at one pixel, added to `s`; returns the path's new minimum and the minimum of `s`.
#[inline(always)]
fn backward_step(
    c: &[u16],
    prev: &[u16],
    prev_min: u16,
    p1: u16,
    p2: u16,
    out: &mut [u16],
    s: &mut [u16],
) -> (u16, u16) {
    let n = c.len();
    let s = &mut s[..n];
    let (lo, at, hi) = (&prev[..n], &prev[1..n + 1], &prev[2..n + 2]);
    let o = &mut out[1..n + 1];
    let jump = prev_min.saturating_add(p2);
    let (mut m, mut sm) = (u16::MAX, u16::MAX);
    for k in 0..n {
        let v = lr(c[k], lo[k], at[k], hi[k], prev_min, jump, p1);
        o[k] = v;
        m = m.min(v);
        let t = s[k].saturating_add(v);
        s[k] = t;
        sm = sm.min(t);
    }
    (m, sm)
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

    #[test]
    fn one_row_sums_the_row_paths_and_three_fresh_downward_paths() {
        let (w, d, p1, p2) = (12, 7, 5, 40);
        let c: Vec<u16> = (0..w * d).map(|i| ((i * 7919) % 97) as u16).collect();
        let mut paths = Paths::new(w, d, p1, p2);
        paths.forward(&c);
        let mut seen = vec![0u16; w * d];
        paths.start_backward();
        for x in (0..w).rev() {
            let (s, m) = paths.backward(x, &c[x * d..][..d]);
            assert_eq!(m, *s.iter().min().unwrap());
            seen[x * d..][..d].copy_from_slice(s);
        }
        let ltr = reference_row(&c, d, p1, p2, false);
        let rtl = reference_row(&c, d, p1, p2, true);
        for i in 0..w * d {
            // On the first row the three downward paths have no predecessor: each is C.
            assert_eq!(seen[i], ltr[i] + rtl[i] + 3 * c[i], "at {i}");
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
            paths.forward(r);
        }
        // The straight-down path at column 1 is a one-dimensional SGM over the column's costs.
        let column: Vec<u16> = rows.iter().flat_map(|r| r[d..2 * d].to_vec()).collect();
        let want = reference_row(&column, d, p1, p2, false);
        let dp = d + 2;
        // Column 1 sits at slot 2 of the last row written, now the "previous" row.
        assert_eq!(&paths.t[0][2 * dp + 1..][..d], &want[3 * d..]);
    }
}
