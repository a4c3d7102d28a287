//! The shapes the virtual row is built from, and how a ray meets them.
//!
//! Every shape answers the same four questions (nearest hit along a ray, surface normal, bounding
//! sphere, inside test) so the renderer and the world's own placement checks share one geometry.
//! Ray directions are unit vectors, so `t` is a distance in metres.

use super::linalg::{V3, axpy, dot, mat_mul, mat_t_mul, norm2, normalize, p3, scale, sub, v3};
use nalgebra::{Matrix3, Point3, Rotation3, Vector3};

/// Hits closer than this along a ray are ignored, so a shadow ray leaving a surface does not meet it.
pub(crate) const T_MIN: f64 = 1e-7;

/// An ellipsoid, stored as the map that sends it onto the unit sphere (intersection and normal both
/// need only that map).
#[derive(Clone, Debug)]
pub(crate) struct Ellipsoid {
    centre: V3,
    /// `diag(1/a, 1/b, 1/c) * R^T`, with `R` the ellipsoid's axes in the base frame.
    to_unit: Matrix3<f64>,
    max_semi_axis: f64,
}

impl Ellipsoid {
    pub fn new(centre: Point3<f64>, axes: Rotation3<f64>, semi_axes: Vector3<f64>) -> Self {
        let inv = Matrix3::from_diagonal(&semi_axes.map(|s| 1.0 / s));
        Self {
            centre: p3(&centre),
            to_unit: inv * axes.matrix().transpose(),
            max_semi_axis: semi_axes.max(),
        }
    }

    /// The map onto the unit sphere, for tests that recover the semi-axes.
    #[cfg(test)]
    pub fn to_unit(&self) -> Matrix3<f64> {
        self.to_unit
    }
}

/// A finite circular cylinder from `base` along the unit `axis`; without caps it is a band (an open
/// tube), which is how the node rings of sugarcane are modelled.
#[derive(Clone, Debug)]
pub(crate) struct Cylinder {
    base: V3,
    axis: V3,
    length: f64,
    radius: f64,
    pub capped: bool,
}

impl Cylinder {
    pub fn new(
        base: Point3<f64>,
        axis: Vector3<f64>,
        length: f64,
        radius: f64,
        capped: bool,
    ) -> Self {
        Self {
            base: p3(&base),
            axis: v3(&axis.normalize()),
            length,
            radius,
            capped,
        }
    }

    /// Axial coordinate and squared radial distance of a point.
    #[inline(always)]
    fn local(&self, p: V3) -> (f64, f64) {
        let w = sub(p, self.base);
        let h = dot(w, self.axis);
        (h, norm2(axpy(w, self.axis, -h)))
    }
}

/// A flat elliptical disc (a leaf): centre, unit normal, unit axes `u` (major) and `v` in its plane.
#[derive(Clone, Debug)]
pub(crate) struct Ellipse {
    pub centre: V3,
    pub normal: V3,
    pub u: V3,
    pub v: V3,
    pub a: f64,
    pub b: f64,
}

impl Ellipse {
    pub fn new(
        centre: Point3<f64>,
        normal: Vector3<f64>,
        major: Vector3<f64>,
        a: f64,
        b: f64,
    ) -> Self {
        let normal = normal.normalize();
        let u = (major - normal * major.dot(&normal)).normalize();
        Self {
            centre: p3(&centre),
            normal: v3(&normal),
            u: v3(&u),
            v: v3(&normal.cross(&u)),
            a,
            b,
        }
    }

    /// The point of the disc at elliptical coordinates (s, c) in [-1, 1] (s along the major axis).
    pub fn at(&self, s: f64, c: f64) -> V3 {
        axpy(axpy(self.centre, self.u, s * self.a), self.v, c * self.b)
    }

