//! The fruit-like targets (tomato, goji cluster, camellia): one target and what hangs on it, built
//! around a sampled centre. Sugarcane, whose targets sit on shared stalks, is in `sugarcane`.

use super::TargetTruth;
use super::geometry::{Cylinder, Ellipsoid, Shape};
use super::layout::Footprint;
use super::sampling::{local_frame, noise_offset, random_rotation, tilted, uniform, vary};
use super::scene::{Object, Role};
use super::shift;
use super::sugarcane::Stalk;
use super::texture::Material;
use drivers::crop::Crop;
use nalgebra::{Point3, Rotation3, Vector3};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};

const TOMATO_RED: [f64; 3] = [0.72, 0.07, 0.04];
const CALYX_GREEN: [f64; 3] = [0.15, 0.40, 0.08];
pub(super) const PEDUNCLE_GREEN: [f64; 3] = [0.18, 0.38, 0.10];
const GOJI_ORANGE: [f64; 3] = [0.85, 0.20, 0.04];
const BRANCH_BROWN: [f64; 3] = [0.30, 0.25, 0.20];
const CAMELLIA_RED_BROWN: [f64; 3] = [0.65, 0.28, 0.10];
pub(super) const STEM_BROWN: [f64; 3] = [0.30, 0.22, 0.14];

/// One target with its geometry, before it joins the world.
#[derive(Clone, Debug)]
pub(crate) struct Built {
    pub truth: TargetTruth,
    /// Radius about the truth centre enclosing all of the target's own (id-map) geometry.
    pub bound: f64,
    pub objects: Vec<Object>,
    /// Copies of the plant parts the target sits on (a node's stalk), which hide parts of it from
    /// any view and so bound its silhouette rather than occlude it.
    pub host: Vec<Object>,
}

impl Built {
    pub fn footprint(&self) -> Footprint {
        Footprint {
            centre: self.truth.centre,
            radius: self.truth.radius,
            bound: self.bound,
        }
    }
}

/// The targets and the plant parts around them that are not leaves.
#[derive(Clone, Debug)]
pub(crate) struct Planting {
    pub targets: Vec<Built>,
    /// Branches, stalk segments, non-target node rings.
    pub scenery: Vec<Object>,
    /// Sugarcane stalks (empty for the fruit crops), on which stalk leaves are grown.
    pub stalks: Vec<Stalk>,
}

/// The crops whose targets are separate fruits or clusters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Fruit {
    Tomato,
    Goji,
    Camellia,
}

impl Fruit {
    pub fn of(crop: Crop) -> Option<Fruit> {
        match crop {
            Crop::Tomato => Some(Fruit::Tomato),
            Crop::Goji => Some(Fruit::Goji),
            Crop::Camellia => Some(Fruit::Camellia),
            Crop::Sugarcane => None,
        }
    }

    /// Target `id` around `centre`; with the shift's stream `shift`, as the shifted row draws it.
    pub fn build(
        self,
        id: usize,
        centre: Point3<f64>,
        rng: &mut ChaCha8Rng,
        shift: Option<&mut ChaCha8Rng>,
    ) -> Built {
        match (self, shift) {
            (Fruit::Tomato, None) => tomato(id, centre, rng),
            (Fruit::Goji, None) => goji(id, centre, rng),
            (Fruit::Camellia, None) => camellia(id, centre, rng),
            (Fruit::Tomato, Some(s)) => shift::tomato(id, centre, rng, s),
            (Fruit::Goji, Some(s)) => shift::goji(id, centre, rng, s),
            (Fruit::Camellia, Some(s)) => shift::camellia(id, centre, rng, s),
        }
    }
}

pub(super) fn truth(id: usize, centre: Point3<f64>, radius: f64) -> TargetTruth {
    TargetTruth {
        id,
        centre,
        radius,
        picked: false,
    }
}

