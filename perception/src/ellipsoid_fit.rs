//! Robust least-squares fit of an ellipsoid, at any orientation, to the surface points and the
//! silhouette of a fruit.
//!
//! Fruit are not spheres: tomatoes are oblate, prolate or ribbed and hang tilted, Camellia fruit are
//! rounder but not round. A sphere fitted to the cap the camera sees measures the cap's curvature,
//! b^2 / a for a depth semi-axis a and a lateral one b, not a, so its centre sits off along the
//! viewing ray by about the mismatch: up to 4 mm on a 40 mm fruit.
//!
//! The model is a general quadric (p - c)^T M (p - c) = 1 with M symmetric positive definite: nine
//! parameters (centre and M's six entries), fitted by Levenberg-Marquardt on the Sampson distance
//! q(p) / |grad q(p)|, the first-order geometric distance (Hartley and Zisserman, Multiple View
//! Geometry, 2nd ed., sec. 4.2.6), trimmed at three robust sigmas as the sphere fit
//! ([`crate::sphere_fit`]). No axis is assumed upright: a fruit's stem axis can lean anywhere (an
//! upright-axis model fitted to tilted, eccentric fruit gave 4.06 mm mean error against 2.83 mm for
//! this one, tomato on the shifted row, seeds 101-110; 0.325 mm on the nominal row either way).
//!
//! The depth semi-axis shows only through the cap's curvature and the reach of the points towards
//! the limb, where the matches are least trustworthy (windows on steep slopes and across the
//! silhouette). The image outline fixes the lateral extent instead: each ray from the camera centre
//! through a point of the silhouette touches the surface, and its least radial coordinate
//! min_t |L (t v - c)| (M = L^T L) is one; rays through a leaf's edge cut the surface and are trimmed
//! ([`Outline`]). A [`ShapePrior`] holds the shape near a sphere, rotation-invariantly: with semi-axes
//! r (1 + e_i), e_i independent with standard deviation s, M's eigenvalues are about (1 - 2 e_i) / r^2,
//! and its deviatoric part (M less a multiple of the identity) has five degrees of freedom whose
//! squared Frobenius norm has mean 8 s^2 / r^4 (relative to 1 / r^2: each of the five has variance
//! 8 s^2 / 5).

use crate::sphere_fit::SphereFit;
use nalgebra::{Matrix3, Point3, SMatrix, SVector, Vector3};

/// How close the semi-axes are expected to be to each other.
#[derive(Clone, Copy, Debug)]
pub struct ShapePrior {
    /// Standard deviation of a semi-axis relative to the common radius.
    pub relative_sd: f64,
    /// Surface points counted as one independent measurement: neighbouring matches share most of
    /// their correlation window, so their errors are not independent.
    pub points_per_sample: f64,
}

/// A fitted ellipsoid.
#[derive(Clone, Debug)]
pub struct EllipsoidFit {
    pub centre: Point3<f64>,
    /// The semi-axes, largest first, metres.
    pub semi_axes: [f64; 3],
    /// RMS of the Sampson distances of the kept points, metres.
    pub rms: f64,
    /// Indices of the kept points.
    pub inliers: Vec<usize>,
    /// Covariance of the centre, m^2.
    pub covariance: Matrix3<f64>,
}

impl EllipsoidFit {
    /// The mean of the semi-axes.
    pub fn radius(&self) -> f64 {
        self.semi_axes.iter().sum::<f64>() / 3.0
    }
}

impl From<EllipsoidFit> for SphereFit {
    fn from(e: EllipsoidFit) -> Self {
        SphereFit {
            centre: e.centre,
            radius: e.radius(),
            rms: e.rms,
            inliers: e.inliers,
            covariance: e.covariance,
        }
    }
}

/// Smallest robust sigma used for trimming and weighting, metres (as the sphere fit's).
const MIN_SIGMA_M: f64 = 0.0004;

type Params = SVector<f64, 9>;
type Normal = SMatrix<f64, 9, 9>;

