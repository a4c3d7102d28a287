//! The crops the harvester knows, shared by the emulated row, perception and the controller.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A crop and, with it, what its target is (see the reference papers in `shared/references`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Crop {
    /// Greenhouse tomato: the fruit (papers 001, 003).
    Tomato,
    /// Sugarcane: a stem node, cut (paper 000).
    Sugarcane,
    /// Goji: the centre of a berry cluster (paper 002).
    Goji,
    /// Camellia oleifera: the fruit (paper 004).
    Camellia,
}

impl Crop {
    pub const ALL: [Crop; 4] = [Crop::Tomato, Crop::Sugarcane, Crop::Goji, Crop::Camellia];

    pub fn name(self) -> &'static str {
        match self {
            Crop::Tomato => "tomato",
            Crop::Sugarcane => "sugarcane",
            Crop::Goji => "goji",
            Crop::Camellia => "camellia",
        }
    }
}

impl fmt::Display for Crop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The crop name was not one of [`Crop::ALL`].
#[derive(Debug, thiserror::Error)]
#[error("unknown crop {0:?} (expected one of: tomato, sugarcane, goji, camellia)")]
pub struct UnknownCrop(pub String);

impl FromStr for Crop {
    type Err = UnknownCrop;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Crop::ALL
            .into_iter()
            .find(|c| c.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| UnknownCrop(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_crop_and_rejects_others() {
        for c in Crop::ALL {
            assert_eq!(c.name().parse::<Crop>().unwrap(), c);
        }
        let e = "potato".parse::<Crop>().unwrap_err();
        assert!(e.to_string().contains("potato"));
    }
}
