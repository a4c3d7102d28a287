//! Sub-pixel corner refinement, as OpenCV's `cornerSubPix`.
//!
//! At the true corner `p`, every image gradient `g(q)` in the window is orthogonal to `q - p` (it is
//! either zero, inside a square, or across an edge through `p`). Minimising
//! `sum w(q) (g(q) . (q - p))^2` gives a 2x2 linear system for `p`; it is solved again around the new
//! estimate until the step is below `eps`. The weights are OpenCV's separable Gaussian
//! `exp(-dx^2 / half^2) exp(-dy^2 / half^2)`, and, as in OpenCV, a corner that wanders further than the
//! half window from its start keeps its start.

use nalgebra::Point2;

/// A grey image as `f32`, row-major.
#[derive(Clone, Debug)]
pub struct GrayF {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl GrayF {
    pub fn from_image(img: &image::GrayImage) -> Self {
        Self {
            width: img.width() as usize,
            height: img.height() as usize,
            data: img.as_raw().iter().map(|&v| f32::from(v)).collect(),
        }
    }

    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Bilinear sample; `None` outside the image.
    pub fn sample(&self, x: f64, y: f64) -> Option<f64> {
        if !(x >= 0.0 && y >= 0.0) {
            return None;
        }
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        if x0 + 1 >= self.width || y0 + 1 >= self.height {
            return None;
        }
        let (ax, ay) = (x - x0 as f64, y - y0 as f64);
        let v = |xx, yy| f64::from(self.at(xx, yy));
        Some(
            (1.0 - ay) * ((1.0 - ax) * v(x0, y0) + ax * v(x0 + 1, y0))
                + ay * ((1.0 - ax) * v(x0, y0 + 1) + ax * v(x0 + 1, y0 + 1)),
        )
    }
}

/// Refines `start` with a `(2 half + 1)^2` window: at most `max_iter` steps, stopping when a step is
/// shorter than `eps` pixels. `None` when the window leaves the image or the system is singular.
pub fn refine(
    img: &GrayF,
    start: Point2<f64>,
    half: usize,
    max_iter: usize,
    eps: f64,
) -> Option<Point2<f64>> {
    let h = half as i64;
    let inv = 1.0 / (half * half) as f64;
    let mut p = start;
    for _ in 0..max_iter {
        let (mut a, mut b, mut c, mut r1, mut r2) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for dy in -h..=h {
            for dx in -h..=h {
                let (qx, qy) = (dx as f64, dy as f64);
                let (x, y) = (p.x + qx, p.y + qy);
                let gx = (img.sample(x + 1.0, y)? - img.sample(x - 1.0, y)?) * 0.5;
                let gy = (img.sample(x, y + 1.0)? - img.sample(x, y - 1.0)?) * 0.5;
                let w = (-(qx * qx + qy * qy) * inv).exp();
                let (gxx, gxy, gyy) = (w * gx * gx, w * gx * gy, w * gy * gy);
                a += gxx;
                b += gxy;
                c += gyy;
                r1 += gxx * qx + gxy * qy;
                r2 += gxy * qx + gyy * qy;
            }
        }
        let det = a * c - b * b;
        if det.abs() <= f64::EPSILON * (a * c).abs().max(1.0) {
            return None;
        }
        let sx = (c * r1 - b * r2) / det;
        let sy = (a * r2 - b * r1) / det;
        p = Point2::new(p.x + sx, p.y + sy);
        if sx * sx + sy * sy < eps * eps {
            break;
        }
    }
    if (p.x - start.x).abs() > half as f64 || (p.y - start.y).abs() > half as f64 {
        return Some(start);
    }
    Some(p)
}
