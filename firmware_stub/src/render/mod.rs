//! A ray-casting stereo renderer of the virtual row, sharing the drivers' camera model exactly.
//!
//! Each pixel averages `S x S` stratified sub-samples, each cast along the ray that
//! `Intrinsics::project` maps back onto it (distortion included; see [`camera`]). Hits are shaded
//! under the world's light (see [`shading`]), passed through the camera's response where the world
//! sets one (exposure, white balance, vignetting: [`crate::world::Look`]), gamma-encoded to 8 bits and
//! given Gaussian sensor noise. A per-pixel id map from the pixel-centre ray tells which target each pixel shows.
//!
//! Speed comes from precomputed ray tables, a screen-space tile grid of bounding spheres, a sun-space
//! grid for shadow rays, and rayon over rows.

mod accel;
mod camera;
mod shading;
#[cfg(test)]
mod tests;
mod trace;

use crate::world::World;
use crate::world::linalg::{add, mat_mul, normalize, scale, v3};
use accel::TileBins;
use camera::RayTable;
use drivers::camera::StereoCalibration;
use image::RgbImage;
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion};
use rayon::prelude::*;
use shading::{SensorNoise, encode};
use trace::Scene;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderOptions {
    /// Sub-samples per pixel side (2 means 2x2); 0 counts as 1.
    pub supersample: u32,
    /// Standard deviation of the sensor noise, in 8-bit units.
    pub noise_sigma: f64,
    /// Seeds the noise, together with each frame's seed.
    pub seed: u64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            supersample: 2,
            noise_sigma: 1.5,
            seed: 0,
        }
    }
}

/// Per pixel, which target it shows: 0 for none, `k + 1` for target id `k` (from the pixel-centre
/// ray, direct visibility; stems, calyces and branches are not targets).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct IdMap {
    pub width: u32,
    pub height: u32,
    pub ids: Vec<u32>,
}

impl IdMap {
    pub fn get(&self, x: u32, y: u32) -> u32 {
        self.ids[(y * self.width + x) as usize]
    }
}

#[derive(Clone, Debug)]
pub struct StereoRender {
    pub left: RgbImage,
    pub right: RgbImage,
    pub left_ids: IdMap,
    pub right_ids: IdMap,
}

/// The rig with its ray tables, built once and reused for every frame.
#[derive(Clone, Debug)]
pub struct StereoRenderer {
    rig: StereoCalibration,
    opts: RenderOptions,
    left: RayTable,
    right: RayTable,
    /// Pose of the right camera in the left camera's frame.
    right_in_left: Isometry3<f64>,
}

impl StereoRenderer {
    pub fn new(rig: StereoCalibration, opts: RenderOptions) -> Self {
        let s = opts.supersample.max(1);
        let left_to_right = Isometry3::from_parts(
            Translation3::from(rig.translation),
            UnitQuaternion::from_rotation_matrix(&rig.rotation),
        );
        Self {
            left: RayTable::new(&rig.left, s),
            right: RayTable::new(&rig.right, s),
            right_in_left: left_to_right.inverse(),
            rig,
            opts,
        }
    }

    pub fn rig(&self) -> &StereoCalibration {
        &self.rig
    }

    /// Renders both cameras with the left one at `left_camera_in_base` (T_base_left); the noise is
    /// seeded by `opts.seed ^ frame_seed`.
    pub fn render(
        &self,
        world: &World,
        left_camera_in_base: &Isometry3<f64>,
        frame_seed: u64,
    ) -> StereoRender {
        let scene = Scene::new(world);
        let seed = self.opts.seed ^ frame_seed;
        let (left, left_ids) = self.view(&scene, &self.left, left_camera_in_base, Some((seed, 0)));
        let right_pose = left_camera_in_base * self.right_in_left;
        let (right, right_ids) = self.view(&scene, &self.right, &right_pose, Some((seed, 1)));
        StereoRender {
            left: left.expect("shaded view has an image"),
            right: right.expect("shaded view has an image"),
            left_ids,
            right_ids,
        }
    }

