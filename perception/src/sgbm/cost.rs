//! The matching cost `C(x, y, d)`: Birchfield-Tomasi on a Sobel-prefiltered image and on the
//! intensities, summed over a square block, as OpenCV's `StereoSGBM` computes it.
//!
//! BT (S. Birchfield and C. Tomasi, "A Pixel Dissimilarity Measure That Is Insensitive to Image
//! Sampling", TPAMI 20(4), 1998) compares a pixel with the linearly interpolated half-pixel
//! neighbourhood of the other image's pixel, `min(max(0, u - v_max, v_min - u), max(0, v - u_max,
//! u_min - v))`, so that a sub-pixel shift costs nothing. OpenCV applies it to the horizontal Sobel
//! response clipped to `[-cap, cap]` (robust to gain and offset between the cameras) and adds the
//! intensities' BT divided by 4 (`calcPixelCostBT`'s `diff_scale`); so do we, per channel.
//!
//! Layout: each right-image plane is stored with its rows reversed, so that for a left pixel `x` the
//! right pixels `x - d`, `d = 0, 1, ...` are consecutive bytes, and every cost row is `x`-major with
//! `d` innermost: the inner loops run over contiguous u8/u16 lanes and vectorise.

use super::Planes;
use rayon::prelude::*;

/// The intensities' BT cost is divided by 4 (OpenCV's `diff_scale`); the Sobel planes' is not.
const INTENSITY_SHIFT: u32 = 2;

/// The matching planes of one image: for each channel its clipped Sobel-x response and its
/// intensity, each with the BT half-pixel minimum and maximum.
pub struct MatchPlanes {
    width: usize,
    height: usize,
    /// Bytes per stored row: the width, plus the disparity range for a reversed (right) image.
    stride: usize,
    /// Per plane, the channels' Sobel planes first, then their intensities: (value, min, max),
    /// `stride * height` bytes each.
    planes: Vec<[Vec<u8>; 3]>,
    /// The largest per-pixel cost, summed over planes: the cost of a disparity whose right pixel
    /// falls outside the image.
    max_cost: u16,
}

impl MatchPlanes {
    /// `pad == 0`: a left image, rows as they are. `pad == D`: a right image, rows reversed and
    /// padded by `D` bytes.
    pub fn new(img: &Planes, cap: u8, pad: usize) -> Self {
        let (w, h) = (img.width(), img.height());
        let stride = w + pad;
        // The Sobel planes of every channel, then the intensities.
        let cn = img.channels();
        let planes = (0..2 * cn)
            .into_par_iter()
            .map(|p| {
                if p < cn {
                    bt_planes(img.plane(p), Some(cap), w, h, stride, pad)
                } else {
                    bt_planes(img.plane(p - cn), None, w, h, stride, pad)
                }
            })
            .collect();
        let n = img.channels() as u16;
        let max_cost = (n * 2 * cap as u16).min(255) + (n * (255 >> 2)).min(255);
        Self {
            width: w,
            height: h,
            stride,
            planes,
            max_cost,
        }
    }

    pub fn max_cost(&self) -> u16 {
        self.max_cost
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }
}

/// OpenCV's `prefilterXSobel`: `(I(x+1) - I(x-1)) * 2 + the same on the rows above and below`,
/// clipped to `[-cap, cap]` and offset by `cap`; the first and last columns are `cap` (zero response),
/// the first and last rows use themselves as their missing neighbour.
/// Row `y` of it into `row` (`w` bytes): one row at a time, so that no whole Sobel image is
/// allocated, filled and read back (a fill of 12 such images a pair was most of the time the
/// matcher spent in `memset`).
fn sobel_x_row(src: &[u8], w: usize, h: usize, y: usize, cap: u8, row: &mut [u8]) {
    let up = &src[y.saturating_sub(1) * w..][..w];
    let mid = &src[y * w..][..w];
    let down = &src[(y + 1).min(h - 1) * w..][..w];
    row[0] = cap;
    row[w - 1] = cap;
    let cap = cap as i32;
    for x in 1..w.saturating_sub(1) {
        let g = (mid[x + 1] as i32 - mid[x - 1] as i32) * 2 + up[x + 1] as i32 - up[x - 1] as i32
            + down[x + 1] as i32
            - down[x - 1] as i32;
        row[x] = (g.clamp(-cap, cap) + cap) as u8;
    }
}