/// The fit's frame and scale: rows e1, e2 across the view and e3 along it; `r0` scales the conic's
/// entries to order one.
struct Frame {
    rot: Matrix3<f64>,
    r0: f64,
}

impl Frame {
    /// M in the frame, from its scaled entries (m11, m12, m13, m22, m23, m33) * r0^2.
    fn conic(&self, x: &Params) -> Matrix3<f64> {
        let s = 1.0 / (self.r0 * self.r0);
        Matrix3::new(x[3], x[4], x[5], x[4], x[6], x[7], x[5], x[7], x[8]) * s
    }

    /// Sampson distance of `p` (`m` the conic of `x`), without the gradient: what trimming needs.
    fn distance(&self, x: &Params, m: &Matrix3<f64>, p: &Point3<f64>) -> Option<f64> {
        let (d, w, n) = self.offset(x, m, p)?;
        Some((d.dot(&w) - 1.0) / (2.0 * n))
    }

    /// `p` less the centre of `x` in the frame (d), the conic's gradient there over two (w = M d)
    /// and its norm; `None` at the centre, where the distance has no direction.
    fn offset(
        &self,
        x: &Params,
        m: &Matrix3<f64>,
        p: &Point3<f64>,
    ) -> Option<(Vector3<f64>, Vector3<f64>, f64)> {
        let c = Vector3::new(x[0], x[1], x[2]);
        let d = self.rot * (p.coords - c);
        let w = m * d;
        let n = w.norm();
        (n >= 1e-12).then_some((d, w, n))
    }

    /// The absolute distance of each of `points` (by index) from the ellipsoid `x`, infinite at its
    /// centre, the conic formed once.
    fn distances<'a>(
        &'a self,
        x: &'a Params,
        points: &'a [Point3<f64>],
    ) -> impl Fn(usize) -> f64 + 'a {
        let m = self.conic(x);
        move |i| {
            self.distance(x, &m, &points[i])
                .map_or(f64::INFINITY, f64::abs)
        }
    }

    /// Sampson distance of `p` and its gradient in the parameters.
    fn residual(&self, x: &Params, m: &Matrix3<f64>, p: &Point3<f64>) -> Option<(f64, Params)> {
        let (d, w, n) = self.offset(x, m, p)?;
        let g = d.dot(&w) - 1.0;
        let e = g / (2.0 * n);
        let s = 1.0 / (self.r0 * self.r0);
        // dg/dx and dn/dx.
        let dg_c = -2.0 * self.rot.transpose() * w;
        let dn_c = -(self.rot.transpose() * (m * w)) / n;
        let dg_m = [
            d.x * d.x,
            2.0 * d.x * d.y,
            2.0 * d.x * d.z,
            d.y * d.y,
            2.0 * d.y * d.z,
            d.z * d.z,
        ]
        .map(|v| v * s);
        let dn_m = [
            w.x * d.x,
            w.x * d.y + w.y * d.x,
            w.x * d.z + w.z * d.x,
            w.y * d.y,
            w.y * d.z + w.z * d.y,
            w.z * d.z,
        ]
        .map(|v| v * s / n);
        let mut j = Params::zeros();
        for k in 0..3 {
            j[k] = dg_c[k] / (2.0 * n) - g * dn_c[k] / (2.0 * n * n);
        }
        for k in 0..6 {
            j[3 + k] = dg_m[k] / (2.0 * n) - g * dn_m[k] / (2.0 * n * n);
        }
        Some((e, j))
    }
}

