//! Sugarcane: near-vertical stalks from the ground to 1 m, ringed by nodes every 120-170 mm. The
//! targets are nodes whose centre lies in the region; only they are yellow, other nodes take the
//! stalk's colour so that colour segmentation sees targets only.

use super::TargetTruth;
use super::crops::{Built, Planting};
use super::geometry::{Cylinder, Ellipse, Shape};
use super::layout::{Region, apart};
use super::sampling::{local_frame, noise_offset, tilted, uniform, vary};
use super::scene::{Object, Role};
use super::texture::Material;
use nalgebra::{Point3, Rotation3, Vector3};
use rand::RngExt;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

const STALK_PURPLE: [f64; 3] = [0.30, 0.16, 0.22];
const NODE_YELLOW: [f64; 3] = [0.80, 0.72, 0.25];
const STALK_TOP_Z: f64 = 1.0;
const BAND_HEIGHT: f64 = 0.010;
/// How far a node ring stands out of the stalk.
const BAND_RELIEF: f64 = 0.0015;
const MAX_TILT: f64 = 4.0 * std::f64::consts::PI / 180.0;
/// Stalks closer than this across the row would crowd each other's nodes.
pub(crate) const MIN_STALK_SPACING: f64 = 0.07;
/// Expected target nodes per stalk, which sets the first guess of the stalk count.
const TARGETS_PER_STALK: f64 = 2.5;
/// Random rows drawn per stalk count before one more stalk is tried.
const TRIES_PER_COUNT: usize = 30;

/// One stalk's axis and nodes (arc lengths along the axis from the ground).
#[derive(Clone, Debug)]
pub(crate) struct Stalk {
    base: Point3<f64>,
    axis: Vector3<f64>,
    length: f64,
    radius: f64,
    nodes: Vec<f64>,
}

impl Stalk {
    fn at(&self, s: f64) -> Point3<f64> {
        self.base + self.axis * s
    }

    fn sample(rng: &mut ChaCha8Rng, y: f64, region: &Region) -> Stalk {
        let half_height = 0.5 * (region.max.z - region.min.z);
        let drift = MAX_TILT.tan() * half_height;
        let (lo, hi) = (region.min.x + drift, region.max.x - drift);
        let x = if lo < hi {
            uniform(rng, lo, hi)
        } else {
            0.5 * (region.min.x + region.max.x)
        };
        let mid = Point3::new(x, y, region.min.z + half_height);
        let axis = tilted(rng, &Vector3::z(), MAX_TILT);
        let base = mid - axis * (mid.z / axis.z);
        let length = STALK_TOP_Z / axis.z;
        let mut nodes = Vec::new();
        let mut s = uniform(rng, 0.03, 0.20);
        while s < length - 0.03 {
            nodes.push(s);
            s += uniform(rng, 0.12, 0.17);
        }
        Stalk {
            base,
            axis,
            length,
            radius: uniform(rng, 0.012, 0.018),
            nodes,
        }
    }

    fn band(&self, s: f64, material: Material, role: Role) -> Object {
        let base = self.at(s - 0.5 * BAND_HEIGHT);
        Object::new(
            Shape::Cylinder(Cylinder::new(
                base,
                self.axis,
                BAND_HEIGHT,
                self.radius + BAND_RELIEF,
                false,
            )),
            material,
            local_frame(&base, &self.frame()),
            role,
        )
    }

    fn frame(&self) -> Rotation3<f64> {
        Rotation3::rotation_between(&Vector3::z(), &self.axis).unwrap_or_else(Rotation3::identity)
    }

    /// The stalk itself, in segments between nodes (the joints hide under the rings), so that each
    /// piece has a tight bounding sphere for the renderer.
    fn segments(&self, material: &Material) -> Vec<Object> {
        let cuts: Vec<f64> = std::iter::once(0.0)
            .chain(self.nodes.iter().copied())
            .chain([self.length])
            .collect();
        let frame = local_frame(&self.base, &self.frame());
        cuts.windows(2)
            .map(|w| {
                Object::new(
                    Shape::Cylinder(Cylinder::new(
                        self.at(w[0]),
                        self.axis,
                        w[1] - w[0],
                        self.radius,
                        true,
                    )),
                    material.clone(),
                    frame,
                    Role::Scenery,
                )
            })
            .collect()
    }

    /// A candidate long narrow leaf (250-400 mm by 18-30 mm) springing sideways and up from a node.
    pub fn leaf(&self, rng: &mut ChaCha8Rng) -> Ellipse {
        let s = self.nodes[rng.random_range(0..self.nodes.len())];
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let from_vertical = uniform(rng, 35f64, 65f64).to_radians();
        let out = Vector3::new(
            uniform(rng, -0.2, 0.1),
            side * from_vertical.sin(),
            from_vertical.cos(),
        )
        .normalize();
        let (a, b) = (uniform(rng, 0.125, 0.20), uniform(rng, 0.009, 0.015));
        let centre = self.at(s) + out * (a + self.radius + 0.002);
        let normal = tilted(rng, &-Vector3::x(), 20f64.to_radians());
        Ellipse::new(centre, normal, out, a, b)
    }
}

