//! The left-right consistency check of OpenCV's `StereoSGBM` (`disp12MaxDiff`), from the same cost
//! volume: the right image's disparity at `xr` is the winner of the left pixel that matched `xr` with
//! the lowest cost; a left pixel whose right pixel disagrees by more than `max_diff` (at both the
//! floor and the ceiling of its sub-pixel disparity) is invalidated. Hirschmüller 2008 §3.4 does the
//! check with a second matching from the right; this one is nearly free.

use super::disparity::{INVALID, SCALE};

/// The right image's winners along one row.
pub struct RightWinners {
    cost: Vec<u16>,
    disp: Vec<i16>,
}

impl RightWinners {
    pub fn new(width: usize) -> Self {
        Self {
            cost: vec![u16::MAX; width],
            disp: vec![-1; width],
        }
    }

    /// Forgets the previous row.
    pub fn reset(&mut self) {
        self.cost.fill(u16::MAX);
        self.disp.fill(-1);
    }

    /// Left pixel `x` picked integer disparity `d` at cost `cost`.
    #[inline(always)]
    pub fn offer(&mut self, x: usize, d: usize, cost: u16) {
        let xr = x - d;
        if self.cost[xr] > cost {
            self.cost[xr] = cost;
            self.disp[xr] = d as i16;
        }
    }

    /// Invalidates the pixels of `row` (fixed-point disparities) that the right image disagrees with.
    ///
    /// Only the pixels `x` in `xs` are checked: the others are left as they are.
    pub fn check(&self, row: &mut [i16], max_diff: u16, xs: std::ops::Range<usize>) {
        let shift = SCALE.trailing_zeros();
        let agrees = |xr: isize, d: i32| {
            xr < 0
                || xr as usize >= self.disp.len()
                || self.disp[xr as usize] < 0
                || (self.disp[xr as usize] as i32 - d).abs() <= max_diff as i32
        };
        for (x, v) in row.iter_mut().enumerate().take(xs.end).skip(xs.start) {
            if *v < 0 {
                continue;
            }
            let floor = (*v as i32) >> shift;
            let ceil = (*v as i32 + SCALE as i32 - 1) >> shift;
            if !agrees(x as isize - floor as isize, floor)
                && !agrees(x as isize - ceil as isize, ceil)
            {
                *v = INVALID;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_consistent_and_drops_contradicted_pixels() {
        let mut rw = RightWinners::new(20);
        // Left pixels 10 and 12 both claim right pixel 5; 12 is cheaper and wins it.
        rw.offer(10, 5, 300);
        rw.offer(12, 7, 200);
        rw.offer(15, 4, 100);
        let mut row = vec![INVALID; 20];
        row[10] = 5 * 16;
        row[12] = 7 * 16;
        row[15] = 4 * 16 + 8;
        let mut outside = row.clone();
        rw.check(&mut outside, 1, 11..20);
        assert_eq!(
            outside[10],
            5 * 16,
            "left of the checked columns: untouched"
        );
        rw.check(&mut row, 1, 0..20);
        assert_eq!(
            row[10], INVALID,
            "right pixel 5 says 7, left pixel 10 says 5"
        );
        assert_eq!(row[12], 7 * 16);
        assert_eq!(row[15], 4 * 16 + 8);
        rw.reset();
        let mut row2 = vec![5 * 16; 20];
        rw.check(&mut row2, 1, 0..20);
        assert!(
            row2[5..].iter().all(|&v| v == 5 * 16),
            "no right winners: nothing to contradict"
        );
    }
}
