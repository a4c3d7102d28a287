//! Bouguet stereo rectification (as OpenCV's `stereoRectify`) and fast remapping.
//!
//! Each camera is rotated by half the relative rotation so both look the same way, then both are
//! turned so the baseline lies along the rectified x axis (R1, R2). Both rectified views share one
//! pinhole matrix (zero disparity at infinity), so a point at depth Z has disparity d = f B / Z on the
//! same row in both images. The rectification maps store, for every rectified pixel, where to sample
//! the original (distorted) image; remapping is bilinear and parallel over rows.

use drivers::camera::{Intrinsics, StereoCalibration};
use image::{Rgb, RgbImage};
use nalgebra::{Matrix3x4, Matrix4, Point3, Rotation3, Vector3};
use rayon::prelude::*;

/// Rectifying rotations, projection matrices and maps of a stereo rig.
#[derive(Clone, Debug)]
pub struct Rectification {
    /// Left camera frame -> rectified left frame.
    pub r1: Rotation3<f64>,
    /// Right camera frame -> rectified right frame.
    pub r2: Rotation3<f64>,
    /// Rectified projection matrices (OpenCV's P1, P2) and disparity-to-depth matrix Q.
    pub p1: Matrix3x4<f64>,
    pub p2: Matrix3x4<f64>,
    pub q: Matrix4<f64>,
    /// Common focal length and principal point of the rectified views, pixels.
    pub f: f64,
    pub cx: f64,
    pub cy: f64,
    /// Length of the rectified baseline, metres.
    pub baseline: f64,
    pub width: u32,
    pub height: u32,
    map_left: Vec<[f32; 2]>,
    map_right: Vec<[f32; 2]>,
}

impl Rectification {
    pub fn new(cal: &StereoCalibration) -> Self {
        let om = cal.rotation.scaled_axis();
        // Half rotation for each camera (OpenCV: r_r = rodrigues(-om / 2)).
        let r_r = Rotation3::from_scaled_axis(om * -0.5);
        let t = r_r * cal.translation;
        // Turn the half-rotated baseline onto the x axis.
        let idx = if t.x.abs() > t.y.abs() { 0 } else { 1 };
        let mut uu = Vector3::zeros();
        uu[idx] = if t[idx] > 0.0 { 1.0 } else { -1.0 };
        let ww = t.cross(&uu);
        let nw = ww.norm();
        let w_r = if nw > 0.0 {
            Rotation3::from_scaled_axis(ww * ((t[idx].abs() / t.norm()).acos() / nw))
        } else {
            Rotation3::identity()
        };
        let r1 = w_r * r_r.inverse();
        let r2 = w_r * r_r;
        let t2 = r2 * cal.translation;

        let (l, r) = (&cal.left, &cal.right);
        let f = (l.fy + r.fy) * 0.5;
        let cx = (l.cx + r.cx) * 0.5;
        let cy = (l.cy + r.cy) * 0.5;
        let tx = t2.x * f;
        let p1 = Matrix3x4::new(f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0);
        let p2 = Matrix3x4::new(f, 0.0, cx, tx, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0);
        let q = Matrix4::new(
            1.0,
            0.0,
            0.0,
            -cx,
            0.0,
            1.0,
            0.0,
            -cy,
            0.0,
            0.0,
            0.0,
            f,
            0.0,
            0.0,
            -1.0 / t2.x,
            0.0,
        );
        let (width, height) = (l.width, l.height);
        let map_left = build_map(l, &r1, f, cx, cy, width, height);
        let map_right = build_map(r, &r2, f, cx, cy, width, height);
        Self {
            r1,
            r2,
            p1,
            p2,
            q,
            f,
            cx,
            cy,
            baseline: t2.x.abs(),
            width,
            height,
            map_left,
            map_right,
        }
    }

    /// Rectifies a (left, right) pair.
    pub fn rectify_pair(&self, left: &RgbImage, right: &RgbImage) -> (RgbImage, RgbImage) {
        rayon::join(
            || remap(left, &self.map_left, self.width, self.height),
            || remap(right, &self.map_right, self.width, self.height),
        )
    }

    /// Depth of a rectified disparity, metres.
    pub fn depth(&self, disparity: f64) -> f64 {
        self.f * self.baseline / disparity
    }

    /// The point seen at rectified left pixel (u, v) with disparity d, in the original (unrectified)
    /// left camera frame.
    pub fn triangulate(&self, u: f64, v: f64, d: f64) -> Point3<f64> {
        let z = self.depth(d);
        let rect = Point3::new((u - self.cx) * z / self.f, (v - self.cy) * z / self.f, z);
        self.r1.inverse() * rect
    }

