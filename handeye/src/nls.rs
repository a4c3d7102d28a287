//! `nls`: the joint robust refinement of `X` and the target pose `W` over every station.
//!
//! The closed-form methods each minimise an algebraic error over relative motions, which weighs the
//! stations unequally and lets one bad station pull every pair it is in. Here the unknowns are fitted
//! to what was measured: each station's target -> camera pose `C_i` against `X^-1 H_i^-1 W`, rotation
//! and translation residuals scaled by their own noise levels (estimated from the data), under a Cauchy
//! loss on each station's whole residual so that a mis-paired station cannot dominate (iteratively
//! reweighted Gauss-Newton with Levenberg-Marquardt damping, Triggs et al. 2000, section 6). The start
//! is the classic method whose solution has the lowest robust cost. A station whose normalised residual
//! exceeds the chi-square(6) 99.99 % point is rejected and reported; the rest are fitted again by plain
//! least squares, whose Gauss-Newton covariance `(J^T J)^-1` gives the error of a point in front of
//! the camera.

use crate::error::Error;
use crate::quality::{self, StationResidual};
use crate::rotation::exp;
use crate::solver::{Estimate, Method};
use crate::station::Problem;
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, SMatrix, Translation3, UnitQuaternion, Vector3,
};

/// Options of the refinement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Options {
    /// Typical target -> camera rotation noise, degrees: only to rank the starts and to mix rotation and
    /// translation before the data give their own scales.
    pub prior_rotation_deg: f64,
    /// Typical target -> camera translation noise, millimetres (same use).
    pub prior_translation_mm: f64,
    /// A station whose squared normalised residual exceeds this is rejected (chi-square(6) 99.99 %: a
    /// mis-paired station is off by degrees, thousands in this unit, so the strict point costs nothing
    /// and keeps good stations of small sets).
    pub reject_chi2: f64,
    /// Depth of the point whose converted error is reported, metres.
    pub point_depth_m: f64,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            prior_rotation_deg: 0.25,
            prior_translation_mm: 1.0,
            reject_chi2: 27.856,
            point_depth_m: 0.5,
        }
    }
}

/// What the refinement returns.
#[derive(Clone, Debug)]
pub struct Refined {
    pub estimate: Estimate,
    /// The classic method it started from.
    pub start: Method,
    /// Indices of the rejected stations, ascending.
    pub rejected: Vec<usize>,
    /// Noise levels estimated from the kept stations: rotation (radians) and translation (metres).
    pub sigma: (f64, f64),
    /// Covariance of `(dR_X, dt_X, dR_W, dt_W)`, `R_X <- R_X exp(dR_X)`, `t_X <- t_X + dt_X`,
    /// `R_W <- exp(dR_W) R_W`, `t_W <- t_W + dt_W`.
    pub covariance: SMatrix<f64, 12, 12>,
    /// 95 % radius of the error of `(0, 0, point_depth_m)` in the camera frame after conversion, metres.
    pub point_error_95: f64,
}

/// The Cauchy constant for a 6-dimensional residual: the usual 2.3849 (95 % efficiency) per dimension.
const CAUCHY_C2: f64 = 2.3849 * 2.3849 * 6.0;
/// The median of chi-square(3) is 2.366; `median |r| / sqrt(2.366)` estimates the per-axis sigma.
const MEDIAN_CHI3: f64 = 1.538_2;
/// Scales never go below these (noise-free data would otherwise divide by round-off).
const FLOOR: (f64, f64) = (1e-9, 1e-9);

pub(crate) fn perturb(e: &Estimate, d: &DVector<f64>) -> Estimate {
    let v = |k: usize| Vector3::new(d[k], d[k + 1], d[k + 2]);
    let rx = e.x.rotation.to_rotation_matrix().into_inner() * exp(&v(0));
    let rw = exp(&v(6)) * e.w.rotation.to_rotation_matrix().into_inner();
    Estimate {
        x: iso(&rx, &(e.x.translation.vector + v(3))),
        w: iso(&rw, &(e.w.translation.vector + v(9))),
    }
}