/// A capped cylinder from `base` along `axis`, textured in its own frame.
pub(super) fn rod(
    rng: &mut ChaCha8Rng,
    base: Point3<f64>,
    axis: Vector3<f64>,
    length: f64,
    radius: f64,
    colour: [f64; 3],
    role: Role,
) -> Object {
    let frame = Rotation3::rotation_between(&Vector3::z(), &axis)
        .unwrap_or_else(|| Rotation3::from_axis_angle(&Vector3::x_axis(), PI));
    let material = Material::matte(vary(rng, colour, 0.1), noise_offset(rng));
    Object::new(
        Shape::Cylinder(Cylinder::new(base, axis, length, radius, true)),
        material,
        local_frame(&base, &frame),
        role,
    )
}

/// A near-spherical red fruit (semi-axes within +-5 % of r = 30-45 mm) with a flattened green calyx
/// on top and a peduncle going up from it.
fn tomato(id: usize, centre: Point3<f64>, rng: &mut ChaCha8Rng) -> Built {
    let r = uniform(rng, 0.030, 0.045);
    let semi = Vector3::from_fn(|_, _| r * uniform(rng, 0.95, 1.05));
    let axes = Rotation3::from_axis_angle(&Vector3::z_axis(), uniform(rng, 0.0, TAU));
    let fruit = Object::new(
        Shape::Ellipsoid(Ellipsoid::new(centre, axes, semi)),
        Material::matte(vary(rng, TOMATO_RED, 0.08), noise_offset(rng)).glossy(0.5, 60.0),
        local_frame(&centre, &axes),
        Role::Target(id),
    );
    let top = centre + Vector3::z() * semi.z;
    let calyx = calyx(rng, top - Vector3::z() * (0.02 * r), axes, r, id);
    let axis = tilted(rng, &Vector3::z(), 20f64.to_radians());
    let (length, radius) = (uniform(rng, 0.025, 0.045), uniform(rng, 0.0025, 0.0035));
    let peduncle = rod(
        rng,
        top,
        axis,
        length,
        radius,
        PEDUNCLE_GREEN,
        Role::Attachment(id),
    );
    Built {
        truth: truth(id, centre, semi.sum() / 3.0),
        bound: semi.max(),
        objects: vec![fruit, calyx, peduncle],
        host: Vec::new(),
    }
}

/// A tomato's flattened green calyx at `centre`, in the fruit's `axes`, for a fruit of radius `r`.
pub(super) fn calyx(
    rng: &mut ChaCha8Rng,
    centre: Point3<f64>,
    axes: Rotation3<f64>,
    r: f64,
    id: usize,
) -> Object {
    Object::new(
        Shape::Ellipsoid(Ellipsoid::new(
            centre,
            axes,
            Vector3::new(0.42 * r, 0.42 * r, 0.10 * r),
        )),
        Material::matte(vary(rng, CALYX_GREEN, 0.1), noise_offset(rng)),
        local_frame(&centre, &axes),
        Role::Attachment(id),
    )
}

/// A cluster of 8-14 elongated berries on a jittered Fibonacci shell of radius 12-16 mm. The branch
/// it hangs from depends on its neighbours and is added by [`goji_branch`].
fn goji(id: usize, nominal: Point3<f64>, rng: &mut ChaCha8Rng) -> Built {
    let shell = uniform(rng, 0.012, 0.016);
    let n = rng.random_range(8..=14usize);
    let golden = PI * (3.0 - 5f64.sqrt());
    let phase = uniform(rng, 0.0, TAU);
    let mut berries = Vec::with_capacity(n);
    for k in 0..n {
        let z = 1.0 - 2.0 * (k as f64 + 0.5) / n as f64;
        let phi = phase + golden * k as f64;
        let on_shell = Vector3::new(
            (1.0 - z * z).sqrt() * phi.cos(),
            (1.0 - z * z).sqrt() * phi.sin(),
            z,
        );
        let dir = tilted(rng, &on_shell, 0.15);
        let c = nominal + dir * (shell * uniform(rng, 0.93, 1.07));
        let rho = uniform(rng, 0.003, 0.005);
        berries.push((c, dir, rho));
    }
    let centroid = Point3::from(
        berries
            .iter()
            .map(|(c, _, _)| c.coords)
            .sum::<Vector3<f64>>()
            / n as f64,
    );
    let mean_rho = berries.iter().map(|b| b.2).sum::<f64>() / n as f64;
    let bound = berries
        .iter()
        .map(|(c, _, rho)| (c - centroid).norm() + 1.3 * rho)
        .fold(0.0, f64::max);
    let objects = berries
        .into_iter()
        .map(|(c, dir, rho)| {
            // Elongated along the radial direction, as berries hanging from a common point.
            let axes = Rotation3::rotation_between(&Vector3::z(), &dir)
                .unwrap_or_else(|| Rotation3::from_axis_angle(&Vector3::x_axis(), PI));
            Object::new(
                Shape::Ellipsoid(Ellipsoid::new(c, axes, Vector3::new(rho, rho, 1.3 * rho))),
                Material::matte(vary(rng, GOJI_ORANGE, 0.08), noise_offset(rng)).glossy(0.35, 40.0),
                local_frame(&c, &axes),
                Role::Target(id),
            )
        })
        .collect();
    Built {
        truth: truth(id, centroid, shell + mean_rho),
        bound,
        objects,
        host: Vec::new(),
    }
}

