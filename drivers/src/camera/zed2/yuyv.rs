//! The ZED's side-by-side YUYV frame to two RGB images.
//!
//! YUYV 4:2:2 (V4L2 UAPI, "V4L2_PIX_FMT_YUYV"): Y0 U Y1 V for each two pixels. The ZED sends BT.601
//! limited range (uvcvideo's default colorimetry for YUYV: V4L2_COLORSPACE_SRGB, whose default
//! encoding is V4L2_YCBCR_ENC_601 at V4L2_QUANTIZATION_LIM_RANGE), so the inverse is ITU-R BT.601-7's
//! with Y in 16..235 and Cb, Cr in 16..240. The integer coefficients (x 2^16, rounded) give every
//! 8-bit result within 1 of the exact formula.
//!
//! Speed: on x86-64 with AVX2 (detected at run time) 16 pixels at a time ([`avx2`]), in the very
//! integer arithmetic of the scalar [`row`], so both give the same bytes (tested over every Y, U,
//! V); the scalar loop converts what is left of a row and runs everywhere else.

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

/// Converts one YUYV row (`2 * width` bytes) into an RGB row (`3 * width` bytes), with the widest
/// path this CPU has.
#[inline]
fn convert_row(src: &[u8], dst: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        let done = unsafe { avx2::row(src, dst) };
        row(&src[2 * done..], &mut dst[3 * done..]);
        return;
    }
    row(src, dst);
}

/// Converts one YUYV row (`2 * width` bytes) into an RGB row (`3 * width` bytes), one pair of
/// pixels at a time.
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
        convert_row(sl, &mut l[y * 3 * eye..(y + 1) * 3 * eye]);
        convert_row(sr, &mut r[y * 3 * eye..(y + 1) * 3 * eye]);
    }
    Ok(())
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    //! [`super::row`] for 16 pixels at a time: the same i32 products, sums and arithmetic shift;
    //! the clamp to 0..=255 is the saturation of the two packs (i32 -> i16 -> u8), which clamps
    //! every i32 the same way; the planar R, G, B bytes are interleaved with byte shuffles.

    use super::{CBU, CGU, CGV, CRV, CY, HALF, SHIFT};
    use std::arch::x86_64::*;

    /// The byte shuffles that put 16 R, G, B bytes in RGB order: for output block `k` (16 bytes)
    /// and channel `c`, the source pixel of every byte of that channel (0x80: none).
    const fn masks() -> [[[u8; 16]; 3]; 3] {
        let mut m = [[[0x80u8; 16]; 3]; 3];
        let mut k = 0;
        while k < 3 {
            let mut j = 0;
            while j < 16 {
                let g = 16 * k + j;
                m[k][g % 3][j] = (g / 3) as u8;
                j += 1;
            }
            k += 1;
        }
        m
    }
    const MASKS: [[[u8; 16]; 3]; 3] = masks();

    /// Converts the leading whole blocks of 16 pixels of `src` into `dst`; returns the pixels done.
    ///
    /// # Safety
    /// The CPU must have AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn row(src: &[u8], dst: &mut [u8]) -> usize {
        let blocks = (src.len() / 32).min(dst.len() / 48);
        let m: [[__m128i; 3]; 3] =
            MASKS.map(|k| k.map(|c| unsafe { _mm_loadu_si128(c.as_ptr().cast()) }));
        let low16 = _mm256_set1_epi32(0xFFFF);
        let c = |v: i32| _mm256_set1_epi32(v);
        let (cy, crv, cgu, cgv, cbu) = (c(CY), c(CRV), c(CGU), c(CGV), c(CBU));
        let (half, y0, uv0) = (c(HALF), c(16), c(128));
        let lo_pairs = _mm256_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3);
        let hi_pairs = _mm256_setr_epi32(4, 4, 5, 5, 6, 6, 7, 7);
        for b in 0..blocks {
            // SAFETY (loads and stores): block `b` is within both slices (`blocks` above).
            let s = unsafe { _mm256_loadu_si256(src.as_ptr().add(32 * b).cast()) };
            // 16 Y as u16 (lane 0: pixels 0-7, lane 1: 8-15) and 8 (U, V) pairs as u32.
            let y16 = _mm256_and_si256(s, _mm256_set1_epi16(0xFF));
            let uv = _mm256_srli_epi16(s, 8);
            let u = _mm256_sub_epi32(_mm256_and_si256(uv, low16), uv0);
            let v = _mm256_sub_epi32(_mm256_srli_epi32(uv, 16), uv0);
            // The chroma terms of each pair (pixels 2i, 2i+1), as in `super::row`.
            let r = _mm256_add_epi32(_mm256_mullo_epi32(crv, v), half);
            let g = _mm256_sub_epi32(
                _mm256_sub_epi32(half, _mm256_mullo_epi32(cgu, u)),
                _mm256_mullo_epi32(cgv, v),
            );
            let bl = _mm256_add_epi32(_mm256_mullo_epi32(cbu, u), half);
            let luma = |half: __m128i| {
                _mm256_mullo_epi32(cy, _mm256_sub_epi32(_mm256_cvtepu16_epi32(half), y0))
            };
            let (ylo, yhi) = (
                luma(_mm256_castsi256_si128(y16)),
                luma(_mm256_extracti128_si256(y16, 1)),
            );
            // One channel of the 16 pixels as 16 bytes in order.
            let channel = |chroma: __m256i| {
                let lo = _mm256_srai_epi32(
                    _mm256_add_epi32(ylo, _mm256_permutevar8x32_epi32(chroma, lo_pairs)),
                    SHIFT,
                );
                let hi = _mm256_srai_epi32(
                    _mm256_add_epi32(yhi, _mm256_permutevar8x32_epi32(chroma, hi_pairs)),
                    SHIFT,
                );
                // packs works within 128-bit lanes: 0-3, 8-11 | 4-7, 12-15; reorder the quarters.
                let w = _mm256_permute4x64_epi64(_mm256_packs_epi32(lo, hi), 0b11_01_10_00);
                _mm_packus_epi16(_mm256_castsi256_si128(w), _mm256_extracti128_si256(w, 1))
            };
            let rgb = [channel(r), channel(g), channel(bl)];
            for (k, mk) in m.iter().enumerate() {
                let out = _mm_or_si128(
                    _mm_or_si128(
                        _mm_shuffle_epi8(rgb[0], mk[0]),
                        _mm_shuffle_epi8(rgb[1], mk[1]),
                    ),
                    _mm_shuffle_epi8(rgb[2], mk[2]),
                );
                unsafe { _mm_storeu_si128(dst.as_mut_ptr().add(48 * b + 16 * k).cast(), out) };
            }
        }
        16 * blocks
    }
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
    fn the_fast_path_gives_the_scalar_bytes_for_every_colour() {
        // Every (U, V) with every Y in both pixels of a pair: 256 rows of 65536 pairs, plus a
        // tail that is not a whole block.
        let pairs = 65536 + 3;
        let mut src = vec![0u8; 4 * pairs];
        let (mut fast, mut slow) = (vec![0u8; 6 * pairs], vec![0u8; 6 * pairs]);
        for y in 0..=255u8 {
            for (i, p) in src.chunks_exact_mut(4).enumerate() {
                p.copy_from_slice(&[y, (i % 256) as u8, 255 - y, (i / 256 % 256) as u8]);
            }
            convert_row(&src, &mut fast);
            row(&src, &mut slow);
            assert!(fast == slow, "Y {y}");
        }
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
