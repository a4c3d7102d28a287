//! Network management (CiA 301 §7.2.8): the NMT node-control command (COB-ID 0x000, two bytes:
//! command specifier and node id, 0 for all nodes) and the NMT error-control message (COB-ID
//! 0x700 + node id, one byte: the node's state; 0 is the boot-up message), §7.2.8.3.

use super::NodeId;
use crate::can::{CanFrame, CanId};

/// COB-ID of the NMT command.
pub const NMT_COB: u16 = 0x000;
/// COB-ID base of heartbeats and boot-up messages.
pub const HEARTBEAT_BASE: u16 = 0x700;

/// The node-control commands, §7.2.8.3.1.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NmtCommand {
    Start = 0x01,
    Stop = 0x02,
    EnterPreOperational = 0x80,
    ResetNode = 0x81,
    ResetCommunication = 0x82,
}

impl NmtCommand {
    pub fn from_code(cs: u8) -> Option<Self> {
        Some(match cs {
            0x01 => NmtCommand::Start,
            0x02 => NmtCommand::Stop,
            0x80 => NmtCommand::EnterPreOperational,
            0x81 => NmtCommand::ResetNode,
            0x82 => NmtCommand::ResetCommunication,
            _ => return None,
        })
    }

    /// The command frame, to one node or (`None`) to all.
    pub fn frame(self, node: Option<NodeId>) -> CanFrame {
        CanFrame::new(
            CanId::Standard(NMT_COB),
            &[self as u8, node.map_or(0, NodeId::get)],
        )
        .expect("two bytes")
    }

    /// The command of an NMT frame and its addressee (0: all nodes).
    pub fn decode(data: &[u8]) -> Option<(Self, u8)> {
        match data {
            [cs, node] => Some((Self::from_code(*cs)?, *node)),
            _ => None,
        }
    }

    /// The state a node is in after the command (the resets end, after boot-up, in pre-operational).
    pub fn next_state(self) -> NmtState {
        match self {
            NmtCommand::Start => NmtState::Operational,
            NmtCommand::Stop => NmtState::Stopped,
            _ => NmtState::PreOperational,
        }
    }
}

/// A node's NMT state as its heartbeat reports it, §7.2.8.3.2.1 Table 40.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum NmtState {
    BootUp,
    Stopped,
    Operational,
    PreOperational,
}

impl NmtState {
    pub fn code(self) -> u8 {
        match self {
            NmtState::BootUp => 0x00,
            NmtState::Stopped => 0x04,
            NmtState::Operational => 0x05,
            NmtState::PreOperational => 0x7F,
        }
    }

    /// The state of a heartbeat's byte (bit 7 is the node-guarding toggle and is ignored).
    pub fn from_code(b: u8) -> Option<Self> {
        Some(match b & 0x7F {
            0x00 => NmtState::BootUp,
            0x04 => NmtState::Stopped,
            0x05 => NmtState::Operational,
            0x7F => NmtState::PreOperational,
            _ => return None,
        })
    }

    /// The heartbeat (or, for [`NmtState::BootUp`], boot-up) frame of `node`.
    pub fn heartbeat(self, node: NodeId) -> CanFrame {
        CanFrame::new(
            CanId::Standard(HEARTBEAT_BASE + u16::from(node.get())),
            &[self.code()],
        )
        .expect("one byte")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_and_states_on_the_wire() {
        let n = NodeId::new(5).unwrap();
        let f = NmtCommand::Start.frame(Some(n));
        assert_eq!(f.id(), CanId::Standard(0));
        assert_eq!(f.data(), [0x01, 0x05]);
        assert_eq!(
            NmtCommand::decode(&[0x82, 0]),
            Some((NmtCommand::ResetCommunication, 0))
        );
        assert_eq!(NmtCommand::decode(&[0x03, 0]), None);
        let hb = NmtState::PreOperational.heartbeat(n);
        assert_eq!((hb.id(), hb.data()), (CanId::Standard(0x705), &[0x7F][..]));
        assert_eq!(NmtState::from_code(0x85), Some(NmtState::Operational));
        assert_eq!(NmtState::from_code(0x01), None);
    }
}
