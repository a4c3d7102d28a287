//! The Gaussian scale space of an image patch and its difference-of-Gaussian (DoG) stack (Lowe 2004,
//! Sec. 3): octaves of `layers + 3` images blurred by sigma0 k^i, k = 2^(1/layers), each octave
//! starting from the previous one's image of twice sigma0 taken every second pixel.

use image::RgbImage;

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

    /// Twice the size, bilinear (Lowe's doubled first octave).
    fn doubled(&self) -> Plane {
        let (w, h) = (self.width * 2, self.height * 2);
        let mut out = Plane::new(w, h);
        for y in 0..h {
            let fy = (y as f32 * 0.5).min((self.height - 1) as f32);
            let (y0, ty) = (fy as usize, fy.fract());
            let y1 = (y0 + 1).min(self.height - 1);
            for x in 0..w {
                let fx = (x as f32 * 0.5).min((self.width - 1) as f32);
                let (x0, tx) = (fx as usize, fx.fract());
                let x1 = (x0 + 1).min(self.width - 1);
                let top = self.at(x0, y0) * (1.0 - tx) + self.at(x1, y0) * tx;
                let bottom = self.at(x0, y1) * (1.0 - tx) + self.at(x1, y1) * tx;
                out.data[y * w + x] = top * (1.0 - ty) + bottom * ty;
            }
        }
        out
    }

    /// Separable Gaussian blur of standard deviation `sigma`, borders replicated.
    pub fn blurred(&self, sigma: f32) -> Plane {
        let r = (3.0 * sigma).ceil().max(1.0) as i64;
        let kernel: Vec<f32> = (-r..=r)
            .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
            .collect();
        let norm: f32 = kernel.iter().sum();
        let kernel: Vec<f32> = kernel.iter().map(|k| k / norm).collect();
        let (w, h) = (self.width as i64, self.height as i64);
        let mut tmp = Plane::new(self.width, self.height);
        // Each row padded by r replicated pixels a side, so the inner loop reads without bounds.
        let mut padded = vec![0f32; self.width + 2 * r as usize];
        for y in 0..h {
            let row = &self.data[(y * w) as usize..((y + 1) * w) as usize];
            let (first, last) = (row[0], row[row.len() - 1]);
            padded[..r as usize].fill(first);
            padded[r as usize..r as usize + row.len()].copy_from_slice(row);
            padded[r as usize + row.len()..].fill(last);
            let dst = &mut tmp.data[(y * w) as usize..((y + 1) * w) as usize];
            for (k, kv) in kernel.iter().enumerate() {
                for (d, s) in dst.iter_mut().zip(&padded[k..k + row.len()]) {
                    *d += kv * s;
                }
            }
        }
        let mut out = Plane::new(self.width, self.height);
        for y in 0..h {
            let dst = &mut out.data[(y * w) as usize..((y + 1) * w) as usize];
            for (k, kv) in kernel.iter().enumerate() {
                let yy = (y + k as i64 - r).clamp(0, h - 1);
                let src = &tmp.data[(yy * w) as usize..((yy + 1) * w) as usize];
                for (d, s) in dst.iter_mut().zip(src) {
                    *d += kv * s;
                }
            }
        }
        out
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

/// The Gaussian and DoG stacks of every octave.
pub struct ScaleSpace {
    pub params: ScaleParams,
    /// `gauss[o][i]`, i in 0..layers + 3.
    pub gauss: Vec<Vec<Plane>>,
    /// `dog[o][i] = gauss[o][i + 1] - gauss[o][i]`, i in 0..layers + 2.
    pub dog: Vec<Vec<Plane>>,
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
                        data: w[1]
                            .data
                            .iter()
                            .zip(&w[0].data)
                            .map(|(a, b)| a - b)
                            .collect(),
                    })
                    .collect()
            })
            .collect();
        ScaleSpace { params, gauss, dog }
    }

    /// Pixels of the input patch a pixel of octave `o` spans.
    pub fn octave_step(&self, o: usize) -> f64 {
        let base = if self.params.double_first { 0.5 } else { 1.0 };
        base * (1u64 << o) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
