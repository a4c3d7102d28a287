//! The shifted domain: the same row with fruit, backgrounds, light and camera our nominal row never
//! shows, to check that localisation holds beyond the renderer it was tuned on (issue 16). Every
//! draw of the shift comes from its own ChaCha8 stream (seeded with the scene seed xor [`SALT`]), so
//! the nominal row's draws are untouched. The ranges are listed in the [`super`] module doc.

use super::Light;
use super::background::WALL_X;
use super::crops::{Built, PEDUNCLE_GREEN, STEM_BROWN, calyx, rod, truth};
use super::geometry::{Cylinder, Ellipsoid, Shape};
use super::leaves::Cover;
use super::linalg::V3;
use super::sampling::{local_frame, noise_offset, random_rotation, tilted, uniform, vary};
use super::scene::{Object, Role};
use super::texture::{Material, Pattern};
use drivers::crop::Crop;
use nalgebra::{Point3, Rotation3, Vector3};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// Mixed into the scene seed for the shift's own stream.
pub(crate) const SALT: u64 = 0x5d1f_7ed0_0da1_c0de;

/// Which row to draw.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Domain {
    /// Today's row, bit for bit.
    #[default]
    Nominal,
    /// Shapes, colours, backgrounds, light and camera beyond the nominal row's (module doc).
    Shifted,
}

impl Domain {
    pub fn name(self) -> &'static str {
        match self {
            Domain::Nominal => "nominal",
            Domain::Shifted => "shifted",
        }
    }
}

impl std::fmt::Display for Domain {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The camera's response in a shifted scene, applied to the linear radiance of every pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Look {
    /// Exposure times white balance, per channel (R, G, B).
    pub gain: [f64; 3],
    /// Vignetting strength `k`: a pixel whose ray has normalised coordinates (x, y) gets
    /// `1 / (1 + k (x^2 + y^2))^2` of its radiance (the natural cos^4 fall-off has k = 1).
    pub vignette: f64,
}

impl Look {
    #[inline(always)]
    pub(crate) fn apply(&self, linear: V3, ray: [f32; 2]) -> V3 {
        let (x, y) = (ray[0] as f64, ray[1] as f64);
        let fall = 1.0 / (1.0 + self.vignette * (x * x + y * y)).powi(2);
        std::array::from_fn(|c| linear[c] * self.gain[c] * fall)
    }
}

/// Largest relative difference of a fruit's polar semi-axis from its equatorial ones.
const MAX_ECCENTRICITY: f64 = 0.25;

const TOMATO_RED: [f64; 3] = [0.72, 0.07, 0.04];
const TOMATO_UNRIPE: [f64; 3] = [0.42, 0.46, 0.10];
const CAMELLIA_RED_BROWN: [f64; 3] = [0.65, 0.28, 0.10];
const CAMELLIA_UNRIPE: [f64; 3] = [0.38, 0.42, 0.16];
const GOJI_ORANGE: [f64; 3] = [0.85, 0.20, 0.04];
const GOJI_UNRIPE: [f64; 3] = [0.60, 0.50, 0.10];
const NODE_GREEN: [f64; 3] = [0.45, 0.50, 0.20];
const NEIGHBOUR_GREEN: [f64; 3] = [0.28, 0.45, 0.10];
const SOIL_RED_BROWN: [f64; 3] = [0.42, 0.24, 0.14];
const DRY_LEAF: [f64; 3] = [0.55, 0.32, 0.12];
const BARK: [f64; 3] = [0.30, 0.18, 0.11];

/// A fruit's semi-axes of mean `r`: equatorial `a U(0.97, 1.03)` each, polar `a (1 + e)` with
/// `e ~ U(-0.25, 0.25)` (oblate below 0, prolate above), scaled so that their mean is `r`.
fn body_axes(s: &mut ChaCha8Rng, r: f64) -> Vector3<f64> {
    let e = uniform(s, -MAX_ECCENTRICITY, MAX_ECCENTRICITY);
    let v = Vector3::new(uniform(s, 0.97, 1.03), uniform(s, 0.97, 1.03), 1.0 + e);
    v * (3.0 * r / v.sum())
}

