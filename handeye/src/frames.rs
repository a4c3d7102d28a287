//! Points and rigid transforms tagged with their frames at the type level (zero-sized markers, no
//! run-time cost).

use nalgebra::{Isometry3, Matrix3, Point3, UnitQuaternion, Vector3};
use std::fmt;
use std::marker::PhantomData;
use std::ops::Mul;

/// A coordinate frame marker.
pub trait Frame: Copy + fmt::Debug + 'static {
    const NAME: &'static str;
}

macro_rules! frame {
    ($(#[$doc:meta])* $name:ident, $label:literal) => {
        $(#[$doc])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        pub struct $name;
        impl Frame for $name {
            const NAME: &'static str = $label;
        }
    };
}

frame!(
    /// The arm's base frame: x forward, y left, z up.
    Base,
    "base"
);
frame!(
    /// The arm's flange (tool0).
    Flange,
    "flange"
);
frame!(
    /// The tool centre point.
    Tool,
    "tool"
);
frame!(
    /// The (left, unrectified) camera's optical frame: x right, y down, z forward.
    Camera,
    "camera"
);

/// A point expressed in frame `F`, metres.
#[derive(Clone, Copy, PartialEq)]
pub struct Point<F: Frame> {
    p: Point3<f64>,
    _frame: PhantomData<F>,
}

impl<F: Frame> Point<F> {
    pub fn new(x: f64, y: f64, z: f64) -> Self {
        Self::from_point(Point3::new(x, y, z))
    }

    pub fn from_point(p: Point3<f64>) -> Self {
        Self {
            p,
            _frame: PhantomData,
        }
    }

    /// The coordinates, losing the frame: for arithmetic and output only.
    pub fn coords(&self) -> Vector3<f64> {
        self.p.coords
    }

    pub fn point(&self) -> Point3<f64> {
        self.p
    }

    /// Distance to another point of the same frame.
    pub fn distance(&self, other: &Point<F>) -> f64 {
        (self.p - other.p).norm()
    }
}

impl<F: Frame> fmt::Debug for Point<F> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}({:.4}, {:.4}, {:.4})",
            F::NAME,
            self.p.x,
            self.p.y,
            self.p.z
        )
    }
}

/// A rigid transform taking coordinates in frame `From` to frame `To` (the pose of `From` in `To`).
#[derive(Clone, Copy, PartialEq)]
pub struct Transform<From: Frame, To: Frame> {
    iso: Isometry3<f64>,
    _frames: PhantomData<(From, To)>,
}

impl<From: Frame, To: Frame> Transform<From, To> {
    pub fn from_isometry(iso: Isometry3<f64>) -> Self {
        Self {
            iso,
            _frames: PhantomData,
        }
    }

    pub fn identity() -> Self {
        Self::from_isometry(Isometry3::identity())
    }

    pub fn isometry(&self) -> &Isometry3<f64> {
        &self.iso
    }

    pub fn rotation(&self) -> UnitQuaternion<f64> {
        self.iso.rotation
    }

    pub fn apply(&self, p: &Point<From>) -> Point<To> {
        Point::from_point(self.iso * p.p)
    }

    /// Rotates a direction given in `From` into `To`.
    pub fn apply_vector(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.iso.rotation * v
    }

    /// The covariance of a point's position given in `From`, expressed in `To`: `R C Rᵀ` (a rigid
    /// transform rotates the uncertainty and its translation leaves it unchanged).
    pub fn apply_covariance(&self, c: &Matrix3<f64>) -> Matrix3<f64> {
        let r = self.iso.rotation.to_rotation_matrix();
        r.matrix() * c * r.matrix().transpose()
    }

    pub fn inverse(&self) -> Transform<To, From> {
        Transform::from_isometry(self.iso.inverse())
    }
}

impl<A: Frame, B: Frame, C: Frame> Mul<Transform<A, B>> for Transform<B, C> {
    type Output = Transform<A, C>;

    fn mul(self, rhs: Transform<A, B>) -> Transform<A, C> {
        Transform::from_isometry(self.iso * rhs.iso)
    }
}

impl<From: Frame, To: Frame> fmt::Debug for Transform<From, To> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let t = self.iso.translation.vector;
        let r = self.iso.rotation.scaled_axis();
        write!(
            f,
            "{}->{}(t=[{:.4}, {:.4}, {:.4}], r=[{:.4}, {:.4}, {:.4}])",
            From::NAME,
            To::NAME,
            t.x,
            t.y,
            t.z,
            r.x,
            r.y,
            r.z
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn composition_and_inverse_round_trip() {
        let a = Transform::<Camera, Flange>::from_isometry(Isometry3::new(
            Vector3::new(0.1, 0.2, 0.3),
            Vector3::new(0.3, 0.0, 0.1),
        ));
        let b = Transform::<Flange, Base>::from_isometry(Isometry3::new(
            Vector3::new(-0.4, 0.0, 0.6),
            Vector3::new(0.0, -1.0, 0.5),
        ));
        let ab: Transform<Camera, Base> = b * a;
        let p = Point::<Camera>::new(0.05, 0.01, 0.4);
        let back = ab.inverse().apply(&ab.apply(&p));
        assert!(back.distance(&p) < 1e-12);
        assert!(format!("{p:?}").starts_with("camera("));
    }

    #[test]
    fn a_covariance_turns_with_the_frame_and_ignores_the_translation() {
        // A camera looking along base +x (camera z = base x, camera x = base -y, camera y = base -z),
        // 2 m away: depth uncertainty along camera z becomes uncertainty along base x.
        let r = nalgebra::Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
            -Vector3::y(),
            -Vector3::z(),
            Vector3::x(),
        ]));
        let t = Transform::<Camera, Base>::from_isometry(Isometry3::from_parts(
            nalgebra::Translation3::new(2.0, 0.0, 0.0),
            UnitQuaternion::from_rotation_matrix(&r),
        ));
        let c = Matrix3::from_diagonal(&Vector3::new(1.0, 4.0, 9.0));
        let b = t.apply_covariance(&c);
        let want = Matrix3::from_diagonal(&Vector3::new(9.0, 1.0, 4.0));
        assert!((b - want).abs().max() < 1e-12, "{b}");
    }
}
