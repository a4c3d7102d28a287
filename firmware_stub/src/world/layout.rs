//! Where targets may go: inside the region, and apart from each other both in the row and in the
//! camera's view, so that no target hides another.

use super::linalg::{V3, dot, norm2, p3, sub};
use nalgebra::{Point3, Vector3};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// Minimum clearance between two targets' discs in the y-z plane (as the camera sees the row).
pub(crate) const YZ_GAP: f64 = 0.015;
/// Minimum clearance between two targets in 3D.
pub(crate) const GAP_3D: f64 = 0.020;
/// Minimum angular clearance between two targets seen from either nominal viewpoint: a perspective
/// view from the side can make a near target cover a farther one that is clear in the y-z plane.
const VIEW_GAP: f64 = 0.01;
/// Candidate positions tried for one target before the layout is restarted.
const TRIES_PER_TARGET: usize = 400;
/// Layouts started before giving up.
const RESTARTS: usize = 30;

/// The optical centres of the stereo camera in its standard pose (the left camera at
/// (0.05, 0, 0.46) looking along +x, the right one 120 mm to its right), from which the world checks
/// that targets are neither hidden by each other nor by more than the allowed share of leaves.
const VIEWPOINTS: [V3; 2] = [[0.05, 0.0, 0.46], [0.05, -0.12, 0.46]];

pub(crate) fn nominal_viewpoints() -> [Point3<f64>; 2] {
    VIEWPOINTS.map(Point3::from)
}

/// The box of allowed target centres.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Region {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
}

impl Region {
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }

    pub fn sample(&self, rng: &mut ChaCha8Rng) -> Point3<f64> {
        Point3::from(Vector3::from_fn(|i, _| {
            rng.random_range(self.min[i]..=self.max[i])
        }))
    }
}

/// What placement needs to know of a target: its truth centre and radius, and the radius of a
/// sphere about the centre enclosing all of its geometry.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Footprint {
    pub centre: Point3<f64>,
    pub radius: f64,
    pub bound: f64,
}

/// Whether two targets keep the y-z, 3D and view clearances.
pub(crate) fn apart(a: &Footprint, b: &Footprint) -> bool {
    let (ca, cb) = (p3(&a.centre), p3(&b.centre));
    let d = sub(cb, ca);
    let yz_ok = d[1].hypot(d[2]) >= a.radius + b.radius + YZ_GAP;
    let ok_3d = norm2(d).sqrt() >= a.radius + b.radius + GAP_3D;
    yz_ok
        && ok_3d
        && VIEWPOINTS.iter().all(|&v| {
            let (da, db) = (sub(ca, v), sub(cb, v));
            let (la, lb) = (norm2(da).sqrt(), norm2(db).sqrt());
            let angle = (dot(da, db) / (la * lb)).clamp(-1.0, 1.0).acos();
            angle >= (a.bound / la).min(1.0).asin() + (b.bound / lb).min(1.0).asin() + VIEW_GAP
        })
}

/// Rejection sampling of `n` targets: `sample(rng, id)` proposes target `id`, which is kept if it
/// lies in the region and is apart from those already placed. A layout that gets stuck is
/// restarted; after [`RESTARTS`] the best count reached is returned as the error.
pub(crate) fn place<T>(
    n: usize,
    region: &Region,
    rng: &mut ChaCha8Rng,
    mut sample: impl FnMut(&mut ChaCha8Rng, usize) -> T,
    footprint: impl Fn(&T) -> Footprint,
) -> Result<Vec<T>, usize> {
    let mut best = 0;
    for _ in 0..RESTARTS {
        let mut placed: Vec<T> = Vec::with_capacity(n);
        'targets: while placed.len() < n {
            for _ in 0..TRIES_PER_TARGET {
                let cand = sample(rng, placed.len());
                let fp = footprint(&cand);
                if region.contains(&fp.centre) && placed.iter().all(|p| apart(&footprint(p), &fp)) {
                    placed.push(cand);
                    continue 'targets;
                }
            }
            break;
        }
        if placed.len() == n {
            return Ok(placed);
        }
        best = best.max(placed.len());
    }
    Err(best)
}