/// A fruit's axes: its polar (stem) axis tilted 0-90 degrees from the vertical, uniformly over the
/// upper hemisphere, and turned at random about it.
fn hanging(s: &mut ChaCha8Rng) -> Rotation3<f64> {
    // Uniform in the cosine is uniform over the hemisphere's area.
    let (cos_tilt, azimuth) = (uniform(s, 0.0, 1.0), uniform(s, 0.0, TAU));
    let sin_tilt = (1.0 - cos_tilt * cos_tilt).sqrt();
    let axis = Vector3::new(azimuth.cos() * sin_tilt, azimuth.sin() * sin_tilt, cos_tilt);
    let tilt =
        Rotation3::rotation_between(&Vector3::z(), &axis).unwrap_or_else(Rotation3::identity);
    tilt * Rotation3::from_axis_angle(&Vector3::z_axis(), uniform(s, 0.0, TAU))
}

/// A fruit's skin: `ripe` with `unripe` towards the stem end (local +z), turning at `turn` times
/// the polar semi-axis `c` over a band of 0.3-0.6 `c` (a target's `turn` is drawn from U(0, 1.3):
/// above 1 it is fully ripe, near 0 its stem half unripe), the unripe colour within +-10 %;
/// highlights 1-3 times the nominal weight at 0.3-1 times its exponent (wider, stronger speculars).
fn skin(
    s: &mut ChaCha8Rng,
    rng: &mut ChaCha8Rng,
    (ripe, unripe): ([f64; 3], [f64; 3]),
    c: f64,
    turn: f64,
    gloss: (f64, f64),
) -> Material {
    let base = vary(rng, ripe, 0.08);
    let other = Vector3::from(unripe) * uniform(s, 0.9, 1.1);
    Material::matte(base, noise_offset(rng))
        .with_pattern(Pattern::Ripening {
            other: [other.x, other.y, other.z],
            from: c * turn,
            width: c * uniform(s, 0.3, 0.6),
        })
        .glossy(
            gloss.0 * uniform(s, 1.0, 3.0),
            gloss.1 * uniform(s, 0.3, 1.0),
        )
}

/// The lobes of a lumpy fruit: `n` ellipsoids around the body's equator in its own frame, each
/// standing 2-6 % of the mean radius out of the body, with radial semi-axes 45-60 % of the body's
/// extent there, tangential ones 1.1 times that and polar ones 75-90 % of the body's. Returns the
/// lobes and the radius about the centre that encloses them.
fn lobes(
    s: &mut ChaCha8Rng,
    centre: Point3<f64>,
    axes: &Rotation3<f64>,
    semi: &Vector3<f64>,
    n: usize,
    skin: &Material,
    id: usize,
) -> (Vec<Object>, f64) {
    let mean = semi.sum() / 3.0;
    let bump = mean * uniform(s, 0.02, 0.06);
    let phase = uniform(s, 0.0, TAU);
    let mut bound: f64 = 0.0;
    let objects = (0..n)
        .map(|k| {
            let phi = phase + TAU * k as f64 / n as f64 + uniform(s, -0.15, 0.15);
            let extent = 1.0 / ((phi.cos() / semi.x).powi(2) + (phi.sin() / semi.y).powi(2)).sqrt();
            let l = extent * uniform(s, 0.45, 0.60);
            let lobe_semi = Vector3::new(l, 1.1 * l, semi.z * uniform(s, 0.75, 0.90));
            let local = Vector3::new(phi.cos(), phi.sin(), 0.0) * (extent - l + bump);
            let c = centre + axes * local;
            let lobe_axes = axes * Rotation3::from_axis_angle(&Vector3::z_axis(), phi);
            bound = bound.max(local.norm() + lobe_semi.max());
            // The body's texture frame, so that the skin runs on across the lobes.
            Object::new(
                Shape::Ellipsoid(Ellipsoid::new(c, lobe_axes, lobe_semi)),
                skin.clone(),
                local_frame(&centre, axes),
                Role::Target(id),
            )
        })
        .collect();
    (objects, bound)
}

