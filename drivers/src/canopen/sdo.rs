//! The SDO protocol's frames (CiA 301 §7.2.4.3): expedited and segmented download and upload, and the
//! abort transfer with its codes (§7.2.4.3.17, Table 22), as one codec for the client of the master
//! and the server of the emulated drives. Block transfer (§7.2.4.3.9 ff.) is not spoken; a server
//! answers it with abort 0x05040001.
//!
//! Every SDO frame is 8 bytes; byte 0 holds the command specifier in bits 7..5 and the flags of the
//! service, bytes 1..2 the index (little-endian) and byte 3 the sub-index of the initiate services.

use std::fmt;

/// COB-ID of client-to-server SDOs: 0x600 + node id (CiA 301 §7.3.5, Table 39).
pub const RX_BASE: u16 = 0x600;
/// COB-ID of server-to-client SDOs: 0x580 + node id.
pub const TX_BASE: u16 = 0x580;

/// The up to 4 data bytes of an expedited transfer, or the size of a segmented one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Initiate {
    /// e = 1: the data is in the frame. With s = 0 the size is not indicated and all 4 bytes count.
    Expedited { data: [u8; 4], len: u8 },
    /// e = 0: segments follow; s = 1 gives the total size.
    Segmented { size: Option<u32> },
}

impl Initiate {
    /// Expedited if `data` is 1..=4 bytes, else segmented with its size (an empty value has no
    /// expedited form: n, the count of unused bytes, is 2 bits wide).
    pub fn for_data(data: &[u8]) -> Self {
        if (1..=4).contains(&data.len()) {
            let mut d = [0; 4];
            d[..data.len()].copy_from_slice(data);
            Initiate::Expedited {
                data: d,
                len: data.len() as u8,
            }
        } else {
            Initiate::Segmented {
                size: Some(data.len() as u32),
            }
        }
    }
}

/// One segment's 0..=7 data bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Segment {
    pub data: [u8; 7],
    pub len: u8,
}

impl Segment {
    pub fn new(bytes: &[u8]) -> Self {
        let len = bytes.len().min(7);
        let mut data = [0; 7];
        data[..len].copy_from_slice(&bytes[..len]);
        Self {
            data,
            len: len as u8,
        }
    }

    pub fn bytes(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }
}

/// Client to server.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoRequest {
    InitiateDownload {
        index: u16,
        sub: u8,
        initiate: Initiate,
    },
    DownloadSegment {
        toggle: bool,
        last: bool,
        segment: Segment,
    },
    InitiateUpload {
        index: u16,
        sub: u8,
    },
    UploadSegment {
        toggle: bool,
    },
    Abort {
        index: u16,
        sub: u8,
        code: AbortCode,
    },
}

/// Server to client.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoResponse {
    InitiateDownload {
        index: u16,
        sub: u8,
    },
    DownloadSegment {
        toggle: bool,
    },
    InitiateUpload {
        index: u16,
        sub: u8,
        initiate: Initiate,
    },
    UploadSegment {
        toggle: bool,
        last: bool,
        segment: Segment,
    },
    Abort {
        index: u16,
        sub: u8,
        code: AbortCode,
    },
}

/// An SDO frame that is not valid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SdoFrameError {
    #[error("SDO frame of {0} bytes: SDOs are 8 bytes")]
    Length(usize),
    #[error("SDO command specifier {0} unknown or not supported (block transfer)")]
    Specifier(u8),
}

/// An SDO abort code, CiA 301 §7.2.4.3.17 Table 22.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct AbortCode(pub u32);

impl AbortCode {
    pub const TOGGLE_BIT: AbortCode = AbortCode(0x0503_0000);
    pub const TIMEOUT: AbortCode = AbortCode(0x0504_0000);
    pub const COMMAND_SPECIFIER: AbortCode = AbortCode(0x0504_0001);
    pub const OUT_OF_MEMORY: AbortCode = AbortCode(0x0504_0005);
    pub const UNSUPPORTED_ACCESS: AbortCode = AbortCode(0x0601_0000);
    pub const WRITE_ONLY: AbortCode = AbortCode(0x0601_0001);
    pub const READ_ONLY: AbortCode = AbortCode(0x0601_0002);
    pub const NO_OBJECT: AbortCode = AbortCode(0x0602_0000);
    pub const NOT_MAPPABLE: AbortCode = AbortCode(0x0604_0041);
    pub const PDO_LENGTH: AbortCode = AbortCode(0x0604_0042);
    pub const PARAMETER_INCOMPATIBLE: AbortCode = AbortCode(0x0604_0043);
    pub const TYPE_LENGTH: AbortCode = AbortCode(0x0607_0010);
    pub const TYPE_LENGTH_HIGH: AbortCode = AbortCode(0x0607_0012);
    pub const TYPE_LENGTH_LOW: AbortCode = AbortCode(0x0607_0013);
    pub const NO_SUB_INDEX: AbortCode = AbortCode(0x0609_0011);
    pub const INVALID_VALUE: AbortCode = AbortCode(0x0609_0030);
    pub const VALUE_TOO_HIGH: AbortCode = AbortCode(0x0609_0031);
    pub const VALUE_TOO_LOW: AbortCode = AbortCode(0x0609_0032);
    pub const GENERAL: AbortCode = AbortCode(0x0800_0000);
    pub const CANNOT_STORE: AbortCode = AbortCode(0x0800_0020);
    pub const DEVICE_STATE: AbortCode = AbortCode(0x0800_0022);

