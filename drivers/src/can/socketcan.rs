//! SocketCAN (Linux's CAN_RAW sockets, `Documentation/networking/can.rst`) through the `socketcan`
//! crate: a native interface (`can0`), a USB adapter with a kernel driver, or a virtual `vcan`.
//!
//! Error frames are asked for with `CAN_RAW_ERR_FILTER` and decoded from their class bits and the
//! controller byte (`linux/can/error.h`); filters are SocketCAN's own `CAN_RAW_FILTER`. The bus state
//! is tracked from the controller's error frames, since a raw socket has no query for it (the netlink
//! query needs privileges this driver does not ask for).

use super::{BusError, BusState, CanBus, CanError, CanEvent, CanFilter, CanFrame, CanId};
use socketcan::{EmbeddedFrame, ExtendedId, Id, Socket, SocketOptions, StandardId};
use std::io::ErrorKind;
use std::time::Duration;

// Error classes of the error frame's identifier, linux/can/error.h.
const CAN_ERR_LOSTARB: u32 = 0x0002;
const CAN_ERR_CRTL: u32 = 0x0004;
const CAN_ERR_ACK: u32 = 0x0020;
const CAN_ERR_BUSOFF: u32 = 0x0040;
const CAN_ERR_RESTARTED: u32 = 0x0100;
// Controller problems, data[1] of a CAN_ERR_CRTL frame.
const CAN_ERR_CRTL_TX_OVERFLOW: u8 = 0x02;
const CAN_ERR_CRTL_WARNING: u8 = 0x04 | 0x08;
const CAN_ERR_CRTL_PASSIVE: u8 = 0x10 | 0x20;
const CAN_ERR_CRTL_ACTIVE: u8 = 0x40;
/// CAN_ERR_MASK: every error class.
const ALL_ERRORS: u32 = 0x1FFF_FFFF;

/// A CAN_RAW socket bound to one interface.
pub struct SocketCanBus {
    socket: socketcan::CanSocket,
    name: String,
    state: BusState,
}

impl SocketCanBus {
    /// Opens interface `ifname` (e.g. `can0`) with every error class reported.
    pub fn open(ifname: &str) -> Result<Self, CanError> {
        let name = format!("socketcan:{ifname}");
        let socket = socketcan::CanSocket::open(ifname).map_err(|e| CanError::Unavailable {
            bus: name.clone(),
            reason: format!("cannot open CAN interface {ifname}: {e}"),
        })?;
        socket
            .set_error_filter(ALL_ERRORS)
            .map_err(|source| CanError::Io {
                bus: name.clone(),
                what: "CAN_RAW_ERR_FILTER",
                source,
            })?;
        Ok(Self {
            socket,
            name,
            state: BusState::ErrorActive,
        })
    }

    fn io(&self, what: &'static str, source: std::io::Error) -> CanError {
        CanError::Io {
            bus: self.name.clone(),
            what,
            source,
        }
    }
}

fn to_socketcan(frame: &CanFrame) -> Option<socketcan::CanFrame> {
    let id: Id = match frame.id() {
        CanId::Standard(raw) => StandardId::new(raw)?.into(),
        CanId::Extended(raw) => ExtendedId::new(raw)?.into(),
    };
    if frame.is_remote() {
        socketcan::CanFrame::new_remote(id, frame.len())
    } else {
        socketcan::CanFrame::new(id, frame.data())
    }
}

fn from_id(id: Id) -> CanId {
    match id {
        Id::Standard(s) => CanId::Standard(s.as_raw()),
        Id::Extended(e) => CanId::Extended(e.as_raw()),
    }
}

/// The one [`BusError`] an error frame is reported as: its gravest class first.
pub fn decode_error(class: u32, data: &[u8]) -> BusError {
    let ctrl = data.get(1).copied().unwrap_or(0);
    if class & CAN_ERR_BUSOFF != 0 {
        BusError::State(BusState::BusOff)
    } else if class & CAN_ERR_RESTARTED != 0 {
        BusError::State(BusState::ErrorActive)
    } else if class & CAN_ERR_CRTL != 0 {
        if ctrl & CAN_ERR_CRTL_PASSIVE != 0 {
            BusError::State(BusState::ErrorPassive)
        } else if ctrl & CAN_ERR_CRTL_WARNING != 0 {
            BusError::State(BusState::ErrorWarning)
        } else if ctrl & CAN_ERR_CRTL_ACTIVE != 0 {
            BusError::State(BusState::ErrorActive)
        } else if ctrl & CAN_ERR_CRTL_TX_OVERFLOW != 0 {
            BusError::TxOverflow
        } else {
            // CAN_ERR_CRTL_RX_OVERFLOW, or a controller problem without detail.
            BusError::Overrun
        }
    } else if class & CAN_ERR_ACK != 0 {
        BusError::NoAck
    } else if class & CAN_ERR_LOSTARB != 0 {
        BusError::ArbitrationLost
    } else {
        // CAN_ERR_PROT, CAN_ERR_BUSERROR, a transceiver problem.
        BusError::Protocol
    }
}

