//! Leaves: green elliptical blades that partly hide targets, and the bookkeeping that keeps every
//! target at most [`MAX_COVER`] hidden by them.
//!
//! Cover is measured by casting probe rays at each target: orthographically along +x (the y-z
//! projection, both over the target's disc and over its true silhouette) and from each nominal
//! camera viewpoint, because a leaf 40 mm in front of a target near the edge of the view shifts by
//! tens of millimetres between those views.

use super::background::WALL_X;
use super::crops::Built;
use super::geometry::{Ellipse, Shape};
use super::layout::nominal_viewpoints;
use super::linalg::{V3, norm2, p3, sub, v3};
use super::sampling::{local_frame, noise_offset, tilted, uniform};
use super::scene::{Object, Role};
use super::sugarcane::Stalk;
use super::texture::{Material, Pattern};
use drivers::crop::Crop;
use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::TAU;

/// The largest share of a target (in any probed view) that leaves may hide.
const MAX_COVER: f64 = 0.35;
/// A leaf placed in front of a target must hide at least this much of it to be worth keeping.
const MIN_OWN_COVER: f64 = 0.03;
/// Probe grid across a target's bounding disc (per side).
const PROBE_GRID: usize = 21;
/// Minimum gap between a leaf and any target's bounding sphere.
const CLEARANCE: f64 = 0.001;
/// Candidate blades tried per wanted leaf.
const LEAF_TRIES: usize = 25;
/// Leaves scattered behind the targets, on top of those hiding targets.
const BACKGROUND_LEAVES: usize = 10;

/// Adds the leaves: 0-2 in front of each target, one on each sugarcane stalk, and a few behind all
/// targets, each only where it keeps clear of solids and within the cover limits.
pub(crate) fn grow(
    rng: &mut ChaCha8Rng,
    crop: Crop,
    targets: &[Built],
    stalks: &[Stalk],
    objects: &mut Vec<Object>,
    cover: &mut Cover,
) {
    let mut add =
        |rng: &mut ChaCha8Rng, blade: Ellipse, own: Option<usize>, objects: &mut Vec<Object>| {
            if !clear_of(&blade, targets, objects) {
                return false;
            }
            let leaf = leaf_object(rng, blade);
            let added = cover.try_add(targets, &leaf, own);
            if added {
                objects.push(leaf);
            }
            added
        };
    for t in targets {
        let wanted = rng.random_range(0..=2usize);
        let mut placed = 0;
        for _ in 0..LEAF_TRIES * wanted {
            if placed == wanted {
                break;
            }
            let blade = front_leaf(rng, crop, t);
            placed += usize::from(add(rng, blade, Some(t.truth.id), objects));
        }
    }
    for stalk in stalks {
        for _ in 0..LEAF_TRIES {
            let blade = stalk.leaf(rng);
            if add(rng, blade, None, objects) {
                break;
            }
        }
    }
    let behind = targets
        .iter()
        .map(|t| t.truth.centre.x + t.bound)
        .fold(f64::MIN, f64::max)
        + 0.015;
    for _ in 0..BACKGROUND_LEAVES {
        for _ in 0..LEAF_TRIES {
            let blade = background_leaf(rng, crop, behind, WALL_X - 0.01);
            if add(rng, blade, None, objects) {
                break;
            }
        }
    }
}

/// A leaf object for a blade: green varying per leaf, with a darker midrib along its length.
fn leaf_object(rng: &mut ChaCha8Rng, blade: Ellipse) -> Object {
    let albedo = Vector3::new(
        uniform(rng, 0.12, 0.25),
        uniform(rng, 0.35, 0.55),
        uniform(rng, 0.06, 0.15),
    );
    let material = Material::matte(albedo, noise_offset(rng)).with_pattern(Pattern::Leaf {
        midrib: 0.06 * blade.b,
    });
    let columns = [blade.u, blade.v, blade.normal].map(Vector3::from);
    let axes = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&columns));
    let centre = Point3::from(blade.centre);
    Object::new(
        Shape::Ellipse(blade),
        material,
        local_frame(&centre, &axes),
        Role::Leaf,
    )
}

/// Semi-axes of a blade: 50-100 mm long and 25-50 mm wide, elongated; goji (Lycium barbarum) has
/// small narrow lanceolate leaves, 20-45 mm by 8-16 mm.
fn blade_size(rng: &mut ChaCha8Rng, crop: Crop) -> (f64, f64) {
    match crop {
        Crop::Goji => {
            let a = uniform(rng, 0.010, 0.0225);
            (a, uniform(rng, 0.25 * a, 0.35 * a).max(0.004))
        }
        _ => {
            let a = uniform(rng, 0.025, 0.050);
            (
                a,
                uniform(rng, 0.0125f64.max(0.35 * a), 0.025f64.min(0.6 * a)),
            )
        }
    }
}

