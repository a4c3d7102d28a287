//! The virtual crop row: targets of one crop with ground truth, leaves that partly hide them, a
//! textured backdrop, and the light, all generated deterministically from a seed.
//!
//! Frames and units: the robot's base frame (x forward towards the row, y left, z up), metres.
//! The camera is expected to look from about (0.05, 0, 0.46) along +x; generation checks visibility
//! from there (see [`RowConfig`]).
//!
//! # Domains
//!
//! [`Domain::Nominal`] is the row the localisation methods were developed on. [`Domain::Shifted`]
//! draws, from a stream of its own (the nominal draws stay as they are), what that row never
//! shows, so that a method tuned on the nominal row can be checked on fruit it was not made for.
//! Its ranges (all uniform unless said otherwise):
//!
//! - **Tomato and Camellia shapes:** ellipsoids of mean radius 30-45 mm (tomato) or 20-30 mm
//!   (Camellia), polar semi-axis `a (1 + e)` with `e` in -0.25..0.25 (oblate to prolate), the two
//!   equatorial ones `a` times 0.97-1.03 each; the polar (stem) axis tilted 0-90 degrees from the
//!   vertical (uniform over the upper hemisphere) and turned at random about it; the stem or
//!   peduncle at the pole, within 20 degrees of its axis. The truth is the body's centre and mean
//!   semi-axis.
//! - **Lumpy surfaces:** with probability 0.6 (tomato, 4-6 lobes) or 0.5 (Camellia, 3-4 lobes),
//!   lobes round the body's equator: ellipsoids standing 2-6 % of the mean radius out of the body,
//!   radial semi-axes 45-60 % of the body's extent there, tangential 1.1 times that, polar 75-90 % of
//!   the body's, spaced evenly with +-0.15 rad jitter.
//! - **Goji clusters:** 6-16 berries (nominal 8-14) of radius 2.5-5.5 mm (nominal 3-5), elongated
//!   1.1-1.8 times (nominal 1.3) along their radial direction, on a shell of mean radius 10-18 mm
//!   (nominal 12-16) flattened or stretched by up to 25 % along a random axis, directions jittered
//!   up to 0.2 rad and distances +-10 %; the truth is the berries' centroid, as in the nominal row.
//! - **Partial ripeness:** a target fruit's ripe colour turns into an unripe one (tomato
//!   yellow-green (0.42, 0.46, 0.10), Camellia green (0.38, 0.42, 0.16), each +-10 %) towards the
//!   stem end, at 0-1.3 times the polar semi-axis above the centre, over a band of 0.3-0.6 of it; a
//!   goji berry is unripe (30-100 % of the way from orange to (0.60, 0.50, 0.10)) with probability
//!   0.25; a sugarcane node's yellow is mixed 0-50 % towards green (0.45, 0.50, 0.20).
//! - **Touching fruit:** beside each tomato or Camellia target with probability 0.35, an unripe
//!   fruit (scenery, never a target) of 0.7-1.0 times its radius, pressed against it (centres
//!   97-100 % of the summed radii apart) within 30 degrees of the row's plane, its ripe colour on
//!   0-40 % of it; kept only where it is 3 mm clear of every other target and the leaves' cover
//!   limit holds.
//! - **Backgrounds in the fruit's hues:** the wall mottled in two of red-brown soil
//!   (0.42, 0.24, 0.14), dry leaves (0.55, 0.32, 0.12) and bark (0.30, 0.18, 0.11), the ground soil
//!   mottled with dry leaves, each +-15 % in brightness; 1-3 upright bark trunks (radius 20-50 mm)
//!   between the targets and the wall; each leaf dry (albedo R 0.40-0.60, G 0.24-0.38,
//!   B 0.08-0.15) with probability 0.35.
//! - **Light:** under [`Light::Sun`], with probability 1/3 backlight (the sun behind the row,
//!   20-45 degrees up, within 40 degrees of the view axis), else the sun behind the camera at
//!   30-70 degrees up within 60 degrees of the view axis; fruit highlights 1-3 times the nominal
//!   weight at 0.3-1 times the nominal exponent (stronger, wider speculars).
//! - **Camera** ([`Look`]): exposure log-uniform 0.55-1.8 (about -0.9 to +0.85 EV, so highlights and
//!   dark fronts clip), white balance gains of red and blue 0.85-1.15 against green, vignetting
//!   `1 / (1 + k (x^2 + y^2))^2` with k = 0-0.3.

