//! An in-process CAN bus: every frame one endpoint sends reaches every other endpoint, in order, as on
//! a real bus where a controller does not receive its own frames. For unit tests of the CANopen master
//! and the emulated drives without a pty; a test can inject error frames and put an endpoint bus-off.

use super::{BusError, BusState, CanBus, CanError, CanEvent, CanFilter, CanFrame, passes};
use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// Frames an endpoint holds before the oldest is dropped (and an overrun reported), so that an
/// endpoint nobody reads cannot grow without bound.
pub const QUEUE: usize = 4096;

#[derive(Default)]
struct Endpoint {
    queue: VecDeque<CanEvent>,
    overrun: bool,
    state: Option<BusState>,
}

#[derive(Default)]
struct Hub {
    endpoints: Vec<Endpoint>,
}

/// The bus itself; [`MemoryBus::endpoint`] attaches a node.
#[derive(Clone, Default)]
pub struct MemoryBus {
    hub: Arc<(Mutex<Hub>, Condvar)>,
}

/// One node's attachment to a [`MemoryBus`].
pub struct MemoryEndpoint {
    hub: Arc<(Mutex<Hub>, Condvar)>,
    index: usize,
    name: String,
    filters: Vec<CanFilter>,
}

impl MemoryBus {
    pub fn new() -> Self {
        Self::default()
    }

    /// A new node on the bus.
    pub fn endpoint(&self) -> MemoryEndpoint {
        let mut hub = self.hub.0.lock().unwrap_or_else(|e| e.into_inner());
        hub.endpoints.push(Endpoint::default());
        let index = hub.endpoints.len() - 1;
        MemoryEndpoint {
            hub: self.hub.clone(),
            index,
            name: format!("memory:{index}"),
            filters: Vec::new(),
        }
    }
}

impl MemoryEndpoint {
    /// Puts this endpoint's controller into `state` and reports the change to it as an error frame
    /// would; a bus-off endpoint can neither send nor receive.
    pub fn set_state(&self, state: BusState) {
        let (lock, cv) = &*self.hub;
        let mut hub = lock.lock().unwrap_or_else(|e| e.into_inner());
        let ep = &mut hub.endpoints[self.index];
        ep.state = (state != BusState::ErrorActive).then_some(state);
        ep.queue.push_back(CanEvent::Error(BusError::State(state)));
        cv.notify_all();
    }
}

impl CanBus for MemoryEndpoint {
    fn name(&self) -> &str {
        &self.name
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        let (lock, cv) = &*self.hub;
        let mut hub = lock.lock().unwrap_or_else(|e| e.into_inner());
        if hub.endpoints[self.index].state == Some(BusState::BusOff) {
            return Err(CanError::BusOff {
                bus: self.name.clone(),
            });
        }
        for (i, ep) in hub.endpoints.iter_mut().enumerate() {
            if i == self.index || ep.state == Some(BusState::BusOff) {
                continue;
            }
            if ep.queue.len() >= QUEUE {
                ep.queue.pop_front();
                ep.overrun = true;
            }
            ep.queue.push_back(CanEvent::Frame {
                frame: *frame,
                timestamp: None,
            });
        }
        cv.notify_all();
        Ok(())
    }

    fn receive(&mut self, timeout: Duration) -> Result<Option<CanEvent>, CanError> {
        let deadline = Instant::now() + timeout;
        let (lock, cv) = &*self.hub;
        let mut hub = lock.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            let ep = &mut hub.endpoints[self.index];
            if std::mem::take(&mut ep.overrun) {
                return Ok(Some(CanEvent::Error(BusError::Overrun)));
            }
            while let Some(event) = ep.queue.pop_front() {
                match event {
                    CanEvent::Frame { frame, .. } if !passes(&self.filters, frame.id()) => {}
                    _ => return Ok(Some(event)),
                }
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            hub = cv
                .wait_timeout(hub, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    fn set_filters(&mut self, filters: &[CanFilter]) -> Result<(), CanError> {
        self.filters = filters.to_vec();
        Ok(())
    }

    fn state(&mut self) -> Result<BusState, CanError> {
        let hub = self.hub.0.lock().unwrap_or_else(|e| e.into_inner());
        Ok(hub.endpoints[self.index]
            .state
            .unwrap_or(BusState::ErrorActive))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::CanId;

    fn frame(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::new(CanId::Standard(id), data).unwrap()
    }

    fn next_frame(ep: &mut MemoryEndpoint) -> Option<CanFrame> {
        match ep.receive(Duration::ZERO).unwrap() {
            Some(CanEvent::Frame { frame, .. }) => Some(frame),
            _ => None,
        }
    }

    #[test]
    fn frames_reach_every_other_node_in_order_and_not_the_sender() {
        let bus = MemoryBus::new();
        let mut a = bus.endpoint();
        let mut b = bus.endpoint();
        let mut c = bus.endpoint();
        a.send(&frame(0x100, &[1])).unwrap();
        a.send(&frame(0x101, &[2])).unwrap();
        assert_eq!(next_frame(&mut b), Some(frame(0x100, &[1])));
        assert_eq!(next_frame(&mut b), Some(frame(0x101, &[2])));
        assert_eq!(next_frame(&mut c), Some(frame(0x100, &[1])));
        assert_eq!(next_frame(&mut a), None);
    }

    #[test]
    fn filters_drop_what_they_do_not_match() {
        let bus = MemoryBus::new();
        let mut a = bus.endpoint();
        let mut b = bus.endpoint();
        b.set_filters(&[CanFilter::exact(CanId::Standard(0x181))])
            .unwrap();
        a.send(&frame(0x182, &[])).unwrap();
        a.send(&frame(0x181, &[7])).unwrap();
        assert_eq!(next_frame(&mut b), Some(frame(0x181, &[7])));
        assert_eq!(next_frame(&mut b), None);
    }

    #[test]
    fn a_bus_off_node_cannot_send_and_is_told() {
        let bus = MemoryBus::new();
        let mut a = bus.endpoint();
        a.set_state(BusState::BusOff);
        assert_eq!(
            a.receive(Duration::ZERO).unwrap(),
            Some(CanEvent::Error(BusError::State(BusState::BusOff)))
        );
        assert_eq!(a.state().unwrap(), BusState::BusOff);
        assert!(matches!(
            a.send(&frame(1, &[])),
            Err(CanError::BusOff { .. })
        ));
    }

    #[test]
    fn an_unread_node_overruns_instead_of_growing() {
        let bus = MemoryBus::new();
        let mut a = bus.endpoint();
        let mut b = bus.endpoint();
        for i in 0..QUEUE + 3 {
            a.send(&frame((i % 0x700) as u16, &[])).unwrap();
        }
        assert_eq!(
            b.receive(Duration::ZERO).unwrap(),
            Some(CanEvent::Error(BusError::Overrun))
        );
        assert_eq!(next_frame(&mut b), Some(frame(3, &[])));
    }
}
