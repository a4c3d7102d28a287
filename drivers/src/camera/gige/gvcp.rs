//! GVCP packets: the GigE Vision control protocol on UDP port 3956 (GigE Vision 2.x, chapter 15 for the
//! header, chapter 16 for each command) and the bootstrap register addresses (chapter 28).
//!
//! Everything is big-endian ("network order", spec 15.1). Parsing never trusts a length field: every
//! slice is checked against the datagram, so a malformed ack is an error, not a panic.

use super::{GigeError, Result};

/// The GVCP port of every device (spec 15.1).
pub const GVCP_PORT: u16 = 3956;
/// First byte of every command (spec 15.3.1).
const KEY: u8 = 0x42;
/// Command flag: the sender wants an acknowledge (spec 15.3.1).
pub const FLAG_ACK_REQUIRED: u8 = 0x01;
/// PACKETRESEND flag: the block id is the extended 64-bit one (spec 16.7).
pub const FLAG_EXTENDED_ID: u8 = 0x10;
/// Largest READMEM/WRITEMEM data in one packet (spec 16.5: 536 bytes, multiple of 4).
pub const MAX_MEM_CHUNK: usize = 536;

/// Command and acknowledge codes (spec table 16-1).
pub mod code {
    pub const DISCOVERY_CMD: u16 = 0x0002;
    pub const DISCOVERY_ACK: u16 = 0x0003;
    pub const PACKETRESEND_CMD: u16 = 0x0040;
    pub const READREG_CMD: u16 = 0x0080;
    pub const READREG_ACK: u16 = 0x0081;
    pub const WRITEREG_CMD: u16 = 0x0082;
    pub const WRITEREG_ACK: u16 = 0x0083;
    pub const READMEM_CMD: u16 = 0x0084;
    pub const READMEM_ACK: u16 = 0x0085;
    pub const WRITEMEM_CMD: u16 = 0x0086;
    pub const WRITEMEM_ACK: u16 = 0x0087;
    pub const PENDING_ACK: u16 = 0x0089;
}

/// Status codes of an acknowledge (spec table 15-3).
pub mod status {
    pub const SUCCESS: u16 = 0x0000;
    pub const NOT_IMPLEMENTED: u16 = 0x8001;
    pub const INVALID_PARAMETER: u16 = 0x8002;
    pub const INVALID_ADDRESS: u16 = 0x8003;
    pub const WRITE_PROTECT: u16 = 0x8004;
    pub const BAD_ALIGNMENT: u16 = 0x8005;
    pub const ACCESS_DENIED: u16 = 0x8006;
    pub const BUSY: u16 = 0x8007;
    pub const ERROR: u16 = 0x8FFF;

    /// The spec's name of a status code, for error messages.
    pub fn name(code: u16) -> &'static str {
        match code {
            SUCCESS => "SUCCESS",
            NOT_IMPLEMENTED => "NOT_IMPLEMENTED",
            INVALID_PARAMETER => "INVALID_PARAMETER",
            INVALID_ADDRESS => "INVALID_ADDRESS",
            WRITE_PROTECT => "WRITE_PROTECT",
            BAD_ALIGNMENT => "BAD_ALIGNMENT",
            ACCESS_DENIED => "ACCESS_DENIED",
            BUSY => "BUSY",
            ERROR => "ERROR",
            _ => "unknown",
        }
    }
}

