//! Per-camera ray tables: for every sub-sample and every pixel centre, the viewing ray that
//! `Intrinsics::project` maps back exactly onto it, computed once per rig.
//!
//! Rays are stored as undistorted normalised coordinates (x/z, y/z) in `f32`, which is exact to
//! about 1e-4 px. They are found by Newton's method on the drivers' own `Distortion::distort`,
//! warm-started from the neighbouring sample, which is far cheaper than `Intrinsics::ray` from
//! scratch and converges to the same inverse.

use drivers::camera::{Distortion, Intrinsics};
use rayon::prelude::*;

/// Side of a screen tile in pixels (the unit of the renderer's object binning).
pub(crate) const TILE: u32 = 16;

/// Convergence threshold of the inversion in normalised units (about 1e-10 px).
const TOLERANCE: f64 = 1e-13;
const MAX_ITERATIONS: usize = 30;

/// Offset of sub-sample `i` of `s` from the pixel centre: stratified, fixed, symmetric.
pub(crate) fn sample_offset(i: u32, s: u32) -> f64 {
    (i as f64 + 0.5) / s as f64 - 0.5
}

/// Undistorted normalised coordinates of the distorted ones `(xd, yd)`, starting from `guess`.
fn undistort_from(d: &Distortion, xd: f64, yd: f64, guess: (f64, f64)) -> (f64, f64) {
    let (mut x, mut y) = guess;
    for _ in 0..MAX_ITERATIONS {
        let (fx, fy) = d.distort(x, y);
        let (ex, ey) = (fx - xd, fy - yd);
        if ex.abs().max(ey.abs()) < TOLERANCE {
            break;
        }
        let h = 1e-7;
        let (ax, ay) = d.distort(x + h, y);
        let (bx, by) = d.distort(x, y + h);
        let (j11, j21, j12, j22) = ((ax - fx) / h, (ay - fy) / h, (bx - fx) / h, (by - fy) / h);
        let det = j11 * j22 - j12 * j21;
        x -= (j22 * ex - j12 * ey) / det;
        y -= (-j21 * ex + j11 * ey) / det;
    }
    (x, y)
}

/// Undistorted normalised coordinates of consecutive pixel positions `(u0 + k * du, v)`, each
/// solve warm-started from the previous one.
fn solve_row(cam: &Intrinsics, u0: f64, du: f64, v: f64, n: usize, out: &mut [[f32; 2]]) {
    let yd = (v - cam.cy) / cam.fy;
    let mut guess = None;
    for (k, slot) in out.iter_mut().take(n).enumerate() {
        let xd = (u0 + k as f64 * du - cam.cx) / cam.fx;
        let sol = undistort_from(&cam.distortion, xd, yd, guess.unwrap_or((xd, yd)));
        guess = Some(sol);
        *slot = [sol.0 as f32, sol.1 as f32];
    }
}

/// The rays of one camera.
#[derive(Clone)]
pub(crate) struct RayTable {
    pub width: u32,
    pub height: u32,
    /// Sub-samples per pixel side.
    pub samples: u32,
    /// Pixel-major: pixel (u, v) owns `samples^2` entries from `(v * width + u) * samples^2`, row of
    /// sub-samples by row.
    rays: Vec<[f32; 2]>,
    centres: Vec<[f32; 2]>,
    pub tiles_x: u32,
    /// Per tile, the box `[x0, y0, x1, y1]` in normalised coordinates holding all of its rays.
    tile_boxes: Vec<[f64; 4]>,
}

/// Millions of rays are no use in debug output: the size says what the table is.
impl std::fmt::Debug for RayTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RayTable")
            .field("width", &self.width)
            .field("height", &self.height)
            .field("samples", &self.samples)
            .finish_non_exhaustive()
    }
}

impl RayTable {
    pub fn new(cam: &Intrinsics, samples: u32) -> Self {
        let (w, h, s) = (cam.width as usize, cam.height as usize, samples as usize);
        let mut rays = vec![[0f32; 2]; w * h * s * s];
        rays.par_chunks_mut(w * s * s)
            .enumerate()
            .for_each(|(v, chunk)| {
                let mut line = vec![[0f32; 2]; w * s];
                for j in 0..s {
                    let vs = v as f64 + sample_offset(j as u32, samples);
                    solve_row(
                        cam,
                        sample_offset(0, samples),
                        1.0 / s as f64,
                        vs,
                        w * s,
                        &mut line,
                    );
                    for (c, ray) in line.iter().enumerate() {
                        let (u, i) = (c / s, c % s);
                        chunk[u * s * s + j * s + i] = *ray;
                    }
                }
            });
        let mut centres = vec![[0f32; 2]; w * h];
        centres
            .par_chunks_mut(w)
            .enumerate()
            .for_each(|(v, row)| solve_row(cam, 0.0, 1.0, v as f64, w, row));
        let (tiles_x, tiles_y) = (cam.width.div_ceil(TILE), cam.height.div_ceil(TILE));
        let mut table = RayTable {
            width: cam.width,
            height: cam.height,
            samples,
            rays,
            centres,
            tiles_x,
            tile_boxes: Vec::new(),
        };
        table.tile_boxes = (0..tiles_x * tiles_y)
            .into_par_iter()
            .map(|t| table.tile_box(t))
            .collect();
        table
    }

