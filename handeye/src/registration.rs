//! Point-pair registration for probe-touch rigs: camera-frame points paired with the base-frame points
//! the probe touched, fitted by a rotation and a translation (no scale), and the error that fit will
//! make elsewhere in the workspace.
//!
//! Without covariances this is Kabsch / Umeyama (Umeyama 1991, without the scale). With a covariance per
//! camera point (stereo depth is its worst axis) the fit minimises `sum r_i^T (R S_i R^T + s_b^2 I)^-1
//! r_i`, the anisotropically weighted problem, which has no closed form: Gauss-Newton from the
//! trace-weighted Kabsch solution. The fit residual (FRE) alone says nothing about accuracy away from
//! the touched points; the target registration error (TRE) does: Fitzpatrick, West and Maurer (1998,
//! eq. 46), `<TRE^2(p)> = FLE^2 / N (1 + 1/3 sum_k d_k^2 / f_k^2)`, with FLE^2 estimated from
//! `FRE^2 N / (N - 2)`, for the unweighted fit; for the weighted one, the first-order covariance of the
//! pose carried to the point (Danilchenko and Fitzpatrick 2011).

use crate::error::Error;
use crate::rotation::{exp, nearest_rotation, skew};
use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point3, Rotation3, SMatrix, Translation3, UnitQuaternion, Vector3,
    Vector6,
};

/// One touched point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pair {
    /// Measured by the camera, metres, camera frame.
    pub camera: Vector3<f64>,
    /// Touched by the probe, metres, base frame.
    pub base: Vector3<f64>,
    /// Covariance of `camera` in the camera frame, m^2; `None` for unweighted.
    pub camera_cov: Option<Matrix3<f64>>,
}

/// A fitted camera -> base transform.
#[derive(Clone, Debug)]
pub struct Registration {
    pub transform: Isometry3<f64>,
    /// `base - T camera` for every pair, metres.
    pub residuals: Vec<Vector3<f64>>,
    /// Whether per-point covariances weighted the fit.
    pub weighted: bool,
    /// What the TRE prediction needs.
    model: TreModel,
}

#[derive(Clone, Debug)]
enum TreModel {
    /// The camera points' centroid, principal axes (columns), squared RMS distances `f_k^2` from each
    /// axis, the estimated `FLE^2` and the number of points.
    Fitzpatrick {
        centroid: Vector3<f64>,
        axes: Matrix3<f64>,
        f2: Vector3<f64>,
        fle2: f64,
        n: f64,
    },
    /// Covariance of `(dr, dt)` with `R <- R exp(dr)`, `t <- t + dt`.
    Covariance(Matrix6<f64>),
}

/// Isotropic base-frame (probe) noise added to every weighted residual, metres: keeps the weights
/// finite when a camera covariance is nearly singular (a calibrated industrial arm repeats to ~0.03 mm).
const PROBE_SIGMA: f64 = 3e-5;

fn kabsch(pairs: &[Pair], w: &[f64]) -> Isometry3<f64> {
    let sw: f64 = w.iter().sum();
    let cc = pairs
        .iter()
        .zip(w)
        .map(|(p, w)| p.camera * *w)
        .sum::<Vector3<f64>>()
        / sw;
    let cb = pairs
        .iter()
        .zip(w)
        .map(|(p, w)| p.base * *w)
        .sum::<Vector3<f64>>()
        / sw;
    let h: Matrix3<f64> = pairs
        .iter()
        .zip(w)
        .map(|(p, w)| (p.base - cb) * (p.camera - cc).transpose() * *w)
        .sum();
    let r = nearest_rotation(&h);
    iso(&r, &(cb - r * cc))
}

fn iso(r: &Matrix3<f64>, t: &Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(*t),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r)),
    )
}

fn residual(t: &Isometry3<f64>, p: &Pair) -> Vector3<f64> {
    p.base - (t * Point3::from(p.camera)).coords
}

/// Jacobian of `R c + t` with respect to `(dr, dt)`.
fn point_jacobian(r: &Matrix3<f64>, c: &Vector3<f64>) -> SMatrix<f64, 3, 6> {
    let mut j = SMatrix::<f64, 3, 6>::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-r * skew(c)));
    j.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    j
}