fn iso(r: &Matrix3<f64>, t: &Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(*t),
        UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(*r)),
    )
}

/// Station residuals scaled by `sigma` as one 6-vector.
fn scaled(r: &StationResidual, sigma: (f64, f64)) -> SMatrix<f64, 6, 1> {
    let mut v = SMatrix::<f64, 6, 1>::zeros();
    v.fixed_rows_mut::<3>(0).copy_from(&(r.rotation / sigma.0));
    v.fixed_rows_mut::<3>(3)
        .copy_from(&(r.translation / sigma.1));
    v
}

/// The stacked scaled residuals of every station, each times `sqrt(weight)`.
fn stack(p: &Problem, e: &Estimate, sigma: (f64, f64), w: &[f64]) -> DVector<f64> {
    let mut out = DVector::zeros(6 * p.len());
    for (i, wi) in w.iter().enumerate() {
        let r = scaled(&quality::residual(p, e, i), sigma) * wi.sqrt();
        out.rows_mut(6 * i, 6).copy_from(&r);
    }
    out
}

/// Central-difference Jacobian of [`stack`] with respect to the 12 perturbation parameters.
fn jacobian(p: &Problem, e: &Estimate, sigma: (f64, f64), w: &[f64]) -> DMatrix<f64> {
    let h = 1e-7;
    let mut j = DMatrix::zeros(6 * p.len(), 12);
    for k in 0..12 {
        let mut d = DVector::zeros(12);
        d[k] = h;
        let plus = stack(p, &perturb(e, &d), sigma, w);
        d[k] = -h;
        let minus = stack(p, &perturb(e, &d), sigma, w);
        j.set_column(k, &((plus - minus) / (2.0 * h)));
    }
    j
}

/// Levenberg-Marquardt on `sum w_i |r_i / sigma|^2` with weights and scales held fixed.
fn least_squares(p: &Problem, start: &Estimate, sigma: (f64, f64), w: &[f64]) -> Estimate {
    let mut e = *start;
    let mut cost = stack(p, &e, sigma, w).norm_squared();
    let mut lambda = 1e-6;
    for _ in 0..30 {
        let r = stack(p, &e, sigma, w);
        let j = jacobian(p, &e, sigma, w);
        let jtj = j.transpose() * &j;
        let g = j.transpose() * r;
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj.clone();
            for k in 0..12 {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-&g))) else {
                lambda *= 10.0;
                continue;
            };
            let cand = perturb(&e, &step);
            let c = stack(p, &cand, sigma, w).norm_squared();
            if c <= cost {
                let small = step.norm() < 1e-12 || (cost - c) <= 1e-14 * cost.max(1e-300);
                e = cand;
                cost = c;
                lambda = (lambda / 10.0).max(1e-12);
                improved = !small;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    e
}

/// Per-axis noise levels from the median station residual norms (robust to a minority of outliers).
fn robust_sigma(res: &[StationResidual], keep: &[bool]) -> (f64, f64) {
    let med = |f: &dyn Fn(&StationResidual) -> f64| {
        let mut v: Vec<f64> = res
            .iter()
            .zip(keep)
            .filter(|(_, k)| **k)
            .map(|(r, _)| f(r))
            .collect();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    };
    (
        (med(&|r| r.rotation.norm()) / MEDIAN_CHI3).max(FLOOR.0),
        (med(&|r| r.translation.norm()) / MEDIAN_CHI3).max(FLOOR.1),
    )
}

/// Squared normalised residual of each station.
fn chi2(res: &[StationResidual], sigma: (f64, f64)) -> Vec<f64> {
    res.iter()
        .map(|r| scaled(r, sigma).norm_squared())
        .collect()
}

/// The robust cost of a candidate at fixed scales.
fn robust_cost(p: &Problem, e: &Estimate, sigma: (f64, f64)) -> f64 {
    chi2(&quality::residuals(p, e), sigma)
        .iter()
        .map(|s| CAUCHY_C2 * (1.0 + s / CAUCHY_C2).ln())
        .sum()
}