/// A red-brown sphere of radius 20-30 mm with a short brown stem on top.
fn camellia(id: usize, centre: Point3<f64>, rng: &mut ChaCha8Rng) -> Built {
    let r = uniform(rng, 0.020, 0.030);
    let fruit = Object::new(
        Shape::sphere(centre, r),
        Material::matte(vary(rng, CAMELLIA_RED_BROWN, 0.08), noise_offset(rng)).glossy(0.15, 20.0),
        local_frame(&centre, &random_rotation(rng)),
        Role::Target(id),
    );
    let axis = tilted(rng, &Vector3::z(), 15f64.to_radians());
    let base = centre + Vector3::z() * (r - 0.002);
    let (length, radius) = (uniform(rng, 0.010, 0.015), uniform(rng, 0.002, 0.003));
    let stem = rod(
        rng,
        base,
        axis,
        length,
        radius,
        STEM_BROWN,
        Role::Attachment(id),
    );
    Built {
        truth: truth(id, centre, r),
        bound: r,
        objects: vec![fruit, stem],
        host: Vec::new(),
    }
}

/// The brown branch (radius 2.5-3 mm) a goji cluster hangs from: roughly along y, just above the
/// cluster, with a thin pedicel down into it. It is shortened until it clears every other target;
/// `None` if even the shortest branch would pass through a neighbour.
pub(crate) fn goji_branch(
    cluster: &Built,
    others: &[Footprint],
    rng: &mut ChaCha8Rng,
) -> Option<Vec<Object>> {
    let c = cluster.truth.centre;
    let radius = uniform(rng, 0.0025, 0.003);
    let (yaw, pitch) = (uniform(rng, -0.4, 0.4), uniform(rng, -0.25, 0.25));
    let dir = Vector3::new(
        yaw.sin() * pitch.cos(),
        yaw.cos() * pitch.cos(),
        pitch.sin(),
    );
    let above = c + Vector3::z() * (cluster.bound + radius + 0.001);
    let along = uniform(rng, 0.2, 0.8);
    let clears = |length: f64| {
        let start = above - dir * (length * along);
        others.iter().all(|o| {
            let h = (o.centre - start).dot(&dir).clamp(0.0, length);
            (o.centre - (start + dir * h)).norm() >= o.bound + radius + 0.003
        })
    };
    let mut length = uniform(rng, 0.10, 0.16);
    while !clears(length) {
        length *= 0.8;
        if length < 2.5 * cluster.bound {
            return None;
        }
    }
    let start = above - dir * (length * along);
    let branch = rod(rng, start, dir, length, radius, BRANCH_BROWN, Role::Scenery);
    let pedicel = rod(
        rng,
        c,
        Vector3::z(),
        above.z - c.z,
        0.001,
        BRANCH_BROWN,
        Role::Scenery,
    );
    Some(vec![branch, pedicel])
}