    /// Euclidean distance from a point to the disc (the rim is sampled finely enough for the
    /// millimetre clearances the world checks).
    pub fn distance_to(&self, p: &Point3<f64>) -> f64 {
        let q = sub(p3(p), self.centre);
        let h = dot(q, self.normal);
        let (qu, qv) = (dot(q, self.u), dot(q, self.v));
        if (qu / self.a).powi(2) + (qv / self.b).powi(2) <= 1.0 {
            return h.abs();
        }
        let rim = (0..128)
            .map(|k| {
                let phi = k as f64 * std::f64::consts::TAU / 128.0;
                (qu - self.a * phi.cos()).hypot(qv - self.b * phi.sin())
            })
            .fold(f64::INFINITY, f64::min);
        rim.hypot(h)
    }
}

#[derive(Clone, Debug)]
pub(crate) enum Shape {
    Sphere {
        centre: V3,
        radius: f64,
    },
    Ellipsoid(Ellipsoid),
    Cylinder(Cylinder),
    Ellipse(Ellipse),
    /// An infinite plane through `point`; `normal` points to the free side.
    Plane {
        point: V3,
        normal: V3,
    },
    /// A calibration chessboard's rectangle.
    Board(super::board::Rectangle),
}

/// Both roots (smaller first) of `t^2 + 2 b t + c = 0`, if real.
#[inline(always)]
fn quadratic_hits(b: f64, c: f64) -> Option<(f64, f64)> {
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    Some((-b - s, -b + s))
}

#[inline(always)]
fn within(t: f64, t_max: f64) -> bool {
    t > T_MIN && t < t_max
}

/// The first of two roots inside `(T_MIN, t_max)`.
#[inline(always)]
fn first_within(roots: (f64, f64), t_max: f64) -> Option<f64> {
    if within(roots.0, t_max) {
        Some(roots.0)
    } else if within(roots.1, t_max) {
        Some(roots.1)
    } else {
        None
    }
}

impl Shape {
    pub fn sphere(centre: Point3<f64>, radius: f64) -> Self {
        Shape::Sphere {
            centre: p3(&centre),
            radius,
        }
    }

    pub fn plane(point: Point3<f64>, normal: Vector3<f64>) -> Self {
        Shape::Plane {
            point: p3(&point),
            normal: v3(&normal.normalize()),
        }
    }

    /// Distance to the nearest hit in `(T_MIN, t_max)` along the unit direction `d`.
    pub fn intersect(&self, o: V3, d: V3, t_max: f64) -> Option<f64> {
        match self {
            Shape::Sphere { centre, radius } => {
                let oc = sub(o, *centre);
                first_within(
                    quadratic_hits(dot(oc, d), norm2(oc) - radius * radius)?,
                    t_max,
                )
            }
            Shape::Ellipsoid(e) => {
                let (o1, d1) = (
                    mat_mul(&e.to_unit, sub(o, e.centre)),
                    mat_mul(&e.to_unit, d),
                );
                let a = norm2(d1);
                first_within(
                    quadratic_hits(dot(o1, d1) / a, (norm2(o1) - 1.0) / a)?,
                    t_max,
                )
            }
            Shape::Cylinder(cy) => cylinder_hit(cy, o, d, t_max),
            Shape::Ellipse(el) => {
                let denom = dot(d, el.normal);
                if denom.abs() < 1e-15 {
                    return None;
                }
                let t = dot(sub(el.centre, o), el.normal) / denom;
                if !within(t, t_max) {
                    return None;
                }
                let q = sub(axpy(o, d, t), el.centre);
                let (s, c) = (dot(q, el.u) / el.a, dot(q, el.v) / el.b);
                (s * s + c * c <= 1.0).then_some(t)
            }
            Shape::Plane { point, normal } => {
                let denom = dot(d, *normal);
                if denom.abs() < 1e-15 {
                    return None;
                }
                let t = dot(sub(*point, o), *normal) / denom;
                within(t, t_max).then_some(t)
            }
            Shape::Board(rect) => rect.intersect(o, d, t_max),
        }
    }