    fn tile_box(&self, tile: u32) -> [f64; 4] {
        let (tx, ty) = (tile % self.tiles_x, tile / self.tiles_x);
        let mut b = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for v in ty * TILE..((ty + 1) * TILE).min(self.height) {
            for u in tx * TILE..((tx + 1) * TILE).min(self.width) {
                for r in self
                    .pixel_samples(u, v)
                    .iter()
                    .chain([&self.centres[(v * self.width + u) as usize]])
                {
                    let (x, y) = (r[0] as f64, r[1] as f64);
                    b = [b[0].min(x), b[1].min(y), b[2].max(x), b[3].max(y)];
                }
            }
        }
        b
    }

    /// The sub-sample rays of pixel (u, v).
    pub fn pixel_samples(&self, u: u32, v: u32) -> &[[f32; 2]] {
        let n = (self.samples * self.samples) as usize;
        let start = (v * self.width + u) as usize * n;
        &self.rays[start..start + n]
    }

    /// The ray through the centre of pixel (u, v).
    pub fn centre(&self, u: u32, v: u32) -> [f32; 2] {
        self.centres[(v * self.width + u) as usize]
    }

    pub fn tile_of(&self, u: u32, v: u32) -> usize {
        ((v / TILE) * self.tiles_x + u / TILE) as usize
    }

    pub fn tile_boxes(&self) -> &[[f64; 4]] {
        &self.tile_boxes
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use drivers::camera::StereoCalibration;
    use nalgebra::Point3;

    fn reprojection_error(cam: &Intrinsics, ray: [f32; 2], u: f64, v: f64, depth: f64) -> f64 {
        let p = Point3::new(ray[0] as f64, ray[1] as f64, 1.0) * depth;
        let px = cam.project(&p).unwrap();
        (px.x - u).hypot(px.y - v)
    }

    #[test]
    fn ray_tables_invert_project_to_a_hundredth_of_a_pixel() {
        let rig = StereoCalibration::zed2_hd();
        for (cam, s) in [(rig.left, 2), (rig.right, 3)] {
            let table = RayTable::new(&cam, s);
            let mut worst: f64 = 0.0;
            let mut checked = 0;
            for v in (0..cam.height).step_by(7) {
                for u in (0..cam.width).step_by(5) {
                    let depth = 0.3 + 0.001 * (u % 500) as f64;
                    for j in 0..s {
                        for i in 0..s {
                            let ray = table.pixel_samples(u, v)[(j * s + i) as usize];
                            let (us, vs) = (
                                u as f64 + sample_offset(i, s),
                                v as f64 + sample_offset(j, s),
                            );
                            worst = worst.max(reprojection_error(&cam, ray, us, vs, depth));
                            checked += 1;
                        }
                    }
                    worst = worst.max(reprojection_error(
                        &cam,
                        table.centre(u, v),
                        u as f64,
                        v as f64,
                        depth,
                    ));
                }
            }
            assert!(checked > 100_000);
            assert!(worst < 0.01, "worst reprojection error {worst} px");
            // The corners, where distortion is strongest.
            for (u, v) in [
                (0, 0),
                (cam.width - 1, 0),
                (0, cam.height - 1),
                (cam.width - 1, cam.height - 1),
            ] {
                let e = reprojection_error(&cam, table.centre(u, v), u as f64, v as f64, 1.0);
                assert!(e < 0.01, "corner ({u}, {v}): {e} px");
            }
            // Tile boxes hold every ray of their tile.
            let b = table.tile_boxes()[table.tile_of(100, 50)];
            let r = table.pixel_samples(100, 50)[0];
            assert!(
                b[0] <= r[0] as f64
                    && r[0] as f64 <= b[2]
                    && b[1] <= r[1] as f64
                    && r[1] as f64 <= b[3]
            );
        }
    }
}