/// A shifted fruit (tomato or camellia) of mean radius `r`: the body, lobes with probability
/// `lumpy` (`lobe_counts` of them), and at the stem end a calyx (tomato) and a stem.
#[allow(clippy::too_many_arguments)]
fn fruit(
    id: usize,
    centre: Point3<f64>,
    r: f64,
    rng: &mut ChaCha8Rng,
    s: &mut ChaCha8Rng,
    colours: ([f64; 3], [f64; 3]),
    gloss: (f64, f64),
    lumpy: f64,
    lobe_counts: std::ops::RangeInclusive<usize>,
    tomato: bool,
) -> Built {
    let semi = body_axes(s, r);
    let axes = hanging(s);
    let turn = uniform(s, 0.0, 1.3);
    let skin = skin(s, rng, colours, semi.z, turn, gloss);
    let mut objects = vec![Object::new(
        Shape::Ellipsoid(Ellipsoid::new(centre, axes, semi)),
        skin.clone(),
        local_frame(&centre, &axes),
        Role::Target(id),
    )];
    let mut bound = semi.max();
    if s.random::<f64>() < lumpy {
        let n = s.random_range(lobe_counts);
        let (l, b) = lobes(s, centre, &axes, &semi, n, &skin, id);
        objects.extend(l);
        bound = bound.max(b);
    }
    let pole = axes * Vector3::z();
    let top = centre + pole * semi.z;
    let (length, radius, colour) = if tomato {
        objects.push(calyx(rng, top - pole * (0.02 * r), axes, r, id));
        (
            uniform(rng, 0.025, 0.045),
            uniform(rng, 0.0025, 0.0035),
            PEDUNCLE_GREEN,
        )
    } else {
        (
            uniform(rng, 0.010, 0.015),
            uniform(rng, 0.002, 0.003),
            STEM_BROWN,
        )
    };
    let axis = tilted(s, &pole, 20f64.to_radians());
    let base = top - pole * (0.002f64.min(0.1 * r));
    objects.push(rod(
        rng,
        base,
        axis,
        length,
        radius,
        colour,
        Role::Attachment(id),
    ));
    Built {
        truth: truth(id, centre, semi.sum() / 3.0),
        bound,
        objects,
        host: Vec::new(),
    }
}

/// A shifted tomato: r = 30-45 mm, lumpy (4-6 lobes) with probability 0.6.
pub(crate) fn tomato(
    id: usize,
    centre: Point3<f64>,
    rng: &mut ChaCha8Rng,
    s: &mut ChaCha8Rng,
) -> Built {
    let r = uniform(rng, 0.030, 0.045);
    fruit(
        id,
        centre,
        r,
        rng,
        s,
        (TOMATO_RED, TOMATO_UNRIPE),
        (0.5, 60.0),
        0.6,
        4..=6,
        true,
    )
}

/// A shifted Camellia fruit: r = 20-30 mm, lumpy (3-4 lobes, the locules) with probability 0.5.
pub(crate) fn camellia(
    id: usize,
    centre: Point3<f64>,
    rng: &mut ChaCha8Rng,
    s: &mut ChaCha8Rng,
) -> Built {
    let r = uniform(rng, 0.020, 0.030);
    fruit(
        id,
        centre,
        r,
        rng,
        s,
        (CAMELLIA_RED_BROWN, CAMELLIA_UNRIPE),
        (0.15, 20.0),
        0.5,
        3..=4,
        false,
    )
}

/// A shifted goji cluster: 6-16 berries (radius 2.5-5.5 mm, elongated 1.1-1.8 times along their
/// radial direction) on a shell of mean radius 10-18 mm flattened or stretched by up to 25 % along
/// a random axis; each berry unripe (orange to yellow-green) with probability 0.25.
pub(crate) fn goji(
    id: usize,
    nominal: Point3<f64>,
    rng: &mut ChaCha8Rng,
    s: &mut ChaCha8Rng,
) -> Built {
    let shell_r = uniform(s, 0.010, 0.018);
    let shell_semi = body_axes(s, shell_r);
    let shell_axes = random_rotation(s);
    let n = s.random_range(6..=16usize);
    let golden = PI * (3.0 - 5f64.sqrt());
    let phase = uniform(s, 0.0, TAU);
    let mut berries = Vec::with_capacity(n);
    for k in 0..n {
        let z = 1.0 - 2.0 * (k as f64 + 0.5) / n as f64;
        let phi = phase + golden * k as f64;
        let on_unit = Vector3::new(
            (1.0 - z * z).sqrt() * phi.cos(),
            (1.0 - z * z).sqrt() * phi.sin(),
            z,
        );
        let dir = tilted(s, &on_unit, 0.2);
        let c = nominal + shell_axes * dir.component_mul(&shell_semi) * uniform(s, 0.9, 1.1);
        let rho = uniform(s, 0.0025, 0.0055);
        let stretch = uniform(s, 1.1, 1.8);
        let radial = (c - nominal).try_normalize(1e-9).unwrap_or(dir);
        berries.push((c, radial, rho, stretch));
    }
    let centroid =
        Point3::from(berries.iter().map(|b| b.0.coords).sum::<Vector3<f64>>() / n as f64);
    let mean_rho = berries.iter().map(|b| b.2).sum::<f64>() / n as f64;
    let bound = berries
        .iter()
        .map(|(c, _, rho, stretch)| (c - centroid).norm() + stretch * rho)
        .fold(0.0, f64::max);
    let objects = berries
        .into_iter()
        .map(|(c, dir, rho, stretch)| {
            let axes = Rotation3::rotation_between(&Vector3::z(), &dir)
                .unwrap_or_else(|| Rotation3::from_axis_angle(&Vector3::x_axis(), PI));
            let colour = if s.random::<f64>() < 0.25 {
                let t = uniform(s, 0.3, 1.0);
                std::array::from_fn(|i| GOJI_ORANGE[i] * (1.0 - t) + GOJI_UNRIPE[i] * t)
            } else {
                GOJI_ORANGE
            };
            Object::new(
                Shape::Ellipsoid(Ellipsoid::new(
                    c,
                    axes,
                    Vector3::new(rho, rho, stretch * rho),
                )),
                Material::matte(vary(rng, colour, 0.08), noise_offset(rng))
                    .glossy(0.35 * uniform(s, 1.0, 3.0), 40.0 * uniform(s, 0.3, 1.0)),
                local_frame(&c, &axes),
                Role::Target(id),
            )
        })
        .collect();
    let shell = shell_semi.sum() / 3.0;
    Built {
        truth: truth(id, centroid, shell + mean_rho),
        bound,
        objects,
        host: Vec::new(),
    }
}

