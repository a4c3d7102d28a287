//! A CANopen master (CiA 301) for CiA 402 drives, written against [`crate::can::CanBus`].
//!
//! The frame codecs are socket-free and shared with the emulated drives of `firmware_stub can-drives`:
//! [`nmt`] (node control, heartbeat and boot-up), [`sdo`] (expedited and segmented transfers, abort
//! codes), [`pdo`] (mappings and the packing of process data), [`emcy`] (emergencies), [`sync`] (the
//! SYNC object). [`eds`] reads electronic data sheets into an [`od::ObjectDictionary`]; [`cia402`]
//! is the drive profile's state machine and its objects; [`master::Master`] runs the services on a
//! bus, and [`heartbeat`] watches the drives' heartbeats on an injected clock.

pub mod cia402;
pub mod drive;
pub mod eds;
pub mod emcy;
pub mod heartbeat;
pub mod master;
pub mod nmt;
pub mod od;
pub mod pdo;
pub mod sdo;
pub mod sdo_server;
pub mod sync;

use std::fmt;

/// A CANopen node id, 1..=127 (CiA 301 §7.3.2.3: 0 is "all nodes" for NMT only).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeId(u8);

impl NodeId {
    /// Refuses 0 and anything above 127, naming the value.
    pub fn new(id: u8) -> Result<Self, NodeIdError> {
        if (1..=127).contains(&id) {
            Ok(NodeId(id))
        } else {
            Err(NodeIdError(id.into()))
        }
    }

    pub fn get(self) -> u8 {
        self.0
    }
}

impl TryFrom<i64> for NodeId {
    type Error = NodeIdError;
    fn try_from(v: i64) -> Result<Self, NodeIdError> {
        u8::try_from(v)
            .map_err(|_| NodeIdError(v))
            .and_then(NodeId::new)
    }
}

impl fmt::Display for NodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "node {}", self.0)
    }
}

/// A node id outside 1..=127.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("node id {0} out of range: CANopen node ids are 1..=127")]
pub struct NodeIdError(pub i64);

/// Parses a node list as a command line gives it: "1-6", "1,3,5", "2".
pub fn parse_nodes(s: &str) -> Result<Vec<NodeId>, String> {
    let mut out = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let num = |t: &str| -> Result<NodeId, String> {
            let v: i64 = t
                .trim()
                .parse()
                .map_err(|_| format!("{t:?}: not a node id"))?;
            NodeId::try_from(v).map_err(|e| e.to_string())
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b)?);
                if a > b {
                    return Err(format!("{part:?}: empty range"));
                }
                out.extend((a.get()..=b.get()).map(NodeId));
            }
            None => out.push(num(part)?),
        }
    }
    out.sort();
    out.dedup();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_ids_and_lists() {
        assert!(NodeId::new(0).is_err());
        assert_eq!(
            NodeId::new(128).unwrap_err().to_string(),
            "node id 128 out of range: CANopen node ids are 1..=127"
        );
        let ids: Vec<u8> = parse_nodes("1-3,6")
            .unwrap()
            .iter()
            .map(|n| n.get())
            .collect();
        assert_eq!(ids, [1, 2, 3, 6]);
        assert!(parse_nodes("0-3").unwrap_err().contains("out of range"));
        assert!(parse_nodes("4-2").is_err());
        assert_eq!(parse_nodes("").unwrap(), vec![]);
    }
}
