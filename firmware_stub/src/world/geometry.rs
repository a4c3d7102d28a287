//! The shapes the virtual row is built from, and how a ray meets them.
//!
//! Every shape answers the same four questions (nearest hit along a ray, surface normal, bounding
//! sphere, inside test) so the renderer and the world's own placement checks share one geometry.
//! Ray directions are unit vectors, so `t` is a distance in metres.

use nalgebra::{Matrix3, Point3, Rotation3, Vector3};

/// Hits closer than this along a ray are ignored, so a shadow ray leaving a surface does not meet it.
pub(crate) const T_MIN: f64 = 1e-7;

/// An ellipsoid, stored as the map that sends it onto the unit sphere (intersection and normal both
/// need only that map).
#[derive(Clone, Debug)]
pub(crate) struct Ellipsoid {
    pub centre: Point3<f64>,
    /// `diag(1/a, 1/b, 1/c) * R^T`, with `R` the ellipsoid's axes in the base frame.
    to_unit: Matrix3<f64>,
    max_semi_axis: f64,
}

impl Ellipsoid {
    pub fn new(centre: Point3<f64>, axes: Rotation3<f64>, semi_axes: Vector3<f64>) -> Self {
        let inv = Matrix3::from_diagonal(&semi_axes.map(|s| 1.0 / s));
        Self {
            centre,
            to_unit: inv * axes.matrix().transpose(),
            max_semi_axis: semi_axes.max(),
        }
    }
}

/// A finite circular cylinder from `base` along the unit `axis`; without caps it is a band (an open
/// tube), which is how the node rings of sugarcane are modelled.
#[derive(Clone, Debug)]
pub(crate) struct Cylinder {
    pub base: Point3<f64>,
    pub axis: Vector3<f64>,
    pub length: f64,
    pub radius: f64,
    pub capped: bool,
}

impl Cylinder {
    /// Axial coordinate and squared radial distance of a point.
    fn local(&self, p: &Point3<f64>) -> (f64, f64) {
        let w = p - self.base;
        let h = w.dot(&self.axis);
        (h, (w - self.axis * h).norm_squared())
    }
}

/// A flat elliptical disc (a leaf): centre, unit normal, unit major axis `u` in the plane.
#[derive(Clone, Debug)]
pub(crate) struct Ellipse {
    pub centre: Point3<f64>,
    pub normal: Vector3<f64>,
    pub u: Vector3<f64>,
    pub v: Vector3<f64>,
    pub a: f64,
    pub b: f64,
}

impl Ellipse {
    pub fn new(centre: Point3<f64>, normal: Vector3<f64>, major: Vector3<f64>, a: f64, b: f64) -> Self {
        let normal = normal.normalize();
        let u = (major - normal * major.dot(&normal)).normalize();
        Self {
            centre,
            normal,
            u,
            v: normal.cross(&u),
            a,
            b,
        }
    }

    /// The point of the disc at elliptical coordinates (s, c) in [-1, 1] (s along the major axis).
    pub fn at(&self, s: f64, c: f64) -> Point3<f64> {
        self.centre + self.u * (s * self.a) + self.v * (c * self.b)
    }