/// A blade at `centre` facing the camera (-x) within `max_tilt`, at a random angle in its plane.
fn facing_blade(rng: &mut ChaCha8Rng, crop: Crop, centre: Point3<f64>, max_tilt: f64) -> Ellipse {
    let (a, b) = blade_size(rng, crop);
    let normal = tilted(rng, &-Vector3::x(), max_tilt);
    let psi = uniform(rng, 0.0, TAU);
    Ellipse::new(
        centre,
        normal,
        Vector3::new(0.0, psi.cos(), psi.sin()),
        a,
        b,
    )
}

/// A candidate leaf 10-40 mm in front of a target's front surface, offset in y-z so that it
/// overlaps the target's edge.
fn front_leaf(rng: &mut ChaCha8Rng, crop: Crop, target: &Built) -> Ellipse {
    let (c, r) = (target.truth.centre, target.bound);
    let gap = uniform(rng, 0.010, 0.040);
    let phi = uniform(rng, 0.0, TAU);
    let rho = r * uniform(rng, 0.6, 1.5) + uniform(rng, 0.005, 0.025);
    let centre = Point3::new(c.x - r - gap, c.y + rho * phi.cos(), c.z + rho * phi.sin());
    facing_blade(rng, crop, centre, 20f64.to_radians())
}

/// A candidate leaf behind every target (x in `[x_min, x_max]`), anywhere across the view.
fn background_leaf(rng: &mut ChaCha8Rng, crop: Crop, x_min: f64, x_max: f64) -> Ellipse {
    let centre = Point3::new(
        uniform(rng, x_min, x_max),
        uniform(rng, -0.45, 0.45),
        uniform(rng, 0.12, 0.85),
    );
    facing_blade(rng, crop, centre, 35f64.to_radians())
}

/// Whether a blade keeps clear of every target's bounding sphere and of every solid (calyx, stalk,
/// ground, wall...), the latter checked on points spread over the blade.
fn clear_of(blade: &Ellipse, targets: &[Built], solids: &[Object]) -> bool {
    if targets
        .iter()
        .any(|t| blade.distance_to(&t.truth.centre) < t.bound + CLEARANCE)
    {
        return false;
    }
    let points: Vec<V3> = std::iter::once(blade.centre)
        .chain((1..=4).flat_map(|ring| {
            (0..16).map(move |k| {
                let (phi, f) = (k as f64 * TAU / 16.0, ring as f64 / 4.0);
                blade.at(f * phi.cos(), f * phi.sin())
            })
        }))
        .collect();
    let reach = blade.a.max(blade.b);
    solids.iter().filter(|o| o.role != Role::Leaf).all(|o| {
        let near = o
            .bound()
            .is_none_or(|(c, r)| norm2(sub(c, blade.centre)).sqrt() <= r + reach);
        !near || points.iter().all(|&p| !o.shape.contains(p))
    })
}

/// One probe ray at a target: where it starts, where it goes, and how far along it the target is.
#[derive(Clone, Debug)]
struct Probe {
    origin: V3,
    dir: V3,
    depth: f64,
}

/// The probes of one target in one view, and which of them leaves already hide.
#[derive(Clone, Debug)]
struct ProbeSet {
    target: usize,
    /// The viewpoint; `None` for the orthographic view along +x.
    viewpoint: Option<Point3<f64>>,
    /// Probes over the target's nominal y-z disc (its truth radius), hidden when a leaf lies in
    /// front of the centre plane, rather than over the target's own silhouette.
    disc: bool,
    probes: Vec<Probe>,
    hidden: Vec<bool>,
}

impl ProbeSet {
    fn new(target: &Built, viewpoint: Option<Point3<f64>>, disc: bool) -> Self {
        // The disc is the target's nominal one; the silhouette may reach out to its bound.
        let (c, r) = (
            target.truth.centre,
            if disc {
                target.truth.radius
            } else {
                target.bound
            },
        );
        let forward = viewpoint.map_or(Vector3::x(), |v| (c - v).normalize());
        let e1 = forward.cross(&Vector3::z()).normalize();
        let e2 = forward.cross(&e1);
        let step = 2.0 / (PROBE_GRID - 1) as f64;
        let mut probes = Vec::new();
        for i in 0..PROBE_GRID {
            for j in 0..PROBE_GRID {
                let (s, t) = (i as f64 * step - 1.0, j as f64 * step - 1.0);
                if s * s + t * t > 1.0 {
                    continue;
                }
                let q = c + (e1 * s + e2 * t) * r;
                let (origin, dir) = match viewpoint {
                    Some(v) => (v, (q - v).normalize()),
                    None => (q - Vector3::x(), Vector3::x()),
                };
                let (origin, dir) = (p3(&origin), v3(&dir));
                let depth = if disc {
                    Some(norm2(sub(p3(&q), origin)).sqrt())
                } else {
                    // The first of the target's objects or its host met, if it is the target.
                    target
                        .objects
                        .iter()
                        .chain(&target.host)
                        .filter_map(|o| {
                            o.intersect(origin, dir, f64::INFINITY)
                                .map(|t| (t, o.target_id()))
                        })
                        .min_by(|a, b| a.0.total_cmp(&b.0))
                        .and_then(|(t, id)| id.map(|_| t))
                };
                if let Some(depth) = depth {
                    probes.push(Probe { origin, dir, depth });
                }
            }
        }
        let hidden = vec![false; probes.len()];
        ProbeSet {
            target: target.truth.id,
            viewpoint,
            disc,
            probes,
            hidden,
        }
    }

