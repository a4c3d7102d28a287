//! The ground truth of a row as its files write it (`firmware_stub render`'s truth.json, the cell's
//! `--truth`): the crop, the seed, and each target's id, centre in the base frame and radius, in
//! millimetres, so that a test or an operator can score a harvest against what is really there.

use crate::world::World;
use serde_json::{Value, json};

/// The truth document of `world`, generated from `seed`.
pub fn document(world: &World, seed: u64) -> Value {
    let targets: Vec<Value> = world
        .targets()
        .iter()
        .map(|t| {
            json!({
                "id": t.id,
                "centre_base_mm": [t.centre.x * 1e3, t.centre.y * 1e3, t.centre.z * 1e3],
                "radius_mm": t.radius * 1e3,
            })
        })
        .collect();
    json!({ "crop": world.crop().name(), "seed": seed, "targets": targets })
}
