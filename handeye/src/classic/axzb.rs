//! AX = ZB from absolute station poses (robot-world-hand-eye): Shah, and Li-Wang-Wu.
//!
//! OpenCV's `calibrateRobotWorldHandEye` solves `A_i X' = Z' B_i` with `A_i` = world -> camera,
//! `B_i` = base -> gripper, `X'` = base -> world and `Z'` = gripper -> camera. With the board as the
//! world, `H_i X C_i = W` is that equation for `A_i = C_i`, `B_i = H_i^-1`, `X' = W^-1`, `Z' = X^-1`.

use super::least_squares;
use crate::error::Error;
use crate::rotation::nearest_rotation;
use crate::solver::{Estimate, Solver};
use crate::station::Problem;
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, SMatrix, Translation3, UnitQuaternion, Vector3,
};

/// One station as `(R_A, t_A, R_B, t_B)`.
type Pose = (Matrix3<f64>, Vector3<f64>, Matrix3<f64>, Vector3<f64>);

/// `(R_A, t_A, R_B, t_B)` of every station in OpenCV's AX = ZB form.
fn stations(problem: &Problem) -> Vec<Pose> {
    problem
        .camera
        .iter()
        .zip(&problem.hand)
        .map(|(c, h)| {
            let b = h.inverse();
            (
                c.rotation.to_rotation_matrix().into_inner(),
                c.translation.vector,
                b.rotation.to_rotation_matrix().into_inner(),
                b.translation.vector,
            )
        })
        .collect()
}

/// `t_X'` and `t_Z'` with both rotations fixed: `R_A t_X' - t_Z' = R_Z' t_B - t_A` (Shah 2013, eq. 12).
fn translations(st: &[Pose], rz: &Matrix3<f64>) -> Result<(Vector3<f64>, Vector3<f64>), Error> {
    let mut a = DMatrix::zeros(3 * st.len(), 6);
    let mut b = DVector::zeros(3 * st.len());
    for (k, (ra, ta, _, tb)) in st.iter().enumerate() {
        a.view_mut((3 * k, 0), (3, 3)).copy_from(ra);
        a.view_mut((3 * k, 3), (3, 3))
            .copy_from(&(-Matrix3::identity()));
        b.rows_mut(3 * k, 3).copy_from(&(rz * tb - ta));
    }
    let t = least_squares(&a, &b)?;
    Ok((
        Vector3::new(t[0], t[1], t[2]),
        Vector3::new(t[3], t[4], t[5]),
    ))
}

fn iso(r: &Matrix3<f64>, t: &Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(*t),
        UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(*r)),
    )
}

/// Back from OpenCV's `(X', Z')` to `(X, W)`.
fn estimate(rx: &Matrix3<f64>, rz: &Matrix3<f64>, st: &[Pose]) -> Result<Estimate, Error> {
    let (rx, rz) = (nearest_rotation(rx), nearest_rotation(rz));
    let (tx, tz) = translations(st, &rz)?;
    Ok(Estimate {
        x: iso(&rz, &tz).inverse(),
        w: iso(&rx, &tx).inverse(),
    })
}

/// Shah (2013): `R_A R_X' R_B^T = R_Z'`, so `sum (R_B (x) R_A) vec(R_X') = n vec(R_Z')` (column-major
/// `vec`); the leading singular pair of that 9 x 9 sum gives both rotations.
pub struct Shah;

impl Solver for Shah {
    fn name(&self) -> &'static str {
        "shah"
    }

    fn estimate(&self, problem: &Problem) -> Result<Estimate, Error> {
        let st = stations(problem);
        let k: SMatrix<f64, 9, 9> = st.iter().map(|(ra, _, rb, _)| rb.kronecker(ra)).sum();
        let svd = k.svd(true, true);
        let top = svd.singular_values.imax();
        let u = svd.u.expect("u").column(top).into_owned();
        let v = svd.v_t.expect("v_t").row(top).transpose();
        let (mut rx, mut rz) = (
            Matrix3::from_column_slice(v.as_slice()),
            Matrix3::from_column_slice(u.as_slice()),
        );
        // The singular pair's common sign: pick the one with positive determinants.
        if rx.determinant() < 0.0 {
            rx = -rx;
            rz = -rz;
        }
        estimate(&rx, &rz, &st)
    }
}

/// Li, Wang and Wu (2010): rotations and translations at once from the Kronecker system
/// `(R_A (x) I) vec(R_X') - (I (x) R_B^T) vec(R_Z') = 0`, `R_A t_X' - t_Z' - (I (x) t_B^T) vec(R_Z') =
/// -t_A` (row-major `vec`), whose scale the translations fix; the rotations are projected onto the
/// rotation group and the translations solved again with them.
pub struct Li;

impl Solver for Li {
    fn name(&self) -> &'static str {
        "li"
    }

    fn estimate(&self, problem: &Problem) -> Result<Estimate, Error> {
        let st = stations(problem);
        let i3 = Matrix3::<f64>::identity();
        let mut a = DMatrix::zeros(12 * st.len(), 24);
        let mut b = DVector::zeros(12 * st.len());
        for (k, (ra, ta, rb, tb)) in st.iter().enumerate() {
            let r = 12 * k;
            a.view_mut((r, 0), (9, 9)).copy_from(&ra.kronecker(&i3));
            a.view_mut((r, 9), (9, 9))
                .copy_from(&(-i3.kronecker(&rb.transpose())));
            a.view_mut((r + 9, 9), (3, 9))
                .copy_from(&(-i3.kronecker(&tb.transpose())));
            a.view_mut((r + 9, 18), (3, 3)).copy_from(ra);
            a.view_mut((r + 9, 21), (3, 3)).copy_from(&(-i3));
            b.rows_mut(r + 9, 3).copy_from(&(-ta));
        }
        let x = least_squares(&a, &b)?;
        let rx = Matrix3::from_row_slice(&x.as_slice()[0..9]);
        let rz = Matrix3::from_row_slice(&x.as_slice()[9..18]);
        estimate(&rx, &rz, &st)
    }
}
