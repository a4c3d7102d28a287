//! The heartbeat consumer (CiA 301 §7.2.8.3.2.2): a node whose heartbeat does not come within its
//! consumer time is lost, and a silent drive is a fault of the arm. Time comes from an injected
//! [`Clock`] so that the decision is reproducible in tests.

use super::NodeId;
use super::nmt::NmtState;
use crate::clock::Clock;
use std::collections::BTreeMap;
use std::sync::Arc;

/// The last heartbeat of each watched node.
pub struct HeartbeatMonitor {
    clock: Arc<dyn Clock>,
    /// Consumer time, seconds: CiA 301 advises it above the producer time (here 2 periods + margin).
    timeout: f64,
    /// When each node was last heard (or watched from), and the state it reported.
    nodes: BTreeMap<NodeId, (f64, Option<NmtState>)>,
}

impl HeartbeatMonitor {
    pub fn new(clock: Arc<dyn Clock>, timeout_s: f64) -> Self {
        Self {
            clock,
            timeout: timeout_s,
            nodes: BTreeMap::new(),
        }
    }

    /// Starts watching `node`, counting from now.
    pub fn watch(&mut self, node: NodeId) {
        let now = self.clock.now();
        self.nodes.insert(node, (now, None));
    }

    /// A heartbeat (or boot-up) from `node`.
    pub fn seen(&mut self, node: NodeId, state: NmtState) {
        let now = self.clock.now();
        if let Some(slot) = self.nodes.get_mut(&node) {
            *slot = (now, Some(state));
        }
    }

    /// The latest reported state of `node`.
    pub fn state(&self, node: NodeId) -> Option<NmtState> {
        self.nodes.get(&node).and_then(|(_, s)| *s)
    }

    /// Watched nodes whose last heartbeat is older than the consumer time.
    pub fn lost(&self) -> Vec<NodeId> {
        let now = self.clock.now();
        self.nodes
            .iter()
            .filter(|(_, (t, _))| now - t > self.timeout)
            .map(|(n, _)| *n)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::SimClock;

    #[test]
    fn a_silent_node_is_lost_after_the_consumer_time() {
        let clock = SimClock::new();
        let mut m = HeartbeatMonitor::new(Arc::new(clock.clone()), 0.25);
        let (a, b) = (NodeId::new(1).unwrap(), NodeId::new(2).unwrap());
        m.watch(a);
        m.watch(b);
        assert_eq!(m.state(a), None);
        assert!(
            m.lost().is_empty(),
            "the consumer time counts from the watch"
        );
        for _ in 0..5 {
            clock.advance(0.1);
            m.seen(a, NmtState::Operational);
        }
        assert_eq!(m.lost(), vec![b]);
        assert_eq!(m.state(a), Some(NmtState::Operational));
        clock.advance(0.2);
        assert_eq!(m.lost(), vec![b]);
        clock.advance(0.1);
        assert_eq!(m.lost(), vec![a, b]);
    }
}