mod background;
mod board;
mod crops;
mod geometry;
mod layout;
mod leaves;
pub(crate) mod linalg;
mod sampling;
mod scene;
mod shift;
mod sugarcane;
#[cfg(test)]
mod tests;
mod texture;

pub use board::Chessboard;
pub(crate) use scene::Object;
pub use shift::{Domain, Look};

use crops::{Built, Fruit, Planting};
use drivers::crop::Crop;
use geometry::Shape;
use layout::Region;
use leaves::Cover;
use nalgebra::{Point3, Rotation3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use scene::Role;
use serde::{Deserialize, Serialize};

/// Layouts tried before giving up on targets hidden by others' stems, branches or stalks.
const LAYOUT_ATTEMPTS: usize = 10;
/// The largest share of a target that other plants' geometry (not leaves) may hide in any view.
const MAX_HIDDEN_BY_OTHERS: f64 = 0.25;

/// The light over the row.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Light {
    /// Direct sun from above and behind-left of the camera, with hard shadows, plus sky ambient.
    Sun,
    /// Overcast: ambient light only, dimmer overall, no shadows or highlights.
    Shade,
}

/// What to generate.
///
/// With the default region every crop fits 12 targets for any seed (checked for 2000 seeds per crop).
/// More fit for nearly every seed up to 18 tomatoes, 20 sugarcane nodes, 24 goji clusters and 30
/// camellia fruits; beyond about 20, 22, 30 and 34 respectively [`World::generate`] reports
/// [`WorldError::TooMany`] for most seeds.
#[derive(Clone, Debug)]
pub struct RowConfig {
    pub crop: Crop,
    pub targets: usize,
    pub seed: u64,
    pub light: Light,
    /// The nominal row, or the shifted one (module doc).
    pub domain: Domain,
    /// The box of target centres (base frame).
    pub region_min: Vector3<f64>,
    pub region_max: Vector3<f64>,
}

impl RowConfig {
    /// Sun, the nominal domain, and target centres in x 0.50-0.62, y +-0.28, z 0.30-0.62 (0.40-0.60 m in front of the
    /// camera).
    pub fn new(crop: Crop, targets: usize, seed: u64) -> Self {
        Self {
            crop,
            targets,
            seed,
            light: Light::Sun,
            domain: Domain::Nominal,
            region_min: Vector3::new(0.50, -0.28, 0.30),
            region_max: Vector3::new(0.62, 0.28, 0.62),
        }
    }
}

/// Ground truth of one target (base frame): the fruit centre and mean radius, the centroid of a goji
/// cluster and shell radius plus mean berry radius, or the sugarcane node's point on the stalk axis
/// and the stalk radius.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetTruth {
    pub id: usize,
    pub centre: Point3<f64>,
    pub radius: f64,
    pub picked: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error("a row needs at least one target (targets = 0)")]
    NoTargets,
    #[error("bad target region: {0}")]
    BadRegion(String),
    #[error(
        "cannot place {requested} {crop} targets apart in the region (the best layout held {placed}); \
         about {max_fit} fit in the default region"
    )]
    TooMany {
        crop: Crop,
        requested: usize,
        placed: usize,
        max_fit: usize,
    },
    #[error(
        "cannot lay out {requested} {crop} targets without another plant's stems hiding one of them; \
         use fewer targets or a larger region"
    )]
    Crowded { crop: Crop, requested: usize },
}

/// The typical most targets that fit in the default region, for error messages.
fn max_fit(crop: Crop) -> usize {
    match crop {
        Crop::Tomato => 20,
        Crop::Sugarcane => 22,
        Crop::Goji => 30,
        Crop::Camellia => 34,
    }
}

/// The generated row. Cloning is cheap enough for a what-if copy (a few hundred primitives).
#[derive(Clone, Debug)]
pub struct World {
    crop: Crop,
    light: Light,
    /// Where the sunlight travels, where the shifted row moves the sun; `None`: the renderer's
    /// nominal sun.
    sun: Option<Vector3<f64>>,
    /// The camera's response, where the shifted row changes it.
    look: Option<Look>,
    targets: Vec<TargetTruth>,
    objects: Vec<Object>,
}

