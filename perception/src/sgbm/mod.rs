//! Dense stereo: our own semi-global matching (SGBM).
//!
//! It is ours because no Rust crate does dense stereo well: the crates that exist are block matchers,
//! unmaintained, or bindings to OpenCV. The method is Hirschmüller's semi-global matching
//! (H. Hirschmüller, "Stereo Processing by Semiglobal Matching and Mutual Information", IEEE TPAMI
//! 30(2), 2008), with the matching cost, block aggregation and post-processing of OpenCV's
//! `StereoSGBM`, whose behaviour we follow where its parameters mean the same thing:
//!
//! 1. [`cost`]: the Birchfield-Tomasi sampling-insensitive cost (Birchfield & Tomasi 1998) on the
//!    clipped horizontal Sobel response of each channel, plus a quarter of the BT cost on the
//!    intensities, summed over a `block` x `block` window, as OpenCV's `calcPixelCostBT` and its box
//!    sum.
//! 2. [`aggregate`]: the path costs of Hirschmüller 2008 eq. 13,
//!    `L_r(p,d) = C(p,d) + min(L_r(p-r,d), L_r(p-r,d±1) + P1, min_k L_r(p-r,k) + P2) - min_k L_r(p-r,k)`,
//!    summed over three paths (left to right, right to left, and straight down from the row above),
//!    those of OpenCV's `MODE_SGBM_3WAY` (the reference in our tests and benchmark).
//! 3. [`select`]: winner-takes-all, the uniqueness ratio, and a sub-pixel step by the equiangular
//!    line fit through the three costs around the winner (fixed point, 1/16 px).
//! 4. [`lrcheck`]: the left-right consistency check from the same cost volume, as OpenCV's
//!    `disp12MaxDiff` (the right image's disparity is the winner of the left pixels that matched it).
//! 5. [`median`]: the 3x3 median OpenCV's `compute` applies to every map, then [`speckle`]: OpenCV's
//!    `filterSpeckles`, which invalidates small connected blobs.
//!
//! Where we depart from OpenCV: the left border columns `x < num_disparities`, which OpenCV leaves
//! invalid, are matched over the disparities whose right pixel lies in the image (`0..=x`); a winner
//! at either end of that range (whose true match may lie outside it) and the first
//! [`sweep::BORDER_RANGE`] columns are dropped, the uniqueness and left-right checks decide on the
//! rest; the full-range columns are checked against the right image's winners as the full-range
//! columns alone claim them (a border pixel's claim over a cut range does not overrule theirs),
//! the border against the winners as every column claims them (whole-image bad-2.0 at 224
//! disparities, tests/tests/sgbm_aloe.rs: 4.79 % with the border checked as the full-range
//! columns, 3.03 % so; OpenCV 3.49 %). The sub-pixel step is the line fit, not the parabola. Measured on aloe
//! (tests/tests/sgbm_aloe.rs, scored on the columns every disparity reaches, OpenCV 4.6 3-way
//! with the same settings): before, with five paths (the two diagonals too), no median and the
//! border's claims in the left-right check, ours kept 1.3 points fewer pixels than OpenCV at every
//! range (0.868 against 0.881 valid at 224 disparities, full size; 0.864 / 0.878 at 256; 0.879 /
//! 0.893 at 112, half size; 0.876 / 0.890 at 128): the missing median made most of that, the
//! diagonals and the border's claims the rest. Now: valid 0.8816 / 0.8812, 0.8781 / 0.8776,
//! 0.8938 / 0.8933, 0.8905 / 0.8899, and bad-2.0 3.39 / 3.49 %, 3.46 / 3.57 %, 3.98 / 4.34 %,
//! 4.08 / 4.47 %.
//!
//! Speed: the costs are u8/u16 lanes laid out disparity-innermost so that the compiler vectorises
//! every inner loop; the whole sweep (costs, paths, selection) is compiled for the x86-64 baseline
//! and again for AVX2 and AVX-512 ([`sweep::Simd`], with `multiversion::target`), the widest one
//! the CPU has chosen once at run time; `HARVESTER_SGBM_SIMD=baseline|avx2|avx512`
//! ([`sweep::SIMD_VAR`]) forces one, to time or check it. The loops are integer with no rounding
//! that could differ, so every path gives the same bits (perception/tests/sgbm_simd.rs). A row's
//! cost-volume buffers (`width * D` u16 each, larger than an L2 cache) are streamed as few times as
//! we could make them: the pixel costs are computed as the horizontal sums need them, into a ring
//! of `block + 1` vectors that stays in L1; the vertical block sum is applied inside the forward
//! pass; the backward pass adds its path into one L1 vector rather than back into the row (on aloe
//! at 128 disparities, the first two cut callgrind's simulated L1 data misses from 51.0 M to
//! 42.1 M a map;
//! with the first minimum reduced as a vector, the matching time fell by about 10 %, 202.8 to
//! 181.7 ms of CPU on 1 thread on an AMD EPYC, Zen 3).
//! Rows are split into horizontal strips, one per thread (`strip_rows`); each strip starts its
//! top-down path [`sweep::OVERLAP`] rows above its first row, as OpenCV's 3-way mode does, so the
//! result depends slightly on the number of threads near the strip seams.

