//! Acceleration structures, rebuilt per frame (a few hundred objects take well under a millisecond):
//! which objects the rays of each screen tile may meet, and which may stand between a point and the
//! sun.

use super::camera::RayTable;
use crate::world::Object;
use crate::world::linalg::{V3, dot, v3};
use nalgebra::{Isometry3, Point3, Vector3};

/// Objects grouped by cell, in compressed rows: cell `k` owns `items[offsets[k]..offsets[k + 1]]`.
#[derive(Clone, Debug)]
struct Bins {
    offsets: Vec<u32>,
    items: Vec<u32>,
}

impl Bins {
    /// Bins `cells` cells, where `cover(object)` lists the cells of each (bounded) object.
    fn build(
        cells: usize,
        objects: &[Object],
        mut cover: impl FnMut(&Object, &mut Vec<usize>),
    ) -> Self {
        let mut per_object: Vec<(u32, Vec<usize>)> = Vec::new();
        let mut counts = vec![0u32; cells + 1];
        for (i, o) in objects.iter().enumerate() {
            let mut list = Vec::new();
            cover(o, &mut list);
            for &c in &list {
                counts[c + 1] += 1;
            }
            per_object.push((i as u32, list));
        }
        for k in 0..cells {
            counts[k + 1] += counts[k];
        }
        let mut fill = counts.clone();
        let mut items = vec![0u32; counts[cells] as usize];
        for (i, list) in per_object {
            for c in list {
                items[fill[c] as usize] = i;
                fill[c] += 1;
            }
        }
        Bins {
            offsets: counts,
            items,
        }
    }

    #[inline(always)]
    fn get(&self, cell: usize) -> &[u32] {
        &self.items[self.offsets[cell] as usize..self.offsets[cell + 1] as usize]
    }
}

/// The range of `s/z` over a sphere with centre `(s, z)` and radius `r` in front of the camera
/// (from the two tangent planes through the optical centre).
fn tangent_range(s: f64, z: f64, r: f64) -> (f64, f64) {
    let root = r * (s * s + z * z - r * r).sqrt();
    let den = z * z - r * r;
    ((s * z - root) / den, (s * z + root) / den)
}

/// Per screen tile of one camera, the objects whose bounding sphere its rays may meet.
#[derive(Clone, Debug)]
pub(crate) struct TileBins(Bins);

impl TileBins {
    /// `cam_in_base` is the camera pose; unbounded objects (planes) are left out, the tracer tests
    /// them for every ray.
    pub fn build(objects: &[Object], table: &RayTable, cam_in_base: &Isometry3<f64>) -> Self {
        let boxes = table.tile_boxes();
        let bins = Bins::build(boxes.len(), objects, |o, out| {
            let Some((c, r)) = o.bound() else { return };
            let p = cam_in_base.inverse_transform_point(&Point3::from(c));
            if p.z + r <= 0.0 {
                return;
            }
            // A sphere reaching the camera's plane may show anywhere.
            let (x0, y0, x1, y1) = if p.z - r <= 1e-4 {
                (
                    f64::NEG_INFINITY,
                    f64::NEG_INFINITY,
                    f64::INFINITY,
                    f64::INFINITY,
                )
            } else {
                let (x0, x1) = tangent_range(p.x, p.z, r);
                let (y0, y1) = tangent_range(p.y, p.z, r);
                (x0, y0, x1, y1)
            };
            out.extend(
                boxes
                    .iter()
                    .enumerate()
                    .filter(|(_, b)| b[0] <= x1 && b[2] >= x0 && b[1] <= y1 && b[3] >= y0)
                    .map(|(k, _)| k),
            );
        });
        TileBins(bins)
    }

    #[inline(always)]
    pub fn get(&self, tile: usize) -> &[u32] {
        self.0.get(tile)
    }
}

/// Cell side of the sun-shadow grid, and the most cells it may have (the side grows to fit).
const SHADOW_CELL: f64 = 0.004;
const SHADOW_MAX_CELLS: usize = 400_000;

/// A grid in the plane across the sun's direction: a shadow ray from `p` can only meet objects whose
/// bounding sphere's shadow disc covers `p`'s cell.
#[derive(Clone, Debug)]
pub(crate) struct ShadowGrid {
    e1: V3,
    e2: V3,
    origin: (f64, f64),
    cell: f64,
    nx: usize,
    ny: usize,
    bins: Bins,
}

impl ShadowGrid {
    /// `to_sun` is the unit direction towards the sun. Planes cast no shadows: the wall is behind
    /// everything as seen from the sun's side and the ground below it.
    pub fn build(objects: &[Object], to_sun: &Vector3<f64>) -> Self {
        let e1 = to_sun.cross(&Vector3::z()).normalize();
        let (e1, e2) = (v3(&e1), v3(&to_sun.cross(&e1)));
        let discs: Vec<Option<(f64, f64, f64)>> = objects
            .iter()
            .map(|o| o.bound().map(|(c, r)| (dot(c, e1), dot(c, e2), r)))
            .collect();
        let mut lo = (f64::INFINITY, f64::INFINITY);
        let mut hi = (f64::NEG_INFINITY, f64::NEG_INFINITY);
        for &(a, b, r) in discs.iter().flatten() {
            lo = (lo.0.min(a - r), lo.1.min(b - r));
            hi = (hi.0.max(a + r), hi.1.max(b + r));
        }
        if lo.0 > hi.0 {
            lo = (0.0, 0.0);
            hi = (0.0, 0.0);
        }
        let (wa, wb) = (hi.0 - lo.0, hi.1 - lo.1);
        let cell = SHADOW_CELL.max((wa * wb / SHADOW_MAX_CELLS as f64).sqrt());
        let (nx, ny) = (
            (wa / cell).ceil() as usize + 1,
            (wb / cell).ceil() as usize + 1,
        );
        let mut index = 0;
        let bins = Bins::build(nx * ny, objects, |_, out| {
            if let Some((a, b, r)) = discs[index] {
                let span = |x: f64, l: f64, n: usize| {
                    (
                        ((x - r - l) / cell).floor().max(0.0) as usize,
                        (((x + r - l) / cell).floor() as usize).min(n - 1),
                    )
                };
                let ((i0, i1), (j0, j1)) = (span(a, lo.0, nx), span(b, lo.1, ny));
                for j in j0..=j1 {
                    for i in i0..=i1 {
                        // Keep cells the disc actually reaches.
                        let (ca, cb) = (
                            lo.0 + (i as f64 + 0.5) * cell,
                            lo.1 + (j as f64 + 0.5) * cell,
                        );
                        if (ca - a).hypot(cb - b) <= r + cell * std::f64::consts::FRAC_1_SQRT_2 {
                            out.push(j * nx + i);
                        }
                    }
                }
            }
            index += 1;
        });
        ShadowGrid {
            e1,
            e2,
            origin: lo,
            cell,
            nx,
            ny,
            bins,
        }
    }

    /// The objects that may shadow `p`.
    #[inline(always)]
    pub fn candidates(&self, p: V3) -> &[u32] {
        let a = (dot(p, self.e1) - self.origin.0) / self.cell;
        let b = (dot(p, self.e2) - self.origin.1) / self.cell;
        if a < 0.0 || b < 0.0 || a >= self.nx as f64 || b >= self.ny as f64 {
            return &[];
        }
        self.bins.get(b as usize * self.nx + a as usize)
    }
}