impl World {
    /// Generates the row of `cfg`, deterministically from `cfg.seed`.
    pub fn generate(cfg: &RowConfig) -> Result<World, WorldError> {
        if cfg.targets == 0 {
            return Err(WorldError::NoTargets);
        }
        let region = check_region(cfg)?;
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let mut shift = match cfg.domain {
            Domain::Nominal => None,
            Domain::Shifted => Some(ChaCha8Rng::seed_from_u64(cfg.seed ^ shift::SALT)),
        };
        let (planting, mut cover) = lay_out(cfg, &region, &mut rng, shift.as_mut())?;
        let Planting {
            mut targets,
            scenery,
            stalks,
        } = planting;
        if let (Some(s), Crop::Sugarcane) = (shift.as_mut(), cfg.crop) {
            shift::recolour_nodes(s, &mut targets);
        }
        let mut objects: Vec<Object> = targets
            .iter()
            .flat_map(|t| t.objects.iter().cloned())
            .chain(scenery)
            .collect();
        match shift.as_mut() {
            None => {
                objects.push(background::wall(&mut rng, background::WALL_X));
                objects.push(background::ground(&mut rng));
            }
            Some(s) => {
                shift::backdrop(s, &mut rng, &targets, &mut objects);
                shift::neighbours(s, &mut rng, cfg.crop, &targets, &mut objects, &mut cover);
            }
        }
        leaves::grow(
            &mut rng,
            cfg.crop,
            &targets,
            &stalks,
            &mut objects,
            &mut cover,
        );
        let (sun, look) = match shift.as_mut() {
            None => (None, None),
            Some(s) => {
                shift::dry_leaves(s, &mut objects);
                (shift::sun(s, cfg.light), Some(shift::look(s)))
            }
        };
        Ok(World {
            crop: cfg.crop,
            light: cfg.light,
            sun,
            look,
            targets: targets.iter().map(|t| t.truth).collect(),
            objects,
        })
    }

    /// One textured camellia-coloured sphere as target 0 in front of the usual wall and ground, no
    /// leaves, sun: for geometric tests of the camera model.
    pub fn single_sphere(centre: Point3<f64>, radius: f64) -> World {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let sphere = Object::new(
            Shape::sphere(centre, radius),
            texture::Material::matte(
                Vector3::new(0.65, 0.28, 0.10),
                sampling::noise_offset(&mut rng),
            ),
            sampling::local_frame(&centre, &Rotation3::identity()),
            Role::Target(0),
        );
        World {
            crop: Crop::Camellia,
            light: Light::Sun,
            sun: None,
            look: None,
            targets: vec![TargetTruth {
                id: 0,
                centre,
                radius,
                picked: false,
            }],
            objects: vec![
                sphere,
                background::wall(&mut rng, background::WALL_X),
                background::ground(&mut rng),
            ],
        }
    }

    /// Only a fronto-parallel, richly textured plane at base x = `depth_x` (no targets, no ground),
    /// for disparity tests. Its crop is nominally tomato.
    pub fn flat_plane(depth_x: f64) -> World {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        World {
            crop: Crop::Tomato,
            light: Light::Sun,
            sun: None,
            look: None,
            targets: Vec::new(),
            objects: vec![background::wall(&mut rng, depth_x)],
        }
    }

    pub fn crop(&self) -> Crop {
        self.crop
    }

    pub fn light(&self) -> Light {
        self.light
    }

    /// The direction the sunlight travels where the shifted row moved the sun (unit, base frame).
    pub fn sun_travel(&self) -> Option<Vector3<f64>> {
        self.sun
    }

    /// The camera's response where the shifted row changes it.
    pub fn look(&self) -> Option<Look> {
        self.look
    }

    pub fn targets(&self) -> &[TargetTruth] {
        &self.targets
    }