/// The value and its BT half-pixel min and max (`(v + neighbour) / 2` on either side), row by row,
/// of the image `src` or, with `sobel = Some(cap)`, of its clipped Sobel response
/// ([`sobel_x_row`]); with `pad > 0` each row is stored reversed in a row of `stride` bytes.
fn bt_planes(
    src: &[u8],
    sobel: Option<u8>,
    w: usize,
    h: usize,
    stride: usize,
    pad: usize,
) -> [Vec<u8>; 3] {
    let mut val = vec![0u8; stride * h];
    let mut lo = vec![0u8; stride * h];
    let mut hi = vec![0u8; stride * h];
    let (mut row_lo, mut row_hi) = (vec![0u8; w], vec![0u8; w]);
    let mut filtered = vec![0u8; if sobel.is_some() { w } else { 0 }];
    let half = |a: u8, b: u8| ((a as u16 + b as u16) / 2) as u8;
    for y in 0..h {
        let row = match sobel {
            Some(cap) => {
                sobel_x_row(src, w, h, y, cap, &mut filtered);
                &filtered[..]
            }
            None => &src[y * w..][..w],
        };
        // The ends have one neighbour; the inside is a vectorisable loop over windows.
        for (x, nx) in [(0, 1.min(w - 1)), (w - 1, w.saturating_sub(2))] {
            let (v, n) = (row[x], half(row[x], row[nx]));
            (row_lo[x], row_hi[x]) = (v.min(n), v.max(n));
        }
        for ((win, l), hh) in row.windows(3).zip(&mut row_lo[1..]).zip(&mut row_hi[1..]) {
            let (a, b) = (half(win[1], win[0]), half(win[1], win[2]));
            *l = win[1].min(a).min(b);
            *hh = win[1].max(a).max(b);
        }
        let at = y * stride;
        for (dst, plane) in [
            (&mut val, row),
            (&mut lo, &row_lo[..]),
            (&mut hi, &row_hi[..]),
        ] {
            let dst = &mut dst[at..at + w];
            if pad > 0 {
                for (o, &i) in dst.iter_mut().zip(plane.iter().rev()) {
                    *o = i;
                }
            } else {
                dst.copy_from_slice(plane);
            }
        }
    }
    [val, lo, hi]
}

/// The rows of the matching planes a cost row reads: row `y` of each left plane (value, BT min,
/// BT max) and where row `y` of the reversed right planes starts.
struct RowPlanes<'a> {
    left: Vec<[&'a [u8]; 3]>,
    right: &'a [[Vec<u8>; 3]],
    base: usize,
    width: usize,
    max_cost: u16,
}

impl<'a> RowPlanes<'a> {
    fn new(left: &'a MatchPlanes, right: &'a MatchPlanes, y: usize) -> Self {
        let w = left.width;
        Self {
            left: left
                .planes
                .iter()
                .map(|[v, lo, hi]| [&v[y * w..][..w], &lo[y * w..][..w], &hi[y * w..][..w]])
                .collect(),
            right: &right.planes,
            base: y * right.stride,
            width: w,
            max_cost: left.max_cost,
        }
    }