/// Sugarcane nodes in the shifted row: each target ring's yellow mixed 0-50 % towards green.
pub(crate) fn recolour_nodes(s: &mut ChaCha8Rng, targets: &mut [Built]) {
    for t in targets {
        for o in t.objects.iter_mut().filter(|o| o.target_id().is_some()) {
            let m = uniform(s, 0.0, 0.5);
            let a = o.material.albedo;
            o.material.albedo = std::array::from_fn(|i| a[i] * (1.0 - m) + NODE_GREEN[i] * m);
        }
    }
}

/// Unripe fruit touching targets (tomato and camellia): beside each target with probability 0.35,
/// one of 0.7-1.0 times its mean radius, mostly green (the ripe colour covering 0-40 % of it),
/// pressed against it (centres 97-100 % of the summed radii apart) in a random direction within
/// 30 degrees of the row's plane. They are scenery: not targets, not removed by a pick. One is kept
/// only where it keeps 3 mm clear of every other target and, with the leaves, no target is hidden
/// beyond the leaves' cover limit.
pub(crate) fn neighbours(
    s: &mut ChaCha8Rng,
    rng: &mut ChaCha8Rng,
    crop: Crop,
    targets: &[Built],
    objects: &mut Vec<Object>,
    cover: &mut Cover,
) {
    let (ripe, gloss) = match crop {
        Crop::Tomato => (TOMATO_RED, (0.5, 60.0)),
        Crop::Camellia => (CAMELLIA_RED_BROWN, (0.15, 20.0)),
        Crop::Goji | Crop::Sugarcane => return,
    };
    for (k, t) in targets.iter().enumerate() {
        if s.random::<f64>() >= 0.35 {
            continue;
        }
        let r = t.truth.radius * uniform(s, 0.7, 1.0);
        let semi = body_axes(s, r);
        let axes = hanging(s);
        let (phi, lean) = (uniform(s, 0.0, TAU), uniform(s, -PI / 6.0, PI / 6.0));
        let dir = Vector3::new(lean.sin(), phi.cos() * lean.cos(), phi.sin() * lean.cos());
        let centre = t.truth.centre + dir * ((t.truth.radius + r) * uniform(s, 0.97, 1.0));
        let clear = targets.iter().enumerate().all(|(j, o)| {
            j == k || (o.truth.centre - centre).norm() >= o.bound + semi.max() + 0.003
        });
        if !clear {
            continue;
        }
        // The ripe colour only on the blossom end: 0-40 % of the fruit.
        let turn = -uniform(s, 0.2, 1.0);
        let skin = skin(s, rng, (ripe, NEIGHBOUR_GREEN), semi.z, turn, gloss);
        let fruit = Object::new(
            Shape::Ellipsoid(Ellipsoid::new(centre, axes, semi)),
            skin,
            local_frame(&centre, &axes),
            Role::Scenery,
        );
        if cover.try_add(targets, &fruit, None) {
            objects.push(fruit);
        }
    }
}

