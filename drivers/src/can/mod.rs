//! The CAN bus: classic CAN 2.0 frames, the [`CanBus`] trait every adapter implements, and the adapters.
//!
//! The CANopen master ([`crate::canopen`]) is written against [`CanBus`] alone, so that the same master
//! runs on a SocketCAN interface ([`socketcan`]), a serial-line adapter speaking Lawicel's slcan
//! protocol ([`slcan_port`], its codec in [`slcan`]), and the in-process bus of the unit tests
//! ([`memory`]). Frames are CAN 2.0A (11-bit) and 2.0B (29-bit) data and remote frames of at most 8 bytes
//! (ISO 11898-1:2015 §10.4); CAN FD is not used by CiA 301 drives.

pub mod memory;
pub mod slcan;
pub mod slcan_port;
pub mod socketcan;

use std::fmt;
use std::time::Duration;

/// A CAN identifier: 11 bits (base format) or 29 bits (extended format), ISO 11898-1 §10.4.2.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CanId {
    Standard(u16),
    Extended(u32),
}

/// Largest base-format identifier.
pub const MAX_STANDARD_ID: u16 = 0x7FF;
/// Largest extended-format identifier.
pub const MAX_EXTENDED_ID: u32 = 0x1FFF_FFFF;

impl CanId {
    /// An 11-bit identifier, refused above 0x7FF.
    pub fn standard(raw: u16) -> Result<Self, CanError> {
        if raw > MAX_STANDARD_ID {
            return Err(CanError::InvalidId { raw: raw.into() });
        }
        Ok(CanId::Standard(raw))
    }

    /// A 29-bit identifier, refused above 0x1FFFFFFF.
    pub fn extended(raw: u32) -> Result<Self, CanError> {
        if raw > MAX_EXTENDED_ID {
            return Err(CanError::InvalidId { raw });
        }
        Ok(CanId::Extended(raw))
    }

    /// The identifier's bits.
    pub fn raw(&self) -> u32 {
        match *self {
            CanId::Standard(id) => id.into(),
            CanId::Extended(id) => id,
        }
    }

    pub fn is_extended(&self) -> bool {
        matches!(self, CanId::Extended(_))
    }
}

impl fmt::Display for CanId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CanId::Standard(id) => write!(f, "0x{id:03X}"),
            CanId::Extended(id) => write!(f, "0x{id:08X}x"),
        }
    }
}

/// One classic CAN frame: a data frame of 0..=8 bytes, or a remote frame asking for `len` bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CanFrame {
    id: CanId,
    remote: bool,
    len: u8,
    data: [u8; 8],
}

impl CanFrame {
    /// A data frame; more than 8 bytes is refused.
    pub fn new(id: CanId, data: &[u8]) -> Result<Self, CanError> {
        if data.len() > 8 {
            return Err(CanError::DataTooLong { len: data.len() });
        }
        let mut bytes = [0; 8];
        bytes[..data.len()].copy_from_slice(data);
        Ok(Self {
            id,
            remote: false,
            len: data.len() as u8,
            data: bytes,
        })
    }

    /// A remote (RTR) frame with data length code `len`, 0..=8.
    pub fn remote(id: CanId, len: u8) -> Result<Self, CanError> {
        if len > 8 {
            return Err(CanError::DataTooLong { len: len.into() });
        }
        Ok(Self {
            id,
            remote: true,
            len,
            data: [0; 8],
        })
    }

    pub fn id(&self) -> CanId {
        self.id
    }

    pub fn is_remote(&self) -> bool {
        self.remote
    }

    /// The data length code.
    pub fn len(&self) -> usize {
        self.len.into()
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The payload (empty for a remote frame).
    pub fn data(&self) -> &[u8] {
        if self.remote {
            &[]
        } else {
            &self.data[..self.len()]
        }
    }

    /// Bits on the wire, stuff bits estimated at their worst case (ISO 11898-1 §10.5: one stuff bit
    /// per four bits of the stuffed region): what a bus-load figure counts.
    pub fn wire_bits(&self) -> u32 {
        let payload = if self.remote {
            0
        } else {
            8 * u32::from(self.len)
        };
        // SOF, arbitration, control, data, CRC: the stuffed region.
        let stuffed = if self.id.is_extended() { 54 } else { 34 } + payload;
        // CRC delimiter, ACK slot and delimiter, EOF, intermission.
        let fixed = 1 + 2 + 7 + 3;
        stuffed + (stuffed - 1) / 4 + fixed
    }
}

impl fmt::Display for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} [{}]", self.id, self.len)?;
        if self.remote {
            return write!(f, " remote");
        }
        for b in self.data() {
            write!(f, " {b:02X}")?;
        }
        Ok(())
    }
}

/// An acceptance filter: a frame passes when `frame.id & mask == id & mask` and its format matches.
/// The semantics of SocketCAN's `can_filter` (linux/can.h), applied in software where the adapter has
/// no such filter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CanFilter {
    pub id: u32,
    pub mask: u32,
    pub extended: bool,
}

