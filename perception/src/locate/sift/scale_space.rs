//! The Gaussian scale space of an image patch and its difference-of-Gaussian (DoG) stack (Lowe 2004,
//! Sec. 3): octaves of `layers + 3` images blurred by sigma0 k^i, k = 2^(1/layers), each octave
//! starting from the previous one's image of twice sigma0 taken every second pixel. The gradients of
//! the images keypoints are found at (1..=layers) are kept with it ([`Gradient`]). The blur is
//! separable and its kernel symmetric; the doubled first octave interpolates halfway samples
//! directly (the same values as the bilinear weights 1/2, 1/2).

use super::gradient::Gradient;
use image::RgbImage;
use multiversion::multiversion;

/// A grey image, values in 0..1, row-major.
#[derive(Clone, Debug)]
pub struct Plane {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Plane {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Luma (Rec. 601) of the rectangle `[x0, x1) x [y0, y1)` of an RGB image, scaled to 0..1.
    pub fn cut(img: &RgbImage, x0: u32, y0: u32, x1: u32, y1: u32) -> Self {
        let (w, h) = ((x1 - x0) as usize, (y1 - y0) as usize);
        let mut data = Vec::with_capacity(w * h);
        for y in y0..y1 {
            for x in x0..x1 {
                let p = img.get_pixel(x, y);
                data.push(
                    (0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32) / 255.0,
                );
            }
        }
        Self {
            width: w,
            height: h,
            data,
        }
    }

    /// Every second pixel: the next octave's base.
    fn halved(&self) -> Plane {
        let (w, h) = (self.width / 2, self.height / 2);
        let mut out = Plane::new(w, h);
        for y in 0..h {
            for x in 0..w {
                out.data[y * w + x] = self.at(2 * x, 2 * y);
            }
        }
        out
    }

    /// Twice the size, bilinear (Lowe's doubled first octave): even samples are the source's, odd
    /// ones halfway between two (the last row and column repeat).
    fn doubled(&self) -> Plane {
        let (sw, sh) = (self.width, self.height);
        let (w, h) = (sw * 2, sh * 2);
        // Rows doubled along x first, then rows interpolated between them.
        let wide: Vec<Vec<f32>> = self
            .data
            .chunks_exact(sw)
            .map(|row| {
                let mut out = Vec::with_capacity(w);
                for x in 0..sw {
                    let next = row[(x + 1).min(sw - 1)];
                    out.push(row[x]);
                    out.push(row[x] * 0.5 + next * 0.5);
                }
                out
            })
            .collect();
        let mut data = Vec::with_capacity(w * h);
        for y in 0..sh {
            let (top, bottom) = (&wide[y], &wide[(y + 1).min(sh - 1)]);
            data.extend_from_slice(top);
            data.extend(top.iter().zip(bottom).map(|(t, b)| t * 0.5 + b * 0.5));
        }
        Plane {
            width: w,
            height: h,
            data,
        }
    }