    /// Marks target `id` picked and removes its geometry (fruit, calyx, peduncle; a goji cluster's
    /// berries; a sugarcane node ring, leaving the bare stalk). `false` if `id` is unknown or was
    /// already picked.
    pub fn pick(&mut self, id: usize) -> bool {
        match self.targets.iter_mut().find(|t| t.id == id) {
            Some(t) if !t.picked => {
                t.picked = true;
                self.objects.retain(|o| o.group() != Some(id));
                true
            }
            _ => false,
        }
    }

    pub(crate) fn objects(&self) -> &[Object] {
        &self.objects
    }

    /// The same row seen through another camera response.
    #[cfg(test)]
    pub(crate) fn with_look(self, look: Option<Look>) -> World {
        World { look, ..self }
    }

    /// A copy with every leaf removed, to measure how much the leaves hide.
    #[cfg(test)]
    pub(crate) fn without_leaves(&self) -> World {
        let mut w = self.clone();
        w.objects.retain(|o| o.role != Role::Leaf);
        w
    }
}

/// Checks that the region is a proper box between the ground and the wall.
fn check_region(cfg: &RowConfig) -> Result<Region, WorldError> {
    let (min, max) = (cfg.region_min, cfg.region_max);
    let bad = |s: String| Err(WorldError::BadRegion(s));
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        if !(min[i].is_finite() && max[i].is_finite()) {
            return bad(format!(
                "region_min.{axis} = {} and region_max.{axis} = {} must be finite",
                min[i], max[i]
            ));
        }
        if min[i] >= max[i] {
            return bad(format!(
                "region_min.{axis} = {} is not below region_max.{axis} = {}",
                min[i], max[i]
            ));
        }
    }
    if max.x > background::WALL_X - 0.08 {
        return bad(format!(
            "region_max.x = {} leaves no room before the wall at x = {}",
            max.x,
            background::WALL_X
        ));
    }
    if min.z < 0.06 || max.z > 0.94 {
        return bad(format!(
            "z from {} to {} must stay within 0.06-0.94 m (above the ground, below the stalk tops)",
            min.z, max.z
        ));
    }
    Ok(Region { min, max })
}

/// The targets and the plants they grow on, laid out so that no target hides another and no other
/// plant part hides more than [`MAX_HIDDEN_BY_OTHERS`] of one.
fn lay_out(
    cfg: &RowConfig,
    region: &Region,
    rng: &mut ChaCha8Rng,
    mut shift: Option<&mut ChaCha8Rng>,
) -> Result<(Planting, Cover), WorldError> {
    let n = cfg.targets;
    let too_many = |placed| WorldError::TooMany {
        crop: cfg.crop,
        requested: n,
        placed,
        max_fit: max_fit(cfg.crop),
    };
    for _ in 0..LAYOUT_ATTEMPTS {
        let planting = match Fruit::of(cfg.crop) {
            Some(fruit) => {
                let targets = layout::place(
                    n,
                    region,
                    rng,
                    |rng, id| fruit.build(id, region.sample(rng), rng, shift.as_deref_mut()),
                    Built::footprint,
                )
                .map_err(too_many)?;
                let scenery = if fruit == Fruit::Goji {
                    match branches(&targets, rng) {
                        Some(s) => s,
                        None => continue,
                    }
                } else {
                    Vec::new()
                };
                Planting {
                    targets,
                    scenery,
                    stalks: Vec::new(),
                }
            }
            None => sugarcane::build(n, region, rng).map_err(too_many)?,
        };
        let cover = Cover::new(&planting.targets);
        let plants: Vec<Object> = planting
            .targets
            .iter()
            .flat_map(|t| t.objects.iter().cloned())
            .chain(planting.scenery.iter().cloned())
            .collect();
        if cover.worst_hidden_by(&planting.targets, &plants) <= MAX_HIDDEN_BY_OTHERS {
            return Ok((planting, cover));
        }
    }
    Err(WorldError::Crowded {
        crop: cfg.crop,
        requested: n,
    })
}

/// The branches of all goji clusters, each clear of the other clusters.
fn branches(targets: &[Built], rng: &mut ChaCha8Rng) -> Option<Vec<Object>> {
    let mut out = Vec::new();
    for (k, t) in targets.iter().enumerate() {
        let others: Vec<_> = targets
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != k)
            .map(|(_, o)| o.footprint())
            .collect();
        out.extend(crops::goji_branch(t, &others, rng)?);
    }
    Some(out)
}
