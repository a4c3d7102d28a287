//! What the emulated ZED 2's sensors see: a render of the virtual row by both eyes (the existing
//! renderer, [`crate::render`]) at the streamed resolution, developed under the current controls and
//! packed as the camera sends it: both eyes side by side in one YUYV 4:2:2 frame (V4L2 UAPI,
//! "V4L2_PIX_FMT_YUYV"), BT.601 limited range, the colour encoding of UVC cameras
//! (`V4L2_COLORSPACE_SRGB` with its default `V4L2_YCBCR_ENC_601`, `V4L2_QUANTIZATION_LIM_RANGE`).
//!
//! Row 0 of each eye carries the frame's sequence number (32 blocks of 8 pixels, bit 31 first, luma
//! 235 for a one, 16 for a zero) so that a test can tell which frame each eye came from.

use super::controls::Look;
use crate::render::{RenderOptions, StereoRenderer};
use crate::world::{RowConfig, World};
use drivers::camera::StereoCalibration;
use drivers::camera::files::ZedResolution;
use drivers::crop::Crop;
use image::RgbImage;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};

/// Bits of the sequence stamp, and pixels a bit.
pub const STAMP_BITS: usize = 32;
pub const STAMP_BLOCK: usize = 8;

/// The rig looks along base +x from (80, 0, 460) mm, as `firmware_stub render` does.
fn pose() -> Isometry3<f64> {
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        -1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0,
    ));
    Isometry3::from_parts(
        Translation3::new(0.080, 0.0, 0.460),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// Renders the row of `crop` with `seed` (12 targets) through `rig` (one resolution's calibration).
pub fn render(
    crop: Crop,
    seed: u64,
    rig: StereoCalibration,
) -> anyhow::Result<(RgbImage, RgbImage)> {
    let world = World::generate(&RowConfig::new(crop, 12, seed))?;
    let opts = RenderOptions {
        supersample: 1,
        ..RenderOptions::default()
    };
    let r = StereoRenderer::new(rig, opts).render(&world, &pose(), seed);
    Ok((r.left, r.right))
}

/// The default rig (`StereoCalibration::zed2_hd`) scaled to `res`: what the emulator renders through
/// when it is given no factory calibration file.
pub fn scaled_rig(res: ZedResolution) -> StereoCalibration {
    let mut rig = StereoCalibration::zed2_hd();
    let (w, h) = res.size();
    let s = f64::from(w) / 1280.0;
    for cam in [&mut rig.left, &mut rig.right] {
        cam.width = w;
        cam.height = h;
        cam.fx *= s;
        cam.fy *= s;
        cam.cx = (cam.cx + 0.5) * s - 0.5;
        cam.cy = (cam.cy + 0.5) * s - 0.5 + (f64::from(h) - 720.0 * s) / 2.0;
    }
    rig.id = format!("zed2-{}-sim", res.tag());
    rig
}

/// BT.601 limited-range Y'CbCr of 8-bit R'G'B' (ITU-R BT.601-7, 2.5.3/2.5.4).
fn ycbcr(r: f64, g: f64, b: f64) -> (f64, f64, f64) {
    let y = 16.0 + (65.481 * r + 128.553 * g + 24.966 * b) / 255.0;
    let cb = 128.0 + (-37.797 * r - 74.203 * g + 112.0 * b) / 255.0;
    let cr = 128.0 + (112.0 * r - 93.786 * g - 18.214 * b) / 255.0;
    (y, cb, cr)
}

/// The side-by-side YUYV frame of the pair under `look`.
pub fn develop(left: &RgbImage, right: &RgbImage, look: &Look) -> Vec<u8> {
    let (w, h) = (left.width() as usize, left.height() as usize);
    let stride = 4 * w; // two eyes, two bytes a pixel
    let mut out = vec![0u8; stride * h];
    let gain = [
        look.exposure * look.red,
        look.exposure,
        look.exposure * look.blue,
    ];
    let luma = |y: f64| -> u8 {
        let n = ((y - 16.0) / 219.0).clamp(0.0, 1.0).powf(look.gamma);
        let y = 16.0 + 219.0 * n;
        ((y - 128.0) * look.contrast + 128.0 + look.brightness)
            .round()
            .clamp(0.0, 255.0) as u8
    };
    let chroma = |c: f64| {
        ((c - 128.0) * look.saturation + 128.0)
            .round()
            .clamp(0.0, 255.0) as u8
    };
    for (eye, img) in [left, right].into_iter().enumerate() {
        let src = img.as_raw();
        for y in 0..h {
            let row = &mut out[y * stride + eye * 2 * w..y * stride + (eye + 1) * 2 * w];
            for x in (0..w - w % 2).step_by(2) {
                let px = |i: usize| {
                    let p = &src[3 * (y * w + i)..3 * (y * w + i) + 3];
                    let c = |k: usize| (f64::from(p[k]) * gain[k]).min(255.0);
                    ycbcr(c(0), c(1), c(2))
                };
                let (y0, cb0, cr0) = px(x);
                let (y1, cb1, cr1) = px(x + 1);
                row[2 * x] = luma(y0);
                row[2 * x + 1] = chroma((cb0 + cb1) / 2.0);
                row[2 * x + 2] = luma(y1);
                row[2 * x + 3] = chroma((cr0 + cr1) / 2.0);
            }
        }
    }
    out
}

/// Writes `sequence` into row 0 of both eyes of a side-by-side YUYV frame `eye_width` wide.
pub fn stamp(frame: &mut [u8], eye_width: usize, sequence: u32) {
    for eye in 0..2 {
        for bit in 0..STAMP_BITS {
            let one = sequence >> (STAMP_BITS - 1 - bit) & 1 == 1;
            for x in 0..STAMP_BLOCK {
                let px = eye * eye_width + bit * STAMP_BLOCK + x;
                frame[2 * px] = if one { 235 } else { 16 };
                frame[2 * px + 1] = 128;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::zed2::controls::Controls;

    #[test]
    fn develop_packs_both_eyes_and_exposure_brightens() {
        let left = RgbImage::from_pixel(4, 2, image::Rgb([100, 100, 100]));
        let right = RgbImage::from_pixel(4, 2, image::Rgb([200, 50, 20]));
        let mut c = Controls::default();
        let f = develop(&left, &right, &c.look());
        assert_eq!(f.len(), 4 * 4 * 2);
        // Grey: Y = 16 + 219 * 100 / 255 ~ 102, chroma 128 (the gamma default 8 keeps it linear).
        assert_eq!(&f[..4], &[102, 128, 102, 128]);
        // The right eye starts at byte 2 * 4 of each row and is red: Cr = 128 + 68, Cb = 128 - 35.
        assert!(f[9] < 100 && f[11] > 190, "{:?}", &f[8..12]);
        c.set(v4l::v4l_sys::V4L2_CID_EXPOSURE, 100);
        let brighter = develop(&left, &right, &c.look());
        assert!(brighter[0] > 180, "{}", brighter[0]);
        let mut s = vec![0u8; 2 * 2 * 256];
        stamp(&mut s, 256, 0x8000_0001);
        assert_eq!(s[0], 235);
        assert_eq!(s[2 * 8], 16);
        assert_eq!(s[2 * (31 * 8)], 235);
        assert_eq!(s[2 * 256], 235);
    }
}
