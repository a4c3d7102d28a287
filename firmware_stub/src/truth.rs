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

/// A target of a truth document, base frame, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrueTarget {
    pub id: u64,
    pub centre_base_m: [f64; 3],
    pub radius_m: f64,
}

/// A truth document as read back: what `harvester run --truth` compares a run with (the cell's
/// own, or the survey of a test rig written in the same layout).
#[derive(Clone, Debug, PartialEq)]
pub struct Truth {
    pub crop: String,
    pub targets: Vec<TrueTarget>,
}

/// Reads a truth document; an error names the field and the value that is wrong.
pub fn parse(text: &str) -> Result<Truth, String> {
    let doc: Value = serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
    let crop = doc["crop"]
        .as_str()
        .ok_or_else(|| format!("crop: {} is not a crop name", doc["crop"]))?
        .to_string();
    let list = doc["targets"]
        .as_array()
        .ok_or_else(|| format!("targets: {} is not a list", doc["targets"]))?;
    let mut targets = Vec::with_capacity(list.len());
    for (i, t) in list.iter().enumerate() {
        let id = t["id"]
            .as_u64()
            .ok_or_else(|| format!("targets[{i}].id: {} is not a whole number", t["id"]))?;
        let centre = t["centre_base_mm"]
            .as_array()
            .filter(|c| c.len() == 3)
            .and_then(|c| c.iter().map(Value::as_f64).collect::<Option<Vec<f64>>>())
            .filter(|c| c.iter().all(|v| v.is_finite()))
            .ok_or_else(|| {
                format!(
                    "targets[{i}].centre_base_mm: {} is not three finite numbers",
                    t["centre_base_mm"]
                )
            })?;
        let radius = t["radius_mm"]
            .as_f64()
            .filter(|r| r.is_finite() && *r > 0.0)
            .ok_or_else(|| {
                format!(
                    "targets[{i}].radius_mm: {} is not a positive number",
                    t["radius_mm"]
                )
            })?;
        targets.push(TrueTarget {
            id,
            centre_base_m: [centre[0] * 1e-3, centre[1] * 1e-3, centre[2] * 1e-3],
            radius_m: radius * 1e-3,
        });
    }
    Ok(Truth { crop, targets })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_document_reads_back_and_bad_fields_are_named() {
        let world = crate::world::World::generate(&crate::world::RowConfig::new(
            drivers::crop::Crop::Tomato,
            3,
            11,
        ))
        .unwrap();
        let doc = document(&world, 11);
        let truth = parse(&doc.to_string()).unwrap();
        assert_eq!(truth.crop, "tomato");
        assert_eq!(truth.targets.len(), world.targets().len());
        for (t, w) in truth.targets.iter().zip(world.targets()) {
            assert_eq!(t.id, w.id as u64);
            for k in 0..3 {
                assert!((t.centre_base_m[k] - w.centre[k]).abs() < 1e-12);
            }
        }
        let mut bad = doc.clone();
        bad["targets"][1]["centre_base_mm"] = serde_json::json!([1.0, "x", 2.0]);
        let e = parse(&bad.to_string()).unwrap_err();
        assert!(e.starts_with("targets[1].centre_base_mm: "), "{e}");
        assert!(parse("{").unwrap_err().starts_with("not JSON"));
        let e = parse(r#"{"crop": 3, "targets": []}"#).unwrap_err();
        assert_eq!(e, "crop: 3 is not a crop name");
    }
}
