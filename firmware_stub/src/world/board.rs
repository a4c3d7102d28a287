//! A calibration chessboard in the virtual row: a flat rectangle of black and white squares with a
//! white margin, which the renderer images through the rig's real lens model, so that calibrating
//! from its images can be checked against the known intrinsics and distortion.
//!
//! The board's own frame has its origin at the first inner corner, x along a row of `cols` inner
//! corners, y down the `rows` rows, z along the normal: inner corner (c, r) is at
//! (c * square, r * square, 0), as `perception::calib::board_points` numbers them.

use super::geometry::{Shape, T_MIN};
use super::linalg::{V3, axpy, dot, p3, sub, v3};
use super::scene::{Object, Role};
use super::texture::{Material, Pattern};
use super::{Light, World};
use drivers::crop::Crop;
use nalgebra::{Isometry3, Point3, Vector3};

/// Linear albedo of the dark squares and of the light squares and margin (printed toner on paper).
const DARK: f64 = 0.04;
const LIGHT: f64 = 0.90;

/// A chessboard by its inner corners (OpenCV's `patternSize`), the side of a square and the width of
/// the white margin around the outer squares, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Chessboard {
    pub cols: usize,
    pub rows: usize,
    pub square: f64,
    pub margin: f64,
}

impl Chessboard {
    /// Extent of the board in its own x and y: the outer squares plus the margin.
    fn extent(&self) -> ([f64; 2], [f64; 2]) {
        let lo = -self.square - self.margin;
        (
            [lo, self.cols as f64 * self.square + self.margin],
            [lo, self.rows as f64 * self.square + self.margin],
        )
    }

    /// Linear albedo at board coordinates (x, y): `cols + 1` by `rows + 1` alternating squares
    /// from -square to `cols * square` and `rows * square`, the one before the first inner corner
    /// (-square..0 in x and y) dark; white beyond.
    pub(crate) fn albedo(&self, x: f64, y: f64) -> f64 {
        let (i, j) = ((x / self.square).floor(), (y / self.square).floor());
        let inside = |k: f64, n: usize| k >= -1.0 && k < n as f64;
        if !(inside(i, self.cols) && inside(j, self.rows)) {
            return LIGHT;
        }
        if (i + j) as i64 % 2 == 0 { DARK } else { LIGHT }
    }
}

/// The board as a shape: a rectangle in the plane through `origin` spanned by the unit axes `u`
/// and `v`, covering `u` coordinates `x` and `v` coordinates `y` (both relative to `origin`).
#[derive(Clone, Debug)]
pub(crate) struct Rectangle {
    origin: V3,
    u: V3,
    v: V3,
    normal: V3,
    x: [f64; 2],
    y: [f64; 2],
}

impl Rectangle {
    /// Nearest hit in `(T_MIN, t_max)` along the unit direction `d`.
    #[inline(always)]
    pub fn intersect(&self, o: V3, d: V3, t_max: f64) -> Option<f64> {
        let denom = dot(d, self.normal);
        if denom.abs() < 1e-15 {
            return None;
        }
        let t = dot(sub(self.origin, o), self.normal) / denom;
        if !(t > T_MIN && t < t_max) {
            return None;
        }
        let q = sub(axpy(o, d, t), self.origin);
        let (a, b) = (dot(q, self.u), dot(q, self.v));
        (a >= self.x[0] && a <= self.x[1] && b >= self.y[0] && b <= self.y[1]).then_some(t)
    }

    pub fn normal(&self) -> V3 {
        self.normal
    }

    /// Centre and radius of a sphere holding the rectangle.
    pub fn bound(&self) -> (V3, f64) {
        let (cx, cy) = (0.5 * (self.x[0] + self.x[1]), 0.5 * (self.y[0] + self.y[1]));
        let centre = axpy(axpy(self.origin, self.u, cx), self.v, cy);
        let r = (0.5 * (self.x[1] - self.x[0])).hypot(0.5 * (self.y[1] - self.y[0]));
        (centre, r)
    }
}

impl World {
    /// Only `board`, at `board_in_base` (its own frame in the base frame), against the sky (no
    /// wall or ground: they would cost most of the rendering time of a calibration set), in overcast
    /// light so that no shadow or highlight crosses the squares. No targets; its crop is nominally
    /// tomato.
    pub fn chessboard(board: &Chessboard, board_in_base: &Isometry3<f64>) -> World {
        let at = |x: f64, y: f64| p3(&(board_in_base * Point3::new(x, y, 0.0)));
        let origin = at(0.0, 0.0);
        let axis = |p: V3| sub(p, origin);
        let (x, y) = board.extent();
        let rect = Rectangle {
            origin,
            u: axis(at(1.0, 0.0)),
            v: axis(at(0.0, 1.0)),
            normal: v3(&(board_in_base.rotation * Vector3::z())),
            x,
            y,
        };
        let material = Material {
            contrast: 0.0,
            ..Material::matte(Vector3::repeat(1.0), Vector3::zeros())
        }
        .with_pattern(Pattern::Checker(*board));
        let object = Object::new(
            Shape::Board(rect),
            material,
            board_in_base.inverse(),
            Role::Scenery,
        );
        World {
            crop: Crop::Tomato,
            light: Light::Shade,
            sun: None,
            look: None,
            targets: Vec::new(),
            objects: vec![object],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn squares_alternate_inside_and_the_margin_is_white() {
        let b = Chessboard {
            cols: 9,
            rows: 6,
            square: 0.03,
            margin: 0.02,
        };
        let h = 0.015;
        assert_eq!(b.albedo(-h, -h), DARK);
        assert_eq!(b.albedo(h, -h), LIGHT);
        assert_eq!(b.albedo(h, h), DARK);
        // The last outer squares, and beyond them the margin.
        assert_eq!(b.albedo(8.0 * 0.03 + h, 5.0 * 0.03 + h), LIGHT);
        assert_eq!(b.albedo(8.0 * 0.03 + h, 4.0 * 0.03 + h), DARK);
        assert_eq!(b.albedo(9.0 * 0.03 + h, 4.0 * 0.03 + h), LIGHT);
        assert_eq!(b.albedo(8.0 * 0.03 + h, 6.0 * 0.03 + h), LIGHT);
        assert_eq!(b.albedo(-0.03 - h, -h), LIGHT);
        let ([x0, x1], [y0, y1]) = b.extent();
        assert!((x0 + 0.05).abs() < 1e-12 && (x1 - 0.29).abs() < 1e-12);
        assert!((y0 + 0.05).abs() < 1e-12 && (y1 - 0.20).abs() < 1e-12);
    }

    #[test]
    fn rays_hit_the_rectangle_and_miss_beside_it() {
        let b = Chessboard {
            cols: 4,
            rows: 3,
            square: 0.05,
            margin: 0.01,
        };
        let pose = Isometry3::translation(0.5, 0.0, 0.3);
        let w = World::chessboard(&b, &pose);
        let Shape::Board(rect) = &w.objects()[0].shape else {
            panic!("the board comes first");
        };
        let (o, d) = ([0.6, 0.05, 0.0], [0.0, 0.0, 1.0]);
        assert!((rect.intersect(o, d, 10.0).unwrap() - 0.3).abs() < 1e-12);
        assert!(rect.intersect([0.3, 0.05, 0.0], d, 10.0).is_none());
        let (c, r) = rect.bound();
        assert!(r > 0.1 && (c[2] - 0.3).abs() < 1e-12);
    }
}