/// Registers the pairs (at least three, not all on one line).
pub fn register(pairs: &[Pair]) -> Result<Registration, Error> {
    if pairs.len() < 3 {
        return Err(Error::TooFewPoints {
            have: pairs.len(),
            need: 3,
        });
    }
    let weighted = pairs.iter().all(|p| p.camera_cov.is_some());
    let centroid = pairs.iter().map(|p| p.camera).sum::<Vector3<f64>>() / pairs.len() as f64;
    let scatter: Matrix3<f64> = pairs
        .iter()
        .map(|p| (p.camera - centroid) * (p.camera - centroid).transpose())
        .sum::<Matrix3<f64>>()
        / pairs.len() as f64;
    let eig = scatter.symmetric_eigen();
    let mut sorted = eig.eigenvalues.as_slice().to_vec();
    sorted.sort_by(f64::total_cmp);
    if sorted[1] < 1e-12 * sorted[2].max(1e-300) || sorted[2] < 1e-18 {
        return Err(Error::Numerical(
            "the touched points lie on one line (or one point): touch points spread in two directions at least".into(),
        ));
    }
    let n = pairs.len() as f64;
    if !weighted {
        let t = kabsch(pairs, &vec![1.0; pairs.len()]);
        let residuals: Vec<_> = pairs.iter().map(|p| residual(&t, p)).collect();
        let fre2 = residuals.iter().map(|r| r.norm_squared()).sum::<f64>() / n;
        // RMS distance of the points from each principal axis: f_k^2 = sum of the other two variances.
        let l = eig.eigenvalues;
        let f2 = Vector3::new(l[1] + l[2], l[0] + l[2], l[0] + l[1]);
        let fle2 = if pairs.len() > 2 {
            fre2 * n / (n - 2.0)
        } else {
            fre2
        };
        return Ok(Registration {
            transform: t,
            residuals,
            weighted,
            model: TreModel::Fitzpatrick {
                centroid,
                axes: eig.eigenvectors,
                f2,
                fle2,
                n,
            },
        });
    }
    let covs: Vec<Matrix3<f64>> = pairs.iter().map(|p| p.camera_cov.unwrap()).collect();
    let w0: Vec<f64> = covs
        .iter()
        .map(|c| 1.0 / (c.trace() + 3.0 * PROBE_SIGMA * PROBE_SIGMA))
        .collect();
    let mut t = kabsch(pairs, &w0);
    let mut info = Matrix6::zeros();
    for _ in 0..20 {
        let r = t.rotation.to_rotation_matrix().into_inner();
        let mut g = Vector6::zeros();
        info = Matrix6::zeros();
        for (p, c) in pairs.iter().zip(&covs) {
            let m = (r * c * r.transpose() + Matrix3::identity() * PROBE_SIGMA * PROBE_SIGMA)
                .try_inverse()
                .ok_or_else(|| Error::Numerical("singular point covariance".into()))?;
            let j = point_jacobian(&r, &p.camera);
            info += j.transpose() * m * j;
            g += j.transpose() * m * residual(&t, p);
        }
        let step = info
            .cholesky()
            .ok_or_else(|| Error::Numerical("singular registration normal equations".into()))?
            .solve(&g);
        let dr = Vector3::new(step[0], step[1], step[2]);
        let dt = Vector3::new(step[3], step[4], step[5]);
        t = iso(&(r * exp(&dr)), &(t.translation.vector + dt));
        if step.norm() < 1e-13 {
            break;
        }
    }
    let cov = info
        .try_inverse()
        .ok_or_else(|| Error::Numerical("singular registration information".into()))?;
    Ok(Registration {
        transform: t,
        residuals: pairs.iter().map(|p| residual(&t, p)).collect(),
        weighted,
        model: TreModel::Covariance(cov),
    })
}

/// The box the camera points of the pairs span, where the predicted TRE is reported: inside it the
/// fit interpolates, and the TRE grows with the distance from the points' centroid (Fitzpatrick, West
/// and Maurer 1998), so its corners bound the error over the touched volume.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TouchedVolume {
    pub centre: Vector3<f64>,
    /// Corner `k` takes the high end of axis `a` where bit `a` of `k` is set (x = bit 0).
    pub corners: [Vector3<f64>; 8],
}

impl TouchedVolume {
    /// The bounding box of the pairs' camera points.
    pub fn of(pairs: &[Pair]) -> Self {
        let lo = pairs
            .iter()
            .fold(Vector3::repeat(f64::INFINITY), |a, p| a.inf(&p.camera));
        let hi = pairs
            .iter()
            .fold(Vector3::repeat(f64::NEG_INFINITY), |a, p| a.sup(&p.camera));
        Self {
            centre: (lo + hi) / 2.0,
            corners: std::array::from_fn(|k| {
                Vector3::new(
                    if k & 1 == 0 { lo.x } else { hi.x },
                    if k & 2 == 0 { lo.y } else { hi.y },
                    if k & 4 == 0 { lo.z } else { hi.z },
                )
            }),
        }
    }
}

impl Registration {
    /// The RMS fit residual (FRE), metres.
    pub fn fre_rms(&self) -> f64 {
        (self.residuals.iter().map(|r| r.norm_squared()).sum::<f64>() / self.residuals.len() as f64)
            .sqrt()
    }

    /// The predicted RMS target registration error at a camera-frame point, metres.
    pub fn predicted_tre(&self, camera_point: &Vector3<f64>) -> f64 {
        match &self.model {
            TreModel::Fitzpatrick {
                centroid,
                axes,
                f2,
                fle2,
                n,
            } => {
                let d = camera_point - centroid;
                let sum: f64 = (0..3)
                    .map(|k| {
                        let a = axes.column(k);
                        let along = a.dot(&d);
                        (d.norm_squared() - along * along) / f2[k].max(1e-300)
                    })
                    .sum();
                (fle2 / n * (1.0 + sum / 3.0)).sqrt()
            }
            TreModel::Covariance(cov) => {
                let r = self.transform.rotation.to_rotation_matrix().into_inner();
                let j = point_jacobian(&r, camera_point);
                (j * cov * j.transpose()).trace().sqrt()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The box of three points: its centre, and the corners in bit order (x, then y, then z).
    #[test]
    fn the_touched_volume_is_the_bounding_box_of_the_camera_points() {
        let pair = |x, y, z| Pair {
            camera: Vector3::new(x, y, z),
            base: Vector3::zeros(),
            camera_cov: None,
        };
        let v = TouchedVolume::of(&[
            pair(0.125, -0.25, 0.75),
            pair(-0.125, 0.0, 0.25),
            pair(0.0, 0.25, 0.5),
        ]);
        assert_eq!(v.centre, Vector3::new(0.0, 0.0, 0.5));
        assert_eq!(v.corners[0], Vector3::new(-0.125, -0.25, 0.25));
        assert_eq!(v.corners[1], Vector3::new(0.125, -0.25, 0.25));
        assert_eq!(v.corners[2], Vector3::new(-0.125, 0.25, 0.25));
        assert_eq!(v.corners[4], Vector3::new(-0.125, -0.25, 0.75));
        assert_eq!(v.corners[7], Vector3::new(0.125, 0.25, 0.75));
    }
}
