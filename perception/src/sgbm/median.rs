//! The 3x3 median that OpenCV's `StereoSGBM::compute` applies to every map before `filterSpeckles`
//! (`medianBlur(disp, disp, 3)`, borders replicated): a pixel that the uniqueness or left-right
//! check dropped among valid neighbours of one surface gets their median back, and a lone outlier
//! among them is replaced. Invalid pixels are negative, below every disparity, so a pixel stays
//! invalid where five or more of its nine are.

use rayon::prelude::*;

/// Sorts the pair so that `a <= b`.
#[inline(always)]
fn order(a: &mut i16, b: &mut i16) {
    let (lo, hi) = ((*a).min(*b), (*a).max(*b));
    (*a, *b) = (lo, hi);
}

/// The median of nine by Paeth's 19-exchange network (A. W. Paeth, "Median finding on a 3x3 grid",
/// Graphics Gems, 1990), branch-free so that a row of pixels vectorises.
#[inline(always)]
fn median9(mut p: [i16; 9]) -> i16 {
    for (a, b) in [
        (1, 2),
        (4, 5),
        (7, 8),
        (0, 1),
        (3, 4),
        (6, 7),
        (1, 2),
        (4, 5),
        (7, 8),
        (0, 3),
        (5, 8),
        (4, 7),
        (3, 6),
        (1, 4),
        (2, 5),
        (4, 7),
        (4, 2),
        (6, 4),
        (4, 2),
    ] {
        let (mut x, mut y) = (p[a], p[b]);
        order(&mut x, &mut y);
        (p[a], p[b]) = (x, y);
    }
    p[4]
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