    /// Only the left camera's image and id map (the same as [`Self::render`]'s left ones): what a
    /// monocular detector's data set needs, at half the cost.
    pub fn render_left(
        &self,
        world: &World,
        left_camera_in_base: &Isometry3<f64>,
        frame_seed: u64,
    ) -> (RgbImage, IdMap) {
        let scene = Scene::new(world);
        let seed = self.opts.seed ^ frame_seed;
        let (left, ids) = self.view(&scene, &self.left, left_camera_in_base, Some((seed, 0)));
        (left.expect("shaded view has an image"), ids)
    }

    /// Only the id maps (left, right): what the visibility tests need, without shading.
    #[cfg(test)]
    fn render_ids(&self, world: &World, left_camera_in_base: &Isometry3<f64>) -> (IdMap, IdMap) {
        let scene = Scene::new(world);
        let (_, left) = self.view(&scene, &self.left, left_camera_in_base, None);
        let (_, right) = self.view(
            &scene,
            &self.right,
            &(left_camera_in_base * self.right_in_left),
            None,
        );
        (left, right)
    }

    /// One camera's id map and, when `shade` carries (noise seed, camera index), its image.
    fn view(
        &self,
        scene: &Scene,
        table: &RayTable,
        pose: &Isometry3<f64>,
        shade: Option<(u64, u64)>,
    ) -> (Option<RgbImage>, IdMap) {
        let bins = TileBins::build(scene.objects(), table, pose);
        let (w, h) = (table.width, table.height);
        let rot: Matrix3<f64> = *pose.rotation.to_rotation_matrix().matrix();
        let origin = v3(&pose.translation.vector);
        let dir = |r: &[f32; 2]| normalize(mat_mul(&rot, [r[0] as f64, r[1] as f64, 1.0]));
        let samples = (table.samples * table.samples) as f64;
        let look = scene.look();
        let row = |v: u32, id_row: &mut [u32], rgb_row: Option<&mut [u8]>| {
            for u in 0..w {
                let tile = bins.get(table.tile_of(u, v));
                let hit = scene.closest(origin, dir(&table.centre(u, v)), tile);
                id_row[u as usize] = hit
                    .and_then(|(i, _)| scene.objects()[i as usize].target_id())
                    .map_or(0, |k| k as u32 + 1);
            }
            let (Some(rgb_row), Some((seed, cam))) = (rgb_row, shade) else {
                return;
            };
            let mut noise = SensorNoise::for_row(seed, cam, v, self.opts.noise_sigma);
            for (u, px) in (0..w).zip(rgb_row.chunks_exact_mut(3)) {
                let tile = bins.get(table.tile_of(u, v));
                let mut sum = [0.0; 3];
                for r in table.pixel_samples(u, v) {
                    sum = add(sum, scene.radiance(origin, dir(r), tile));
                }
                let mut mean = scale(sum, 1.0 / samples);
                if let Some(look) = &look {
                    mean = look.apply(mean, table.centre(u, v));
                }
                for (c, out) in px.iter_mut().enumerate() {
                    *out = (encode(mean[c]) + noise.next()).round().clamp(0.0, 255.0) as u8;
                }
            }
        };
        let mut ids = vec![0u32; (w * h) as usize];
        let image = if shade.is_some() {
            let mut rgb = vec![0u8; (w * h * 3) as usize];
            rgb.par_chunks_mut(w as usize * 3)
                .zip(ids.par_chunks_mut(w as usize))
                .enumerate()
                .for_each(|(v, (rgb_row, id_row))| row(v as u32, id_row, Some(rgb_row)));
            Some(RgbImage::from_raw(w, h, rgb).expect("buffer matches the image size"))
        } else {
            ids.par_chunks_mut(w as usize)
                .enumerate()
                .for_each(|(v, id_row)| row(v as u32, id_row, None));
            None
        };
        (
            image,
            IdMap {
                width: w,
                height: h,
                ids,
            },
        )
    }
}
