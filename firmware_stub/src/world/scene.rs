//! What the world is made of: shapes with a material, a texture frame, and an owner.

use super::geometry::{Shape, may_hit_bound};
use super::linalg::{V3, add, mat_mul, v3};
use super::texture::Material;
use nalgebra::{Isometry3, Matrix3};

/// Who an object belongs to, which decides what picking removes and what the id map reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Role {
    /// Geometry that is target `id` itself in the id maps (fruit, berries, node ring).
    Target(usize),
    /// Removed with target `id` when it is picked, but not the target (calyx, peduncle, stem).
    Attachment(usize),
    Leaf,
    /// Background, stalks, branches, non-target nodes.
    Scenery,
}

#[derive(Clone, Debug)]
pub(crate) struct Object {
    pub shape: Shape,
    pub material: Material,
    pub role: Role,
    /// The map from the base frame to the object-local frame in which the texture is defined, as
    /// `local = rotation * p + shift`.
    local_rotation: Matrix3<f64>,
    local_shift: V3,
    /// Cached [`Shape::bound`], checked before every exact intersection.
    bound: Option<(V3, f64)>,
}

impl Object {
    pub fn new(shape: Shape, material: Material, to_local: Isometry3<f64>, role: Role) -> Self {
        let bound = shape.bound();
        Self {
            shape,
            material,
            role,
            local_rotation: *to_local.rotation.to_rotation_matrix().matrix(),
            local_shift: v3(&to_local.translation.vector),
            bound,
        }
    }

    pub fn bound(&self) -> Option<(V3, f64)> {
        self.bound
    }

    /// Nearest hit closer than `t_max` along the unit direction `d`.
    #[inline(always)]
    pub fn intersect(&self, o: V3, d: V3, t_max: f64) -> Option<f64> {
        if let Some((c, r)) = self.bound
            && !matches!(self.shape, Shape::Sphere { .. })
            && !may_hit_bound(o, d, c, r, t_max)
        {
            return None;
        }
        self.shape.intersect(o, d, t_max)
    }

    /// The target this object shows in the id maps.
    pub fn target_id(&self) -> Option<usize> {
        match self.role {
            Role::Target(id) => Some(id),
            _ => None,
        }
    }

    /// The target whose picking removes this object.
    pub fn group(&self) -> Option<usize> {
        match self.role {
            Role::Target(id) | Role::Attachment(id) => Some(id),
            _ => None,
        }
    }

    pub fn albedo_at(&self, p: V3) -> V3 {
        self.material
            .albedo_at(add(mat_mul(&self.local_rotation, p), self.local_shift))
    }
}
