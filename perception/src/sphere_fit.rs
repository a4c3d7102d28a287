//! Robust least-squares sphere fit to surface points (the tomato paper, 003, fits its fruit this way).
//!
//! An algebraic fit (linear in centre and c^2 - r^2) starts Gauss-Newton on the geometric residuals
//! |p - c| - r; points further than three robust standard deviations (1.4826 MAD, floored) are dropped
//! and the fit repeated, which removes matches on a leaf edge, a highlight or a berry behind the cluster.

use nalgebra::{Matrix3, Matrix4, Point3, Vector3, Vector4};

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

/// Smallest robust sigma used for trimming: below this, residuals are noise of the matcher.
const MIN_SIGMA_M: f64 = 0.0004;

fn algebraic(points: &[Point3<f64>], idx: &[usize]) -> Option<(Point3<f64>, f64)> {
    let mut ata = Matrix4::zeros();
    let mut atb = Vector4::zeros();
    for &i in idx {
        let p = points[i];
        let row = Vector4::new(2.0 * p.x, 2.0 * p.y, 2.0 * p.z, 1.0);
        ata += row * row.transpose();
        atb += row * p.coords.norm_squared();
    }
    let s = ata.lu().solve(&atb)?;
    let c = Point3::new(s[0], s[1], s[2]);
    let r2 = s[3] + c.coords.norm_squared();
    (r2 > 0.0).then(|| (c, r2.sqrt()))
}

/// Gauss-Newton on the geometric distance; returns centre, radius, and the 4x4 normal matrix.
fn geometric(
    points: &[Point3<f64>],
    idx: &[usize],
    mut c: Point3<f64>,
    mut r: f64,
) -> (Point3<f64>, f64, Matrix4<f64>) {
    let mut jtj = Matrix4::zeros();
    for _ in 0..10 {
        jtj = Matrix4::zeros();
        let mut jtr = Vector4::zeros();
        for &i in idx {
            let d = points[i] - c;
            let n = d.norm();
            if n < 1e-12 {
                continue;
            }
            let u = d / n;
            let j = Vector4::new(-u.x, -u.y, -u.z, -1.0);
            let res = n - r;
            jtj += j * j.transpose();
            jtr += j * res;
        }
        let Some(step) = jtj.lu().solve(&(-jtr)) else {
            break;
        };
        c += Vector3::new(step[0], step[1], step[2]);
        r += step[3];
        if step.norm() < 1e-9 {
            break;
        }
    }
    (c, r, jtj)
}

/// Fits a sphere to `points`, trimming outliers; `None` with fewer than `min_points` left.
pub fn fit_sphere(points: &[Point3<f64>], min_points: usize) -> Option<SphereFit> {
    let min_points = min_points.max(4);
    let mut idx: Vec<usize> = (0..points.len()).collect();
    if idx.len() < min_points {
        return None;
    }
    let (mut c, mut r) = algebraic(points, &idx)?;
    let mut normal = Matrix4::zeros();
    for _ in 0..4 {
        (c, r, normal) = geometric(points, &idx, c, r);
        let mut res: Vec<f64> = idx
            .iter()
            .map(|&i| ((points[i] - c).norm() - r).abs())
            .collect();
        res.sort_by(f64::total_cmp);
        let sigma = (1.4826 * res[res.len() / 2]).max(MIN_SIGMA_M);
        let kept: Vec<usize> = (0..points.len())
            .filter(|&i| ((points[i] - c).norm() - r).abs() < 3.0 * sigma)
            .collect();
        if kept.len() < min_points {
            return None;
        }
        if kept == idx {
            break;
        }
        idx = kept;
    }
    let ss: f64 = idx
        .iter()
        .map(|&i| ((points[i] - c).norm() - r).powi(2))
        .sum();
    let dof = (idx.len() as f64 - 4.0).max(1.0);
    let var = ss / dof;
    let covariance = normal
        .try_inverse()
        .map(|inv| inv.fixed_view::<3, 3>(0, 0) * var)
        .unwrap_or_else(|| Matrix3::identity() * f64::INFINITY);
    Some(SphereFit {
        centre: c,
        radius: r,
        rms: (ss / idx.len() as f64).sqrt(),
        inliers: idx,
        covariance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on the camera-facing cap of a sphere, with deterministic pseudo-noise.
    fn cap(c: Point3<f64>, r: f64, n: usize, noise: f64) -> Vec<Point3<f64>> {
        (0..n)
            .map(|i| {
                let t = i as f64 * 2.399_963; // golden angle
                let z = 1.0 - 0.6 * (i as f64 + 0.5) / n as f64; // cos of polar angle 1 .. 0.4
                let s = (1.0 - z * z).sqrt();
                let dir = Vector3::new(s * t.cos(), s * t.sin(), -z);
                let jitter = noise * ((i * 7919 % 1000) as f64 / 500.0 - 1.0);
                c + dir * (r + jitter)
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
        let fit = fit_sphere(&pts, 50).unwrap();
        assert!((fit.centre - c).norm() < 0.0008, "{:?}", fit.centre);
        assert!((fit.radius - 0.04).abs() < 0.0008);
        assert!(fit.inliers.len() < 720);
    }

    #[test]
    fn too_few_points_give_none() {
        let pts = cap(Point3::origin(), 0.03, 10, 0.0);
        assert!(fit_sphere(&pts, 20).is_none());
    }
}
