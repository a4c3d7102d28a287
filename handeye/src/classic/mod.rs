//! The closed-form hand-eye methods OpenCV offers: AX = XB (`calibrateHandEye`) by Tsai-Lenz,
//! Park-Martin, Horaud, Andreff and Daniilidis, and AX = ZB (`calibrateRobotWorldHandEye`) by Shah and Li.
//!
//! They follow OpenCV's construction (every station pair `i < j` for AX = XB, every station for
//! AX = ZB) so that noise-free results agree with it, with three differences that only matter on
//! real data: quaternion signs are aligned across a pair before any quaternion method uses it (the
//! OpenCV 4.6-4.9 failure at relative rotations near 180 degrees), logarithms stay accurate at tiny
//! rotations, and Andreff's and Li's translations are solved again with the rotation fixed on the
//! rotation group instead of taken from the unconstrained linear solve.

mod axxb;
mod axzb;

pub use axxb::{Andreff, Daniilidis, Horaud, ParkMartin, TsaiLenz};
pub use axzb::{Li, Shah};

use crate::error::Error;
use crate::rotation::{nearest_rotation, quat_wxyz};
use crate::station::{Motion, Problem};
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3, Vector4,
};

/// A relative motion with the quaternions of `A` and `B` on a common sign.
#[derive(Clone, Copy, Debug)]
struct AlignedMotion {
    m: Motion,
    qa: Vector4<f64>,
    qb: Vector4<f64>,
}

/// Below this `w` (relative rotation above about 157 degrees) the `w >= 0` convention no longer fixes
/// the sign of `B`'s quaternion relative to `A`'s: noise can put the two on opposite hemispheres.
const AMBIGUOUS_W: f64 = 0.2;

/// Quaternions of every motion, `B`'s sign chosen so that `q_A q_X = q_X q_B` holds with the same sign.
/// Near-half-turn motions are aligned with a first rotation estimate from the unambiguous ones (its
/// rotated axis of `B` must point along the axis of `A`).
fn aligned(motions: &[Motion]) -> Vec<AlignedMotion> {
    let mut out: Vec<AlignedMotion> = motions
        .iter()
        .map(|m| AlignedMotion {
            m: *m,
            qa: quat_wxyz(m.a.rotation.to_rotation_matrix().matrix()),
            qb: quat_wxyz(m.b.rotation.to_rotation_matrix().matrix()),
        })
        .collect();
    let ambiguous = |a: &AlignedMotion| a.qa[0] < AMBIGUOUS_W || a.qb[0] < AMBIGUOUS_W;
    let clear: Vec<(Vector3<f64>, Vector3<f64>)> = out
        .iter()
        .filter(|a| !ambiguous(a))
        .map(|a| {
            (
                a.qa.fixed_rows::<3>(1).into(),
                a.qb.fixed_rows::<3>(1).into(),
            )
        })
        .collect();
    if clear.len() < 2 || clear.len() == out.len() {
        return out;
    }
    let r0 = rotation_from_axes(&clear);
    for a in out.iter_mut().filter(|a| ambiguous(a)) {
        let va: Vector3<f64> = a.qa.fixed_rows::<3>(1).into();
        let vb: Vector3<f64> = a.qb.fixed_rows::<3>(1).into();
        if (r0 * vb).dot(&va) < 0.0 {
            a.qb = -a.qb;
        }
    }
    out
}

/// The rotation `R` best mapping each `beta` onto its `alpha` (`alpha = R beta`): the orthogonal factor
/// of `sum alpha beta^T`, which is Park and Martin's `(M^T M)^-1/2 M^T` with `M = sum beta alpha^T`.
fn rotation_from_axes(pairs: &[(Vector3<f64>, Vector3<f64>)]) -> Matrix3<f64> {
    let m: Matrix3<f64> = pairs.iter().map(|(a, b)| a * b.transpose()).sum();
    nearest_rotation(&m)
}

/// Least squares `min |A x - b|` by SVD (OpenCV's `solve(..., DECOMP_SVD)`).
fn least_squares(a: &DMatrix<f64>, b: &DVector<f64>) -> Result<DVector<f64>, Error> {
    a.clone()
        .svd(true, true)
        .solve(b, 1e-12)
        .map_err(|e| Error::Numerical(e.to_string()))
}

/// The right singular vector of the smallest singular value (the null vector of a homogeneous system).
fn null_vector(a: &DMatrix<f64>) -> DVector<f64> {
    smallest_right_vectors(a, 1).remove(0)
}

/// The `k` right singular vectors of the smallest singular values, smallest first.
fn smallest_right_vectors(a: &DMatrix<f64>, k: usize) -> Vec<DVector<f64>> {
    // The eigenvectors of A^T A are A's right singular vectors, also when A has fewer rows than columns.
    let ata = a.transpose() * a;
    let eig = ata.symmetric_eigen();
    let mut idx: Vec<usize> = (0..eig.eigenvalues.len()).collect();
    idx.sort_by(|&p, &q| eig.eigenvalues[p].total_cmp(&eig.eigenvalues[q]));
    idx.iter()
        .take(k)
        .map(|&c| eig.eigenvectors.column(c).into_owned())
        .collect()
}

/// `X`'s translation given its rotation: `(R_A - I) t_X = R_X t_B - t_A` over every motion (Tsai and
/// Lenz eq. 15, used by OpenCV for Tsai, Park and Horaud).
fn translation(motions: &[Motion], rx: &Matrix3<f64>) -> Result<Vector3<f64>, Error> {
    let mut a = DMatrix::zeros(3 * motions.len(), 3);
    let mut b = DVector::zeros(3 * motions.len());
    for (k, m) in motions.iter().enumerate() {
        let ra = m.a.rotation.to_rotation_matrix().into_inner();
        a.view_mut((3 * k, 0), (3, 3))
            .copy_from(&(ra - Matrix3::identity()));
        b.rows_mut(3 * k, 3)
            .copy_from(&(rx * m.b.translation.vector - m.a.translation.vector));
    }
    let t = least_squares(&a, &b)?;
    Ok(Vector3::new(t[0], t[1], t[2]))
}

/// An isometry from a rotation matrix (projected onto the rotation group) and a translation.
fn isometry(r: &Matrix3<f64>, t: &Vector3<f64>) -> Isometry3<f64> {
    let rot = nalgebra::Rotation3::from_matrix_unchecked(nearest_rotation(r));
    Isometry3::from_parts(
        Translation3::from(*t),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// `W` for a known `X`: the chordal mean of every station's `H_i X C_i` (rotation) and their mean
/// translation.
pub(crate) fn target_pose(problem: &Problem, x: &Isometry3<f64>) -> Isometry3<f64> {
    let n = problem.len() as f64;
    let mut r = Matrix3::zeros();
    let mut t = Vector3::zeros();
    for (h, c) in problem.hand.iter().zip(&problem.camera) {
        let w = h * x * c;
        r += w.rotation.to_rotation_matrix().into_inner();
        t += w.translation.vector;
    }
    isometry(&r, &(t / n))
}