    /// The BT cost of pixel `x` for every disparity, `cost[k]`, `k < d`. Disparities whose right
    /// pixel lies left of the image get [`MatchPlanes::max_cost`].
    ///
    /// The costs are summed in u8 lanes, the Sobel planes' and the intensities' apart (each
    /// saturating at 255, which the default cap of 15 never reaches: 3 x 30 and 3 x 63), one
    /// channel group per loop, so that the inner loops run on 32 (AVX2) or 64 (AVX-512) lanes, and
    /// widened to u16 once. `scratch` holds `2 d` bytes.
    #[inline(always)]
    fn pixel(&self, x: usize, d: usize, cost: &mut [u16], scratch: &mut [u8]) {
        let cost = &mut cost[..d];
        let (sobel, intensity) = scratch[..2 * d].split_at_mut(d);
        let b = self.base + self.width - 1 - x;
        let (l, r) = (&self.left[..], self.right);
        // Written out: closures here would not be inlined into the AVX builds of the sweep.
        if l.len() == 6 {
            let sob = [
                pixel_planes(&l[0], &r[0], x, b, d),
                pixel_planes(&l[1], &r[1], x, b, d),
                pixel_planes(&l[2], &r[2], x, b, d),
            ];
            group3::<0>(sob, sobel);
            let int = [
                pixel_planes(&l[3], &r[3], x, b, d),
                pixel_planes(&l[4], &r[4], x, b, d),
                pixel_planes(&l[5], &r[5], x, b, d),
            ];
            group3::<INTENSITY_SHIFT>(int, intensity);
        } else {
            group1::<0>(pixel_planes(&l[0], &r[0], x, b, d), sobel);
            group1::<INTENSITY_SHIFT>(pixel_planes(&l[1], &r[1], x, b, d), intensity);
        }
        for ((c, &a), &b) in cost.iter_mut().zip(&*sobel).zip(&*intensity) {
            *c = a as u16 + b as u16;
        }
        if x + 1 < d {
            cost[x + 1..].fill(self.max_cost);
        }
    }
}

/// The BT cost of row `y` for every pixel and disparity: `out[x * d + k]`, `k < d`, as
/// [`RowPlanes::pixel`] gives it (the tests' reference for the block sums).
#[cfg(test)]
fn pixel_cost_row(
    left: &MatchPlanes,
    right: &MatchPlanes,
    y: usize,
    d: usize,
    out: &mut [u16],
    scratch: &mut [u8],
) {
    let row = RowPlanes::new(left, right, y);
    for (x, cost) in out[..left.width * d].chunks_exact_mut(d).enumerate() {
        row.pixel(x, d, cost, scratch);
    }
}

/// The horizontal sums of row `y`'s pixel costs, `out[x] = sum of C(x + dx), |dx| <= r` (the
/// columns beyond the borders replicated), each pixel's costs computed just before the sums need
/// them into `ring`, `2 r + 2` vectors of `d` that stay in the L1 cache: no row of pixel costs is
/// written out and read back.
#[inline(always)]
fn horizontal_sum_row(
    row: &RowPlanes,
    d: usize,
    r: usize,
    out: &mut [u16],
    ring: &mut [u16],
    scratch: &mut [u8],
) {
    let w = row.width;
    let n = 2 * r + 2;
    // Column `c`'s costs live in slot `c % n`; at step `x` the ring holds columns
    // `x - r - 1 ..= x + r`, clamped to the image. Written without closures: they would not be
    // inlined into the AVX builds of the sweep.
    for c in 0..=r.min(w - 1) {
        row.pixel(c, d, &mut ring[c % n * d..][..d], scratch);
    }
    let first = &mut out[..d];
    first.fill(0);
    for dx in -(r as isize)..=r as isize {
        let c = dx.clamp(0, w as isize - 1) as usize;
        for (o, &p) in first.iter_mut().zip(&ring[c % n * d..][..d]) {
            *o += p;
        }
    }
    // The slots of the columns added and dropped at step `x`, advanced without a division.
    let (mut add_slot, mut sub_slot) = (r.min(w - 1) % n, 0);
    for x in 1..w {
        if x + r < w {
            add_slot = if add_slot + 1 == n { 0 } else { add_slot + 1 };
            row.pixel(x + r, d, &mut ring[add_slot * d..][..d], scratch);
        }
        let (done, rest) = out.split_at_mut(x * d);
        let prev = &done[(x - 1) * d..];
        let (a, s) = (&ring[add_slot * d..][..d], &ring[sub_slot * d..][..d]);
        for (((o, &p), &a), &s) in rest[..d].iter_mut().zip(prev).zip(a).zip(s) {
            *o = p.wrapping_add(a).wrapping_sub(s);
        }
        if x > r {
            sub_slot = if sub_slot + 1 == n { 0 } else { sub_slot + 1 };
        }
    }
}

/// A left pixel (value, BT min, BT max) and the right pixels of its disparities (the same three).
type PixelPlanes<'a> = ([u8; 3], [&'a [u8]; 3]);