/// Bootstrap registers (spec chapter 28, table 28-1) and the stream channel registers (28.x, SCPx at
/// 0x0D00 + 0x40 x).
pub mod reg {
    pub const VERSION: u32 = 0x0000;
    pub const DEVICE_MODE: u32 = 0x0004;
    pub const MAC_HIGH: u32 = 0x0008;
    pub const MAC_LOW: u32 = 0x000C;
    pub const IP_CONFIG_OPTIONS: u32 = 0x0010;
    pub const IP_CONFIG_CURRENT: u32 = 0x0014;
    pub const CURRENT_IP: u32 = 0x0024;
    pub const SUBNET_MASK: u32 = 0x0034;
    pub const GATEWAY: u32 = 0x0044;
    pub const MANUFACTURER_NAME: u32 = 0x0048;
    pub const MODEL_NAME: u32 = 0x0068;
    pub const DEVICE_VERSION: u32 = 0x0088;
    pub const MANUFACTURER_INFO: u32 = 0x00A8;
    pub const SERIAL_NUMBER: u32 = 0x00D8;
    pub const USER_NAME: u32 = 0x00E8;
    pub const FIRST_URL: u32 = 0x0200;
    pub const SECOND_URL: u32 = 0x0400;
    pub const NUM_INTERFACES: u32 = 0x0600;
    pub const NUM_MESSAGE_CHANNELS: u32 = 0x0900;
    pub const NUM_STREAM_CHANNELS: u32 = 0x0904;
    pub const GVCP_CAPABILITY: u32 = 0x0934;
    pub const HEARTBEAT_TIMEOUT: u32 = 0x0938;
    pub const TIMESTAMP_FREQ_HIGH: u32 = 0x093C;
    pub const TIMESTAMP_FREQ_LOW: u32 = 0x0940;
    /// Timestamp Control: write [`super::TIMESTAMP_LATCH`] to copy the clock into the latched value.
    pub const TIMESTAMP_CONTROL: u32 = 0x0944;
    pub const TIMESTAMP_LATCHED_HIGH: u32 = 0x0948;
    pub const TIMESTAMP_LATCHED_LOW: u32 = 0x094C;
    pub const GVCP_CONFIG: u32 = 0x0954;
    /// GVSP Configuration (GigE Vision 2.0): [`super::GVSP_CONFIG_64BIT_ID`] turns extended ids on.
    pub const GVSP_CONFIG: u32 = 0x0960;
    pub const CCP: u32 = 0x0A00;
    pub const SCP0_HOST_PORT: u32 = 0x0D00;
    pub const SCP0_PACKET_SIZE: u32 = 0x0D04;
    pub const SCP0_PACKET_DELAY: u32 = 0x0D08;
    pub const SCP0_DEST_ADDR: u32 = 0x0D18;
}

/// CCP bits (spec 28.x "Control Channel Privilege"; bit 31 in the spec's MSB-0 numbering is 0x1).
pub mod ccp {
    pub const EXCLUSIVE: u32 = 0x0000_0001;
    pub const CONTROL: u32 = 0x0000_0002;
}

/// GVCP capability bit: PACKETRESEND_CMD supported (spec 28.x, bit 29 MSB-0).
pub const CAP_PACKET_RESEND: u32 = 0x0000_0004;
/// Timestamp Control bit 30 (MSB-0): latch the current timestamp (bit 31, 0x1, resets the clock).
pub const TIMESTAMP_LATCH: u32 = 0x0000_0002;
/// GVSP Configuration bit 1 (MSB-0): 64-bit block ids and 32-bit packet ids on the stream (the
/// extended-id header, spec 24.2.2), what SFNC's `GevGVSPExtendedIDMode` switches.
pub const GVSP_CONFIG_64BIT_ID: u32 = 0x4000_0000;

/// Encodes a command: the 8-byte header of spec 15.3.1 followed by `payload`.
pub fn encode_cmd(flags: u8, command: u16, req_id: u16, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(8 + payload.len());
    out.push(KEY);
    out.push(flags);
    out.extend_from_slice(&command.to_be_bytes());
    out.extend_from_slice(&(payload.len() as u16).to_be_bytes());
    out.extend_from_slice(&req_id.to_be_bytes());
    out.extend_from_slice(payload);
    out
}

/// A parsed command, as a device sees it (the emulated camera's side).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cmd<'a> {
    pub flags: u8,
    pub command: u16,
    pub req_id: u16,
    pub payload: &'a [u8],
}

