//! Robust least-squares fits of spheres (fruit, berry-cluster envelopes) and of vertical cylinders
//! (a stalk at a node ring) to surface points. The tomato paper (003) fits its fruit with a sphere.
//!
//! Both are one fit in different dimensions: a ball (centre, radius) in 3D for a sphere, and in 2D on
//! the points projected along the cylinder axis for a cylinder. An algebraic fit (linear in the centre
//! and c^2 - r^2) starts Gauss-Newton on the geometric residuals |p - c| - r; points further than three
//! robust standard deviations (1.4826 MAD, floored) are dropped and the fit repeated, which removes
//! matches on a leaf edge, a highlight or a berry behind the cluster. An optional radius prior (from
//! the silhouette) steadies fits whose points cover too little of the surface to fix the radius.

use nalgebra::{DMatrix, DVector, Matrix3, Point3, SVector, Vector2, Vector3};

#[derive(Clone, Debug)]
pub struct SphereFit {
    pub centre: Point3<f64>,
    pub radius: f64,
    /// RMS of the geometric residuals of the kept points, metres.
    pub rms: f64,
    /// Indices of the kept points.
    pub inliers: Vec<usize>,
    /// Covariance of the centre from the Gauss-Newton normal matrix, m^2.
    pub covariance: Matrix3<f64>,
}

/// A radius the fit is drawn towards, with the weight of that many points.
#[derive(Clone, Copy, Debug)]
pub struct RadiusPrior {
    pub radius: f64,
    pub weight: f64,
}

/// Where Gauss-Newton starts: the algebraic fit, or a given centre and radius. A shallow cap or arc
/// has a second minimum with the centre in front of the surface; a start behind the surface (from
/// the silhouette) keeps the fit on the right side.
#[derive(Clone, Copy, Debug)]
pub struct Start {
    pub centre: Point3<f64>,
    pub radius: f64,
}

/// Smallest robust sigma used for trimming: below this, residuals are noise of the matcher.
const MIN_SIGMA_M: f64 = 0.0004;

struct Ball<const D: usize> {
    centre: SVector<f64, D>,
    radius: f64,
    inliers: Vec<usize>,
    rms: f64,
    /// Covariance of the centre.
    covariance: DMatrix<f64>,
}

/// `m += v vᵀ` over the first `n` entries of `v`, summed element by element (no temporaries: this
/// runs once a point and iteration).
fn add_outer(m: &mut DMatrix<f64>, v: &[f64; 4], n: usize) {
    for a in 0..n {
        for b in 0..n {
            m[(a, b)] += v[a] * v[b];
        }
    }
}

fn algebraic<const D: usize>(
    points: &[SVector<f64, D>],
    idx: &[usize],
) -> Option<(SVector<f64, D>, f64)> {
    let mut ata = DMatrix::zeros(D + 1, D + 1);
    let mut atb = DVector::zeros(D + 1);
    for &i in idx {
        let p = &points[i];
        let mut row = [1.0; 4];
        for k in 0..D {
            row[k] = p[k] * 2.0;
        }
        add_outer(&mut ata, &row, D + 1);
        let n2 = p.norm_squared();
        for k in 0..=D {
            atb[k] += row[k] * n2;
        }
    }
    let s = ata.lu().solve(&atb)?;
    let c = SVector::<f64, D>::from_fn(|k, _| s[k]);
    let r2 = s[D] + c.norm_squared();
    (r2 > 0.0).then(|| (c, r2.sqrt()))
}

/// Gauss-Newton on the geometric distance; returns centre, radius and the normal matrix.
fn geometric<const D: usize>(
    points: &[SVector<f64, D>],
    idx: &[usize],
    mut c: SVector<f64, D>,
    mut r: f64,
    prior: Option<RadiusPrior>,
) -> (SVector<f64, D>, f64, DMatrix<f64>) {
    let mut jtj = DMatrix::zeros(D + 1, D + 1);
    for _ in 0..15 {
        jtj = DMatrix::zeros(D + 1, D + 1);
        let mut jtr = DVector::zeros(D + 1);
        let mut j = [-1.0; 4];
        for &i in idx {
            let diff = points[i] - c;
            let n = diff.norm();
            if n < 1e-12 {
                continue;
            }
            for k in 0..D {
                j[k] = -diff[k] / n;
            }
            add_outer(&mut jtj, &j, D + 1);
            for k in 0..=D {
                jtr[k] += j[k] * (n - r);
            }
        }
        if let Some(p) = prior {
            jtj[(D, D)] += p.weight;
            jtr[D] += p.weight * (r - p.radius);
        }
        let Some(step) = jtj.clone().lu().solve(&(-jtr)) else {
            break;
        };
        for k in 0..D {
            c[k] += step[k];
        }
        r += step[D];
        if step.norm() < 1e-9 {
            break;
        }
    }
    (c, r, jtj)
}

