//! Bouguet stereo rectification, exactly as OpenCV's `stereoRectify` with `CALIB_ZERO_DISPARITY`, and
//! fast remapping.
//!
//! Bouguet's algorithm (J.-Y. Bouguet, Camera Calibration Toolbox for MATLAB; OpenCV's
//! `cvStereoRectify`): each camera is rotated by half the relative rotation so both look the same way,
//! then both are turned so the baseline lies along the rectified x axis (R1, R2). Both rectified views
//! share one pinhole matrix (zero disparity at infinity): the focal length is the mean of the two `fy`,
//! the principal point the mean of the points that centre the four undistorted image corners; a point
//! at depth Z has disparity d = f B / Z on the same row in both images. `alpha` scales the result
//! between 0 (only valid pixels: the largest inscribed rectangle fills the image) and 1 (every source
//! pixel kept), as OpenCV's; `None` is OpenCV's `alpha = -1` (no scaling). ([`Rectification::new`],
//! the harvest's view, differs only in its principal point: see there.) The valid ROIs are OpenCV's
//! `validPixROI1/2`. Corner undistortion uses OpenCV's `undistortPoints` iteration (5 fixed-point
//! steps), so the principal point, the scale and the ROI match OpenCV to the last digits.
//!
//! The rectification maps store, for every rectified pixel, where to sample the original (distorted)
//! image, as a fixed-point offset and 11-bit fractions; remapping is bilinear in integer arithmetic and
//! parallel over rows.

use drivers::camera::{Intrinsics, StereoCalibration};
use image::{Rgb, RgbImage};
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Point3, Rotation3, Vector3};
use rayon::prelude::*;
use serde::Serialize;

/// A rectangle of valid rectified pixels (OpenCV's `validPixROI`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Roi {
    pub x: i32,
    pub y: i32,
    pub width: i32,
    pub height: i32,
}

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
    /// Valid rectified pixels of each view (OpenCV's validPixROI1, validPixROI2).
    pub roi_left: Roi,
    pub roi_right: Roi,
    map_left: Vec<MapEntry>,
    map_right: Vec<MapEntry>,
    /// Widths of the left and right source images, which the map offsets index.
    source_widths: [u32; 2],
}

/// Bits of the sub-pixel fractions in the remap tables.
const FRAC_BITS: u32 = 11;
const FRAC_ONE: u32 = 1 << FRAC_BITS;

/// Where one rectified pixel samples its source: the top-left pixel of the 2x2 neighbourhood
/// (`u32::MAX` outside the image) and the fractions along x and y.
#[derive(Clone, Copy, Debug, PartialEq)]
struct MapEntry {
    offset: u32,
    fx: u16,
    fy: u16,
}

impl MapEntry {
    const OUTSIDE: MapEntry = MapEntry {
        offset: u32::MAX,
        fx: 0,
        fy: 0,
    };
}