    /// Rectified left pixel of a point in the original left camera frame.
    pub fn project_left(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        let r = self.r1 * p;
        (r.z > 1e-9).then(|| (self.f * r.x / r.z + self.cx, self.f * r.y / r.z + self.cy))
    }
}

fn build_map(
    cam: &Intrinsics,
    r: &Rotation3<f64>,
    f: f64,
    cx: f64,
    cy: f64,
    width: u32,
    height: u32,
) -> Vec<[f32; 2]> {
    let r_inv = r.inverse();
    (0..height)
        .into_par_iter()
        .flat_map_iter(|v| {
            (0..width).map(move |u| {
                let ray = r_inv * Vector3::new((u as f64 - cx) / f, (v as f64 - cy) / f, 1.0);
                match cam.project(&Point3::from(ray)) {
                    Some(p) => [p.x as f32, p.y as f32],
                    None => [f32::NAN, f32::NAN],
                }
            })
        })
        .collect()
}

/// Bilinear remap; samples outside the source image are black.
fn remap(src: &RgbImage, map: &[[f32; 2]], width: u32, height: u32) -> RgbImage {
    let (sw, sh) = (src.width() as i64, src.height() as i64);
    let raw = src.as_raw();
    let mut out = vec![0u8; (width * height * 3) as usize];
    out.par_chunks_mut((width * 3) as usize)
        .zip(map.par_chunks(width as usize))
        .for_each(|(row, mrow)| {
            for (px, &[x, y]) in row.chunks_mut(3).zip(mrow) {
                if !(x.is_finite() && y.is_finite()) {
                    continue;
                }
                let (x0, y0) = (x.floor() as i64, y.floor() as i64);
                if x0 < 0 || y0 < 0 || x0 + 1 >= sw || y0 + 1 >= sh {
                    continue;
                }
                let (ax, ay) = (x - x0 as f32, y - y0 as f32);
                let at = |xx: i64, yy: i64, c: usize| raw[((yy * sw + xx) * 3) as usize + c] as f32;
                for (c, out_c) in px.iter_mut().enumerate() {
                    let top = at(x0, y0, c) * (1.0 - ax) + at(x0 + 1, y0, c) * ax;
                    let bottom = at(x0, y0 + 1, c) * (1.0 - ax) + at(x0 + 1, y0 + 1, c) * ax;
                    *out_c = (top * (1.0 - ay) + bottom * ay).round() as u8;
                }
            }
        });
    RgbImage::from_raw(width, height, out)
        .unwrap_or_else(|| RgbImage::from_pixel(1, 1, Rgb([0; 3])))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_lands_on_the_same_row_with_disparity_f_b_over_z() {
        let cal = StereoCalibration::zed2_hd();
        let rect = Rectification::new(&cal);
        let p = Point3::new(0.05, -0.03, 0.45);
        // Right camera coordinates, then rectified right frame.
        let pr = rect.r2 * cal.left_to_right(&p);
        let ul = rect.project_left(&p).unwrap();
        let (ur, vr) = (
            rect.f * pr.x / pr.z + rect.cx,
            rect.f * pr.y / pr.z + rect.cy,
        );
        assert!((ul.1 - vr).abs() < 1e-9, "rows differ: {} vs {}", ul.1, vr);
        let d = ul.0 - ur;
        let back = rect.triangulate(ul.0, ul.1, d);
        assert!((back - p).norm() < 1e-9);
        assert!((rect.baseline - cal.baseline()).abs() < 1e-12);
    }

    #[test]
    fn the_map_samples_where_the_distorted_camera_sees_the_ray() {
        let cal = StereoCalibration::zed2_hd();
        let rect = Rectification::new(&cal);
        let p = Point3::new(-0.2, 0.1, 0.6);
        let (u, v) = rect.project_left(&p).unwrap();
        let idx = (v.round() as u32 * rect.width + u.round() as u32) as usize;
        let [mx, my] = rect.map_left[idx];
        // Sampling position for the nearest rectified pixel, compared with the direct projection
        // of the ray through that pixel centre.
        let ray = rect.r1.inverse()
            * Vector3::new(
                (u.round() - rect.cx) / rect.f,
                (v.round() - rect.cy) / rect.f,
                1.0,
            );
        let direct = cal.left.project(&Point3::from(ray)).unwrap();
        assert!((mx as f64 - direct.x).abs() < 1e-3 && (my as f64 - direct.y).abs() < 1e-3);
    }
}