/// Parses a command datagram (spec 15.3.1): key 0x42, flags, command, length, request id.
pub fn parse_cmd(buf: &[u8]) -> Result<Cmd<'_>> {
    if buf.len() < 8 {
        return Err(malformed(format!(
            "command of {} bytes, header is 8",
            buf.len()
        )));
    }
    if buf[0] != KEY {
        return Err(malformed(format!(
            "command key 0x{:02x}, expected 0x42",
            buf[0]
        )));
    }
    let len = be16(buf, 4) as usize;
    let payload = buf.get(8..8 + len).ok_or_else(|| {
        malformed(format!(
            "command says {len} payload bytes, has {}",
            buf.len() - 8
        ))
    })?;
    Ok(Cmd {
        flags: buf[1],
        command: be16(buf, 2),
        req_id: be16(buf, 6),
        payload,
    })
}

/// Encodes an acknowledge: the 8-byte header of spec 15.3.2 followed by `payload`.
pub fn encode_ack(status: u16, answer: u16, ack_id: u16, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(8 + payload.len());
    out.extend_from_slice(&status.to_be_bytes());
    out.extend_from_slice(&answer.to_be_bytes());
    out.extend_from_slice(&(payload.len() as u16).to_be_bytes());
    out.extend_from_slice(&ack_id.to_be_bytes());
    out.extend_from_slice(payload);
    out
}

/// A parsed acknowledge (spec 15.3.2).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ack<'a> {
    pub status: u16,
    pub answer: u16,
    pub ack_id: u16,
    pub payload: &'a [u8],
}

/// Parses an acknowledge datagram; the payload is exactly the length the header announces.
pub fn parse_ack(buf: &[u8]) -> Result<Ack<'_>> {
    if buf.len() < 8 {
        return Err(malformed(format!(
            "ack of {} bytes, header is 8",
            buf.len()
        )));
    }
    let len = be16(buf, 4) as usize;
    let payload = buf.get(8..8 + len).ok_or_else(|| {
        malformed(format!(
            "ack says {len} payload bytes, has {}",
            buf.len() - 8
        ))
    })?;
    Ok(Ack {
        status: be16(buf, 0),
        answer: be16(buf, 2),
        ack_id: be16(buf, 6),
        payload,
    })
}

/// What one datagram means to a host waiting for the acknowledge of request `id` to `command`
/// (spec 15.3: only the ack with the request's id answers it; 16.9: PENDING_ACK extends the wait).
#[derive(Debug)]
pub enum AckOutcome<'a> {
    /// Not the answer: malformed, or the ack of another (earlier) request.
    Ignore,
    /// PENDING_ACK: the device needs this many more milliseconds.
    Pending(u16),
    /// The answer: its payload, or the error it carries.
    Done(Result<&'a [u8]>),
}

/// Interprets `raw` as the acknowledge of request `id`, which expects `answer` (named `name`).
pub fn interpret_ack<'a>(
    raw: &'a [u8],
    id: u16,
    name: &'static str,
    answer: u16,
) -> AckOutcome<'a> {
    let Ok(ack) = parse_ack(raw) else {
        return AckOutcome::Ignore;
    };
    if ack.ack_id != id {
        return AckOutcome::Ignore;
    }
    if ack.answer == code::PENDING_ACK && ack.payload.len() >= 4 {
        return AckOutcome::Pending(be16(ack.payload, 2));
    }
    AckOutcome::Done(if ack.status != status::SUCCESS {
        Err(GigeError::Status {
            command: name,
            status: ack.status,
            name: status::name(ack.status),
        })
    } else if ack.answer != answer {
        Err(malformed(format!(
            "{name}: answer 0x{:04x}, expected 0x{answer:04x}",
            ack.answer
        )))
    } else {
        Ok(ack.payload)
    })
}

