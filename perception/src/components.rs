//! Binary masks: morphology and connected components.

/// A binary image, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    pub data: Vec<bool>,
}

/// One 8-connected region of a mask.
#[derive(Clone, Debug)]
pub struct Region {
    pub pixels: Vec<(u32, u32)>,
    /// x0, y0, x1, y1, inclusive.
    pub bbox: [u32; 4],
}

impl Region {
    pub fn area(&self) -> usize {
        self.pixels.len()
    }

    /// Mean pixel position.
    pub fn centroid(&self) -> (f64, f64) {
        let n = self.pixels.len().max(1) as f64;
        let (sx, sy) = self
            .pixels
            .iter()
            .fold((0.0, 0.0), |(a, b), &(x, y)| (a + x as f64, b + y as f64));
        (sx / n, sy / n)
    }

    /// Convex hull of the pixel centres, counter-clockwise in image coordinates.
    pub fn hull(&self) -> Vec<(f64, f64)> {
        convex_hull(
            self.pixels
                .iter()
                .map(|&(x, y)| (x as f64, y as f64))
                .collect(),
        )
    }

    pub fn touches_border(&self, width: u32, height: u32) -> bool {
        let [x0, y0, x1, y1] = self.bbox;
        x0 == 0 || y0 == 0 || x1 + 1 >= width || y1 + 1 >= height
    }
}