pub mod aggregate;
pub mod cost;
pub mod disparity;
pub mod lrcheck;
pub mod median;
pub mod select;
pub mod speckle;
pub mod sweep;

pub use disparity::Disparity;

use image::{DynamicImage, GrayImage, RgbImage};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Why a disparity map could not be computed, read or written.
#[derive(Debug, thiserror::Error)]
pub enum SgbmError {
    #[error("{}: cannot read image: {message}", path.display())]
    Read { path: PathBuf, message: String },
    #[error("{}: cannot write: {message}", path.display())]
    Write { path: PathBuf, message: String },
    #[error(
        "the pair differs in size: left {}x{}, right {}x{}",
        left.0, left.1, right.0, right.1
    )]
    SizeMismatch {
        left: (usize, usize),
        right: (usize, usize),
    },
    #[error("the pair differs in channels: left {left}, right {right}")]
    ChannelMismatch { left: usize, right: usize },
    #[error("{name} = {value}: {why}")]
    Param {
        name: &'static str,
        value: String,
        why: &'static str,
    },
}

/// An 8-bit image as separate channel planes: 1 (grey) or 3 (RGB).
#[derive(Clone, Debug)]
pub struct Planes {
    width: usize,
    height: usize,
    channels: Vec<Vec<u8>>,
}

impl Planes {
    /// One plane.
    pub fn from_gray(img: &GrayImage) -> Self {
        Self {
            width: img.width() as usize,
            height: img.height() as usize,
            channels: vec![img.as_raw().clone()],
        }
    }

    /// Three planes, R, G, B.
    pub fn from_rgb(img: &RgbImage) -> Self {
        let n = img.as_raw().len() / 3;
        let mut channels: Vec<Vec<u8>> = (0..3).map(|_| Vec::with_capacity(n)).collect();
        for px in img.as_raw().chunks_exact(3) {
            for (plane, &v) in channels.iter_mut().zip(px) {
                plane.push(v);
            }
        }
        Self {
            width: img.width() as usize,
            height: img.height() as usize,
            channels,
        }
    }

    /// Grey planes for an image without colour, RGB otherwise (alpha dropped, 16 bits cut to 8).
    pub fn from_dynamic(img: &DynamicImage) -> Self {
        if img.color().has_color() {
            Self::from_rgb(&img.to_rgb8())
        } else {
            Self::from_gray(&img.to_luma8())
        }
    }