    /// The specification's wording of the code.
    pub fn description(self) -> &'static str {
        match self.0 {
            0x0503_0000 => "toggle bit not alternated",
            0x0504_0000 => "SDO protocol timed out",
            0x0504_0001 => "client/server command specifier not valid or unknown",
            0x0504_0002 => "invalid block size",
            0x0504_0003 => "invalid sequence number",
            0x0504_0004 => "CRC error",
            0x0504_0005 => "out of memory",
            0x0601_0000 => "unsupported access to an object",
            0x0601_0001 => "attempt to read a write only object",
            0x0601_0002 => "attempt to write a read only object",
            0x0602_0000 => "object does not exist in the object dictionary",
            0x0604_0041 => "object cannot be mapped to the PDO",
            0x0604_0042 => {
                "the number and length of the objects to be mapped would exceed the PDO length"
            }
            0x0604_0043 => "general parameter incompatibility",
            0x0604_0047 => "general internal incompatibility in the device",
            0x0606_0000 => "access failed due to a hardware error",
            0x0607_0010 => "data type does not match, length of service parameter does not match",
            0x0607_0012 => "data type does not match, length of service parameter too high",
            0x0607_0013 => "data type does not match, length of service parameter too low",
            0x0609_0011 => "sub-index does not exist",
            0x0609_0030 => "invalid value for parameter",
            0x0609_0031 => "value of parameter written too high",
            0x0609_0032 => "value of parameter written too low",
            0x0609_0036 => "maximum value is less than minimum value",
            0x060A_0023 => "resource not available: SDO connection",
            0x0800_0000 => "general error",
            0x0800_0020 => "data cannot be transferred or stored to the application",
            0x0800_0021 => "data cannot be transferred or stored because of local control",
            0x0800_0022 => {
                "data cannot be transferred or stored because of the present device state"
            }
            0x0800_0023 => "object dictionary dynamic generation failed or no object dictionary",
            0x0800_0024 => "no data available",
            _ => "not a CiA 301 abort code",
        }
    }
}

impl fmt::Display for AbortCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "SDO abort 0x{:08X} ({})", self.0, self.description())
    }
}

fn multiplexer(out: &mut [u8; 8], index: u16, sub: u8) {
    out[1..3].copy_from_slice(&index.to_le_bytes());
    out[3] = sub;
}

fn index_sub(b: &[u8; 8]) -> (u16, u8) {
    (u16::from_le_bytes([b[1], b[2]]), b[3])
}

fn encode_initiate(cs: u8, index: u16, sub: u8, initiate: &Initiate) -> [u8; 8] {
    let mut out = [0u8; 8];
    multiplexer(&mut out, index, sub);
    match *initiate {
        Initiate::Expedited { data, len } => {
            // n: bytes of 4..7 that hold no data; e = 1, s = 1.
            out[0] = cs << 5 | (4 - len.min(4)) << 2 | 0b11;
            out[4..8].copy_from_slice(&data);
        }
        Initiate::Segmented { size: Some(size) } => {
            out[0] = cs << 5 | 0b01;
            out[4..8].copy_from_slice(&size.to_le_bytes());
        }
        Initiate::Segmented { size: None } => out[0] = cs << 5,
    }
    out
}

fn decode_initiate(b: &[u8; 8]) -> Initiate {
    let e = b[0] & 0b10 != 0;
    let s = b[0] & 0b01 != 0;
    let mut data = [0; 4];
    data.copy_from_slice(&b[4..8]);
    match (e, s) {
        (true, true) => Initiate::Expedited {
            data,
            len: 4 - ((b[0] >> 2) & 0b11),
        },
        (true, false) => Initiate::Expedited { data, len: 4 },
        (false, true) => Initiate::Segmented {
            size: Some(u32::from_le_bytes(data)),
        },
        (false, false) => Initiate::Segmented { size: None },
    }
}