impl CanFilter {
    /// Exactly one identifier.
    pub fn exact(id: CanId) -> Self {
        Self {
            id: id.raw(),
            mask: if id.is_extended() {
                MAX_EXTENDED_ID
            } else {
                MAX_STANDARD_ID.into()
            },
            extended: id.is_extended(),
        }
    }

    pub fn matches(&self, id: CanId) -> bool {
        id.is_extended() == self.extended && id.raw() & self.mask == self.id & self.mask
    }
}

/// Whether `id` passes `filters` (no filters: every frame passes).
pub fn passes(filters: &[CanFilter], id: CanId) -> bool {
    filters.is_empty() || filters.iter().any(|f| f.matches(id))
}

/// The controller's fault-confinement state, ISO 11898-1 §12.1.4: error-active below 96 counted
/// errors (warning from 96), error-passive from 128, bus-off from 256 transmit errors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum BusState {
    ErrorActive,
    ErrorWarning,
    ErrorPassive,
    BusOff,
}

/// What an error frame or an adapter's status reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BusError {
    /// The controller's receive buffer overflowed: frames were lost.
    Overrun,
    /// The transmit buffer overflowed: a frame was not sent.
    TxOverflow,
    /// Lost arbitration (not an error of the bus; reported by some adapters).
    ArbitrationLost,
    /// A protocol violation on the bus (bit, stuff, form, CRC or ACK error).
    Protocol,
    /// No node acknowledged a transmitted frame.
    NoAck,
    /// The fault-confinement state changed.
    State(BusState),
    /// The adapter refused a command (slcan's BEL).
    Refused,
}

impl fmt::Display for BusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BusError::Overrun => write!(f, "receive overrun: frames lost"),
            BusError::TxOverflow => write!(f, "transmit buffer full: a frame was not sent"),
            BusError::ArbitrationLost => write!(f, "arbitration lost"),
            BusError::Protocol => write!(f, "protocol error on the bus"),
            BusError::NoAck => write!(f, "no acknowledgement"),
            BusError::State(s) => write!(f, "bus state {s:?}"),
            BusError::Refused => write!(f, "the adapter refused a command"),
        }
    }
}

/// What a receive returns: a frame (with the adapter's timestamp where it gives one) or an error frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CanEvent {
    Frame {
        frame: CanFrame,
        /// The adapter's receive time; slcan's wraps every 60 s.
        timestamp: Option<Duration>,
    },
    Error(BusError),
}

/// Errors of a bus.
#[derive(Debug, thiserror::Error)]
pub enum CanError {
    #[error("CAN identifier 0x{raw:X} out of range")]
    InvalidId { raw: u32 },
    #[error("CAN frame of {len} bytes: at most 8")]
    DataTooLong { len: usize },
    #[error("{bus}: {what}: {source}")]
    Io {
        bus: String,
        what: &'static str,
        source: std::io::Error,
    },
    #[error("{bus}: {0}", .message)]
    Adapter { bus: String, message: String },
    #[error("{bus}: bus-off: the controller no longer takes part in bus traffic")]
    BusOff { bus: String },
    #[error("{bus}: the bus is closed")]
    Closed { bus: String },
    #[error("{bus}: {reason}")]
    Unavailable { bus: String, reason: String },
}

/// A CAN interface. Receive and send are blocking with a bound; filters apply to what `receive`
/// returns; error frames come through `receive` as [`CanEvent::Error`].
pub trait CanBus: Send {
    /// The interface's name, for messages ("slcan:/dev/pts/3", "socketcan:can0", "memory:0").
    fn name(&self) -> &str;
    /// Queues one frame for transmission.
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError>;
    /// The next frame or error that passes the filters, waiting at most `timeout`; `None` on timeout.
    fn receive(&mut self, timeout: Duration) -> Result<Option<CanEvent>, CanError>;
    /// Replaces the acceptance filters (empty: accept everything).
    fn set_filters(&mut self, filters: &[CanFilter]) -> Result<(), CanError>;
    /// The controller's fault-confinement state, as the adapter reports it.
    fn state(&mut self) -> Result<BusState, CanError>;
}

impl<T: CanBus + ?Sized> CanBus for Box<T> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        (**self).send(frame)
    }
    fn receive(&mut self, timeout: Duration) -> Result<Option<CanEvent>, CanError> {
        (**self).receive(timeout)
    }
    fn set_filters(&mut self, filters: &[CanFilter]) -> Result<(), CanError> {
        (**self).set_filters(filters)
    }
    fn state(&mut self) -> Result<BusState, CanError> {
        (**self).state()
    }
}

/// Where a bus is, as a configuration or command line names it: `slcan:PATH[@BITRATE]` (a serial
/// adapter; 1 Mbit/s by default) or `socketcan:IFNAME`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BusSpec {
    Slcan {
        path: std::path::PathBuf,
        bitrate: slcan::Bitrate,
    },
    SocketCan {
        ifname: String,
    },
}

