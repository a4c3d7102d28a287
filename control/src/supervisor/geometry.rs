//! The shapes the supervisor reasons with, in metres in the base frame: axis-aligned boxes and the
//! spheres that bound the moving bodies (tool, camera).
//!
//! Spheres and boxes because the test between them is exact, branch-free and cheap enough to run at
//! every sample of every path (the closest point of a box to a point is the point clamped to the box,
//! Ericson, *Real-Time Collision Detection*, 5.1.3), and a sphere's test does not depend on the
//! body's orientation.

use nalgebra::{Point3, Vector3};

/// An axis-aligned box, base frame, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
}

impl Aabb {
    /// The whole sphere (`centre`, `radius`) lies inside the box.
    pub fn contains_sphere(&self, centre: &Point3<f64>, radius: f64) -> bool {
        (0..3).all(|i| centre[i] - radius >= self.min[i] && centre[i] + radius <= self.max[i])
    }

    /// Distance from `p` to the box, 0 inside it.
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        let closest = p
            .coords
            .zip_zip_map(&self.min, &self.max, |v, lo, hi| v.clamp(lo, hi));
        (p.coords - closest).norm()
    }

    /// The sphere (`centre`, `radius`) touches or overlaps the box.
    pub fn intersects_sphere(&self, centre: &Point3<f64>, radius: f64) -> bool {
        self.distance(centre) <= radius
    }
}

/// A named box the bodies must stay out of (a post, the cart's cabinet, a person's side of the row).
#[derive(Clone, Debug, PartialEq)]
pub struct KeepOut {
    pub name: String,
    pub region: Aabb,
}

/// A sphere fixed to a body of the arm, in that body's frame (the TCP, or the camera's optical frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodySphere {
    pub centre: Point3<f64>,
    pub radius: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_box() -> Aabb {
        Aabb {
            min: Vector3::new(0.0, 0.0, 0.0),
            max: Vector3::new(1.0, 1.0, 1.0),
        }
    }

    #[test]
    fn sphere_box_distance_is_to_the_nearest_face_edge_or_corner() {
        let b = unit_box();
        assert_eq!(b.distance(&Point3::new(0.5, 0.5, 0.5)), 0.0);
        assert!((b.distance(&Point3::new(1.5, 0.5, 0.5)) - 0.5).abs() < 1e-12);
        // Off a corner: the distance is to the corner, not to the nearest face's plane.
        let corner = b.distance(&Point3::new(1.3, 1.4, 0.5));
        assert!((corner - 0.5).abs() < 1e-12, "{corner}");
        assert!(b.intersects_sphere(&Point3::new(1.3, 1.4, 0.5), 0.5));
        assert!(!b.intersects_sphere(&Point3::new(1.3, 1.4, 0.5), 0.49));
    }

    #[test]
    fn a_sphere_is_inside_only_when_all_of_it_is() {
        let b = unit_box();
        assert!(b.contains_sphere(&Point3::new(0.5, 0.5, 0.5), 0.5));
        assert!(!b.contains_sphere(&Point3::new(0.5, 0.5, 0.6), 0.5));
        assert!(!b.contains_sphere(&Point3::new(0.5, 0.5, 0.5), 0.51));
    }
}
