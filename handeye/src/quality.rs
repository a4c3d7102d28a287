//! How good a hand-eye result is, in the units a picking task cares about: per-station residuals in
//! degrees and millimetres, and the 95 % error of a point in front of the camera once converted to the
//! base frame.

use crate::rotation::log;
use crate::solver::Estimate;
use crate::station::Problem;
use nalgebra::{Matrix3, Vector3};

/// The residual of one station: what the camera saw against what `X` and `W` predict.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StationResidual {
    /// `log(R_obs R_pred^T)`, radians, camera frame.
    pub rotation: Vector3<f64>,
    /// `t_obs - t_pred`, metres, camera frame.
    pub translation: Vector3<f64>,
}

impl StationResidual {
    pub fn rotation_deg(&self) -> f64 {
        self.rotation.norm().to_degrees()
    }

    pub fn translation_mm(&self) -> f64 {
        self.translation.norm() * 1e3
    }
}

/// Station `i`'s residual: the observed target -> camera `C_i` against `X^-1 H_i^-1 W`.
pub fn residual(problem: &Problem, e: &Estimate, i: usize) -> StationResidual {
    let pred = e.x.inverse() * problem.hand[i].inverse() * e.w;
    let obs = problem.camera[i];
    let r = obs.rotation.to_rotation_matrix().into_inner()
        * pred.rotation.to_rotation_matrix().into_inner().transpose();
    StationResidual {
        rotation: log(&r),
        translation: obs.translation.vector - pred.translation.vector,
    }
}

/// Every station's residual.
pub fn residuals(problem: &Problem, e: &Estimate) -> Vec<StationResidual> {
    (0..problem.len())
        .map(|i| residual(problem, e, i))
        .collect()
}

/// The error of the point `(0, 0, depth)` in the camera frame after conversion by `X`, for two
/// estimates: the figure of merit of the protocol. Rotations preserve length, so this is also
/// its error in the base frame through any robot pose.
pub fn point_error(a: &Estimate, b: &Estimate, depth: f64) -> f64 {
    let p = nalgebra::Point3::new(0.0, 0.0, depth);
    (a.x * p - b.x * p).norm()
}

/// The radius that holds probability `prob` of a zero-mean 3D Gaussian with covariance `cov`.
///
/// `|e|^2 = sum l_k z_k^2` is a weighted sum of chi-square variables; writing `z = rho u` with `u` on
/// the unit sphere and `rho^2 ~ chi2(3)`, `P(|e| <= r) = E_u[F_chi2(3)(r^2 / u^T L u)]`, averaged here
/// over a Fibonacci lattice of directions (the integrand is smooth), then solved for `r` by bisection.
pub fn radius_quantile(cov: &Matrix3<f64>, prob: f64) -> f64 {
    let l = cov.symmetric_eigen().eigenvalues.map(|v| v.max(0.0));
    let lmax = l.max();
    if lmax <= 0.0 {
        return 0.0;
    }
    const N: usize = 2000;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let quad: Vec<f64> = (0..N)
        .map(|k| {
            let z = 1.0 - (2.0 * k as f64 + 1.0) / N as f64;
            let s = (1.0 - z * z).sqrt();
            let phi = golden * k as f64;
            let u = Vector3::new(s * phi.cos(), s * phi.sin(), z);
            (u.component_mul(&u)).dot(&l)
        })
        .collect();
    let cdf = |r: f64| {
        quad.iter()
            .map(|q| chi2_3_cdf(r * r / q.max(1e-300)))
            .sum::<f64>()
            / N as f64
    };
    let (mut lo, mut hi) = (0.0, 10.0 * lmax.sqrt());
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if cdf(mid) < prob {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The chi-square CDF with three degrees of freedom: `erf(sqrt(y/2)) - sqrt(2y/pi) exp(-y/2)`.
fn chi2_3_cdf(y: f64) -> f64 {
    if y <= 0.0 {
        return 0.0;
    }
    (erf((y / 2.0).sqrt()) - (2.0 * y / std::f64::consts::PI).sqrt() * (-y / 2.0).exp()).max(0.0)
}

/// The error function for `x >= 0`: its Maclaurin series below 3, the continued fraction of `erfc`
/// above (both to about 1e-15).
fn erf(x: f64) -> f64 {
    if x < 3.0 {
        let mut term = x;
        let mut sum = x;
        let x2 = x * x;
        let mut k = 0.0;
        while term.abs() > 1e-17 * sum.abs() {
            k += 1.0;
            term *= -x2 / k;
            sum += term / (2.0 * k + 1.0);
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    } else {
        // erfc(x) = exp(-x^2)/sqrt(pi) * 1/(x + 1/2/(x + 1/(x + 3/2/(x + ...)))), evaluated bottom-up.
        let mut f = x;
        for k in (1..60).rev() {
            f = x + (k as f64 / 2.0) / f;
        }
        1.0 - (-x * x).exp() / (std::f64::consts::PI.sqrt() * f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erf_matches_known_values() {
        for (x, v) in [
            (0.5, 0.520_499_877_813_046_5),
            (1.0, 0.842_700_792_949_714_9),
            (2.5, 0.999_593_047_982_555),
            (3.5, 0.999_999_256_901_627_7),
        ] {
            assert!((erf(x) - v).abs() < 1e-13, "erf({x}) = {}", erf(x));
        }
    }

    #[test]
    fn isotropic_quantile_is_the_chi_square_one() {
        // chi2(3) at 0.95 is 7.814728.
        let r = radius_quantile(&(Matrix3::identity() * 4.0), 0.95);
        assert!((r - 2.0 * 7.814_728_f64.sqrt()).abs() < 1e-4, "{r}");
    }

    #[test]
    fn a_one_axis_covariance_gives_the_normal_quantile() {
        // All variance on one axis: |e| = |N(0, 1)|, whose 95 % radius is 1.959964.
        let cov = Matrix3::from_diagonal(&Vector3::new(0.0, 1.0, 0.0));
        let r = radius_quantile(&cov, 0.95);
        assert!((r - 1.959_964).abs() < 2e-3, "{r}");
    }
}