impl std::str::FromStr for BusSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        if let Some(rest) = s.strip_prefix("slcan:") {
            let (path, bps) = match rest.rsplit_once('@') {
                Some((p, b)) => (
                    p,
                    b.parse::<u32>()
                        .map_err(|_| format!("{s:?}: bit rate {b:?} is not a number"))?,
                ),
                None => (rest, 1_000_000),
            };
            if path.is_empty() {
                return Err(format!("{s:?}: no serial device after slcan:"));
            }
            let bitrate = slcan::Bitrate::from_bps(bps).ok_or_else(|| {
                format!("{s:?}: slcan has no bit rate {bps} (10k, 20k, 50k, 100k, 125k, 250k, 500k, 800k, 1M)")
            })?;
            Ok(BusSpec::Slcan {
                path: path.into(),
                bitrate,
            })
        } else if let Some(ifname) = s.strip_prefix("socketcan:") {
            if ifname.is_empty() {
                return Err(format!("{s:?}: no interface after socketcan:"));
            }
            Ok(BusSpec::SocketCan {
                ifname: ifname.into(),
            })
        } else {
            Err(format!(
                "{s:?}: expected slcan:PATH[@BITRATE] or socketcan:IFNAME"
            ))
        }
    }
}

impl BusSpec {
    /// The bus's bit rate, for bus-load figures (SocketCAN's is set with `ip link`: 1 Mbit/s assumed).
    pub fn bitrate(&self) -> u32 {
        match self {
            BusSpec::Slcan { bitrate, .. } => bitrate.bps(),
            BusSpec::SocketCan { .. } => 1_000_000,
        }
    }

    /// Opens the bus.
    pub fn open(&self) -> Result<Box<dyn CanBus>, CanError> {
        Ok(match self {
            BusSpec::Slcan { path, bitrate } => Box::new(slcan_port::SlcanBus::open(
                path,
                slcan_port::SlcanConfig {
                    bitrate: *bitrate,
                    ..slcan_port::SlcanConfig::default()
                },
            )?),
            BusSpec::SocketCan { ifname } => Box::new(socketcan::SocketCanBus::open(ifname)?),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bus_specs_parse_or_say_why_not() {
        assert_eq!(
            "slcan:/dev/ttyACM0@500000".parse::<BusSpec>(),
            Ok(BusSpec::Slcan {
                path: "/dev/ttyACM0".into(),
                bitrate: slcan::Bitrate::K500
            })
        );
        assert_eq!(
            "socketcan:can0".parse::<BusSpec>(),
            Ok(BusSpec::SocketCan {
                ifname: "can0".into()
            })
        );
        assert!(
            "slcan:/dev/x@300000"
                .parse::<BusSpec>()
                .unwrap_err()
                .contains("no bit rate 300000")
        );
        assert!(
            "can0"
                .parse::<BusSpec>()
                .unwrap_err()
                .contains("expected slcan:")
        );
        let err = BusSpec::SocketCan {
            ifname: "nocan7".into(),
        }
        .open()
        .err()
        .unwrap();
        assert!(
            err.to_string()
                .starts_with("socketcan:nocan7: cannot open CAN interface nocan7"),
            "{err}"
        );
    }

    #[test]
    fn identifiers_out_of_range_are_refused() {
        assert!(CanId::standard(0x7FF).is_ok());
        assert!(matches!(
            CanId::standard(0x800),
            Err(CanError::InvalidId { raw: 0x800 })
        ));
        assert!(CanId::extended(0x1FFF_FFFF).is_ok());
        assert!(CanId::extended(0x2000_0000).is_err());
        assert!(matches!(
            CanFrame::new(CanId::Standard(1), &[0; 9]),
            Err(CanError::DataTooLong { len: 9 })
        ));
    }

    #[test]
    fn filters_match_by_mask_and_format() {
        let f = CanFilter {
            id: 0x580,
            mask: 0x780,
            extended: false,
        };
        assert!(f.matches(CanId::Standard(0x581)));
        assert!(f.matches(CanId::Standard(0x5FF)));
        assert!(!f.matches(CanId::Standard(0x601)));
        assert!(!f.matches(CanId::Extended(0x581)));
        assert!(passes(&[], CanId::Standard(0x123)));
        assert!(!passes(
            &[CanFilter::exact(CanId::Standard(0x80))],
            CanId::Standard(0x81)
        ));
    }

    #[test]
    fn wire_bits_of_a_full_standard_frame() {
        // 34 + 64 = 98 stuffed bits, 24 worst-case stuff bits, 13 fixed: 135 bits.
        let f = CanFrame::new(CanId::Standard(0x181), &[0; 8]).unwrap();
        assert_eq!(f.wire_bits(), 135);
        let sync = CanFrame::new(CanId::Standard(0x80), &[]).unwrap();
        assert_eq!(sync.wire_bits(), 34 + 8 + 13);
    }
}