fn encode_segment(cs: u8, toggle: bool, last: bool, segment: &Segment) -> [u8; 8] {
    let mut out = [0u8; 8];
    out[0] = cs << 5 | u8::from(toggle) << 4 | (7 - segment.len.min(7)) << 1 | u8::from(last);
    out[1..8].copy_from_slice(&segment.data);
    out
}

fn decode_segment(b: &[u8; 8]) -> (bool, bool, Segment) {
    let len = 7 - ((b[0] >> 1) & 0b111);
    let mut data = [0; 7];
    data.copy_from_slice(&b[1..8]);
    (b[0] & 0x10 != 0, b[0] & 1 != 0, Segment { data, len })
}

fn encode_abort(index: u16, sub: u8, code: AbortCode) -> [u8; 8] {
    let mut out = [0u8; 8];
    out[0] = 0x80;
    multiplexer(&mut out, index, sub);
    out[4..8].copy_from_slice(&code.0.to_le_bytes());
    out
}

fn eight(bytes: &[u8]) -> Result<[u8; 8], SdoFrameError> {
    bytes
        .try_into()
        .map_err(|_| SdoFrameError::Length(bytes.len()))
}

impl SdoRequest {
    pub fn encode(&self) -> [u8; 8] {
        match self {
            SdoRequest::InitiateDownload {
                index,
                sub,
                initiate,
            } => encode_initiate(1, *index, *sub, initiate),
            SdoRequest::DownloadSegment {
                toggle,
                last,
                segment,
            } => encode_segment(0, *toggle, *last, segment),
            SdoRequest::InitiateUpload { index, sub } => {
                let mut out = [0u8; 8];
                out[0] = 2 << 5;
                multiplexer(&mut out, *index, *sub);
                out
            }
            SdoRequest::UploadSegment { toggle } => {
                let mut out = [0u8; 8];
                out[0] = 3 << 5 | u8::from(*toggle) << 4;
                out
            }
            SdoRequest::Abort { index, sub, code } => encode_abort(*index, *sub, *code),
        }
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, SdoFrameError> {
        let b = eight(bytes)?;
        let (index, sub) = index_sub(&b);
        Ok(match b[0] >> 5 {
            0 => {
                let (toggle, last, segment) = decode_segment(&b);
                SdoRequest::DownloadSegment {
                    toggle,
                    last,
                    segment,
                }
            }
            1 => SdoRequest::InitiateDownload {
                index,
                sub,
                initiate: decode_initiate(&b),
            },
            2 => SdoRequest::InitiateUpload { index, sub },
            3 => SdoRequest::UploadSegment {
                toggle: b[0] & 0x10 != 0,
            },
            4 => SdoRequest::Abort {
                index,
                sub,
                code: AbortCode(u32::from_le_bytes([b[4], b[5], b[6], b[7]])),
            },
            cs => return Err(SdoFrameError::Specifier(cs)),
        })
    }
}

impl SdoResponse {
    pub fn encode(&self) -> [u8; 8] {
        match self {
            SdoResponse::InitiateDownload { index, sub } => {
                let mut out = [0u8; 8];
                out[0] = 3 << 5;
                multiplexer(&mut out, *index, *sub);
                out
            }
            SdoResponse::DownloadSegment { toggle } => {
                let mut out = [0u8; 8];
                out[0] = 1 << 5 | u8::from(*toggle) << 4;
                out
            }
            SdoResponse::InitiateUpload {
                index,
                sub,
                initiate,
            } => encode_initiate(2, *index, *sub, initiate),
            SdoResponse::UploadSegment {
                toggle,
                last,
                segment,
            } => encode_segment(0, *toggle, *last, segment),
            SdoResponse::Abort { index, sub, code } => encode_abort(*index, *sub, *code),
        }
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, SdoFrameError> {
        let b = eight(bytes)?;
        let (index, sub) = index_sub(&b);
        Ok(match b[0] >> 5 {
            0 => {
                let (toggle, last, segment) = decode_segment(&b);
                SdoResponse::UploadSegment {
                    toggle,
                    last,
                    segment,
                }
            }
            1 => SdoResponse::DownloadSegment {
                toggle: b[0] & 0x10 != 0,
            },
            2 => SdoResponse::InitiateUpload {
                index,
                sub,
                initiate: decode_initiate(&b),
            },
            3 => SdoResponse::InitiateDownload { index, sub },
            4 => SdoResponse::Abort {
                index,
                sub,
                code: AbortCode(u32::from_le_bytes([b[4], b[5], b[6], b[7]])),
            },
            cs => return Err(SdoFrameError::Specifier(cs)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_of_the_specification() {
        // Expedited upload of the device type: request 40 00 10 00, answer 43 00 10 00 + 4 bytes.
        let req = SdoRequest::InitiateUpload {
            index: 0x1000,
            sub: 0,
        };
        assert_eq!(req.encode(), [0x40, 0x00, 0x10, 0, 0, 0, 0, 0]);
        let resp = SdoResponse::decode(&[0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00]).unwrap();
        assert_eq!(
            resp,
            SdoResponse::InitiateUpload {
                index: 0x1000,
                sub: 0,
                initiate: Initiate::Expedited {
                    data: [0x92, 0x01, 0x02, 0x00],
                    len: 4
                }
            }
        );
        // Expedited download of 2 bytes (heartbeat time 1000 ms): 2B 17 10 00 E8 03 00 00.
        let dl = SdoRequest::InitiateDownload {
            index: 0x1017,
            sub: 0,
            initiate: Initiate::for_data(&1000u16.to_le_bytes()),
        };
        assert_eq!(dl.encode(), [0x2B, 0x17, 0x10, 0, 0xE8, 0x03, 0, 0]);
        assert_eq!(
            SdoResponse::InitiateDownload {
                index: 0x1017,
                sub: 0
            }
            .encode(),
            [0x60, 0x17, 0x10, 0, 0, 0, 0, 0]
        );
        // Segmented upload answer with size 23, last segment of 2 bytes with toggle set: 1B.
        let seg = SdoResponse::UploadSegment {
            toggle: true,
            last: true,
            segment: Segment::new(b"ve"),
        };
        assert_eq!(seg.encode()[0], 0x1B);
        // An abort: 80 idx sub code.
        let ab = SdoResponse::Abort {
            index: 0x6064,
            sub: 0,
            code: AbortCode::READ_ONLY,
        };
        assert_eq!(ab.encode(), [0x80, 0x64, 0x60, 0, 0x02, 0, 0x01, 0x06]);
        assert_eq!(
            AbortCode::READ_ONLY.to_string(),
            "SDO abort 0x06010002 (attempt to write a read only object)"
        );
    }

    #[test]
    fn every_request_and_response_round_trips() {
        let reqs = [
            SdoRequest::InitiateDownload {
                index: 0x2000,
                sub: 0,
                initiate: Initiate::Segmented { size: Some(17) },
            },
            SdoRequest::InitiateDownload {
                index: 0x6040,
                sub: 0,
                initiate: Initiate::for_data(&[0x0F, 0]),
            },
            SdoRequest::DownloadSegment {
                toggle: true,
                last: false,
                segment: Segment::new(b"abcdefg"),
            },
            SdoRequest::UploadSegment { toggle: false },
            SdoRequest::Abort {
                index: 1,
                sub: 2,
                code: AbortCode::TIMEOUT,
            },
        ];
        for r in reqs {
            assert_eq!(SdoRequest::decode(&r.encode()).unwrap(), r);
        }
        let resps = [
            SdoResponse::DownloadSegment { toggle: true },
            SdoResponse::UploadSegment {
                toggle: false,
                last: true,
                segment: Segment::new(b""),
            },
            SdoResponse::InitiateUpload {
                index: 0x1008,
                sub: 0,
                initiate: Initiate::Segmented { size: None },
            },
        ];
        for r in resps {
            assert_eq!(SdoResponse::decode(&r.encode()).unwrap(), r);
        }
    }

    #[test]
    fn an_empty_value_goes_segmented() {
        assert_eq!(
            Initiate::for_data(&[]),
            Initiate::Segmented { size: Some(0) }
        );
        assert!(matches!(
            Initiate::for_data(&[1]),
            Initiate::Expedited { len: 1, .. }
        ));
    }

    #[test]
    fn bad_frames_are_errors() {
        assert_eq!(
            SdoResponse::decode(&[0x43, 0, 0x10]),
            Err(SdoFrameError::Length(3))
        );
        // ccs 5/6 is block transfer.
        assert_eq!(
            SdoRequest::decode(&[0xC0, 0, 0, 0, 0, 0, 0, 0]),
            Err(SdoFrameError::Specifier(6))
        );
    }
}