/// Stalks spread across the region's width: ceil(n / 2.5) of them at first, one more whenever
/// random rows keep offering too few nodes in the region, up to one per [`MIN_STALK_SPACING`].
/// `Err` carries the most targets any row offered.
pub(crate) fn build(n: usize, region: &Region, rng: &mut ChaCha8Rng) -> Result<Planting, usize> {
    let width = region.max.y - region.min.y;
    let max_stalks = (width / MIN_STALK_SPACING).floor() as usize + 1;
    let first = (n as f64 / TARGETS_PER_STALK).ceil() as usize;
    let mut best = 0;
    for count in first.max(1)..=max_stalks {
        for _ in 0..TRIES_PER_COUNT {
            let stalks = spread(count, region, rng);
            let mut nodes: Vec<(usize, f64)> = stalks
                .iter()
                .enumerate()
                .flat_map(|(i, st)| st.nodes.iter().map(move |&s| (i, s)))
                .filter(|&(i, s)| region.contains(&stalks[i].at(s)))
                .collect();
            best = best.max(nodes.len().min(n));
            if nodes.len() < n {
                continue;
            }
            nodes.shuffle(rng);
            nodes.truncate(n);
            nodes.sort_by(|p, q| p.0.cmp(&q.0).then(p.1.total_cmp(&q.1)));
            if let Some(row) = assemble(&stalks, &nodes, rng) {
                return Ok(row);
            }
        }
    }
    Err(best)
}

/// `count` stalks evenly spread in y with jitter.
fn spread(count: usize, region: &Region, rng: &mut ChaCha8Rng) -> Vec<Stalk> {
    let margin = 0.02f64.min(0.25 * (region.max.y - region.min.y));
    let (lo, hi) = (region.min.y + margin, region.max.y - margin);
    (0..count)
        .map(|i| {
            let y = if count == 1 {
                uniform(rng, lo + 0.3 * (hi - lo), hi - 0.3 * (hi - lo))
            } else {
                let pitch = (hi - lo) / (count - 1) as f64;
                (lo + pitch * i as f64 + uniform(rng, -0.15, 0.15) * pitch).clamp(lo, hi)
            };
            Stalk::sample(rng, y, region)
        })
        .collect()
}

/// The row's objects with `targets` (stalk, arc length) as target nodes; `None` if two targets are
/// not apart.
fn assemble(stalks: &[Stalk], targets: &[(usize, f64)], rng: &mut ChaCha8Rng) -> Option<Planting> {
    let materials: Vec<Material> = stalks
        .iter()
        .map(|_| Material::matte(vary(rng, STALK_PURPLE, 0.08), noise_offset(rng)))
        .collect();
    let segments: Vec<Vec<Object>> = stalks
        .iter()
        .zip(&materials)
        .map(|(st, m)| st.segments(m))
        .collect();
    let built: Vec<Built> = targets
        .iter()
        .enumerate()
        .map(|(id, &(i, s))| {
            let st = &stalks[i];
            let yellow = Material::matte(vary(rng, NODE_YELLOW, 0.06), noise_offset(rng));
            let outer = st.radius + BAND_RELIEF;
            // The segments meeting at this node, the only ones near enough to cover it.
            let k = st
                .nodes
                .iter()
                .position(|&n| n == s)
                .expect("a target is one of the stalk's nodes");
            Built {
                truth: TargetTruth {
                    id,
                    centre: st.at(s),
                    radius: st.radius,
                    picked: false,
                },
                bound: outer.hypot(0.5 * BAND_HEIGHT),
                objects: vec![st.band(s, yellow, Role::Target(id))],
                host: segments[i][k..k + 2].to_vec(),
            }
        })
        .collect();
    for (k, a) in built.iter().enumerate() {
        if built[..k]
            .iter()
            .any(|b| !apart(&a.footprint(), &b.footprint()))
        {
            return None;
        }
    }
    let mut scenery = Vec::new();
    for (i, (st, segs)) in stalks.iter().zip(segments).enumerate() {
        scenery.extend(segs);
        for &s in &st.nodes {
            if !targets.contains(&(i, s)) {
                scenery.push(st.band(s, materials[i].clone(), Role::Scenery));
            }
        }
    }
    Some(Planting {
        targets: built,
        scenery,
        stalks: stalks.to_vec(),
    })
}