/// The wall and the ground of the shifted row, in the fruit's own hues: red-brown soil, dry leaves
/// and bark (two of the three mottled on the wall, soil and dry leaves on the ground, each colour
/// within +-15 % brightness), and 1-3 upright bark trunks of radius 20-50 mm between the targets and
/// the wall, which hide no target.
pub(crate) fn backdrop(
    s: &mut ChaCha8Rng,
    rng: &mut ChaCha8Rng,
    targets: &[Built],
    objects: &mut Vec<Object>,
) {
    let palette = [SOIL_RED_BROWN, DRY_LEAF, BARK];
    let first = s.random_range(0..3usize);
    let second = (first + s.random_range(1..3usize)) % 3;
    let tone = |s: &mut ChaCha8Rng, c: [f64; 3]| {
        let v = vary(s, c, 0.15);
        [v.x, v.y, v.z]
    };
    let wall = Material::matte(vary(s, palette[first], 0.15), noise_offset(rng)).with_pattern(
        Pattern::Mottled {
            other: tone(s, palette[second]),
        },
    );
    objects.push(Object::new(
        Shape::plane(Point3::new(WALL_X, 0.0, 0.0), -Vector3::x()),
        wall,
        nalgebra::Isometry3::identity(),
        Role::Scenery,
    ));
    let ground = Material::matte(vary(s, SOIL_RED_BROWN, 0.15), noise_offset(rng)).with_pattern(
        Pattern::Mottled {
            other: tone(s, DRY_LEAF),
        },
    );
    objects.push(Object::new(
        Shape::plane(Point3::origin(), Vector3::z()),
        ground,
        nalgebra::Isometry3::identity(),
        Role::Scenery,
    ));
    let behind = targets
        .iter()
        .map(|t| t.truth.centre.x + t.bound)
        .fold(f64::MIN, f64::max)
        + 0.01;
    for _ in 0..s.random_range(1..=3usize) {
        let radius = uniform(s, 0.020, 0.050);
        let (lo, hi) = (behind + radius, WALL_X - radius - 0.01);
        if lo >= hi {
            break;
        }
        let base = Point3::new(uniform(s, lo, hi), uniform(s, -0.35, 0.35), 0.0);
        let frame = Rotation3::identity();
        objects.push(Object::new(
            Shape::Cylinder(Cylinder::new(base, Vector3::z(), 1.0, radius, true)),
            Material::matte(vary(s, BARK, 0.15), noise_offset(rng)),
            local_frame(&base, &frame),
            Role::Scenery,
        ));
    }
}

/// Turns each leaf dry (brown to orange-brown, the fruit's hues) with probability 0.35.
pub(crate) fn dry_leaves(s: &mut ChaCha8Rng, objects: &mut [Object]) {
    for o in objects.iter_mut().filter(|o| o.role == Role::Leaf) {
        if s.random::<f64>() < 0.35 {
            o.material.albedo = [
                uniform(s, 0.40, 0.60),
                uniform(s, 0.24, 0.38),
                uniform(s, 0.08, 0.15),
            ];
        }
    }
}

/// Where the sun's light travels in a shifted scene under [`Light::Sun`]: with probability 1/3
/// from behind the row towards the camera (backlight, 20-45 degrees up, within 40 degrees of the
/// view axis), else from the camera's side at 30-70 degrees up, within 60 degrees of the view axis.
/// `None` in shade.
pub(crate) fn sun(s: &mut ChaCha8Rng, light: Light) -> Option<Vector3<f64>> {
    if light == Light::Shade {
        return None;
    }
    let back = s.random::<f64>() < 1.0 / 3.0;
    let (elevation, azimuth) = if back {
        (
            uniform(s, 20f64.to_radians(), 45f64.to_radians()),
            uniform(s, -40f64.to_radians(), 40f64.to_radians()),
        )
    } else {
        (
            uniform(s, 30f64.to_radians(), 70f64.to_radians()),
            uniform(s, -60f64.to_radians(), 60f64.to_radians()),
        )
    };
    let forward = if back { -1.0 } else { 1.0 };
    let horizontal = elevation.cos();
    let travel = Vector3::new(
        forward * horizontal * azimuth.cos(),
        horizontal * azimuth.sin(),
        -elevation.sin(),
    );
    Some(travel)
}

/// The camera of a shifted scene: exposure log-uniform in 0.55-1.8 (about -0.9 to +0.85 EV),
/// white balance gains of red and blue 0.85-1.15 against green, vignetting k = 0-0.3 (at the ZED
/// 2 HD corners, x^2 + y^2 = 1.1, down to 0.56).
pub(crate) fn look(s: &mut ChaCha8Rng) -> Look {
    let exposure = uniform(s, 0.55f64.ln(), 1.8f64.ln()).exp();
    let (r, b) = (uniform(s, 0.85, 1.15), uniform(s, 0.85, 1.15));
    Look {
        gain: [r * exposure, exposure, b * exposure],
        vignette: uniform(s, 0.0, 0.3),
    }
}