/// Runs the refinement on a problem that has passed the degeneracy check.
pub fn refine(p: &Problem, opts: &Options) -> Result<Refined, Error> {
    let prior = (
        opts.prior_rotation_deg.to_radians(),
        opts.prior_translation_mm * 1e-3,
    );
    let (start, mut e) = Method::CLASSIC
        .iter()
        .filter_map(|m| m.classic().map(|s| (*m, s)))
        .filter_map(|(m, s)| s.estimate(p).ok().map(|e| (m, e)))
        .filter(|(_, e)| e.x.translation.vector.iter().all(|v| v.is_finite()))
        .min_by(|a, b| robust_cost(p, &a.1, prior).total_cmp(&robust_cost(p, &b.1, prior)))
        .ok_or_else(|| Error::Numerical("no closed-form method gave a start".into()))?;

    // Iteratively reweighted: scales from the median residuals, Cauchy weights per station.
    let all = vec![true; p.len()];
    let mut sigma = prior;
    for _ in 0..20 {
        let res = quality::residuals(p, &e);
        sigma = robust_sigma(&res, &all);
        let w: Vec<f64> = chi2(&res, sigma)
            .iter()
            .map(|s| 1.0 / (1.0 + s / CAUCHY_C2))
            .collect();
        let next = least_squares(p, &e, sigma, &w);
        let moved = quality::point_error(&next, &e, opts.point_depth_m);
        e = next;
        if moved < 1e-9 {
            break;
        }
    }
    let res = quality::residuals(p, &e);
    let rejected: Vec<usize> = chi2(&res, sigma)
        .iter()
        .enumerate()
        .filter(|(_, s)| **s > opts.reject_chi2)
        .map(|(i, _)| i)
        .collect();
    let kept = p.without(&rejected);
    if kept.len() < 3 {
        return Err(Error::TooFewStations {
            have: kept.len(),
            need: 3,
        });
    }

    // Plain least squares on the kept stations; the scales from the residual sums with the degrees of
    // freedom split evenly between rotation and translation.
    let ones = vec![1.0; kept.len()];
    let dof = (3.0 * kept.len() as f64 - 6.0).max(1.0);
    for _ in 0..5 {
        let next = least_squares(&kept, &e, sigma, &ones);
        let res = quality::residuals(&kept, &next);
        let ss = res.iter().fold((0.0, 0.0), |acc, r| {
            (
                acc.0 + r.rotation.norm_squared(),
                acc.1 + r.translation.norm_squared(),
            )
        });
        let new_sigma = (
            (ss.0 / dof).sqrt().max(FLOOR.0),
            (ss.1 / dof).sqrt().max(FLOOR.1),
        );
        let settled = (new_sigma.0 / sigma.0 - 1.0).abs() < 1e-3
            && (new_sigma.1 / sigma.1 - 1.0).abs() < 1e-3;
        e = next;
        sigma = new_sigma;
        if settled {
            break;
        }
    }
    e = least_squares(&kept, &e, sigma, &ones);

    let j = jacobian(&kept, &e, sigma, &ones);
    let info = j.transpose() * &j;
    let cov = info
        .try_inverse()
        .ok_or_else(|| Error::Numerical("singular information matrix".into()))?;
    let covariance = SMatrix::<f64, 12, 12>::from_iterator(cov.iter().copied());
    let pc = Vector3::new(0.0, 0.0, opts.point_depth_m);
    let rx = e.x.rotation.to_rotation_matrix().into_inner();
    let mut jp = SMatrix::<f64, 3, 12>::zeros();
    jp.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(-rx * crate::rotation::skew(&pc)));
    jp.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    let cov_p = jp * covariance * jp.transpose();
    Ok(Refined {
        estimate: e,
        start,
        rejected,
        sigma,
        covariance,
        point_error_95: quality::radius_quantile(&cov_p, 0.95),
    })
}