    /// Unit outward normal at a surface point (for discs and planes: the stored side).
    pub fn normal(&self, p: V3) -> V3 {
        match self {
            Shape::Sphere { centre, .. } => normalize(sub(p, *centre)),
            Shape::Ellipsoid(e) => {
                normalize(mat_t_mul(&e.to_unit, mat_mul(&e.to_unit, sub(p, e.centre))))
            }
            Shape::Cylinder(cy) => {
                let (h, rho2) = cy.local(p);
                let side_err = (rho2.sqrt() - cy.radius).abs();
                let cap_err = h.abs().min((h - cy.length).abs());
                if cy.capped && cap_err < side_err {
                    if h < cy.length * 0.5 {
                        scale(cy.axis, -1.0)
                    } else {
                        cy.axis
                    }
                } else {
                    normalize(axpy(sub(p, cy.base), cy.axis, -h))
                }
            }
            Shape::Ellipse(el) => el.normal,
            Shape::Plane { normal, .. } => *normal,
            Shape::Board(rect) => rect.normal(),
        }
    }

    /// A sphere (centre, radius) enclosing the shape; `None` for the unbounded plane.
    pub fn bound(&self) -> Option<(V3, f64)> {
        match self {
            Shape::Sphere { centre, radius } => Some((*centre, *radius)),
            Shape::Ellipsoid(e) => Some((e.centre, e.max_semi_axis)),
            Shape::Cylinder(cy) => {
                let half = cy.length * 0.5;
                Some((axpy(cy.base, cy.axis, half), half.hypot(cy.radius)))
            }
            Shape::Ellipse(el) => Some((el.centre, el.a.max(el.b))),
            Shape::Plane { .. } => None,
            Shape::Board(rect) => Some(rect.bound()),
        }
    }

    /// Whether a point is inside the solid (a band counts as solid; a disc has no inside; a plane's
    /// inside is the half-space behind it).
    pub fn contains(&self, p: V3) -> bool {
        match self {
            Shape::Sphere { centre, radius } => norm2(sub(p, *centre)) <= radius * radius,
            Shape::Ellipsoid(e) => norm2(mat_mul(&e.to_unit, sub(p, e.centre))) <= 1.0,
            Shape::Cylinder(cy) => {
                let (h, rho2) = cy.local(p);
                (0.0..=cy.length).contains(&h) && rho2 <= cy.radius * cy.radius
            }
            Shape::Ellipse(_) | Shape::Board(_) => false,
            Shape::Plane { point, normal } => dot(sub(p, *point), *normal) < 0.0,
        }
    }
}

/// Nearest hit on a cylinder's side (both walls, so an open band is seen from inside too) or caps.
#[inline(always)]
fn cylinder_hit(cy: &Cylinder, o: V3, d: V3, t_max: f64) -> Option<f64> {
    let w = sub(o, cy.base);
    let (wa, da) = (dot(w, cy.axis), dot(d, cy.axis));
    let (wp, dp) = (axpy(w, cy.axis, -wa), axpy(d, cy.axis, -da));
    let a = norm2(dp);
    let mut best = t_max;
    if a > 1e-18
        && let Some((t0, t1)) =
            quadratic_hits(dot(wp, dp) / a, (norm2(wp) - cy.radius * cy.radius) / a)
    {
        for t in [t0, t1] {
            let h = wa + t * da;
            if within(t, best) && (0.0..=cy.length).contains(&h) {
                best = t;
            }
        }
    }
    if cy.capped && da.abs() > 1e-18 {
        for h in [0.0, cy.length] {
            let t = (h - wa) / da;
            if within(t, best) && norm2(axpy(wp, dp, t)) <= cy.radius * cy.radius {
                best = t;
            }
        }
    }
    (best < t_max).then_some(best)
}