/// Convex hull of points (Andrew's monotone chain); collinear points are dropped.
pub fn convex_hull(mut pts: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut hull: Vec<(f64, f64)> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(f64, f64)>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

impl Mask {
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            data: vec![false; (width * height) as usize],
        }
    }

    pub fn get(&self, x: u32, y: u32) -> bool {
        self.data[(y * self.width + x) as usize]
    }

    /// Square dilation (`grow = true`) or erosion by a (2r+1) x (2r+1) element, as two separable
    /// passes of a running count. Outside the image counts as unset.
    fn morph(&self, r: u32, grow: bool) -> Mask {
        if r == 0 {
            return self.clone();
        }
        let (w, h) = (self.width as usize, self.height as usize);
        let r = r as usize;
        let full = 2 * r + 1;
        let set = |count: usize| if grow { count > 0 } else { count == full };
        // Along each row, a running count of the set pixels in the window.
        let mut rows = vec![false; self.data.len()];
        for (src, out) in self.data.chunks_exact(w).zip(rows.chunks_exact_mut(w)) {
            let mut count = src[..=r.min(w - 1)].iter().filter(|&&v| v).count();
            for i in 0..w {
                out[i] = set(count);
                if i + r + 1 < w && src[i + r + 1] {
                    count += 1;
                }
                if i >= r && src[i - r] {
                    count -= 1;
                }
            }
        }
        // Down the columns, all at once: one count a column, swept row by row, so that the image
        // is read along its rows.
        let mut both = vec![false; self.data.len()];
        // u32 rather than usize: eight counts fill a vector.
        let mut count = vec![0u32; w];
        for row in rows.chunks_exact(w).take(r.min(h - 1) + 1) {
            for (c, &v) in count.iter_mut().zip(row) {
                *c += u32::from(v);
            }
        }
        for y in 0..h {
            for (o, &c) in both[y * w..(y + 1) * w].iter_mut().zip(&count) {
                *o = set(c as usize);
            }
            if y + r + 1 < h {
                for (c, &v) in count
                    .iter_mut()
                    .zip(&rows[(y + r + 1) * w..(y + r + 2) * w])
                {
                    *c += u32::from(v);
                }
            }
            if y >= r {
                for (c, &v) in count.iter_mut().zip(&rows[(y - r) * w..(y - r + 1) * w]) {
                    *c -= u32::from(v);
                }
            }
        }
        Mask {
            width: self.width,
            height: self.height,
            data: both,
        }
    }

    pub fn dilate(&self, r: u32) -> Mask {
        self.morph(r, true)
    }

    pub fn erode(&self, r: u32) -> Mask {
        self.morph(r, false)
    }

    /// Closing (dilate, then erode) bridges gaps narrower than about 2r.
    pub fn close(&self, r: u32) -> Mask {
        self.dilate(r).erode(r)
    }

    /// Opening (erode, then dilate) removes specks smaller than about 2r.
    pub fn open(&self, r: u32) -> Mask {
        self.erode(r).dilate(r)
    }

    /// 8-connected regions with at least `min_area` pixels.
    pub fn regions(&self, min_area: usize) -> Vec<Region> {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut seen = vec![false; w * h];
        let mut out = Vec::new();
        let mut stack = Vec::new();
        for start in 0..w * h {
            if !self.data[start] || seen[start] {
                continue;
            }
            seen[start] = true;
            stack.push(start);
            let mut pixels = Vec::new();
            let mut bbox = [u32::MAX, u32::MAX, 0, 0];
            while let Some(i) = stack.pop() {
                let (x, y) = ((i % w) as u32, (i / w) as u32);
                pixels.push((x, y));
                bbox = [
                    bbox[0].min(x),
                    bbox[1].min(y),
                    bbox[2].max(x),
                    bbox[3].max(y),
                ];
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                        if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                            continue;
                        }
                        let j = ny as usize * w + nx as usize;
                        if self.data[j] && !seen[j] {
                            seen[j] = true;
                            stack.push(j);
                        }
                    }
                }
            }
            if pixels.len() >= min_area {
                out.push(Region { pixels, bbox });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(m: &mut Mask, x0: u32, y0: u32, s: u32) {
        for y in y0..y0 + s {
            for x in x0..x0 + s {
                m.data[(y * m.width + x) as usize] = true;
            }
        }
    }

    #[test]
    fn erosion_and_dilation_shrink_and_grow_by_the_radius() {
        let mut m = Mask::new(40, 40);
        square(&mut m, 10, 10, 10);
        let e = m.erode(2);
        assert_eq!(e.data.iter().filter(|v| **v).count(), 36);
        let d = m.dilate(2);
        assert_eq!(d.data.iter().filter(|v| **v).count(), 196);
    }

    /// The separable running counts give what the square element gives pixel by pixel, at the
    /// image's edges too (outside unset), on a speckled mask of odd size.
    #[test]
    fn morphology_is_the_square_element_pixel_by_pixel() {
        let (w, h) = (23u32, 17u32);
        let mut m = Mask::new(w, h);
        let mut state = 12345u32;
        for v in m.data.iter_mut() {
            state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
            *v = !(state >> 16).is_multiple_of(3);
        }
        for r in [1u32, 2, 5, 12] {
            for grow in [true, false] {
                let got = m.morph(r, grow);
                for y in 0..h as i64 {
                    for x in 0..w as i64 {
                        let r = r as i64;
                        let mut n = 0;
                        for yy in y - r..=y + r {
                            for xx in x - r..=x + r {
                                let inside =
                                    (0..w as i64).contains(&xx) && (0..h as i64).contains(&yy);
                                n += usize::from(inside && m.get(xx as u32, yy as u32));
                            }
                        }
                        let full = ((2 * r + 1) * (2 * r + 1)) as usize;
                        let want = if grow { n > 0 } else { n == full };
                        assert_eq!(
                            got.get(x as u32, y as u32),
                            want,
                            "r {r} grow {grow} at {x},{y}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn the_hull_of_a_square_is_its_corners() {
        let mut m = Mask::new(20, 20);
        square(&mut m, 3, 4, 6);
        let hull = m.regions(1)[0].hull();
        assert_eq!(hull.len(), 4);
        for corner in [(3.0, 4.0), (8.0, 4.0), (8.0, 9.0), (3.0, 9.0)] {
            assert!(hull.contains(&corner), "{hull:?}");
        }
    }

    #[test]
    fn regions_are_split_and_small_ones_dropped() {
        let mut m = Mask::new(40, 40);
        square(&mut m, 1, 1, 5);
        square(&mut m, 20, 20, 8);
        square(&mut m, 35, 1, 1);
        let r = m.regions(10);
        assert_eq!(r.len(), 2);
        assert_eq!(r[1].bbox, [20, 20, 27, 27]);
        // A one-pixel gap is bridged by closing.
        let mut g = Mask::new(30, 10);
        square(&mut g, 2, 2, 5);
        square(&mut g, 8, 2, 5);
        assert_eq!(g.regions(1).len(), 2);
        assert_eq!(g.close(1).regions(1).len(), 1);
    }
}
