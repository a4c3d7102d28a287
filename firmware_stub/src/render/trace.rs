//! Tracing one ray through the world: nearest hit, sun visibility, and the radiance it brings back.

use super::accel::ShadowGrid;
use super::shading::{Lighting, SKY};
use crate::world::linalg::{V3, axpy, dot, scale, v3};
use crate::world::{Look, Object, World};
use nalgebra::Vector3;

/// Shadow rays start this far off the surface, along its normal, so they do not hit it.
const SHADOW_OFFSET: f64 = 2e-6;

/// A world prepared for one frame.
pub(crate) struct Scene<'a> {
    objects: &'a [Object],
    look: Option<Look>,
    /// Objects without a bounding sphere (planes), tested by every ray.
    unbounded: Vec<u32>,
    lighting: Lighting,
    shadows: Option<ShadowGrid>,
}

impl<'a> Scene<'a> {
    pub fn new(world: &'a World) -> Self {
        let objects = world.objects();
        let mut lighting = Lighting::of(world.light());
        if let (Some(_), Some(travel)) = (lighting.to_sun, world.sun_travel()) {
            lighting.to_sun = Some(v3(&-travel));
        }
        Scene {
            objects,
            look: world.look(),
            unbounded: (0..objects.len() as u32)
                .filter(|&i| objects[i as usize].bound().is_none())
                .collect(),
            lighting,
            shadows: lighting
                .to_sun
                .map(|l| ShadowGrid::build(objects, &Vector3::from(l))),
        }
    }

    pub fn objects(&self) -> &'a [Object] {
        self.objects
    }

    /// The camera's response, where the world sets one.
    pub fn look(&self) -> Option<Look> {
        self.look
    }

    /// The nearest object along the unit ray among the planes and `candidates`, and its distance.
    #[inline(always)]
    pub fn closest(&self, o: V3, d: V3, candidates: &[u32]) -> Option<(u32, f64)> {
        let mut best: Option<(u32, f64)> = None;
        let mut t_max = f64::INFINITY;
        for list in [&self.unbounded[..], candidates] {
            for &i in list {
                if let Some(t) = self.objects[i as usize].intersect(o, d, t_max) {
                    best = Some((i, t));
                    t_max = t;
                }
            }
        }
        best
    }

    /// Whether the sun reaches `p` (no object on the way towards it).
    #[inline(always)]
    fn sunlit(&self, grid: &ShadowGrid, p: V3, to_sun: V3) -> bool {
        for &i in grid.candidates(p) {
            if self.objects[i as usize]
                .intersect(p, to_sun, f64::INFINITY)
                .is_some()
            {
                return false;
            }
        }
        true
    }

    /// Linear radiance arriving along the unit ray.
    pub fn radiance(&self, o: V3, d: V3, candidates: &[u32]) -> V3 {
        let Some((i, t)) = self.closest(o, d, candidates) else {
            return SKY;
        };
        let object = &self.objects[i as usize];
        let p = axpy(o, d, t);
        let mut n = object.shape.normal(p);
        if dot(n, d) > 0.0 {
            // Leaves and the inside of open bands are seen from either side.
            n = scale(n, -1.0);
        }
        let sunlit = match (self.lighting.to_sun, &self.shadows) {
            (Some(l), Some(grid)) => {
                dot(n, l) > 0.0 && self.sunlit(grid, axpy(p, n, SHADOW_OFFSET), l)
            }
            _ => false,
        };
        let m = &object.material;
        self.lighting.shade(
            object.albedo_at(p),
            m.specular,
            m.shininess,
            n,
            scale(d, -1.0),
            sunlit,
        )
    }
}