    /// Euclidean distance from a point to the disc (the rim is sampled finely enough for the
    /// millimetre clearances the world checks).
    pub fn distance_to(&self, p: &Point3<f64>) -> f64 {
        let q = p - self.centre;
        let h = q.dot(&self.normal);
        let (qu, qv) = (q.dot(&self.u), q.dot(&self.v));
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
    Sphere { centre: Point3<f64>, radius: f64 },
    Ellipsoid(Ellipsoid),
    Cylinder(Cylinder),
    Ellipse(Ellipse),
    /// An infinite plane through `point`; `normal` points to the free side.
    Plane { point: Point3<f64>, normal: Vector3<f64> },
}

/// Both roots (smaller first) of `t^2 + 2 b t + c = 0`, if real.
fn quadratic_hits(b: f64, c: f64) -> Option<(f64, f64)> {
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    Some((-b - s, -b + s))
}

impl Shape {
    /// Distance to the nearest hit in `(T_MIN, t_max)` along the unit direction `d`.
    pub fn intersect(&self, o: &Point3<f64>, d: &Vector3<f64>, t_max: f64) -> Option<f64> {
        let within = |t: f64| t > T_MIN && t < t_max;
        match self {
            Shape::Sphere { centre, radius } => {
                let oc = o - centre;
                let (t0, t1) = quadratic_hits(oc.dot(d), oc.norm_squared() - radius * radius)?;
                [t0, t1].into_iter().find(|&t| within(t))
            }
            Shape::Ellipsoid(e) => {
                let (o1, d1) = (e.to_unit * (o - e.centre), e.to_unit * d);
                let a = d1.norm_squared();
                let (t0, t1) = quadratic_hits(o1.dot(&d1) / a, (o1.norm_squared() - 1.0) / a)?;
                [t0, t1].into_iter().find(|&t| within(t))
            }
            Shape::Cylinder(cy) => {
                let w = o - cy.base;
                let (wa, da) = (w.dot(&cy.axis), d.dot(&cy.axis));
                let (wp, dp) = (w - cy.axis * wa, d - cy.axis * da);
                let a = dp.norm_squared();
                let mut best: Option<f64> = None;
                let mut consider = |t: f64| {
                    if within(t) && best.is_none_or(|b| t < b) {
                        best = Some(t);
                    }
                };
                if a > 1e-18
                    && let Some((t0, t1)) = quadratic_hits(
                        wp.dot(&dp) / a,
                        (wp.norm_squared() - cy.radius * cy.radius) / a,
                    )
                {
                    for t in [t0, t1] {
                        let h = wa + t * da;
                        if (0.0..=cy.length).contains(&h) {
                            consider(t);
                        }
                    }
                }
                if cy.capped && da.abs() > 1e-18 {
                    for h in [0.0, cy.length] {
                        let t = (h - wa) / da;
                        if (wp + dp * t).norm_squared() <= cy.radius * cy.radius {
                            consider(t);
                        }
                    }
                }
                best
            }
            Shape::Ellipse(el) => {
                let denom = d.dot(&el.normal);
                if denom.abs() < 1e-15 {
                    return None;
                }
                let t = (el.centre - o).dot(&el.normal) / denom;
                if !within(t) {
                    return None;
                }
                let q = o + d * t - el.centre;
                let (s, c) = (q.dot(&el.u) / el.a, q.dot(&el.v) / el.b);
                (s * s + c * c <= 1.0).then_some(t)
            }
            Shape::Plane { point, normal } => {
                let denom = d.dot(normal);
                if denom.abs() < 1e-15 {
                    return None;
                }
                Some((point - o).dot(normal) / denom).filter(|&t| within(t))
            }
        }
    }

    /// Unit outward normal at a surface point (for discs and planes: the stored side).
    pub fn normal(&self, p: &Point3<f64>) -> Vector3<f64> {
        match self {
            Shape::Sphere { centre, .. } => (p - centre).normalize(),
            Shape::Ellipsoid(e) => (e.to_unit.transpose() * (e.to_unit * (p - e.centre))).normalize(),
            Shape::Cylinder(cy) => {
                let (h, rho2) = cy.local(p);
                let side_err = (rho2.sqrt() - cy.radius).abs();
                let cap_err = h.abs().min((h - cy.length).abs());
                if cy.capped && cap_err < side_err {
                    if h < cy.length * 0.5 { -cy.axis } else { cy.axis }
                } else {
                    let w = p - cy.base;
                    (w - cy.axis * h).normalize()
                }
            }
            Shape::Ellipse(el) => el.normal,
            Shape::Plane { normal, .. } => *normal,
        }
    }

    /// A sphere enclosing the shape; `None` for the unbounded plane.
    pub fn bound(&self) -> Option<(Point3<f64>, f64)> {
        match self {
            Shape::Sphere { centre, radius } => Some((*centre, *radius)),
            Shape::Ellipsoid(e) => Some((e.centre, e.max_semi_axis)),
            Shape::Cylinder(cy) => {
                let half = cy.length * 0.5;
                Some((cy.base + cy.axis * half, half.hypot(cy.radius)))
            }
            Shape::Ellipse(el) => Some((el.centre, el.a.max(el.b))),
            Shape::Plane { .. } => None,
        }
    }

    /// Whether a point is inside the solid (a band counts as solid; a disc has no inside; a plane's
    /// inside is the half-space behind it).
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        match self {
            Shape::Sphere { centre, radius } => (p - centre).norm_squared() <= radius * radius,
            Shape::Ellipsoid(e) => (e.to_unit * (p - e.centre)).norm_squared() <= 1.0,
            Shape::Cylinder(cy) => {
                let (h, rho2) = cy.local(p);
                (0.0..=cy.length).contains(&h) && rho2 <= cy.radius * cy.radius
            }
            Shape::Ellipse(_) => false,
            Shape::Plane { point, normal } => (p - point).dot(normal) < 0.0,
        }
    }
}

