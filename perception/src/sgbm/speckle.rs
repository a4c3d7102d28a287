//! OpenCV's `filterSpeckles`: a small connected blob of disparities, where 4-neighbours differ by at
//! most `max_diff`, is an island of mismatches (a speckle) rather than a surface, and is invalidated.

use super::disparity::INVALID;

/// Invalidates every blob of at most `max_size` pixels of the fixed-point map `data` (`w` x `h`).
/// The flood fill stacks pixels as (x, y), not as an index to divide by the width: a division per
/// pixel was most of the filter's time. A blob's pixels are kept only while it is small enough to
/// be invalidated; past that it is only counted (most pixels lie in blobs far larger than the
/// window).
pub fn filter(data: &mut [i16], w: usize, h: usize, max_size: usize, max_diff: i16) {
    let mut seen = vec![false; w * h];
    let mut stack: Vec<(u32, u32)> = Vec::new();
    let mut blob: Vec<usize> = Vec::new();
    for start in 0..w * h {
        if data[start] < 0 || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(((start % w) as u32, (start / w) as u32));
        blob.clear();
        let mut size = 0;
        while let Some((x, y)) = stack.pop() {
            let (x, y) = (x as usize, y as usize);
            let p = y * w + x;
            size += 1;
            if size <= max_size {
                blob.push(p);
            }
            let v = data[p];
            let mut visit = |q: usize, at: (usize, usize)| {
                if !seen[q] && data[q] >= 0 && (data[q] as i32 - v as i32).abs() <= max_diff as i32
                {
                    seen[q] = true;
                    stack.push((at.0 as u32, at.1 as u32));
                }
            };
            if x > 0 {
                visit(p - 1, (x - 1, y));
            }
            if x + 1 < w {
                visit(p + 1, (x + 1, y));
            }
            if y > 0 {
                visit(p - w, (x, y - 1));
            }
            if y + 1 < h {
                visit(p + w, (x, y + 1));
            }
        }
        if size <= max_size {
            for &p in &blob {
                data[p] = INVALID;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn removes_small_islands_only() {
        let (w, h) = (10, 6);
        let mut d = vec![160i16; w * h];
        // A 2x2 island at a different depth, and one pixel 1 px off (the same surface).
        for (x, y) in [(2, 2), (3, 2), (2, 3), (3, 3)] {
            d[y * w + x] = 800;
        }
        d[5 * w + 8] = 170;
        d[0] = INVALID;
        filter(&mut d, w, h, 4, 32);
        assert!(
            [(2, 2), (3, 2), (2, 3), (3, 3)]
                .iter()
                .all(|&(x, y)| d[y * w + x] == INVALID)
        );
        assert_eq!(d[5 * w + 8], 170);
        assert_eq!(d[w], 160);
        assert_eq!(d.iter().filter(|&&v| v == INVALID).count(), 5);
    }
}
