//! AX = XB from relative motions: Tsai-Lenz, Park-Martin, Horaud, Andreff, Daniilidis.

use super::{
    AlignedMotion, aligned, isometry, least_squares, null_vector, rotation_from_axes,
    smallest_right_vectors, target_pose, translation,
};
use crate::error::Error;
use crate::rotation::{left_product, quat_log, quat_mul, quat_to_matrix, right_product, skew};
use crate::solver::{Estimate, Solver};
use crate::station::Problem;
use nalgebra::{DMatrix, DVector, Matrix3, SMatrix, Vector3, Vector4};

fn vector_part(q: &Vector4<f64>) -> Vector3<f64> {
    Vector3::new(q[1], q[2], q[3])
}

/// `X` from its rotation: translation by Tsai-Lenz eq. 15, then `W` by averaging.
fn finish(problem: &Problem, rx: &Matrix3<f64>) -> Result<Estimate, Error> {
    let motions = problem.motions();
    let t = translation(&motions, rx)?;
    let x = isometry(rx, &t);
    Ok(Estimate {
        x,
        w: target_pose(problem, &x),
    })
}

/// Tsai and Lenz (1989): the modified Rodrigues vectors `P = 2 sin(theta/2) n` satisfy
/// `skew(P_A + P_B) P' = P_B - P_A` (eq. 12) with `P' = P_X / sqrt(4 - |P_X|^2)`; eq. 14 scales back.
pub struct TsaiLenz;

impl Solver for TsaiLenz {
    fn name(&self) -> &'static str {
        "tsai"
    }

    fn estimate(&self, problem: &Problem) -> Result<Estimate, Error> {
        let am = aligned(&problem.motions());
        let mut a = DMatrix::zeros(3 * am.len(), 3);
        let mut b = DVector::zeros(3 * am.len());
        for (k, m) in am.iter().enumerate() {
            let pa = 2.0 * vector_part(&m.qa);
            let pb = 2.0 * vector_part(&m.qb);
            a.view_mut((3 * k, 0), (3, 3)).copy_from(&skew(&(pa + pb)));
            b.rows_mut(3 * k, 3).copy_from(&(pb - pa));
        }
        let p = least_squares(&a, &b)?;
        let p = Vector3::new(p[0], p[1], p[2]);
        // eq. 14: P_X = 2 P' / sqrt(1 + |P'|^2); its half is the quaternion's vector part.
        let v = p / (1.0 + p.norm_squared()).sqrt();
        let w = (1.0 - v.norm_squared()).max(0.0).sqrt();
        finish(problem, &quat_to_matrix(&Vector4::new(w, v.x, v.y, v.z)))
    }
}

/// Park and Martin (1994): with `alpha = log R_A`, `beta = log R_B`, `R_X = (M^T M)^-1/2 M^T` for
/// `M = sum beta alpha^T`; the logarithms come from the sign-aligned quaternions.
pub struct ParkMartin;

impl Solver for ParkMartin {
    fn name(&self) -> &'static str {
        "park"
    }

    fn estimate(&self, problem: &Problem) -> Result<Estimate, Error> {
        let pairs: Vec<_> = aligned(&problem.motions())
            .iter()
            .map(|m| (quat_log(&m.qa), quat_log(&m.qb)))
            .collect();
        finish(problem, &rotation_from_axes(&pairs))
    }
}

/// Horaud and Dornaika (1995): `q_A q_X = q_X q_B` is linear in `q_X`; the unit minimiser of
/// `sum |(L(q_A) - R(q_B)) q_X|^2` is the eigenvector of the smallest eigenvalue.
pub struct Horaud;

impl Solver for Horaud {
    fn name(&self) -> &'static str {
        "horaud"
    }

    fn estimate(&self, problem: &Problem) -> Result<Estimate, Error> {
        let am = aligned(&problem.motions());
        let mut a = DMatrix::zeros(4 * am.len(), 4);
        for (k, m) in am.iter().enumerate() {
            a.view_mut((4 * k, 0), (4, 4))
                .copy_from(&(left_product(&m.qa) - right_product(&m.qb)));
        }
        let q = null_vector(&a);
        finish(
            problem,
            &quat_to_matrix(&Vector4::new(q[0], q[1], q[2], q[3])),
        )
    }
}

/// Andreff, Horaud and Espiau (2001): `(I9 - R_A (x) R_B) vec(R_X) = 0` (row-major `vec`); the null
/// vector, scaled to unit determinant (their eq. 15) and projected onto the rotations. The translation
/// is then solved with that rotation.
pub struct Andreff;