    /// Reads a PNG or JPEG file.
    pub fn open(path: &Path) -> Result<Self, SgbmError> {
        let img = image::open(path).map_err(|e| SgbmError::Read {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Ok(Self::from_dynamic(&img))
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// Number of channels, 1 or 3.
    pub fn channels(&self) -> usize {
        self.channels.len()
    }

    /// The plane of channel `c`, row-major.
    pub fn plane(&self, c: usize) -> &[u8] {
        &self.channels[c]
    }
}

/// The parameters of the matcher; the names and meanings are OpenCV `StereoSGBM`'s.
#[derive(Clone, Debug, PartialEq)]
pub struct Sgbm {
    /// Disparities searched: `0..num_disparities` px.
    pub num_disparities: usize,
    /// Side of the square matching window, odd.
    pub block_size: usize,
    /// Penalty of a one-disparity step between neighbours (Hirschmüller 2008 eq. 11).
    pub p1: u16,
    /// Penalty of a larger step; raised to `p1 + 1` when smaller, as OpenCV does.
    pub p2: u16,
    /// Clip of the Sobel response, at least 15 (OpenCV's `max(preFilterCap, 15) | 1`).
    pub pre_filter_cap: u8,
    /// The winner's cost must beat every disparity more than 1 px away by this many percent.
    pub uniqueness_ratio: u8,
    /// Blobs of at most this many pixels are invalidated; 0 turns the filter off.
    pub speckle_window_size: usize,
    /// Largest disparity step inside one blob, px.
    pub speckle_range: u16,
    /// Largest left-right disagreement, px; `None` turns the check off.
    pub disp12_max_diff: Option<u16>,
}

impl Sgbm {
    /// OpenCV's recommended settings for `channels` channels: `P1 = 8 cn b^2`, `P2 = 32 cn b^2`,
    /// uniqueness 10 %, speckle window 100 px with a 2 px range, left-right check at 1 px.
    pub fn new(num_disparities: usize, block_size: usize, channels: usize) -> Self {
        let area = (channels * block_size * block_size).min(u16::MAX as usize / 32) as u16;
        Self {
            num_disparities,
            block_size,
            p1: 8 * area,
            p2: 32 * area,
            pre_filter_cap: 15,
            uniqueness_ratio: 10,
            speckle_window_size: 100,
            speckle_range: 2,
            disp12_max_diff: Some(1),
        }
    }

    /// Checks the parameters against an image width.
    pub fn validate(&self, width: usize) -> Result<(), SgbmError> {
        let bad = |name, value: String, why| Err(SgbmError::Param { name, value, why });
        if self.num_disparities == 0 || self.num_disparities > 1024 {
            return bad(
                "num_disparities",
                self.num_disparities.to_string(),
                "must be 1..=1024",
            );
        }
        if self.num_disparities >= width {
            return bad(
                "num_disparities",
                self.num_disparities.to_string(),
                "must be below the image width",
            );
        }
        if self.block_size.is_multiple_of(2) || self.block_size > 15 {
            return bad(
                "block_size",
                self.block_size.to_string(),
                "must be odd and at most 15",
            );
        }
        if self.p1 == 0 {
            return bad("p1", self.p1.to_string(), "must be positive");
        }
        if self.uniqueness_ratio >= 100 {
            return bad(
                "uniqueness_ratio",
                self.uniqueness_ratio.to_string(),
                "must be below 100",
            );
        }
        Ok(())
    }

    /// The disparity map of a rectified pair, left image as reference: `right(x - d) ~ left(x)`, on
    /// the widest SIMD path this CPU has or the one [`sweep::SIMD_VAR`] forces.
    pub fn compute(&self, left: &Planes, right: &Planes) -> Result<Disparity, SgbmError> {
        self.compute_on(sweep::Simd::selected()?, left, right)
    }

    /// [`Sgbm::compute`] on the SIMD path `simd`: an error where this CPU lacks it.
    pub fn compute_on(
        &self,
        simd: sweep::Simd,
        left: &Planes,
        right: &Planes,
    ) -> Result<Disparity, SgbmError> {
        if !simd.supported() {
            return Err(SgbmError::Param {
                name: "simd",
                value: simd.name().to_string(),
                why: "this CPU lacks the instructions",
            });
        }
        let (w, h) = (left.width, left.height);
        if (w, h) != (right.width, right.height) {
            return Err(SgbmError::SizeMismatch {
                left: (w, h),
                right: (right.width, right.height),
            });
        }
        if left.channels() != right.channels() {
            return Err(SgbmError::ChannelMismatch {
                left: left.channels(),
                right: right.channels(),
            });
        }
        self.validate(w)?;
        if h < 3 {
            return Err(SgbmError::Param {
                name: "height",
                value: h.to_string(),
                why: "the image needs at least 3 rows",
            });
        }
        let cap = self.pre_filter_cap.clamp(15, 63) | 1;
        let d = self.num_disparities;
        let (lm, rm) = rayon::join(
            || cost::MatchPlanes::new(left, cap, 0),
            || cost::MatchPlanes::new(right, cap, d),
        );
        let mut data = vec![disparity::INVALID; w * h];
        let mut strips = Vec::new();
        let mut rest = &mut data[..];
        let mut y0 = 0;
        for rows in strip_rows(h, rayon::current_num_threads()) {
            let (strip, tail) = rest.split_at_mut(rows * w);
            strips.push((y0, strip));
            rest = tail;
            y0 += rows;
        }
        strips
            .into_par_iter()
            .for_each(|(y0, out)| sweep::run(simd, self, &lm, &rm, y0, out));
        let mut data = median::filter(&data, w, h);
        if self.speckle_window_size > 0 {
            speckle::filter(
                &mut data,
                w,
                h,
                self.speckle_window_size,
                (self.speckle_range as i32 * disparity::SCALE as i32).min(i16::MAX as i32) as i16,
            );
        }
        Ok(Disparity::from_fixed(w, h, data))
    }
}

/// Rows of each of up to `threads` strips of `h` rows, one per thread, the first strip `OVERLAP`
/// rows longer than the others, which also sweep `OVERLAP` rows above their own: the same work for
/// every thread, so that neither waits on an idle machine. Two strips per thread, handed out as
/// threads come free, were tried for a loaded machine: each seam sweeps [`sweep::OVERLAP`] rows
/// twice (10 % more rows at 720 and 2 threads), and with another process holding a core the extra
/// rows cost more than the balance won (`scripts/bench_sgbm.py`, load 3.4 on 2 cores: 2 threads
/// 421-432 ms against 372-379 ms on 1; one strip a thread, in an earlier build at load 3.7: 385 ms
/// against 393 ms).
fn strip_rows(h: usize, threads: usize) -> Vec<usize> {
    let n = threads.clamp(1, (h / (2 * sweep::OVERLAP)).max(1));
    let later = (h - sweep::OVERLAP.min(h)) / n;
    let mut rows = vec![later; n];
    rows[0] = h - later * (n - 1);
    rows
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strips_share_the_work() {
        assert_eq!(strip_rows(720, 1), vec![720]);
        assert_eq!(strip_rows(720, 2), vec![372, 348]);
        assert_eq!(strip_rows(720, 4).iter().sum::<usize>(), 720);
        assert_eq!(strip_rows(30, 8), vec![30]);
    }

    /// A textured pair with a known constant disparity.
    fn shifted_pair(w: usize, h: usize, shift: usize) -> (Planes, Planes) {
        let tex = |x: usize, y: usize| {
            let v = (x as u32).wrapping_mul(2654435761) ^ (y as u32).wrapping_mul(40503);
            ((v >> 13) & 0xff) as u8
        };
        let left = GrayImage::from_fn(w as u32, h as u32, |x, y| {
            image::Luma([tex(x as usize + 1000, y as usize)])
        });
        let right = GrayImage::from_fn(w as u32, h as u32, |x, y| {
            image::Luma([tex(x as usize + 1000 + shift, y as usize)])
        });
        (Planes::from_gray(&left), Planes::from_gray(&right))
    }

    #[test]
    fn recovers_a_constant_shift() {
        let (l, r) = shifted_pair(160, 60, 9);
        let disp = Sgbm::new(32, 5, 1).compute(&l, &r).unwrap();
        let mut good = 0;
        for y in 0..60 {
            for x in 20..160 {
                if disp.get(x, y).is_some_and(|d| (d - 9.0).abs() < 0.5) {
                    good += 1;
                }
            }
        }
        assert!(good as f64 > 0.95 * (140.0 * 60.0), "{good}");
    }

    #[test]
    fn rejects_bad_input() {
        let (l, _) = shifted_pair(64, 32, 0);
        let (r, _) = shifted_pair(60, 32, 0);
        assert!(matches!(
            Sgbm::new(16, 5, 1).compute(&l, &r),
            Err(SgbmError::SizeMismatch { .. })
        ));
        let e = Sgbm::new(16, 4, 1).compute(&l, &l).unwrap_err();
        assert!(e.to_string().contains("block_size = 4"), "{e}");
        let e = Sgbm::new(80, 5, 1).compute(&l, &l).unwrap_err();
        assert!(e.to_string().contains("num_disparities = 80"), "{e}");
    }
}
