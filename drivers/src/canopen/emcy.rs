//! Emergency messages (CiA 301 §7.2.7): COB-ID 0x080 + node id, 8 bytes: the emergency error code
//! (little-endian u16), the error register (object 0x1001), five manufacturer-specific bytes. An
//! error code of 0x0000 says the error is reset. Codes are named from CiA 301 Table 21 and the drive
//! profile's CiA 402-2 (IEC 61800-7-201 Annex: 0x8611 following error and friends).

use super::NodeId;
use crate::can::{CanFrame, CanId};

/// COB-ID base of EMCY.
pub const EMCY_BASE: u16 = 0x080;

/// One emergency.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Emergency {
    pub code: u16,
    pub register: u8,
    pub vendor: [u8; 5],
}

impl Emergency {
    pub fn frame(&self, node: NodeId) -> CanFrame {
        let mut d = [0u8; 8];
        d[..2].copy_from_slice(&self.code.to_le_bytes());
        d[2] = self.register;
        d[3..].copy_from_slice(&self.vendor);
        CanFrame::new(CanId::Standard(EMCY_BASE + u16::from(node.get())), &d).expect("8 bytes")
    }

    /// An EMCY payload; anything but 8 bytes is refused.
    pub fn decode(data: &[u8]) -> Result<Self, String> {
        let d: [u8; 8] = data
            .try_into()
            .map_err(|_| format!("EMCY of {} bytes: 8 expected", data.len()))?;
        Ok(Self {
            code: u16::from_le_bytes([d[0], d[1]]),
            register: d[2],
            vendor: [d[3], d[4], d[5], d[6], d[7]],
        })
    }

    /// The code's meaning, by its most specific known prefix.
    pub fn description(&self) -> &'static str {
        describe(self.code)
    }
}

/// CiA 301 Table 21 (classes) and CiA 402-2's drive codes.
pub fn describe(code: u16) -> &'static str {
    match code {
        0x0000 => "error reset or no error",
        0x8611 => "following error",
        0x8612 => "reference limit",
        0x8110 => "CAN overrun (objects lost)",
        0x8120 => "CAN in error passive mode",
        0x8130 => "life guard error or heartbeat error",
        0x8140 => "recovered from bus off",
        0x8150 => "CAN-ID collision",
        0x8210 => "PDO not processed due to length error",
        0x8220 => "PDO length exceeded",
        0x8240 => "unexpected SYNC data length",
        0x8250 => "RPDO timeout",
        0x2310 => "continuous over-current",
        0x3210 => "DC link over-voltage",
        0x3220 => "DC link under-voltage",
        0x4310 => "excess temperature drive",
        0x5530 => "EEPROM error",
        0x7121 => "motor blocked",
        0x7305 => "incremental sensor 1 fault",
        _ => match code >> 8 {
            0x10 => "generic error",
            0x20..=0x2F => "current",
            0x30..=0x3F => "voltage",
            0x40..=0x4F => "temperature",
            0x50 => "device hardware",
            0x60..=0x6F => "device software",
            0x70 => "additional modules",
            0x80..=0x8F => "monitoring",
            0x90 => "external error",
            0xF0 => "additional functions",
            0xFF => "device specific",
            _ => "unknown error code",
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn emergencies_round_trip_and_are_named() {
        let n = NodeId::new(4).unwrap();
        let e = Emergency {
            code: 0x8611,
            register: 0x21,
            vendor: [1, 2, 3, 4, 5],
        };
        let f = e.frame(n);
        assert_eq!(f.id(), CanId::Standard(0x84));
        assert_eq!(f.data(), [0x11, 0x86, 0x21, 1, 2, 3, 4, 5]);
        assert_eq!(Emergency::decode(f.data()), Ok(e));
        assert_eq!(e.description(), "following error");
        assert_eq!(describe(0x3211), "voltage");
        assert!(Emergency::decode(&[0; 3]).is_err());
    }
}