    /// Whether an object with bounding sphere (centre, radius) can reach any probe of this set.
    fn may_touch(&self, target: &Built, centre: V3, radius: f64) -> bool {
        let (c, centre) = (target.truth.centre, Point3::from(centre));
        match self.viewpoint {
            None => (centre - c).yz().norm() <= radius + target.bound,
            Some(v) => {
                let (dt, dl) = (c - v, centre - v);
                let half = |r: f64, d: f64| (r / d).min(1.0).asin();
                dl.norm() <= radius
                    || dt.angle(&dl) <= half(target.bound, dt.norm()) + half(radius, dl.norm())
            }
        }
    }

    /// Per probe, whether `object` lies in front of the target along it.
    fn hits<'a>(&'a self, object: &'a Object) -> impl Iterator<Item = bool> + 'a {
        self.probes
            .iter()
            .map(|p| object.intersect(p.origin, p.dir, p.depth).is_some())
    }

    fn fraction(&self, hidden: usize) -> f64 {
        hidden as f64 / self.probes.len().max(1) as f64
    }
}

/// The probes of every target, with the leaf cover accumulated so far.
#[derive(Clone, Debug)]
pub(crate) struct Cover {
    sets: Vec<ProbeSet>,
}

impl Cover {
    pub fn new(targets: &[Built]) -> Self {
        let mut sets = Vec::new();
        for t in targets {
            sets.push(ProbeSet::new(t, None, true));
            sets.push(ProbeSet::new(t, None, false));
            for v in nominal_viewpoints() {
                sets.push(ProbeSet::new(t, Some(v), false));
            }
        }
        Cover { sets }
    }

    /// For each set `object` may reach: its index, which probes `object` hides, and how many of
    /// those are not hidden yet.
    fn added(&self, targets: &[Built], object: &Object) -> Vec<(usize, Vec<bool>, usize)> {
        let (centre, radius) = object.bound().expect("occluders are bounded");
        self.sets
            .iter()
            .enumerate()
            .filter(|(_, s)| s.may_touch(&targets[s.target], centre, radius))
            .map(|(k, s)| {
                let hits: Vec<bool> = s.hits(object).collect();
                let new = hits
                    .iter()
                    .zip(&s.hidden)
                    .filter(|&(&hit, &was)| hit && !was)
                    .count();
                (k, hits, new)
            })
            .collect()
    }

    /// Adds `leaf` if, with it, no target is hidden more than [`MAX_COVER`] in any view, and (when
    /// it is meant to hide `own`) it hides at least a little of that target. Returns whether it was
    /// added.
    pub fn try_add(&mut self, targets: &[Built], leaf: &Object, own: Option<usize>) -> bool {
        let added = self.added(targets, leaf);
        let fits = added.iter().all(|&(k, _, new)| {
            let s = &self.sets[k];
            s.fraction(s.hidden.iter().filter(|&&h| h).count() + new) <= MAX_COVER
        });
        let useful = own.is_none_or(|id| {
            added.iter().any(|&(k, _, new)| {
                self.sets[k].target == id
                    && self.sets[k].viewpoint.is_none()
                    && !self.sets[k].disc
                    && self.sets[k].fraction(new) >= MIN_OWN_COVER
            })
        });
        if !(fits && useful) {
            return false;
        }
        for (k, hits, _) in added {
            for (h, hit) in self.sets[k].hidden.iter_mut().zip(hits) {
                *h |= hit;
            }
        }
        true
    }

    /// The largest share of any target's silhouette, in any view, that `objects` hide, not counting
    /// the target's own objects.
    pub fn worst_hidden_by(&self, targets: &[Built], objects: &[Object]) -> f64 {
        self.sets
            .iter()
            .filter(|s| !s.disc)
            .map(|s| {
                let t = &targets[s.target];
                let others: Vec<&Object> = objects
                    .iter()
                    .filter(|o| o.group() != Some(s.target))
                    .filter(|o| o.bound().is_some_and(|(c, r)| s.may_touch(t, c, r)))
                    .collect();
                let hidden = s
                    .probes
                    .iter()
                    .filter(|p| {
                        others
                            .iter()
                            .any(|o| o.intersect(p.origin, p.dir, p.depth).is_some())
                    })
                    .count();
                s.fraction(hidden)
            })
            .fold(0.0, f64::max)
    }
}
