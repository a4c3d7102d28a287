//! The ZED's side-by-side YUYV frame to two RGB images.
//!
//! YUYV 4:2:2 (V4L2 UAPI, "V4L2_PIX_FMT_YUYV"): Y0 U Y1 V for each two pixels. The ZED sends BT.601
//! limited range (uvcvideo's default colorimetry for YUYV: V4L2_COLORSPACE_SRGB, whose default
//! encoding is V4L2_YCBCR_ENC_601 at V4L2_QUANTIZATION_LIM_RANGE), so the inverse is ITU-R BT.601-7's
//! with Y in 16..235 and Cb, Cr in 16..240. The integer coefficients (x 2^16, rounded) give every
//! 8-bit result within 1 of the exact formula.

use image::RgbImage;

const SHIFT: i32 = 16;
const HALF: i32 = 1 << (SHIFT - 1);
// 255/219, and the chroma terms 255/224 * (2 (1 - Kr)), ... of BT.601 (Kr 0.299, Kb 0.114).
const CY: i32 = 76309; // 1.164383
const CRV: i32 = 104597; // 1.596027
const CGU: i32 = 25675; // 0.391762
const CGV: i32 = 53279; // 0.812968
const CBU: i32 = 132201; // 2.017232

#[inline]
fn clamp8(v: i32) -> u8 {
    (v >> SHIFT).clamp(0, 255) as u8
}

/// Converts one YUYV row (`2 * width` bytes) into an RGB row (`3 * width` bytes).
#[inline]
fn row(src: &[u8], dst: &mut [u8]) {
    for (s, d) in src.chunks_exact(4).zip(dst.chunks_exact_mut(6)) {
        let u = i32::from(s[1]) - 128;
        let v = i32::from(s[3]) - 128;
        let r = CRV * v + HALF;
        let g = -CGU * u - CGV * v + HALF;
        let b = CBU * u + HALF;
        for (k, y) in [s[0], s[2]].into_iter().enumerate() {
            let y = CY * (i32::from(y) - 16);
            d[3 * k] = clamp8(y + r);
            d[3 * k + 1] = clamp8(y + g);
            d[3 * k + 2] = clamp8(y + b);
        }
    }
}

/// Why a frame could not be converted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("a {got}-byte frame where a {width}x{height} side-by-side YUYV frame is {want} bytes")]
pub struct FrameSizeError {
    pub got: usize,
    pub want: usize,
    pub width: u32,
    pub height: u32,
}

/// Splits a side-by-side YUYV frame `width` x `height` (both eyes; `width` even per eye) into the
/// left and right RGB images, reusing `left` and `right`'s buffers.
pub fn split(
    frame: &[u8],
    width: u32,
    height: u32,
    left: &mut RgbImage,
    right: &mut RgbImage,
) -> Result<(), FrameSizeError> {
    let (w, h) = (width as usize, height as usize);
    let want = 2 * w * h;
    if frame.len() < want || w % 4 != 0 {
        return Err(FrameSizeError {
            got: frame.len(),
            want,
            width,
            height,
        });
    }
    let eye = w / 2;
    for img in [&mut *left, &mut *right] {
        if img.dimensions() != (eye as u32, height) {
            *img = RgbImage::new(eye as u32, height);
        }
    }
    let (l, r) = (&mut **left, &mut **right);
    for y in 0..h {
        let src = &frame[y * 2 * w..(y + 1) * 2 * w];
        let (sl, sr) = src.split_at(2 * eye);
        row(sl, &mut l[y * 3 * eye..(y + 1) * 3 * eye]);
        row(sr, &mut r[y * 3 * eye..(y + 1) * 3 * eye]);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The exact BT.601 limited-range inverse.
    fn exact(y: u8, u: u8, v: u8) -> [f64; 3] {
        let (y, u, v) = (
            f64::from(y) - 16.0,
            f64::from(u) - 128.0,
            f64::from(v) - 128.0,
        );
        [
            255.0 / 219.0 * y + 255.0 / 224.0 * 1.402 * v,
            255.0 / 219.0 * y
                - 255.0 / 224.0 * (1.772 * 0.114 / 0.587) * u
                - 255.0 / 224.0 * (1.402 * 0.299 / 0.587) * v,
            255.0 / 219.0 * y + 255.0 / 224.0 * 1.772 * u,
        ]
        .map(|c| c.round().clamp(0.0, 255.0))
    }

    #[test]
    fn every_colour_is_within_one_of_bt601() {
        let mut worst = 0.0f64;
        for y in (0..=255u8).step_by(3) {
            for u in (0..=255u8).step_by(5) {
                for v in (0..=255u8).step_by(5) {
                    let mut d = [0u8; 6];
                    row(&[y, u, y, v], &mut d);
                    for (got, want) in d[..3].iter().zip(exact(y, u, v)) {
                        worst = worst.max((f64::from(*got) - want).abs());
                    }
                }
            }
        }
        assert!(worst <= 1.0, "worst error {worst}");
    }

    #[test]
    fn split_puts_each_half_in_its_eye_and_refuses_a_short_frame() {
        // 8x1: left eye white (Y 235), right eye black (Y 16), neutral chroma.
        let mut f = Vec::new();
        for _ in 0..2 {
            f.extend_from_slice(&[235, 128, 235, 128]);
        }
        for _ in 0..2 {
            f.extend_from_slice(&[16, 128, 16, 128]);
        }
        let (mut l, mut r) = (RgbImage::new(1, 1), RgbImage::new(1, 1));
        split(&f, 8, 1, &mut l, &mut r).unwrap();
        assert_eq!(l.dimensions(), (4, 1));
        assert!(l.pixels().all(|p| p.0 == [255, 255, 255]));
        assert!(r.pixels().all(|p| p.0 == [0, 0, 0]));
        let e = split(&f[..10], 8, 1, &mut l, &mut r).unwrap_err();
        assert_eq!(e.want, 16);
        assert!(e.to_string().contains("10-byte frame"));
    }
}