/// Left pixel `x` of one plane and the right pixels of its disparities, from `b` on.
#[inline(always)]
fn pixel_planes<'a>(
    l: &[&[u8]; 3],
    [rv, rlo, rhi]: &'a [Vec<u8>; 3],
    x: usize,
    b: usize,
    d: usize,
) -> PixelPlanes<'a> {
    (
        [l[0][x], l[1][x], l[2][x]],
        [&rv[b..b + d], &rlo[b..b + d], &rhi[b..b + d]],
    )
}

/// The BT dissimilarity of a left pixel and one right pixel.
#[inline(always)]
fn bt([u, u0, u1]: [u8; 3], v: u8, v0: u8, v1: u8) -> u8 {
    let c0 = u.saturating_sub(v1).max(v0.saturating_sub(u));
    let c1 = v.saturating_sub(u1).max(u0.saturating_sub(v));
    c0.min(c1)
}

/// `out[k] = BT(k) >> SHIFT` of one plane.
#[inline(always)]
fn group1<const SHIFT: u32>((u, [v, v0, v1]): PixelPlanes, out: &mut [u8]) {
    let n = out.len();
    let (v, v0, v1) = (&v[..n], &v0[..n], &v1[..n]);
    for k in 0..n {
        out[k] = bt(u, v[k], v0[k], v1[k]) >> SHIFT;
    }
}

/// `out[k] = sum of BT(k) >> SHIFT` over three planes, saturating.
#[inline(always)]
fn group3<const SHIFT: u32>([(ua, a), (ub, b), (uc, c)]: [PixelPlanes; 3], out: &mut [u8]) {
    let n = out.len();
    let (a, a0, a1) = (&a[0][..n], &a[1][..n], &a[2][..n]);
    let (b, b0, b1) = (&b[0][..n], &b[1][..n], &b[2][..n]);
    let (c, c0, c1) = (&c[0][..n], &c[1][..n], &c[2][..n]);
    for k in 0..n {
        out[k] = (bt(ua, a[k], a0[k], a1[k]) >> SHIFT)
            .saturating_add(bt(ub, b[k], b0[k], b1[k]) >> SHIFT)
            .saturating_add(bt(uc, c[k], c0[k], c1[k]) >> SHIFT);
    }
}

/// The block sum of the pixel costs, `C(x, y, d) = sum over |dx|, |dy| <= r`, with the borders
/// replicated; rows come in order and each costs one new pixel-cost row, kept in a ring of
/// horizontal sums (OpenCV's `hsumBuf`).
pub struct BlockCost<'a> {
    left: &'a MatchPlanes,
    right: &'a MatchPlanes,
    d: usize,
    r: usize,
    height: usize,
    ring: Vec<u16>,
    ring_rows: Vec<usize>,
    /// The pixel costs of the last `2 r + 2` columns, for the horizontal sums.
    pix: Vec<u16>,
    scratch: Vec<u8>,
    sum: Vec<u16>,
}

impl<'a> BlockCost<'a> {
    pub fn new(
        left: &'a MatchPlanes,
        right: &'a MatchPlanes,
        height: usize,
        d: usize,
        block: usize,
    ) -> Self {
        let r = block / 2;
        let wd = left.width * d;
        let n = 2 * r + 2;
        Self {
            left,
            right,
            d,
            r,
            height,
            ring: vec![0; n * wd],
            ring_rows: vec![usize::MAX; n],
            pix: vec![0; n * d],
            scratch: vec![0; 2 * d],
            sum: vec![0; wd],
        }
    }

    /// The slot of the ring that holds the horizontal sums of row `k`, computing them if needed.
    #[inline(always)]
    fn hsum(&mut self, k: usize) -> usize {
        let slot = k % self.ring_rows.len();
        if self.ring_rows[slot] != k {
            let wd = self.sum.len();
            horizontal_sum_row(
                &RowPlanes::new(self.left, self.right, k),
                self.d,
                self.r,
                &mut self.ring[slot * wd..][..wd],
                &mut self.pix,
                &mut self.scratch,
            );
            self.ring_rows[slot] = k;
        }
        slot
    }

    fn row_of(&self, k: isize) -> usize {
        k.clamp(0, self.height as isize - 1) as usize
    }

