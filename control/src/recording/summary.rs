//! A run at a glance from its recording alone: what `harvester recording summary` prints.
//!
//! Everything comes from the messages (the `/targets` entities' outcomes and cycle times, the
//! `/supervisor` log, the captures), so a recording cut short by `kill -9` is summarised as far as
//! it goes; how the run ended comes from the `report` metadata where the run lived to write it.

use super::read::Contents;
use super::topics;
use foxglove::Decode;
use foxglove::schemas::{Log, SceneUpdate, log};
use serde::Serialize;
use std::collections::BTreeMap;

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Summary {
    pub crop: Option<String>,
    pub mode: Option<String>,
    /// Seconds on the run's clock from the first message to the last.
    pub seconds: f64,
    pub captures: usize,
    /// Targets whose story ended (one `/targets` entity each).
    pub targets: usize,
    pub picked: usize,
    pub missed: usize,
    pub skipped: usize,
    /// Cycle seconds of the attempted targets: mean and max.
    pub cycle_s_mean: Option<f64>,
    pub cycle_s_max: Option<f64>,
    /// `/supervisor` messages by kind: refusals and skips are warnings, faults and stops errors.
    pub refusals: usize,
    pub errors: usize,
    /// Each `/supervisor` message, in order.
    pub supervisor: Vec<String>,
    /// How the run ended, from its report, if it was written.
    pub ended: Option<String>,
    /// Why the file ends early, if it does.
    pub damage: Option<String>,
}

fn decode<T: Decode>(data: &[u8]) -> Option<T> {
    T::decode(data).ok()
}

impl Summary {
    pub fn of(c: &Contents) -> Self {
        let mut outcomes: BTreeMap<String, (String, Option<f64>)> = BTreeMap::new();
        for m in c.messages_on(topics::TARGETS) {
            let Some(update) = decode::<SceneUpdate>(&m.data) else {
                continue;
            };
            for e in update.entities {
                let get = |k: &str| e.metadata.iter().find(|kv| kv.key == k).map(|kv| &kv.value);
                let outcome = get("outcome").cloned().unwrap_or_default();
                let cycle = get("cycle_s").and_then(|v| v.parse().ok());
                outcomes.insert(e.id, (outcome, cycle));
            }
        }
        let count = |p: &str| outcomes.values().filter(|(o, _)| o.starts_with(p)).count();
        let cycles: Vec<f64> = outcomes
            .values()
            .filter(|(o, _)| !o.starts_with("skipped"))
            .filter_map(|(_, c)| *c)
            .collect();
        let (mut refusals, mut errors, mut supervisor) = (0, 0, Vec::new());
        for m in c.messages_on(topics::SUPERVISOR) {
            let Some(l) = decode::<Log>(&m.data) else {
                continue;
            };
            if l.level >= log::Level::Error as i32 {
                errors += 1;
            } else if l.level == log::Level::Warning as i32 {
                refusals += 1;
            }
            supervisor.push(l.message);
        }
        let run = c.metadata(topics::RUN_METADATA);
        let ended = c
            .metadata(topics::REPORT_METADATA)
            .and_then(|m| m.get("json"))
            .and_then(|j| serde_json::from_str::<serde_json::Value>(j).ok())
            .and_then(|v| v.get("ended").and_then(|e| e.as_str()).map(str::to_string));
        Summary {
            crop: run.and_then(|r| r.get("crop").cloned()),
            mode: run.and_then(|r| r.get("mode").cloned()),
            seconds: c.time_range().map_or(0.0, |(a, b)| (b - a) as f64 * 1e-9),
            captures: c.messages_on(topics::LEFT_IMAGE).count(),
            targets: outcomes.len(),
            picked: count("picked"),
            missed: count("missed"),
            skipped: count("skipped"),
            cycle_s_mean: (!cycles.is_empty())
                .then(|| cycles.iter().sum::<f64>() / cycles.len() as f64),
            cycle_s_max: cycles.iter().copied().reduce(f64::max),
            refusals,
            errors,
            supervisor,
            ended,
            damage: c.damage.clone(),
        }
    }
}
