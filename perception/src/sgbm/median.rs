//! The 3x3 median that OpenCV's `StereoSGBM::compute` applies to every map before `filterSpeckles`
//! (`medianBlur(disp, disp, 3)`, borders replicated): a pixel that the uniqueness or left-right
//! check dropped among valid neighbours of one surface gets their median back, and a lone outlier
//! among them is replaced. Invalid pixels are negative, below every disparity, so a pixel stays
//! invalid where five or more of its nine are.

use rayon::prelude::*;

/// The median of nine by Paeth's 19-exchange network (A. W. Paeth, "Median finding on a 3x3 grid",
/// Graphics Gems, 1990): minima and maxima only, written out so that a row of pixels vectorises (the
/// compiler drops the halves of exchanges whose result is not used).
#[inline(always)]
#[allow(unused_variables)]
fn median9([p0, p1, p2, p3, p4, p5, p6, p7, p8]: [i16; 9]) -> i16 {
    let s = |a: i16, b: i16| (a.min(b), a.max(b));
    let (p1, p2) = s(p1, p2);
    let (p4, p5) = s(p4, p5);
    let (p7, p8) = s(p7, p8);
    let (p0, p1) = s(p0, p1);
    let (p3, p4) = s(p3, p4);
    let (p6, p7) = s(p6, p7);
    let (p1, p2) = s(p1, p2);
    let (p4, p5) = s(p4, p5);
    let (p7, p8) = s(p7, p8);
    let (p0, p3) = s(p0, p3);
    let (p5, p8) = s(p5, p8);
    let (p4, p7) = s(p4, p7);
    let (p3, p6) = s(p3, p6);
    let (p1, p4) = s(p1, p4);
    let (p2, p5) = s(p2, p5);
    let (p4, p7) = s(p4, p7);
    let (p4, p2) = s(p4, p2);
    let (p6, p4) = s(p6, p4);
    let (p4, p2) = s(p4, p2);
    p4
}

/// The left, centre and right neighbours of the `n` inner pixels of a row.
fn columns(row: &[i16], n: usize) -> [&[i16]; 3] {
    [&row[..n], &row[1..n + 1], &row[2..n + 2]]
}

/// The 3x3 median of the fixed-point map `data` (`w` x `h`), the borders replicated.
pub fn filter(data: &[i16], w: usize, h: usize) -> Vec<i16> {
    let mut out = vec![0i16; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let up = &data[y.saturating_sub(1) * w..][..w];
        let mid = &data[y * w..][..w];
        let down = &data[(y + 1).min(h - 1) * w..][..w];
        let at = |x: usize| {
            let (l, r) = (x.saturating_sub(1), (x + 1).min(w - 1));
            median9([
                up[l], up[x], up[r], mid[l], mid[x], mid[r], down[l], down[x], down[r],
            ])
        };
        row[0] = at(0);
        if w > 1 {
            row[w - 1] = at(w - 1);
        }
        if w > 2 {
            let inner = &mut row[1..w - 1];
            let n = inner.len();
            let ([u0, u1, u2], [m0, m1, m2], [d0, d1, d2]) =
                (columns(up, n), columns(mid, n), columns(down, n));
            for (x, o) in inner.iter_mut().enumerate() {
                *o = median9([
                    u0[x], u1[x], u2[x], m0[x], m1[x], m2[x], d0[x], d1[x], d2[x],
                ]);
            }
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_network_finds_the_median_of_nine() {
        // Pseudo-random nines (an LCG), many with ties, against a sort.
        let mut state = 12345u32;
        for _ in 0..100_000 {
            let p: [i16; 9] = std::array::from_fn(|_| {
                state = state.wrapping_mul(1664525).wrapping_add(1013904223);
                ((state >> 16) % 23) as i16 - 3
            });
            let mut sorted = p;
            sorted.sort();
            assert_eq!(median9(p), sorted[4], "{p:?}");
        }
    }

    #[test]
    fn is_the_median_of_every_window() {
        let (w, h) = (7, 5);
        let data: Vec<i16> = (0..w * h).map(|i| ((i * 7919) % 41) as i16 - 8).collect();
        let out = filter(&data, w, h);
        for y in 0..h {
            for x in 0..w {
                let mut win = Vec::new();
                for dy in -1isize..=1 {
                    for dx in -1isize..=1 {
                        let yy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                        let xx = (x as isize + dx).clamp(0, w as isize - 1) as usize;
                        win.push(data[yy * w + xx]);
                    }
                }
                win.sort();
                assert_eq!(out[y * w + x], win[4], "at {x}, {y}");
            }
        }
    }
}