/// Whether a ray can meet a bounding sphere within `(T_MIN, t_max)` (cheap rejection before the
/// exact test).
#[inline(always)]
pub(crate) fn may_hit_bound(o: V3, d: V3, centre: V3, r: f64, t_max: f64) -> bool {
    let oc = sub(centre, o);
    let tc = dot(oc, d);
    norm2(oc) - tc * tc <= r * r && tc + r > T_MIN && tc - r < t_max
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: [f64; 3], d: [f64; 3]) -> (V3, V3) {
        (o, normalize(d))
    }

    #[test]
    fn hits_and_normals_of_each_shape() {
        let (o, d) = ray([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]);
        let sphere = Shape::sphere(Point3::new(1.0, 0.0, 0.0), 0.1);
        assert!((sphere.intersect(o, d, 10.0).unwrap() - 0.9).abs() < 1e-12);
        let ell = Shape::Ellipsoid(Ellipsoid::new(
            Point3::new(1.0, 0.0, 0.0),
            Rotation3::from_axis_angle(&Vector3::z_axis(), 0.5),
            Vector3::new(0.2, 0.1, 0.05),
        ));
        let t = ell.intersect(o, d, 10.0).unwrap();
        let p = axpy(o, d, t);
        assert!(ell.contains(axpy(p, d, 1e-6)) && !ell.contains(axpy(p, d, -1e-6)));
        assert!(dot(ell.normal(p), d) < 0.0);
        let axis = Cylinder::new(Point3::new(1.0, 0.0, -0.5), Vector3::z(), 1.0, 0.05, true);
        let cyl = Shape::Cylinder(axis.clone());
        assert!((cyl.intersect(o, d, 10.0).unwrap() - 0.95).abs() < 1e-12);
        let (o2, d2) = ray([1.0, 0.0, 2.0], [0.0, 0.0, -1.0]);
        assert!((cyl.intersect(o2, d2, 10.0).unwrap() - 1.5).abs() < 1e-12);
        assert_eq!(cyl.normal([1.0, 0.01, 0.5]), [0.0, 0.0, 1.0]);
        let band = Shape::Cylinder(Cylinder {
            capped: false,
            ..axis
        });
        // Looking down the open tube the ray passes through without a hit.
        assert!(band.intersect(o2, d2, 10.0).is_none());
        // From inside the tube, the far wall.
        assert!((band.intersect([1.0, 0.0, 0.0], d, 10.0).unwrap() - 0.05).abs() < 1e-12);
        let leaf = Shape::Ellipse(Ellipse::new(
            Point3::new(0.5, 0.0, 0.0),
            -Vector3::x(),
            Vector3::y(),
            0.05,
            0.02,
        ));
        assert!((leaf.intersect(o, d, 10.0).unwrap() - 0.5).abs() < 1e-12);
        let (o3, d3) = ray([0.0, 0.0, 0.03], [1.0, 0.0, 0.0]);
        assert!(
            leaf.intersect(o3, d3, 10.0).is_none(),
            "outside the minor axis"
        );
        let wall = Shape::plane(Point3::new(2.0, 0.0, 0.0), -Vector3::x());
        assert!((wall.intersect(o, d, 10.0).unwrap() - 2.0).abs() < 1e-12);
        assert!(wall.intersect(o, d, 1.5).is_none(), "beyond t_max");
        assert!(wall.contains([2.1, 0.0, 0.0]) && !wall.contains([1.9, 0.0, 0.0]));
    }

    #[test]
    fn disc_distance_and_bound_rejection() {
        let leaf = Ellipse::new(Point3::origin(), Vector3::x(), Vector3::y(), 0.05, 0.02);
        assert!((leaf.distance_to(&Point3::new(0.01, 0.0, 0.0)) - 0.01).abs() < 1e-12);
        assert!((leaf.distance_to(&Point3::new(0.0, 0.08, 0.0)) - 0.03).abs() < 1e-6);
        let (o, d) = ray([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]);
        assert!(may_hit_bound(o, d, [1.0, 0.05, 0.0], 0.06, 10.0));
        assert!(!may_hit_bound(o, d, [1.0, 0.07, 0.0], 0.06, 10.0));
        assert!(!may_hit_bound(o, d, [-1.0, 0.0, 0.0], 0.06, 10.0), "behind");
    }
}