/// The values of a READREG_ACK (spec 16.3): one 32-bit value per address asked for.
pub fn readreg_values(payload: &[u8], expected: usize) -> Result<Vec<u32>> {
    if payload.len() != expected * 4 {
        return Err(malformed(format!(
            "READREG_ACK with {} bytes for {expected} registers",
            payload.len()
        )));
    }
    Ok(payload
        .chunks_exact(4)
        .map(|c| u32::from_be_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

/// The data of a READMEM_ACK (spec 16.5): the address echoed, then the bytes.
pub fn readmem_data(payload: &[u8], address: u32, count: usize) -> Result<&[u8]> {
    if payload.len() != 4 + count {
        return Err(malformed(format!(
            "READMEM_ACK with {} bytes for {count} asked",
            payload.len()
        )));
    }
    let echoed = be32(payload, 0);
    if echoed != address {
        return Err(malformed(format!(
            "READMEM_ACK for 0x{echoed:08x}, asked 0x{address:08x}"
        )));
    }
    Ok(&payload[4..])
}

/// The PACKETRESEND_CMD payload (spec 16.7): stream channel, block id, first and last packet id; the
/// extended form (flag 0x10) carries the 64-bit block id after them.
pub fn encode_resend(
    channel: u16,
    block_id: u64,
    extended: bool,
    first: u32,
    last: u32,
) -> Vec<u8> {
    let mut p = Vec::with_capacity(20);
    p.extend_from_slice(&channel.to_be_bytes());
    let short_id = if extended { 0 } else { block_id as u16 };
    p.extend_from_slice(&short_id.to_be_bytes());
    p.extend_from_slice(&first.to_be_bytes());
    p.extend_from_slice(&last.to_be_bytes());
    if extended {
        p.extend_from_slice(&block_id.to_be_bytes());
    }
    p
}

/// A parsed PACKETRESEND_CMD: `(channel, block id, first packet, last packet)`.
pub fn parse_resend(flags: u8, payload: &[u8]) -> Result<(u16, u64, u32, u32)> {
    let extended = flags & FLAG_EXTENDED_ID != 0;
    let need = if extended { 20 } else { 12 };
    if payload.len() < need {
        return Err(malformed(format!(
            "PACKETRESEND of {} bytes, needs {need}",
            payload.len()
        )));
    }
    let block = if extended {
        u64::from_be_bytes(payload[12..20].try_into().expect("8 bytes checked above"))
    } else {
        u64::from(be16(payload, 2))
    };
    let mask = if extended { u32::MAX } else { 0x00FF_FFFF };
    Ok((
        be16(payload, 0),
        block,
        be32(payload, 4) & mask,
        be32(payload, 8) & mask,
    ))
}

pub(crate) fn be16(b: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([b[at], b[at + 1]])
}

pub(crate) fn be32(b: &[u8], at: usize) -> u32 {
    u32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn malformed(what: String) -> GigeError {
    GigeError::Malformed(what)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cmd_round_trip() {
        let raw = encode_cmd(
            FLAG_ACK_REQUIRED,
            code::READREG_CMD,
            7,
            &0x0A00u32.to_be_bytes(),
        );
        let cmd = parse_cmd(&raw).unwrap();
        assert_eq!(
            (cmd.flags, cmd.command, cmd.req_id),
            (1, code::READREG_CMD, 7)
        );
        assert_eq!(cmd.payload, &[0, 0, 0x0A, 0]);
    }

    #[test]
    fn short_or_lying_acks_are_errors() {
        assert!(parse_ack(&[0; 7]).is_err());
        let mut raw = encode_ack(0, code::READREG_ACK, 1, &[0; 4]);
        raw[5] = 8; // claims 8 payload bytes, has 4
        assert!(parse_ack(&raw).is_err());
        assert!(readreg_values(&[0; 6], 2).is_err());
        assert!(readmem_data(&[0, 0, 0, 4, 1], 8, 1).is_err());
    }

    #[test]
    fn resend_round_trip_both_id_sizes() {
        let p = encode_resend(0, 0xFFFF, false, 3, 9);
        assert_eq!(parse_resend(0, &p).unwrap(), (0, 0xFFFF, 3, 9));
        let p = encode_resend(0, 1 << 40, true, 3, 9);
        assert_eq!(
            parse_resend(FLAG_EXTENDED_ID, &p).unwrap(),
            (0, 1 << 40, 3, 9)
        );
    }
}
