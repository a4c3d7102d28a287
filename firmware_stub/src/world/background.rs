//! The backdrop of the row: a textured wall of foliage and soil behind the plants, and the ground.

use super::geometry::Shape;
use super::sampling::noise_offset;
use super::scene::{Object, Role};
use super::texture::{Material, Pattern};
use nalgebra::{Isometry3, Point3, Vector3};
use rand_chacha::ChaCha8Rng;

/// The wall behind the row, facing the robot.
pub(crate) const WALL_X: f64 = 0.85;

const WALL_SOIL: [f64; 3] = [0.30, 0.28, 0.22];
const WALL_FOLIAGE: [f64; 3] = [0.11, 0.17, 0.08];
const GROUND_SOIL: [f64; 3] = [0.32, 0.26, 0.18];
const GROUND_MOSS: [f64; 3] = [0.20, 0.22, 0.12];

/// A plane facing -x at `x`, mottled soil and dark foliage with the standard texture: low saturation
/// so that it never looks like a target to colour segmentation.
pub(crate) fn wall(rng: &mut ChaCha8Rng, x: f64) -> Object {
    let material = Material::matte(Vector3::from(WALL_SOIL), noise_offset(rng)).with_pattern(
        Pattern::Mottled {
            other: WALL_FOLIAGE,
        },
    );
    Object::new(
        Shape::plane(Point3::new(x, 0.0, 0.0), -Vector3::x()),
        material,
        Isometry3::identity(),
        Role::Scenery,
    )
}

/// The ground plane z = 0.
pub(crate) fn ground(rng: &mut ChaCha8Rng) -> Object {
    let material = Material::matte(Vector3::from(GROUND_SOIL), noise_offset(rng))
        .with_pattern(Pattern::Mottled { other: GROUND_MOSS });
    Object::new(
        Shape::plane(Point3::origin(), Vector3::z()),
        material,
        Isometry3::identity(),
        Role::Scenery,
    )
}