/// A ball in `D` dimensions (3: a sphere, 2: a circle), `D` at most 3.
fn fit_ball<const D: usize>(
    points: &[SVector<f64, D>],
    min_points: usize,
    prior: Option<RadiusPrior>,
    start: Option<(SVector<f64, D>, f64)>,
) -> Option<Ball<D>> {
    let min_points = min_points.max(D + 2);
    let all: Vec<usize> = (0..points.len()).collect();
    if all.len() < min_points {
        return None;
    }
    let residual = |c: &SVector<f64, D>, r: f64, i: usize| ((points[i] - c).norm() - r).abs();
    let (mut c, mut r, mut idx) = match start {
        // A start knows the size: points further off its sphere than its radius lie on something
        // else (a leaf in front, the background behind). A first Gauss-Newton step that takes them
        // in can settle on a far larger, shallower sphere through the cap, which trimming does not
        // leave again (camellia seed 6: 1 % such points gave a 51 mm sphere for a 24 mm fruit).
        Some((c, r)) => {
            let near: Vec<usize> = all
                .iter()
                .copied()
                .filter(|&i| residual(&c, r, i) < r)
                .collect();
            (c, r, near)
        }
        None => {
            let (c, r) = algebraic(points, &all)?;
            (c, r, all)
        }
    };
    if idx.len() < min_points {
        return None;
    }
    let mut normal = DMatrix::zeros(D + 1, D + 1);
    for _ in 0..4 {
        (c, r, normal) = geometric(points, &idx, c, r, prior);
        let mut res: Vec<f64> = idx.iter().map(|&i| residual(&c, r, i)).collect();
        let mid = res.len() / 2;
        let (_, median, _) = res.select_nth_unstable_by(mid, f64::total_cmp);
        let sigma = (1.4826 * *median).max(MIN_SIGMA_M);
        let kept: Vec<usize> = (0..points.len())
            .filter(|&i| residual(&c, r, i) < 3.0 * sigma)
            .collect();
        if kept.len() < min_points {
            return None;
        }
        if kept == idx {
            break;
        }
        idx = kept;
    }
    let ss: f64 = idx.iter().map(|&i| residual(&c, r, i).powi(2)).sum();
    let var = ss / (idx.len() as f64 - (D + 1) as f64).max(1.0);
    let covariance = normal
        .try_inverse()
        .map(|inv| inv.view((0, 0), (D, D)) * var)
        .unwrap_or_else(|| DMatrix::from_element(D, D, f64::INFINITY));
    Some(Ball {
        centre: c,
        radius: r,
        rms: (ss / idx.len() as f64).sqrt(),
        inliers: idx,
        covariance,
    })
}

/// Fits a sphere to `points`, trimming outliers; `None` with fewer than `min_points` left.
pub fn fit_sphere(
    points: &[Point3<f64>],
    min_points: usize,
    prior: Option<RadiusPrior>,
    start: Option<Start>,
) -> Option<SphereFit> {
    let pts: Vec<Vector3<f64>> = points.iter().map(|p| p.coords).collect();
    let start = start.map(|s| (s.centre.coords, s.radius));
    let b = fit_ball(&pts, min_points, prior, start)?;
    Some(SphereFit {
        centre: Point3::new(b.centre[0], b.centre[1], b.centre[2]),
        radius: b.radius,
        rms: b.rms,
        inliers: b.inliers,
        covariance: Matrix3::from_iterator(b.covariance.iter().copied()),
    })
}