/// Whether a ray can meet a bounding sphere within `(T_MIN, t_max)` (cheap rejection before the
/// exact test).
pub(crate) fn may_hit_bound(o: &Point3<f64>, d: &Vector3<f64>, centre: &Point3<f64>, r: f64, t_max: f64) -> bool {
    let oc = centre - o;
    let tc = oc.dot(d);
    oc.norm_squared() - tc * tc <= r * r && tc + r > T_MIN && tc - r < t_max
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: [f64; 3], d: [f64; 3]) -> (Point3<f64>, Vector3<f64>) {
        (Point3::from(o), Vector3::from(d).normalize())
    }

    #[test]
    fn hits_and_normals_of_each_shape() {
        let (o, d) = ray([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]);
        let sphere = Shape::Sphere { centre: Point3::new(1.0, 0.0, 0.0), radius: 0.1 };
        assert!((sphere.intersect(&o, &d, 10.0).unwrap() - 0.9).abs() < 1e-12);
        let ell = Shape::Ellipsoid(Ellipsoid::new(
            Point3::new(1.0, 0.0, 0.0),
            Rotation3::from_axis_angle(&Vector3::z_axis(), 0.5),
            Vector3::new(0.2, 0.1, 0.05),
        ));
        let t = ell.intersect(&o, &d, 10.0).unwrap();
        let p = o + d * t;
        assert!(ell.contains(&(p + d * 1e-6)) && !ell.contains(&(p - d * 1e-6)));
        assert!(ell.normal(&p).dot(&d) < 0.0);
        let cyl = Shape::Cylinder(Cylinder {
            base: Point3::new(1.0, 0.0, -0.5),
            axis: Vector3::z(),
            length: 1.0,
            radius: 0.05,
            capped: true,
        });
        assert!((cyl.intersect(&o, &d, 10.0).unwrap() - 0.95).abs() < 1e-12);
        let (o2, d2) = ray([1.0, 0.0, 2.0], [0.0, 0.0, -1.0]);
        assert!((cyl.intersect(&o2, &d2, 10.0).unwrap() - 1.5).abs() < 1e-12);
        assert!((cyl.normal(&Point3::new(1.0, 0.01, 0.5)) - Vector3::z()).norm() < 1e-12);
        let band = Shape::Cylinder(Cylinder { capped: false, ..match &cyl {
            Shape::Cylinder(c) => c.clone(),
            _ => unreachable!(),
        } });
        // Looking down the open tube the ray passes through without a hit.
        assert!(band.intersect(&o2, &d2, 10.0).is_none());
        let leaf = Shape::Ellipse(Ellipse::new(
            Point3::new(0.5, 0.0, 0.0),
            Vector3::new(-1.0, 0.0, 0.0),
            Vector3::y(),
            0.05,
            0.02,
        ));
        assert!((leaf.intersect(&o, &d, 10.0).unwrap() - 0.5).abs() < 1e-12);
        let (o3, d3) = ray([0.0, 0.0, 0.03], [1.0, 0.0, 0.0]);
        assert!(leaf.intersect(&o3, &d3, 10.0).is_none(), "outside the minor axis");
        let wall = Shape::Plane { point: Point3::new(2.0, 0.0, 0.0), normal: -Vector3::x() };
        assert!((wall.intersect(&o, &d, 10.0).unwrap() - 2.0).abs() < 1e-12);
        assert!(wall.intersect(&o, &d, 1.5).is_none(), "beyond t_max");
    }

    #[test]
    fn disc_distance_and_bound_rejection() {
        let leaf = Ellipse::new(Point3::origin(), Vector3::x(), Vector3::y(), 0.05, 0.02);
        assert!((leaf.distance_to(&Point3::new(0.01, 0.0, 0.0)) - 0.01).abs() < 1e-12);
        assert!((leaf.distance_to(&Point3::new(0.0, 0.08, 0.0)) - 0.03).abs() < 1e-6);
        let (o, d) = ray([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]);
        assert!(may_hit_bound(&o, &d, &Point3::new(1.0, 0.05, 0.0), 0.06, 10.0));
        assert!(!may_hit_bound(&o, &d, &Point3::new(1.0, 0.07, 0.0), 0.06, 10.0));
        assert!(!may_hit_bound(&o, &d, &Point3::new(-1.0, 0.0, 0.0), 0.06, 10.0), "behind");
    }
}