/// Prior rows: the deviatoric part of M (its departure from a sphere's multiple of the identity),
/// whose five degrees of freedom each have variance 8 s^2 / 5 (module doc): the three diagonal
/// entries less their mean and the three off-diagonal entries times sqrt 2, each over that sd.
fn prior_rows(x: &Params, s: f64) -> [(f64, Params); 6] {
    let sd = 2.0 * s * (2.0f64 / 5.0).sqrt();
    let diag = [3usize, 6, 8];
    let mean = (x[3] + x[6] + x[8]) / 3.0;
    let diagonal = |i: usize| {
        let mut j = Params::zeros();
        for &k in &diag {
            j[k] = ((if k == i { 1.0 } else { 0.0 }) - 1.0 / 3.0) / sd;
        }
        ((x[i] - mean) / sd, j)
    };
    let off = |i: usize| {
        let mut j = Params::zeros();
        j[i] = std::f64::consts::SQRT_2 / sd;
        (x[i] * std::f64::consts::SQRT_2 / sd, j)
    };
    [
        diagonal(3),
        diagonal(6),
        diagonal(8),
        off(4),
        off(5),
        off(7),
    ]
}

/// Rays from the camera centre (unit, camera frame) through the target's image outline, which
/// touch the surface where the outline is the silhouette and cut it where a leaf hides the edge.
#[derive(Clone, Debug)]
pub struct Outline {
    pub rays: Vec<Vector3<f64>>,
    /// Standard deviation of a ray's miss distance at the target, metres (the outline's pixel error
    /// times depth over focal length).
    pub sigma: f64,
}

impl Frame {
    /// Signed distance from `ray` to the surface, approximately (the ray's least radial coordinate
    /// less one, times `r0`): zero where it touches, negative where it cuts.
    fn ray_residual(&self, x: &Params, ray: &Vector3<f64>) -> f64 {
        let m = self.conic(x);
        let o = self.rot * -Vector3::new(x[0], x[1], x[2]);
        let v = self.rot * ray;
        let (mv, mo) = (m * v, m * o);
        let q = o.dot(&mo) - v.dot(&mo).powi(2) / v.dot(&mv);
        (q.max(0.0).sqrt() - 1.0) * self.r0
    }

    /// The ray residual and its gradient by central differences.
    fn ray_row(&self, x: &Params, ray: &Vector3<f64>) -> (f64, Params) {
        let mut j = Params::zeros();
        for k in 0..9 {
            let h = if k < 3 {
                1e-6
            } else {
                1e-6 * x[k].abs().max(1e-3)
            };
            let (mut a, mut b) = (*x, *x);
            a[k] += h;
            b[k] -= h;
            j[k] = (self.ray_residual(&a, ray) - self.ray_residual(&b, ray)) / (2.0 * h);
        }
        (self.ray_residual(x, ray), j)
    }
}

/// What one refinement sees: the kept points and rays and their weights.
struct Data<'a> {
    points: &'a [Point3<f64>],
    idx: &'a [usize],
    /// Robust sigma of the points' residuals, metres.
    sigma: f64,
    rays: &'a [Vector3<f64>],
    ray_sigma: f64,
    prior: Option<ShapePrior>,
}

/// Whitened normal equations of the kept points (each over `sigma`, with `points_per_sample`
/// points per independent measurement), the rays and the prior; `None` where a point sits at the
/// centre.
fn normal_equations(frame: &Frame, x: &Params, data: &Data<'_>) -> Option<(Normal, Params, f64)> {
    let m = frame.conic(x);
    let mut jtj = Normal::zeros();
    let mut jtr = Params::zeros();
    let mut cost = 0.0;
    let w = data
        .prior
        .map_or(1.0, |p| 1.0 / p.points_per_sample.max(1.0))
        / data.sigma.powi(2);
    let mut add = |e: f64, j: Params, w: f64| {
        jtj += j * j.transpose() * w;
        jtr += j * (e * w);
        cost += e * e * w;
    };
    for &i in data.idx {
        let (e, j) = frame.residual(x, &m, &data.points[i])?;
        add(e, j, w);
    }
    for ray in data.rays {
        let (e, j) = frame.ray_row(x, ray);
        add(e, j, data.ray_sigma.powi(-2));
    }
    if let Some(p) = data.prior {
        for (v, j) in prior_rows(x, p.relative_sd) {
            add(v, j, 1.0);
        }
    }
    Some((jtj, jtr, cost))
}

