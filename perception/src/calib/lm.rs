//! Levenberg-Marquardt for small dense least-squares problems, with a central-difference Jacobian.
//!
//! Minimises `|r(x)|^2` with Marquardt's scaling (`J^T J + lambda diag(J^T J)`), as OpenCV's
//! `CvLevMarq` which `calibrateCamera` and `stereoCalibrate` use.

use nalgebra::{DMatrix, DVector};

/// Where the minimisation stopped.
#[derive(Clone, Debug)]
pub struct Solution {
    pub x: DVector<f64>,
    /// `|r(x)|^2`.
    pub cost: f64,
    pub iterations: usize,
}

fn jacobian(
    r: &impl Fn(&DVector<f64>) -> DVector<f64>,
    x: &DVector<f64>,
    m: usize,
) -> DMatrix<f64> {
    let mut j = DMatrix::zeros(m, x.len());
    let mut xp = x.clone();
    for k in 0..x.len() {
        let h = 1e-6 * x[k].abs().max(1.0);
        xp[k] = x[k] + h;
        let a = r(&xp);
        xp[k] = x[k] - h;
        let b = r(&xp);
        xp[k] = x[k];
        j.set_column(k, &((a - b) / (2.0 * h)));
    }
    j
}

/// Minimises `|r(x)|^2` from `x0`, for at most `max_iter` accepted or rejected steps.
pub fn minimize(
    r: impl Fn(&DVector<f64>) -> DVector<f64>,
    x0: DVector<f64>,
    max_iter: usize,
) -> Solution {
    let mut x = x0;
    let mut res = r(&x);
    let mut cost = res.norm_squared();
    let mut lambda = 1e-3;
    let mut iterations = 0;
    let mut jac = jacobian(&r, &x, res.len());
    while iterations < max_iter {
        iterations += 1;
        let jtj = jac.transpose() * &jac;
        let g = jac.transpose() * &res;
        let mut a = jtj.clone();
        for k in 0..a.nrows() {
            a[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
        }
        let Some(step) = a.cholesky().map(|c| c.solve(&-&g)) else {
            lambda *= 10.0;
            continue;
        };
        let xn = &x + &step;
        let rn = r(&xn);
        let cn = rn.norm_squared();
        if cn.is_finite() && cn < cost {
            let gain = (cost - cn) / cost.max(f64::MIN_POSITIVE);
            x = xn;
            res = rn;
            cost = cn;
            lambda = (lambda / 10.0).max(1e-12);
            if gain < 1e-12 || step.norm() < 1e-12 * (x.norm() + 1e-12) {
                break;
            }
            jac = jacobian(&r, &x, res.len());
        } else {
            lambda *= 10.0;
            if lambda > 1e12 {
                break;
            }
        }
    }
    Solution {
        x,
        cost,
        iterations,
    }
}