impl CanBus for SocketCanBus {
    fn name(&self) -> &str {
        &self.name
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        if self.state == BusState::BusOff {
            return Err(CanError::BusOff {
                bus: self.name.clone(),
            });
        }
        let raw = to_socketcan(frame).ok_or(CanError::InvalidId {
            raw: frame.id().raw(),
        })?;
        self.socket
            .write_frame(&raw)
            .map_err(|e| self.io("write", e))
    }

    fn receive(&mut self, timeout: Duration) -> Result<Option<CanEvent>, CanError> {
        let raw = match self.socket.read_frame_timeout(timeout) {
            Ok(raw) => raw,
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => {
                return Ok(None);
            }
            Err(e) => return Err(self.io("read", e)),
        };
        let event = match raw {
            socketcan::CanFrame::Error(err) => {
                let e = decode_error(err.error_bits(), err.data());
                if let BusError::State(s) = e {
                    self.state = s;
                }
                CanEvent::Error(e)
            }
            socketcan::CanFrame::Remote(r) => CanEvent::Frame {
                frame: CanFrame::remote(from_id(r.id()), r.dlc() as u8)?,
                timestamp: None,
            },
            socketcan::CanFrame::Data(d) => CanEvent::Frame {
                frame: CanFrame::new(from_id(d.id()), d.data())?,
                timestamp: None,
            },
        };
        Ok(Some(event))
    }

    fn set_filters(&mut self, filters: &[CanFilter]) -> Result<(), CanError> {
        // CAN_EFF_FLAG in id and mask selects the format, as linux/can.h's can_filter has it.
        const EFF: u32 = 0x8000_0000;
        let raw: Vec<socketcan::CanFilter> = filters
            .iter()
            .map(|f| {
                let flag = if f.extended { EFF } else { 0 };
                socketcan::CanFilter::new(f.id | flag, f.mask | EFF)
            })
            .collect();
        let result = if raw.is_empty() {
            self.socket.set_filter_accept_all()
        } else {
            self.socket.set_filters(&raw)
        };
        result.map_err(|e| self.io("CAN_RAW_FILTER", e))
    }

    fn state(&mut self) -> Result<BusState, CanError> {
        Ok(self.state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_frames_decode_to_their_gravest_class() {
        assert_eq!(
            decode_error(CAN_ERR_BUSOFF | CAN_ERR_CRTL, &[0, 0x20]),
            BusError::State(BusState::BusOff)
        );
        assert_eq!(
            decode_error(CAN_ERR_CRTL, &[0, 0x10]),
            BusError::State(BusState::ErrorPassive)
        );
        assert_eq!(
            decode_error(CAN_ERR_CRTL, &[0, 0x08]),
            BusError::State(BusState::ErrorWarning)
        );
        assert_eq!(decode_error(CAN_ERR_CRTL, &[0, 0x01]), BusError::Overrun);
        assert_eq!(decode_error(CAN_ERR_ACK, &[]), BusError::NoAck);
        assert_eq!(decode_error(0x0008, &[]), BusError::Protocol);
    }

    #[test]
    fn frames_convert_both_ways() {
        let f = CanFrame::new(CanId::Extended(0x1234567), &[1, 2, 3]).unwrap();
        let raw = to_socketcan(&f).unwrap();
        assert_eq!(from_id(raw.id()), f.id());
        assert_eq!(raw.data(), f.data());
    }

    /// Needs a CAN interface: `ip link add dev vcan0 type vcan && ip link set up vcan0` (module
    /// vcan). Where there is none, the test says so and passes without a bus.
    #[test]
    fn vcan0_round_trip_or_skip() {
        let (Ok(mut a), Ok(mut b)) = (SocketCanBus::open("vcan0"), SocketCanBus::open("vcan0"))
        else {
            eprintln!(
                "skipped: no CAN interface vcan0 on this machine (no CAN sockets here; \
                 `modprobe vcan; ip link add dev vcan0 type vcan; ip link set up vcan0`)"
            );
            return;
        };
        let f = CanFrame::new(CanId::Standard(0x601), &[0x40, 0x00, 0x10, 0]).unwrap();
        a.send(&f).unwrap();
        match b.receive(Duration::from_secs(1)).unwrap() {
            Some(CanEvent::Frame { frame, .. }) => assert_eq!(frame, f),
            other => panic!("{other:?}"),
        }
    }
}