    /// Separable Gaussian blur of standard deviation `sigma`, borders replicated. The kernel is
    /// symmetric, so each pair of taps at +-k takes one product; the outputs are summed in blocks
    /// held in registers.
    pub fn blurred(&self, sigma: f32) -> Plane {
        let r = (3.0 * sigma).ceil().max(1.0) as usize;
        let kernel: Vec<f32> = (0..=r)
            .map(|i| (-((i * i) as f32) / (2.0 * sigma * sigma)).exp())
            .collect();
        let norm: f32 = kernel[0] + 2.0 * kernel[1..].iter().sum::<f32>();
        let kernel: Vec<f32> = kernel.iter().map(|k| k / norm).collect();
        let (w, h) = (self.width, self.height);
        let mut tmp = vec![0f32; w * h];
        // Each row padded by r replicated pixels a side, so the taps read without bounds.
        let mut padded = vec![0f32; w + 2 * r];
        for (row, out) in self.data.chunks_exact(w).zip(tmp.chunks_exact_mut(w)) {
            padded[..r].fill(row[0]);
            padded[r..r + w].copy_from_slice(row);
            padded[r + w..].fill(row[w - 1]);
            let pairs: Vec<(&[f32], &[f32])> = (1..=r)
                .map(|k| (&padded[r - k..][..w], &padded[r + k..][..w]))
                .collect();
            symmetric_taps(out, &kernel, &padded[r..r + w], &pairs);
        }
        let mut data = vec![0f32; w * h];
        let line = |y: isize| {
            let yy = y.clamp(0, h as isize - 1) as usize;
            &tmp[yy * w..(yy + 1) * w]
        };
        let mut pairs = Vec::with_capacity(r);
        for (y, out) in (0..h as isize).zip(data.chunks_exact_mut(w)) {
            pairs.clear();
            pairs.extend((1..=r as isize).map(|k| (line(y - k), line(y + k))));
            symmetric_taps(out, &kernel, line(y), &pairs);
        }
        Plane {
            width: w,
            height: h,
            data,
        }
    }
}

/// `out = kernel[0] centre + sum over k of kernel[k] (pairs[k - 1].0 + pairs[k - 1].1)`, where the
/// lines are the input shifted by 0 and by -k and +k (a row's pixels, or a row of rows), in blocks
/// of outputs held in registers; the last block overlaps the one before where the width is not a
/// multiple of the block. Compiled for AVX2 and AVX-512 as well, chosen at run time (see
/// [`super`]).
#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma",
    "x86_64+avx2+fma"
))]
fn symmetric_taps(out: &mut [f32], kernel: &[f32], centre: &[f32], pairs: &[(&[f32], &[f32])]) {
    const B: usize = 16;
    let w = out.len();
    if w < B {
        for (i, o) in out.iter_mut().enumerate() {
            *o = kernel[1..]
                .iter()
                .zip(pairs)
                .fold(kernel[0] * centre[i], |acc, (kv, (lo, hi))| {
                    acc + kv * (lo[i] + hi[i])
                });
        }
        return;
    }
    let mut x = 0;
    while x < w {
        // The last block ends at the row's end, overlapping the one before.
        let at = x.min(w - B);
        let mut acc = [0f32; B];
        for (a, c) in acc.iter_mut().zip(&centre[at..at + B]) {
            *a = kernel[0] * c;
        }
        for (kv, (lo, hi)) in kernel[1..].iter().zip(pairs) {
            for ((a, l), h) in acc.iter_mut().zip(&lo[at..at + B]).zip(&hi[at..at + B]) {
                *a += kv * (l + h);
            }
        }
        out[at..at + B].copy_from_slice(&acc);
        x += B;
    }
}

/// Parameters of the scale space.
#[derive(Clone, Copy, Debug)]
pub struct ScaleParams {
    /// Scales sampled an octave (Lowe's s = 3).
    pub layers: usize,
    /// Blur of each octave's first image (Lowe: 1.6).
    pub sigma0: f32,
    /// Upsample the patch twice before the first octave (Lowe Sec. 3.3).
    pub double_first: bool,
    /// Octaves stop when the smaller side would fall below this.
    pub min_side: usize,
}

impl Default for ScaleParams {
    fn default() -> Self {
        Self {
            layers: 3,
            sigma0: 1.6,
            double_first: false,
            min_side: 16,
        }
    }
}

/// The DoG stack of every octave and the gradients of its Gaussian images (the Gaussian images
/// `gauss[o][i]`, i in 0..layers + 3, are needed no further).
pub struct ScaleSpace {
    pub params: ScaleParams,
    /// `dog[o][i] = gauss[o][i + 1] - gauss[o][i]`, i in 0..layers + 2.
    pub dog: Vec<Vec<Plane>>,
    /// `grad[o][i - 1]`: the gradient of `gauss[o][i]`, i in 1..=layers.
    grad: Vec<Vec<Gradient>>,
}

impl ScaleSpace {
    /// The scale space of a patch (camera blur taken as 0.5 px, Lowe Sec. 3.3).
    pub fn build(patch: &Plane, params: ScaleParams) -> ScaleSpace {
        let (base, camera_blur) = if params.double_first {
            (patch.doubled(), 1.0f32)
        } else {
            (patch.clone(), 0.5f32)
        };
        let s = params.layers;
        let k = 2f32.powf(1.0 / s as f32);
        // Incremental blur from image i - 1 to image i of an octave.
        let steps: Vec<f32> = (1..s + 3)
            .map(|i| {
                let prev = params.sigma0 * k.powi(i as i32 - 1);
                let total = prev * k;
                (total * total - prev * prev).sqrt()
            })
            .collect();
        let first = (params.sigma0 * params.sigma0 - camera_blur * camera_blur)
            .max(0.01)
            .sqrt();
        let mut gauss: Vec<Vec<Plane>> = Vec::new();
        let mut start = base.blurred(first);
        loop {
            if start.width.min(start.height) < params.min_side {
                break;
            }
            let mut oct = vec![start];
            for step in &steps {
                let next = oct.last().expect("octave has a first image").blurred(*step);
                oct.push(next);
            }
            start = oct[s].halved();
            gauss.push(oct);
        }
        let dog = gauss
            .iter()
            .map(|oct| {
                oct.windows(2)
                    .map(|w| Plane {
                        width: w[0].width,
                        height: w[0].height,
                        data: difference(&w[1].data, &w[0].data),
                    })
                    .collect()
            })
            .collect();
        let grad = gauss
            .iter()
            .map(|oct| oct[1..=s].iter().map(Gradient::of).collect())
            .collect();
        ScaleSpace { params, dog, grad }
    }