    /// Starts before row `y`: the sum over rows `y - r - 1 ..= y + r - 1` (clamped to the image,
    /// as every row is), which [`BlockCost::step`] to row `y` turns into row `y`'s.
    #[inline(always)]
    pub fn start(&mut self, y: usize) {
        self.sum.fill(0);
        let wd = self.sum.len();
        for k in y as isize - self.r as isize - 1..=(y + self.r) as isize - 1 {
            let slot = self.hsum(self.row_of(k));
            let add = &self.ring[slot * wd..][..wd];
            for (s, &a) in self.sum.iter_mut().zip(add) {
                *s = s.wrapping_add(a);
            }
        }
    }

    /// The step from row `y - 1` to row `y`: the running sum and the horizontal sums of the row
    /// that enters the block and of the row that leaves it, for the caller to apply
    /// ([`Step::apply`]) in its own pass over the row, so that the sum is not a pass of its own.
    #[inline(always)]
    pub fn step(&mut self, y: usize) -> Step<'_> {
        let wd = self.sum.len();
        let new = self.hsum(self.row_of((y + self.r) as isize));
        let old = self.hsum(self.row_of(y as isize - self.r as isize - 1));
        Step {
            sum: &mut self.sum,
            add: &self.ring[new * wd..][..wd],
            sub: &self.ring[old * wd..][..wd],
        }
    }

    /// `C(x, y, d)` of the current row, `[x * d + k]`.
    pub fn row(&self) -> &[u16] {
        &self.sum
    }
}

/// The block sums' step to the next row: `C(x, y, d) = sum + add - sub`, element by element
/// (wrapping: the sum itself never exceeds u16).
pub struct Step<'a> {
    pub sum: &'a mut [u16],
    pub add: &'a [u16],
    pub sub: &'a [u16],
}

impl Step<'_> {
    /// Applies the step in a pass of its own.
    #[cfg(test)]
    pub fn apply(self) {
        for ((s, &a), &b) in self.sum.iter_mut().zip(self.add).zip(self.sub) {
            *s = s.wrapping_add(a).wrapping_sub(b);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::GrayImage;

    fn planes(w: u32, h: u32, f: impl Fn(u32, u32) -> u8) -> Planes {
        Planes::from_gray(&GrayImage::from_fn(w, h, |x, y| image::Luma([f(x, y)])))
    }

    #[test]
    fn bt_cost_is_zero_at_the_true_shift_and_max_outside() {
        let tex = |x: u32, y: u32| ((x * 37 + y * 11) % 97 * 2) as u8;
        let l = planes(40, 6, tex);
        let r = planes(40, 6, |x, y| tex(x + 3, y));
        let (lm, rm) = (MatchPlanes::new(&l, 15, 0), MatchPlanes::new(&r, 15, 8));
        let mut out = vec![0; 40 * 8];
        pixel_cost_row(&lm, &rm, 3, 8, &mut out, &mut [0; 16]);
        for x in 4..38 {
            assert_eq!(out[x * 8 + 3], 0, "x {x}");
        }
        assert_eq!(out[2 * 8 + 3], lm.max_cost());
    }

    #[test]
    fn block_sum_matches_a_direct_sum() {
        let tex = |x: u32, y: u32| ((x * 7919 + y * 104729) % 251) as u8;
        let (w, h, d, b) = (30usize, 9usize, 4usize, 5usize);
        let l = planes(w as u32, h as u32, tex);
        let r = planes(w as u32, h as u32, |x, y| tex(x + 1, y));
        let (lm, rm) = (MatchPlanes::new(&l, 15, 0), MatchPlanes::new(&r, 15, d));
        let rows: Vec<Vec<u16>> = (0..h)
            .map(|y| {
                let mut out = vec![0; w * d];
                pixel_cost_row(&lm, &rm, y, d, &mut out, &mut [0; 8]);
                out
            })
            .collect();
        let mut block = BlockCost::new(&lm, &rm, h, d, b);
        block.start(2);
        for y in 2..h {
            block.step(y).apply();
            for x in 0..w {
                for k in 0..d {
                    let mut s = 0u16;
                    for dy in -2isize..=2 {
                        for dx in -2isize..=2 {
                            let yy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                            let xx = (x as isize + dx).clamp(0, w as isize - 1) as usize;
                            s += rows[yy][xx * d + k];
                        }
                    }
                    assert_eq!(block.row()[x * d + k], s, "x {x} y {y} d {k}");
                }
            }
        }
    }
}