/// Levenberg-Marquardt from `x`.
fn refine(frame: &Frame, mut x: Params, data: &Data<'_>) -> Option<(Params, Normal)> {
    let (mut jtj, mut jtr, mut cost) = normal_equations(frame, &x, data)?;
    let mut lambda = 1e-4;
    for _ in 0..30 {
        let mut damped = jtj;
        for k in 0..9 {
            damped[(k, k)] *= 1.0 + lambda;
        }
        let Some(step) = damped.lu().solve(&(-jtr)) else {
            break;
        };
        let trial = x + step;
        match normal_equations(frame, &trial, data) {
            Some((j2, r2, c2)) if c2 <= cost => {
                let gain = cost - c2;
                (x, jtj, jtr, cost) = (trial, j2, r2, c2);
                lambda = (lambda * 0.3).max(1e-9);
                if gain < 1e-9 * cost.max(1.0) {
                    break;
                }
            }
            _ => {
                lambda *= 10.0;
                if lambda > 1e6 {
                    break;
                }
            }
        }
    }
    Some((x, jtj))
}

/// Fits an ellipsoid to `points` and, where given, the `outline` rays (camera frame), starting from
/// the sphere `start` (a sphere fit of the same points) and trimming outliers among both; `None`
/// with fewer than `min_points` kept or a fit that is no closed ellipsoid.
pub fn fit_ellipsoid(
    points: &[Point3<f64>],
    outline: Option<&Outline>,
    start: &SphereFit,
    min_points: usize,
    prior: Option<ShapePrior>,
) -> Option<EllipsoidFit> {
    let min_points = min_points.max(9);
    let e3 = start.centre.coords.try_normalize(1e-9)?;
    let across = if e3.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = e3.cross(&across).normalize();
    let e2 = e3.cross(&e1);
    let frame = Frame {
        rot: Matrix3::from_rows(&[e1.transpose(), e2.transpose(), e3.transpose()]),
        r0: start.radius,
    };
    let c = start.centre;
    let mut x = Params::from_column_slice(&[c.x, c.y, c.z, 1.0, 0.0, 0.0, 1.0, 0.0, 1.0]);
    let mut idx: Vec<usize> = start
        .inliers
        .iter()
        .copied()
        .filter(|&i| i < points.len())
        .collect();
    if idx.len() < min_points {
        return None;
    }
    let robust_sigma = |x: &Params, idx: &[usize]| {
        let abs_residual = frame.distances(x, points);
        let mut r: Vec<f64> = idx.iter().map(|&i| abs_residual(i)).collect();
        let mid = r.len() / 2;
        let (_, median, _) = r.select_nth_unstable_by(mid, f64::total_cmp);
        (1.4826 * *median).max(MIN_SIGMA_M)
    };
    let (all_rays, ray_sigma) = outline.map_or((&[][..], 1.0), |o| (&o.rays[..], o.sigma));
    let touching = |x: &Params| -> Vec<Vector3<f64>> {
        all_rays
            .iter()
            .filter(|r| frame.ray_residual(x, r).abs() < 3.0 * ray_sigma)
            .copied()
            .collect()
    };
    let mut rays = touching(&x);
    let mut sigma = robust_sigma(&x, &idx);
    let mut normal = Normal::zeros();
    for _ in 0..4 {
        let data = Data {
            points,
            idx: &idx,
            sigma,
            rays: &rays,
            ray_sigma,
            prior,
        };
        (x, normal) = refine(&frame, x, &data)?;
        sigma = robust_sigma(&x, &idx);
        let abs_residual = frame.distances(&x, points);
        let kept: Vec<usize> = (0..points.len())
            .filter(|&i| abs_residual(i) < 3.0 * sigma)
            .collect();
        if kept.len() < min_points {
            return None;
        }
        let kept_rays = touching(&x);
        if kept == idx && kept_rays == rays {
            break;
        }
        (idx, rays) = (kept, kept_rays);
    }
    let eigen = (frame.conic(&x) * (frame.r0 * frame.r0)).symmetric_eigen();
    if eigen.eigenvalues.min() <= 0.0 {
        return None;
    }
    let mut semi_axes = eigen.eigenvalues.map(|l| frame.r0 / l.sqrt());
    semi_axes.as_mut_slice().sort_by(|a, b| b.total_cmp(a));
    let abs_residual = frame.distances(&x, points);
    let ss: f64 = idx.iter().map(|&i| abs_residual(i).powi(2)).sum();
    // The normal matrix is whitened by sigma; rescale where the residuals scatter more.
    let var = ss / (idx.len() as f64 - 9.0).max(1.0) / (sigma * sigma);
    let covariance = normal
        .try_inverse()
        .map(|inv| inv.fixed_view::<3, 3>(0, 0).into_owned() * var.max(1.0))
        .unwrap_or_else(|| Matrix3::from_element(f64::INFINITY));
    Some(EllipsoidFit {
        centre: Point3::new(x[0], x[1], x[2]),
        semi_axes: [semi_axes[0], semi_axes[1], semi_axes[2]],
        rms: (ss / idx.len() as f64).sqrt(),
        inliers: idx,
        covariance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sphere_fit::fit_sphere;
    use nalgebra::Rotation3;

    /// Deterministic pseudo-noise in [-1, 1].
    fn jitter(i: usize) -> f64 {
        (i * 7919 % 1000) as f64 / 500.0 - 1.0
    }

    /// An ellipsoid (semi-axes `semi` along its own x, y and z) turned by `turn`, seen by a camera
    /// at the origin: surface points whose normal faces the camera at more than `min_cos`, with
    /// `noise` along the normal, and rays through its silhouette.
    struct Seen {
        points: Vec<Point3<f64>>,
        rays: Vec<Vector3<f64>>,
    }

    fn seen(
        c: Point3<f64>,
        semi: Vector3<f64>,
        turn: Rotation3<f64>,
        min_cos: f64,
        noise: f64,
    ) -> Seen {
        let (mut points, mut rays) = (Vec::new(), Vec::new());
        let n_samples = 40_000;
        for i in 0..n_samples {
            let t = i as f64 * 2.399_963;
            let cz = 1.0 - 2.0 * (i as f64 + 0.5) / n_samples as f64;
            let s = (1.0 - cz * cz).sqrt();
            let unit = Vector3::new(s * t.cos(), s * t.sin(), cz);
            let p = c + turn * unit.component_mul(&semi);
            let n = turn * unit.component_div(&semi).normalize();
            let facing = -n.dot(&p.coords.normalize());
            if facing > min_cos && i % 10 == 0 {
                points.push(p + n * (noise * jitter(i)));
            }
            if facing.abs() < 0.003 && i % 3 == 0 {
                rays.push(p.coords.normalize());
            }
        }
        Seen { points, rays }
    }

    const PRIOR: ShapePrior = ShapePrior {
        relative_sd: 0.029,
        points_per_sample: 10.0,
    };

    #[test]
    fn finds_the_centre_of_an_ellipsoid_that_a_sphere_fit_misses() {
        let c = Point3::new(0.04, -0.03, 0.5);
        // Deep and narrow, as far apart as the virtual row's tomatoes get.
        let semi = Vector3::new(0.038, 0.040, 0.042);
        let yaw = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.3);
        let mut s = seen(c, semi, yaw, 0.3, 0.0003);
        // A leaf in front: every 9th point 15 mm nearer; and its edge across the outline: the
        // rays on the left turned 10 % inwards.
        for p in s.points.iter_mut().step_by(9) {
            p.z -= 0.015;
        }
        let towards = c.coords.normalize();
        for r in s.rays.iter_mut().filter(|r| r.x < towards.x - 0.05) {
            *r = (*r * 0.9 + towards * 0.1).normalize();
        }
        let sphere = fit_sphere(&s.points, 30, None, None).unwrap();
        let outline = Outline {
            rays: s.rays.clone(),
            sigma: 0.0003,
        };
        let fit = fit_ellipsoid(&s.points, Some(&outline), &sphere, 30, Some(PRIOR)).unwrap();
        let (sphere_error, error) = ((sphere.centre - c).norm(), (fit.centre - c).norm());
        assert!(sphere_error > 0.002, "sphere error {sphere_error}");
        assert!(
            error < 0.0004,
            "ellipsoid error {error}: {:?}",
            fit.semi_axes
        );
        for (a, b) in fit.semi_axes.iter().zip([0.042, 0.040, 0.038]) {
            assert!((a - b).abs() < 0.0005, "{:?}", fit.semi_axes);
        }
        assert!((fit.radius() - semi.sum() / 3.0).abs() < 0.0005);
        // The leaf points are trimmed.
        assert!(fit.inliers.len() < s.points.len() * 95 / 100);
        let u = (fit.centre - c).normalize();
        let sd = (u.transpose() * fit.covariance * u)[(0, 0)].sqrt();
        assert!(sd.is_finite() && sd < 0.002, "sd {sd}");
    }

    #[test]
    fn a_fruit_leaning_towards_the_camera_is_fitted_at_its_own_tilt() {
        // A prolate fruit (polar semi-axis 20 % longer), its stem axis leaning 50 degrees towards the
        // camera and 30 degrees sideways: no axis is upright, and the depth semi-axis differs from
        // both lateral ones.
        let c = Point3::new(0.03, 0.02, 0.48);
        let semi = Vector3::new(0.036, 0.036, 0.0432);
        let tilt = Rotation3::from_axis_angle(&Vector3::x_axis(), 50f64.to_radians())
            * Rotation3::from_axis_angle(&Vector3::z_axis(), 30f64.to_radians());
        let s = seen(c, semi, tilt, 0.3, 0.0002);
        let sphere = fit_sphere(&s.points, 30, None, None).unwrap();
        let outline = Outline {
            rays: s.rays.clone(),
            sigma: 0.0003,
        };
        let weak = ShapePrior {
            relative_sd: 0.1,
            ..PRIOR
        };
        let fit = fit_ellipsoid(&s.points, Some(&outline), &sphere, 30, Some(weak)).unwrap();
        let (sphere_error, error) = ((sphere.centre - c).norm(), (fit.centre - c).norm());
        assert!(sphere_error > 0.002, "sphere error {sphere_error}");
        assert!(
            error < 0.0005,
            "ellipsoid error {error}: {:?}",
            fit.semi_axes
        );
        assert!(
            (fit.semi_axes[0] - 0.0432).abs() < 0.001,
            "{:?}",
            fit.semi_axes
        );
    }

    #[test]
    fn without_the_outline_the_prior_holds_the_shape_near_a_sphere() {
        let c = Point3::new(-0.02, 0.01, 0.45);
        let s = seen(
            c,
            Vector3::repeat(0.025),
            Rotation3::identity(),
            0.3,
            0.0003,
        );
        let sphere = fit_sphere(&s.points, 30, None, None).unwrap();
        let fit = fit_ellipsoid(&s.points, None, &sphere, 30, Some(PRIOR)).unwrap();
        assert!((fit.centre - c).norm() < 0.0003, "{:?}", fit.centre);
        for a in fit.semi_axes {
            assert!((a - 0.025).abs() < 0.0005, "{:?}", fit.semi_axes);
        }
    }

    #[test]
    fn too_few_points_give_none() {
        let s = seen(
            Point3::new(0.0, 0.0, 0.5),
            Vector3::repeat(0.03),
            Rotation3::identity(),
            0.3,
            0.0,
        );
        let sphere = fit_sphere(&s.points, 30, None, None).unwrap();
        let few = &s.points[..5];
        assert!(fit_ellipsoid(few, None, &sphere, 30, None).is_none());
    }
}