impl Solver for Andreff {
    fn name(&self) -> &'static str {
        "andreff"
    }

    fn estimate(&self, problem: &Problem) -> Result<Estimate, Error> {
        let motions = problem.motions();
        let mut a = DMatrix::zeros(9 * motions.len(), 9);
        for (k, m) in motions.iter().enumerate() {
            let ra = m.a.rotation.to_rotation_matrix().into_inner();
            let rb = m.b.rotation.to_rotation_matrix().into_inner();
            let block = SMatrix::<f64, 9, 9>::identity() - ra.kronecker(&rb);
            a.view_mut((9 * k, 0), (9, 9)).copy_from(&block);
        }
        let v = null_vector(&a);
        let r = Matrix3::from_row_slice(v.as_slice());
        let det = r.determinant();
        let r = r * (det.signum() / det.abs().cbrt());
        finish(problem, &r)
    }
}

/// Daniilidis (1999): with unit dual quaternions `(a, a')`, `(b, b')` of `A` and `B` (sign-aligned), each
/// motion gives the 6 x 8 block of his eq. 31 on `(q, q')`; the solution is the combination
/// `l1 v7 + l2 v8` of the two smallest right singular vectors that satisfies `|q| = 1` and `q . q' = 0`.
pub struct Daniilidis;

/// The dual part `q' = t q / 2` of the dual quaternion of `(q, t)`.
fn dual_part(q: &Vector4<f64>, t: &Vector3<f64>) -> Vector4<f64> {
    quat_mul(&Vector4::new(0.0, t.x, t.y, t.z), q) * 0.5
}

fn daniilidis_block(m: &AlignedMotion) -> SMatrix<f64, 6, 8> {
    let (a, b) = (m.qa, m.qb);
    let a2 = dual_part(&a, &m.m.a.translation.vector);
    let b2 = dual_part(&b, &m.m.b.translation.vector);
    let (av, bv, a2v, b2v) = (
        vector_part(&a),
        vector_part(&b),
        vector_part(&a2),
        vector_part(&b2),
    );
    let mut s = SMatrix::<f64, 6, 8>::zeros();
    s.view_mut((0, 0), (3, 1)).copy_from(&(av - bv));
    s.view_mut((0, 1), (3, 3)).copy_from(&skew(&(av + bv)));
    s.view_mut((3, 0), (3, 1)).copy_from(&(a2v - b2v));
    s.view_mut((3, 1), (3, 3)).copy_from(&skew(&(a2v + b2v)));
    s.view_mut((3, 4), (3, 1)).copy_from(&(av - bv));
    s.view_mut((3, 5), (3, 3)).copy_from(&skew(&(av + bv)));
    s
}

impl Solver for Daniilidis {
    fn name(&self) -> &'static str {
        "daniilidis"
    }

    fn estimate(&self, problem: &Problem) -> Result<Estimate, Error> {
        let am = aligned(&problem.motions());
        let mut t = DMatrix::zeros(6 * am.len(), 8);
        for (k, m) in am.iter().enumerate() {
            t.view_mut((6 * k, 0), (6, 8))
                .copy_from(&daniilidis_block(m));
        }
        let v = smallest_right_vectors(&t, 2);
        let split = |x: &DVector<f64>| {
            (
                Vector4::new(x[0], x[1], x[2], x[3]),
                Vector4::new(x[4], x[5], x[6], x[7]),
            )
        };
        let ((u1, v1), (u2, v2)) = (split(&v[0]), split(&v[1]));
        // q . q' = 0: s^2 u1.v1 + s (u1.v2 + u2.v1) + u2.v2 = 0 with s = l1 / l2 (eq. 35).
        let (qa, qb, qc) = (u1.dot(&v1), u1.dot(&v2) + u2.dot(&v1), u2.dot(&v2));
        let norm = |l1: f64, l2: f64| {
            l1 * l1 * u1.dot(&u1) + 2.0 * l1 * l2 * u1.dot(&u2) + l2 * l2 * u2.dot(&u2)
        };
        let (l1, l2) = if qa.abs() < 1e-12 * (qb.abs() + qc.abs()).max(1e-300) {
            // Linear: l2 (qb l1 + qc l2) = 0 -> l1 / l2 = -qc / qb, or l2 = 0 when qb dominates.
            if qb.abs() > 1e-300 {
                (-qc / qb, 1.0)
            } else {
                (1.0, 0.0)
            }
        } else {
            let disc = (qb * qb - 4.0 * qa * qc).max(0.0).sqrt();
            let s1 = (-qb + disc) / (2.0 * qa);
            let s2 = (-qb - disc) / (2.0 * qa);
            // The root giving the larger |q|^2 is the real one (the other is near the null space).
            if norm(s1, 1.0) >= norm(s2, 1.0) {
                (s1, 1.0)
            } else {
                (s2, 1.0)
            }
        };
        let scale = 1.0 / norm(l1, l2).sqrt();
        let q = (u1 * l1 + u2 * l2) * scale;
        let q2 = (v1 * l1 + v2 * l2) * scale;
        // t = 2 q' q*.
        let conj = Vector4::new(q[0], -q[1], -q[2], -q[3]);
        let t = vector_part(&(quat_mul(&q2, &conj) * 2.0));
        let x = isometry(&quat_to_matrix(&q), &t);
        Ok(Estimate {
            x,
            w: target_pose(problem, &x),
        })
    }
}