/// OpenCV's `undistortPoints` for one pixel (no R, no P): 5 fixed-point iterations, as
/// `cvUndistortPoints` runs them; normalised coordinates out.
fn undistort_points_opencv(cam: &Intrinsics, u: f64, v: f64) -> (f64, f64) {
    let d = cam.distortion;
    let (x0, y0) = ((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy);
    let (mut x, mut y) = (x0, y0);
    for _ in 0..5 {
        let r2 = x * x + y * y;
        let icdist = 1.0 / (1.0 + ((d.k3 * r2 + d.k2) * r2 + d.k1) * r2);
        if icdist < 0.0 {
            return (x0, y0);
        }
        let dx = 2.0 * d.p1 * x * y + d.p2 * (r2 + 2.0 * x * x);
        let dy = d.p1 * (r2 + 2.0 * y * y) + 2.0 * d.p2 * x * y;
        x = (x0 - dx) * icdist;
        y = (y0 - dy) * icdist;
    }
    (x, y)
}

/// Rotated by `r`, projected with focal length `f` and principal point `c`.
fn rotate_project(r: &Matrix3<f64>, x: f64, y: f64, f: f64, c: (f64, f64)) -> (f64, f64) {
    let p = r * Vector3::new(x, y, 1.0);
    (f * p.x / p.z + c.0, f * p.y / p.z + c.1)
}

/// OpenCV's `icvGetRectangles`: the inscribed (inner) and bounding (outer) rectangles, as
/// (x0, y0, x1, y1), of a 9x9 grid of source pixels mapped into the rectified view.
fn rectangles(cam: &Intrinsics, r: &Matrix3<f64>, f: f64, c: (f64, f64)) -> ([f64; 4], [f64; 4]) {
    const N: u32 = 9;
    let mut inner = [f64::MIN, f64::MIN, f64::MAX, f64::MAX];
    let mut outer = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
    for y in 0..N {
        for x in 0..N {
            let u = (x * cam.width) as f32 / (N - 1) as f32;
            let v = (y * cam.height) as f32 / (N - 1) as f32;
            let (xn, yn) = undistort_points_opencv(cam, u as f64, v as f64);
            let (px, py) = rotate_project(r, xn, yn, f, c);
            let (px, py) = (px as f32 as f64, py as f32 as f64);
            outer = [
                outer[0].min(px),
                outer[1].min(py),
                outer[2].max(px),
                outer[3].max(py),
            ];
            if x == 0 {
                inner[0] = inner[0].max(px);
            }
            if x == N - 1 {
                inner[2] = inner[2].min(px);
            }
            if y == 0 {
                inner[1] = inner[1].max(py);
            }
            if y == N - 1 {
                inner[3] = inner[3].min(py);
            }
        }
    }
    (inner, outer)
}

impl Rectification {
    /// The rectification the harvest runs on: OpenCV's rotations, focal length and P2/Q layout, with
    /// the principal point at the mean of the two cameras' (OpenCV centres the undistorted image
    /// corners instead, about 10 px off on the ZED 2 at HD) and no scaling; the localisation tests and
    /// the simulated harvest are framed for this view. [`Rectification::with_alpha`] is OpenCV's.
    pub fn new(cal: &StereoCalibration) -> Self {
        Self::build(cal, None, false)
    }

    /// Exactly OpenCV's `stereoRectify(..., CALIB_ZERO_DISPARITY, alpha)` at the original image
    /// size; `alpha` is clamped to at most 1, `None` means no scaling (OpenCV's -1).
    pub fn with_alpha(cal: &StereoCalibration, alpha: Option<f64>) -> Self {
        Self::build(cal, alpha, true)
    }

    fn build(cal: &StereoCalibration, alpha: Option<f64>, opencv_centre: bool) -> Self {
        let om = cal.rotation.scaled_axis();
        // Half rotation for each camera (OpenCV: r_r = rodrigues(-om / 2)).
        let r_r = Rotation3::from_scaled_axis(om * -0.5);
        let t = r_r * cal.translation;
        // Turn the half-rotated baseline onto the x axis (the y axis for a vertical rig).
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
        let (width, height) = (l.width, l.height);
        let (nx, ny) = (width as f64, height as f64);
        // Vertical focal length of both (the horizontal one for a vertical rig).
        let mut f = if idx == 0 {
            (l.fy + r.fy) * 0.5
        } else {
            (l.fx + r.fx) * 0.5
        };
        // Principal point: centre the four undistorted, rotated image corners; then the mean of both.
        let centre = |cam: &Intrinsics, rot: &Rotation3<f64>| {
            let mut avg = (0.0, 0.0);
            for (u, v) in [
                (0.0, 0.0),
                (nx - 1.0, 0.0),
                (0.0, ny - 1.0),
                (nx - 1.0, ny - 1.0),
            ] {
                let (x, y) = undistort_points_opencv(cam, u, v);
                let (px, py) = rotate_project(rot.matrix(), x, y, f, (0.0, 0.0));
                avg = (
                    avg.0 + px as f32 as f64 / 4.0,
                    avg.1 + py as f32 as f64 / 4.0,
                );
            }
            ((nx - 1.0) / 2.0 - avg.0, (ny - 1.0) / 2.0 - avg.1)
        };
        let (c1, c2) = if opencv_centre {
            (centre(l, &r1), centre(r, &r2))
        } else {
            ((l.cx, l.cy), (r.cx, r.cy))
        };
        let (cx, cy) = ((c1.0 + c2.0) * 0.5, (c1.1 + c2.1) * 0.5);

        let (inner1, outer1) = rectangles(l, r1.matrix(), f, (cx, cy));
        let (inner2, outer2) = rectangles(r, r2.matrix(), f, (cx, cy));
        let mut s = 1.0;
        if let Some(alpha) = alpha.map(|a| a.min(1.0)) {
            // OpenCV: s0 makes the inscribed rectangles fill the image, s1 keeps the bounding ones in.
            let ratios = |rect: &[f64; 4]| {
                [
                    cx / (cx - rect[0]),
                    cy / (cy - rect[1]),
                    (nx - cx) / (rect[2] - cx),
                    (ny - cy) / (rect[3] - cy),
                ]
            };
            let s0 = ratios(&inner1)
                .into_iter()
                .chain(ratios(&inner2))
                .fold(f64::MIN, f64::max);
            let s1 = ratios(&outer1)
                .into_iter()
                .chain(ratios(&outer2))
                .fold(f64::MAX, f64::min);
            s = s0 * (1.0 - alpha) + s1 * alpha;
        }
        f *= s;
        let roi = |inner: &[f64; 4]| {
            let x0 = ((inner[0] - cx) * s + cx).ceil() as i32;
            let y0 = ((inner[1] - cy) * s + cy).ceil() as i32;
            let w = ((inner[2] - inner[0]) as f32 as f64 * s).floor() as i32;
            let h = ((inner[3] - inner[1]) as f32 as f64 * s).floor() as i32;
            let (x1, y1) = ((x0 + w).min(width as i32), (y0 + h).min(height as i32));
            let (x0, y0) = (x0.max(0), y0.max(0));
            Roi {
                x: x0,
                y: y0,
                width: (x1 - x0).max(0),
                height: (y1 - y0).max(0),
            }
        };
        let (roi_left, roi_right) = (roi(&inner1), roi(&inner2));

        let p1 = Matrix3x4::new(f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0);
        let mut p2 = p1;
        p2[(idx, 3)] = t2[idx] * f;
        #[rustfmt::skip]
        let q = Matrix4::new(
            1.0, 0.0, 0.0, -cx,
            0.0, 1.0, 0.0, -cy,
            0.0, 0.0, 0.0, f,
            0.0, 0.0, -1.0 / t2[idx], 0.0,
        );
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
            baseline: t2[idx].abs(),
            width,
            height,
            roi_left,
            roi_right,
            map_left,
            map_right,
            source_widths: [l.width, r.width],
        }
    }

    /// Rectifies a (left, right) pair.
    pub fn rectify_pair(&self, left: &RgbImage, right: &RgbImage) -> (RgbImage, RgbImage) {
        rayon::join(
            || remap(left, &self.map_left, self.width, self.height),
            || remap(right, &self.map_right, self.width, self.height),
        )
    }

    /// Where every rectified pixel of the left (`right == false`) or right view samples its source
    /// image, `[x, y]` row by row as the fixed-point tables hold it, `[-1, -1]` where it falls
    /// outside: the map of OpenCV's `initUndistortRectifyMap` as one `CV_32FC2`, for handing these
    /// very maps to another remap (scripts/bench_remap.py times OpenCV's on them).
    pub fn sample_positions(&self, right: bool) -> Vec<[f32; 2]> {
        let (map, src_width) = if right {
            (&self.map_right, self.source_widths[1])
        } else {
            (&self.map_left, self.source_widths[0])
        };
        let frac = FRAC_ONE as f64;
        map.iter()
            .map(|e| {
                if e.offset == u32::MAX {
                    return [-1.0, -1.0];
                }
                let (x, y) = (e.offset % src_width, e.offset / src_width);
                [
                    (x as f64 + e.fx as f64 / frac) as f32,
                    (y as f64 + e.fy as f64 / frac) as f32,
                ]
            })
            .collect()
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

/// Source position of every rectified pixel, as fixed-point table entries.
fn build_map(
    cam: &Intrinsics,
    r: &Rotation3<f64>,
    f: f64,
    cx: f64,
    cy: f64,
    width: u32,
    height: u32,
) -> Vec<MapEntry> {
    let r_inv = r.inverse();
    let (sw, sh) = (cam.width as f64, cam.height as f64);
    (0..height)
        .into_par_iter()
        .flat_map_iter(|v| {
            (0..width).map(move |u| {
                let ray = r_inv * Vector3::new((u as f64 - cx) / f, (v as f64 - cy) / f, 1.0);
                let Some(p) = cam.project(&Point3::from(ray)) else {
                    return MapEntry::OUTSIDE;
                };
                // Quantise first, then test the 2x2 neighbourhood against the source image.
                let qx = (p.x * FRAC_ONE as f64).round();
                let qy = (p.y * FRAC_ONE as f64).round();
                let limit = FRAC_ONE as f64;
                if !(qx >= 0.0 && qy >= 0.0 && qx < (sw - 1.0) * limit && qy < (sh - 1.0) * limit) {
                    return MapEntry::OUTSIDE;
                }
                let (qx, qy) = (qx as u32, qy as u32);
                MapEntry {
                    offset: (qy >> FRAC_BITS) * cam.width + (qx >> FRAC_BITS),
                    fx: (qx & (FRAC_ONE - 1)) as u16,
                    fy: (qy & (FRAC_ONE - 1)) as u16,
                }
            })
        })
        .collect()
}

/// Bilinear remap in integer arithmetic, parallel over rows; samples outside the source are black.
/// The four weights are formed once a pixel (products of the 11-bit fractions, 22 bits, so that
/// 255 times their sum still fits in `u32`) and shared by the three channels. On x86-64 with AVX2
/// (detected at run time) rows go through [`avx2::remap_row`], which gives the same bytes.
fn remap(src: &RgbImage, map: &[MapEntry], width: u32, height: u32) -> RgbImage {
    let stride = src.width() as usize * 3;
    let raw = src.as_raw();
    let mut out = vec![0u8; (width * height * 3) as usize];
    #[cfg(target_arch = "x86_64")]
    let fast = std::is_x86_feature_detected!("avx2");
    out.par_chunks_mut((width * 3) as usize)
        .zip(map.par_chunks(width as usize))
        .for_each(|(row, mrow)| {
            #[cfg(target_arch = "x86_64")]
            if fast {
                // SAFETY: the CPU has AVX2 (checked above).
                unsafe { avx2::remap_row(raw, stride, mrow, row) };
                return;
            }
            remap_row(raw, stride, mrow, row);
        });
    RgbImage::from_raw(width, height, out)
        .unwrap_or_else(|| RgbImage::from_pixel(1, 1, Rgb([0; 3])))
}

const SHIFT: u32 = 2 * FRAC_BITS;
const ROUND: u32 = 1 << (SHIFT - 1);

/// One output pixel of [`remap`]; untouched (black) where the map points outside `raw`.
#[inline]
fn remap_pixel(raw: &[u8], stride: usize, e: &MapEntry, px: &mut [u8]) {
    let at = e.offset as usize * 3;
    // Outside the source (the marker, or an image smaller than the calibration's).
    let (Some(top), Some(bottom)) = (raw.get(at..at + 6), raw.get(at + stride..at + stride + 6))
    else {
        return;
    };
    let (ax, ay) = (e.fx as u32, e.fy as u32);
    let (bx, by) = (FRAC_ONE - ax, FRAC_ONE - ay);
    let (w00, w01, w10, w11) = (bx * by, ax * by, bx * ay, ax * ay);
    for c in 0..3 {
        let v = top[c] as u32 * w00
            + top[c + 3] as u32 * w01
            + bottom[c] as u32 * w10
            + bottom[c + 3] as u32 * w11;
        px[c] = ((v + ROUND) >> SHIFT) as u8;
    }
}

/// One row of [`remap`], a pixel at a time.
fn remap_row(raw: &[u8], stride: usize, mrow: &[MapEntry], row: &mut [u8]) {
    for (px, e) in row.chunks_exact_mut(3).zip(mrow) {
        remap_pixel(raw, stride, e, px);
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    //! [`super::remap_row`] two pixels at a time, one in each 128-bit lane. The bilinear sum is
    //! taken in its separable form, (t0 bx + t1 ax) by + (b0 bx + b1 ax) ay, which is the very
    //! integer the scalar sum of the four products is (the products distribute exactly; every
    //! partial sum stays below 2^31), so both paths give the same bytes. The horizontal step is one
    //! `madd` of the two neighbours' bytes (as i16) with (bx, ax); the vertical one 32-bit
    //! multiplies. A pixel whose 8-byte loads would leave the image goes the scalar way.

    use super::{FRAC_ONE, MapEntry, ROUND, SHIFT, remap_pixel};
    use std::arch::x86_64::*;

    /// The two neighbours' channels side by side as i16: (t0r, t1r, t0g, t1g, t0b, t1b, 0, 0).
    const PAIRS: [i8; 16] = [0, -1, 3, -1, 1, -1, 4, -1, 2, -1, 5, -1, -1, -1, -1, -1];

    /// # Safety
    /// The CPU must have AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn remap_row(raw: &[u8], stride: usize, mrow: &[MapEntry], row: &mut [u8]) {
        let pairs = _mm256_broadcastsi128_si256(unsafe { _mm_loadu_si128(PAIRS.as_ptr().cast()) });
        let round = _mm256_set1_epi32(ROUND as i32);
        let n = mrow.len().min(row.len() / 3);
        // The 8 bytes at `at` and at `at + stride`, when both lie within the image.
        let rows_at = |e: &MapEntry| -> Option<(__m128i, __m128i)> {
            let at = e.offset as usize * 3;
            if e.offset == u32::MAX || at + stride + 8 > raw.len() {
                return None;
            }
            // SAFETY: both 8-byte loads lie within `raw` (checked just above).
            unsafe {
                Some((
                    _mm_loadl_epi64(raw.as_ptr().add(at).cast()),
                    _mm_loadl_epi64(raw.as_ptr().add(at + stride).cast()),
                ))
            }
        };
        let weights = |e: &MapEntry| {
            let (ax, ay) = (e.fx as i32, e.fy as i32);
            let (bx, by) = (FRAC_ONE as i32 - ax, FRAC_ONE as i32 - ay);
            (
                _mm_set1_epi32(bx | (ax << 16)),
                _mm_set1_epi32(by),
                _mm_set1_epi32(ay),
            )
        };
        let mut i = 0;
        while i + 1 < n {
            let (e0, e1) = (&mrow[i], &mrow[i + 1]);
            let (Some((t0, b0)), Some((t1, b1))) = (rows_at(e0), rows_at(e1)) else {
                for k in i..i + 2 {
                    remap_pixel(raw, stride, &mrow[k], &mut row[3 * k..3 * k + 3]);
                }
                i += 2;
                continue;
            };
            let (wx0, wy0, vy0) = weights(e0);
            let (wx1, wy1, vy1) = weights(e1);
            let top = _mm256_shuffle_epi8(_mm256_set_m128i(t1, t0), pairs);
            let bottom = _mm256_shuffle_epi8(_mm256_set_m128i(b1, b0), pairs);
            let wx = _mm256_set_m128i(wx1, wx0);
            let h_top = _mm256_madd_epi16(top, wx);
            let h_bottom = _mm256_madd_epi16(bottom, wx);
            let v = _mm256_add_epi32(
                _mm256_add_epi32(
                    _mm256_mullo_epi32(h_top, _mm256_set_m128i(wy1, wy0)),
                    _mm256_mullo_epi32(h_bottom, _mm256_set_m128i(vy1, vy0)),
                ),
                round,
            );
            let v = _mm256_srli_epi32(v, SHIFT as i32);
            // Each lane: R, G, B, 0 as i32 -> bytes 0..3 of the lane.
            let bytes = _mm256_packus_epi16(_mm256_packus_epi32(v, v), _mm256_setzero_si256());
            let p0 = _mm_cvtsi128_si32(_mm256_castsi256_si128(bytes)).to_le_bytes();
            let p1 = _mm_cvtsi128_si32(_mm256_extracti128_si256(bytes, 1)).to_le_bytes();
            row[3 * i..3 * i + 3].copy_from_slice(&p0[..3]);
            row[3 * i + 3..3 * i + 6].copy_from_slice(&p1[..3]);
            i += 2;
        }
        for k in i..n {
            remap_pixel(raw, stride, &mrow[k], &mut row[3 * k..3 * k + 3]);
        }
    }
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
    fn the_fast_remap_gives_the_scalar_bytes() {
        let cal = StereoCalibration::zed2_hd();
        let rect = Rectification::new(&cal);
        let (w, h) = (cal.left.width, cal.left.height);
        let texture = |x: u32, y: u32| {
            let k = x.wrapping_mul(0x9E37_79B9) ^ y.wrapping_mul(0x85EB_CA6B);
            Rgb([(k >> 3) as u8, (k >> 11) as u8, (k >> 19) as u8])
        };
        // The calibration's size, and a smaller source whose last rows make the 8-byte loads of
        // the fast path go the scalar way.
        for src in [
            RgbImage::from_fn(w, h, texture),
            RgbImage::from_fn(w, h / 2, texture),
        ] {
            let fast = remap(&src, &rect.map_left, rect.width, rect.height);
            let mut slow = vec![0u8; fast.as_raw().len()];
            for (row, mrow) in slow
                .chunks_mut(3 * rect.width as usize)
                .zip(rect.map_left.chunks(rect.width as usize))
            {
                remap_row(src.as_raw(), 3 * w as usize, mrow, row);
            }
            assert!(
                fast.as_raw() == &slow,
                "{}x{}: the two paths differ",
                w,
                src.height()
            );
            assert!(fast.pixels().filter(|p| p.0 != [0; 3]).count() > 100_000);
        }
    }

    #[test]
    fn the_map_samples_where_the_distorted_camera_sees_the_ray() {
        let cal = StereoCalibration::zed2_hd();
        let rect = Rectification::new(&cal);
        let p = Point3::new(-0.2, 0.1, 0.6);
        let (u, v) = rect.project_left(&p).unwrap();
        let idx = (v.round() as u32 * rect.width + u.round() as u32) as usize;
        let e = rect.map_left[idx];
        let mx = (e.offset % cal.left.width) as f64 + e.fx as f64 / FRAC_ONE as f64;
        let my = (e.offset / cal.left.width) as f64 + e.fy as f64 / FRAC_ONE as f64;
        // Sampling position for the nearest rectified pixel, compared with the direct projection
        // of the ray through that pixel centre.
        let ray = rect.r1.inverse()
            * Vector3::new(
                (u.round() - rect.cx) / rect.f,
                (v.round() - rect.cy) / rect.f,
                1.0,
            );
        let direct = cal.left.project(&Point3::from(ray)).unwrap();
        assert!((mx - direct.x).abs() < 1e-3 && (my - direct.y).abs() < 1e-3);
    }
}