    /// The gradient of Gaussian image `layer` (1..=layers) of octave `o`.
    pub fn gradient(&self, o: usize, layer: usize) -> &Gradient {
        &self.grad[o][layer - 1]
    }

    /// Pixels of the input patch a pixel of octave `o` spans.
    pub fn octave_step(&self, o: usize) -> f64 {
        let base = if self.params.double_first { 0.5 } else { 1.0 };
        base * (1u64 << o) as f64
    }
}

/// `a - b`, sample by sample. Compiled for AVX2 and AVX-512 as well, chosen at run time (see
/// [`super`]).
#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma",
    "x86_64+avx2+fma"
))]
fn difference(a: &[f32], b: &[f32]) -> Vec<f32> {
    a.iter().zip(b).map(|(a, b)| a - b).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_matches_a_direct_convolution_at_any_width() {
        // Widths below, at and off the block of 16 (the last block overlaps).
        for (w, h) in [(7, 5), (16, 9), (37, 11)] {
            let mut p = Plane::new(w, h);
            for (i, v) in p.data.iter_mut().enumerate() {
                *v = ((i * 37 + 11) % 23) as f32 / 23.0;
            }
            let sigma = 1.3f32;
            let r = (3.0 * sigma).ceil() as i64;
            let k: Vec<f64> = (-r..=r)
                .map(|i| (-(i * i) as f64 / (2.0 * (sigma as f64).powi(2))).exp())
                .collect();
            let norm: f64 = k.iter().sum();
            let at = |x: i64, y: i64| {
                p.at(
                    x.clamp(0, w as i64 - 1) as usize,
                    y.clamp(0, h as i64 - 1) as usize,
                ) as f64
            };
            let b = p.blurred(sigma);
            for y in 0..h as i64 {
                for x in 0..w as i64 {
                    let mut v = 0.0;
                    for (a, ka) in (-r..=r).zip(&k) {
                        for (c, kc) in (-r..=r).zip(&k) {
                            v += ka * kc * at(x + c, y + a);
                        }
                    }
                    v /= norm * norm;
                    let got = b.at(x as usize, y as usize) as f64;
                    assert!((got - v).abs() < 1e-5, "{w}x{h} ({x}, {y}): {got} vs {v}");
                }
            }
        }
    }

    #[test]
    fn doubling_puts_the_source_on_even_samples_and_halves_between() {
        let p = Plane {
            width: 3,
            height: 2,
            data: vec![0.0, 0.4, 1.0, 0.2, 0.6, 0.8],
        };
        let d = p.doubled();
        assert_eq!((d.width, d.height), (6, 4));
        let want = [
            [0.0, 0.2, 0.4, 0.7, 1.0, 1.0],
            [0.1, 0.3, 0.5, 0.7, 0.9, 0.9],
            [0.2, 0.4, 0.6, 0.7, 0.8, 0.8],
            [0.2, 0.4, 0.6, 0.7, 0.8, 0.8],
        ];
        for (y, row) in want.iter().enumerate() {
            for (x, v) in row.iter().enumerate() {
                assert!((d.at(x, y) - v).abs() < 1e-6, "({x}, {y}): {}", d.at(x, y));
            }
        }
    }

    #[test]
    fn blur_keeps_the_mean_and_spreads_a_point_by_sigma() {
        let mut p = Plane::new(41, 41);
        p.data[20 * 41 + 20] = 1.0;
        let b = p.blurred(2.0);
        let sum: f32 = b.data.iter().sum();
        assert!((sum - 1.0).abs() < 1e-4, "{sum}");
        // Second moment along x of the blurred point: sigma^2.
        let var: f32 = (0..41)
            .flat_map(|y| (0..41).map(move |x| (x, y)))
            .map(|(x, y)| b.at(x, y) * (x as f32 - 20.0).powi(2))
            .sum();
        assert!((var - 4.0).abs() < 0.1, "{var}");
    }
}