/// Fits a circle to 2D points (an image outline): centre and radius; `None` with fewer than
/// `min_points` left after trimming.
pub fn fit_circle(points: &[(f64, f64)], min_points: usize) -> Option<((f64, f64), f64)> {
    let pts: Vec<Vector2<f64>> = points.iter().map(|&(x, y)| Vector2::new(x, y)).collect();
    let b = fit_ball(&pts, min_points, None, None)?;
    Some(((b.centre[0], b.centre[1]), b.radius))
}

/// Fits a cylinder whose axis runs along `axis` (unit) to `points`: a circle fit across the axis. The
/// returned centre is the axis point at the mean height of the kept points, the covariance that of the
/// circle centre (with the height's standard error along the axis).
pub fn fit_cylinder(
    points: &[Point3<f64>],
    axis: &Vector3<f64>,
    min_points: usize,
    prior: Option<RadiusPrior>,
    start: Option<Start>,
) -> Option<SphereFit> {
    let axis = axis.normalize();
    let u = axis
        .cross(&Vector3::z())
        .try_normalize(1e-9)
        .unwrap_or_else(Vector3::x);
    let w = axis.cross(&u);
    let flat: Vec<Vector2<f64>> = points
        .iter()
        .map(|p| Vector2::new(p.coords.dot(&u), p.coords.dot(&w)))
        .collect();
    let start = start.map(|s| {
        let c = s.centre.coords;
        (Vector2::new(c.dot(&u), c.dot(&w)), s.radius)
    });
    let b = fit_ball(&flat, min_points, prior, start)?;
    let heights: Vec<f64> = b
        .inliers
        .iter()
        .map(|&i| points[i].coords.dot(&axis))
        .collect();
    let n = heights.len() as f64;
    let h = heights.iter().sum::<f64>() / n;
    let h_var = heights.iter().map(|x| (x - h).powi(2)).sum::<f64>() / (n * n);
    let centre = u * b.centre[0] + w * b.centre[1] + axis * h;
    let basis = nalgebra::Matrix3x2::from_columns(&[u, w]);
    let c2 = nalgebra::Matrix2::from_iterator(b.covariance.iter().copied());
    let covariance = basis * c2 * basis.transpose() + axis * axis.transpose() * h_var;
    Some(SphereFit {
        centre: Point3::from(centre),
        radius: b.radius,
        rms: b.rms,
        inliers: b.inliers,
        covariance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic pseudo-noise in [-1, 1].
    fn jitter(i: usize) -> f64 {
        (i * 7919 % 1000) as f64 / 500.0 - 1.0
    }

    /// Points on the camera-facing cap of a sphere.
    fn cap(c: Point3<f64>, r: f64, n: usize, noise: f64) -> Vec<Point3<f64>> {
        (0..n)
            .map(|i| {
                let t = i as f64 * 2.399_963; // golden angle
                let z = 1.0 - 0.6 * (i as f64 + 0.5) / n as f64; // cos of polar angle 1 .. 0.4
                let s = (1.0 - z * z).sqrt();
                let dir = Vector3::new(s * t.cos(), s * t.sin(), -z);
                c + dir * (r + noise * jitter(i))
            })
            .collect()
    }

    #[test]
    fn fits_a_noisy_cap_and_ignores_outliers() {
        let c = Point3::new(0.03, -0.02, 0.45);
        let mut pts = cap(c, 0.04, 800, 0.0005);
        // A leaf in front: 15 % of the points 20 mm too near.
        for p in pts.iter_mut().step_by(7) {
            p.z -= 0.02;
        }
        let fit = fit_sphere(&pts, 50, None, None).unwrap();
        assert!((fit.centre - c).norm() < 0.0008, "{:?}", fit.centre);
        assert!((fit.radius - 0.04).abs() < 0.0008);
        assert!(fit.inliers.len() < 720);
    }

    #[test]
    fn a_radius_prior_fixes_a_cap_too_small_to_fix_the_radius() {
        let c = Point3::new(0.0, 0.0, 0.5);
        // A 25-degree cap with 2 mm bumps: the free radius is poorly determined.
        let pts: Vec<Point3<f64>> = (0..300)
            .map(|i| {
                let t = i as f64 * 2.399_963;
                let z = 1.0 - 0.1 * (i as f64 + 0.5) / 300.0;
                let s = (1.0 - z * z).sqrt();
                c + Vector3::new(s * t.cos(), s * t.sin(), -z) * (0.02 + 0.002 * jitter(i))
            })
            .collect();
        let prior = RadiusPrior {
            radius: 0.02,
            weight: 1e6,
        };
        let fit = fit_sphere(&pts, 20, Some(prior), None).unwrap();
        assert!((fit.centre - c).norm() < 0.001, "{:?}", fit.centre);
    }

    #[test]
    fn fits_a_cylinder_band_seen_from_the_front() {
        let axis = Vector3::new(0.0, -1.0, 0.02).normalize();
        let centre = Point3::new(0.05, 0.1, 0.5);
        let u = axis.cross(&Vector3::z()).normalize();
        let w = axis.cross(&u);
        let r = 0.015;
        let pts: Vec<Point3<f64>> = (0..400)
            .map(|i| {
                // The arc facing the camera (-z), +-60 degrees, 10 mm high.
                let a = (i % 40) as f64 / 39.0 * 2.1 - 1.05;
                let h = (i / 40) as f64 / 9.0 * 0.01 - 0.005;
                let radial = u * a.sin() - w * a.cos() * w.z.signum();
                centre + radial * (r + 0.0003 * jitter(i)) + axis * h
            })
            .collect();
        let fit = fit_cylinder(&pts, &axis, 50, None, None).unwrap();
        assert!((fit.centre - centre).norm() < 0.0005, "{:?}", fit.centre);
        assert!((fit.radius - r).abs() < 0.0005);
    }

    #[test]
    fn a_start_behind_a_shallow_arc_keeps_the_centre_behind_it() {
        // A 30-degree arc of a 15 mm stalk, 1 mm of noise: the free fit may put the centre in front.
        let centre = Point3::new(0.0, 0.0, 0.45);
        let pts: Vec<Point3<f64>> = (0..200)
            .map(|i| {
                let a = (i % 20) as f64 / 19.0 * 1.0 - 0.5;
                let h = (i / 20) as f64 * 0.001;
                centre + Vector3::new(a.sin(), h, -a.cos()) * (0.015 + 0.001 * jitter(i))
            })
            .collect();
        let start = Start {
            centre: Point3::new(0.0, 0.005, 0.45),
            radius: 0.016,
        };
        let fit = fit_cylinder(&pts, &-Vector3::y(), 20, None, Some(start)).unwrap();
        assert!(fit.centre.z > 0.44, "{:?}", fit.centre);
    }

    #[test]
    fn a_start_keeps_far_off_points_out_of_the_first_step() {
        // A 24 mm fruit's cap with 0.3 mm of noise, and 2 % of matches 60-70 mm in front of it or
        // behind it (a leaf, the background), as in camellia seed 6 of the bench.
        // The wrong matches lie on the rays of rim pixels, most of them on one side, as there.
        let c = Point3::new(-0.25, 0.09, 0.47);
        let mut pts = cap(c, 0.024, 1500, 0.0003);
        let rim: Vec<Point3<f64>> = pts.iter().filter(|p| p.x < c.x - 0.018).copied().collect();
        let far_rim: Vec<Point3<f64>> = pts.iter().filter(|p| p.x > c.x + 0.018).copied().collect();
        pts.extend(rim.iter().step_by(rim.len() / 24).map(|p| p * 1.15));
        pts.extend(far_rim.iter().step_by(far_rim.len() / 6).map(|p| p * 0.87));
        let start = Start {
            centre: c + Vector3::new(0.002, -0.001, 0.003),
            radius: 0.022,
        };
        let fit = fit_sphere(&pts, 30, None, Some(start)).unwrap();
        assert!((fit.centre - c).norm() < 0.001, "{:?}", fit.centre);
        assert!((fit.radius - 0.024).abs() < 0.001, "{}", fit.radius);
    }

    #[test]
    fn too_few_points_give_none() {
        let pts = cap(Point3::origin(), 0.03, 10, 0.0);
        assert!(fit_sphere(&pts, 20, None, None).is_none());
    }
}
