//! Lawicel's serial-line CAN protocol (slcan), as one socket-free codec for both ends.
//!
//! The specification is Lawicel AB's "CAN232 / CANUSB ASCII command set" (the protocol CANable, USBtin
//! and Linux's `slcan` line discipline speak): every command and every reply is a line of printable
//! ASCII ended by CR (0x0D); an adapter answers a command it cannot carry out with BEL (0x07). The host
//! side ([`super::slcan_port::SlcanBus`]) encodes [`Command`]s and decodes [`Reply`]s; the emulated
//! adapter of `firmware_stub can-drives` decodes commands and encodes replies with the same functions,
//! so the two cannot drift apart. Bytes in, values out: no I/O, no clock; a line longer than any
//! valid line is dropped whole, so garbage costs bounded memory and no good line after it.
//!
//! The commands used (CAN232 manual, "Commands"): `Sn` bit rate, `sxxyy` BTR0/BTR1, `O` open, `L` open
//! listen-only, `C` close, `tiiil<dd..>` / `Tiiiiiiiil<dd..>` transmit a base / extended data frame,
//! `riiil` / `Riiiiiiiil` the remote frames, `F` status flags, `V` version, `N` serial number, `Zn`
//! timestamps off/on. Received frames have the transmit syntax, followed with `Z1` by a 4-digit hex
//! millisecond timestamp that wraps at 60 000 (0xEA60).

use super::{CanError, CanFrame, CanId};
use std::fmt;

/// Line terminator: CR.
pub const CR: u8 = b'\r';
/// The adapter's refusal: BEL.
pub const BEL: u8 = 0x07;
/// The longest valid line, terminator excluded: `T` + 8 id digits + DLC + 16 data digits + 4
/// timestamp digits.
pub const MAX_LINE: usize = 1 + 8 + 1 + 16 + 4;
/// slcan timestamps wrap at 60 s (CAN232 manual, `Zn`).
pub const TIMESTAMP_WRAP_MS: u16 = 60_000;

/// The bit rates of the `Sn` command, S0 to S8.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Bitrate {
    K10,
    K20,
    K50,
    K100,
    K125,
    K250,
    K500,
    K800,
    M1,
}

const BITRATES: [(Bitrate, u32); 9] = [
    (Bitrate::K10, 10_000),
    (Bitrate::K20, 20_000),
    (Bitrate::K50, 50_000),
    (Bitrate::K100, 100_000),
    (Bitrate::K125, 125_000),
    (Bitrate::K250, 250_000),
    (Bitrate::K500, 500_000),
    (Bitrate::K800, 800_000),
    (Bitrate::M1, 1_000_000),
];

impl Bitrate {
    /// The `Sn` rate for `bps`, if slcan has one.
    pub fn from_bps(bps: u32) -> Option<Self> {
        BITRATES.iter().find(|(_, b)| *b == bps).map(|(r, _)| *r)
    }

    pub fn bps(self) -> u32 {
        BITRATES[self.code() as usize].1
    }

    /// n of `Sn`.
    pub fn code(self) -> u8 {
        BITRATES.iter().position(|(r, _)| *r == self).unwrap_or(0) as u8
    }

    fn from_code(code: u8) -> Option<Self> {
        BITRATES.get(usize::from(code)).map(|(r, _)| *r)
    }
}

/// The status byte of the `F` command (bits as the SJA1000's interrupt register, CAN232 manual).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct StatusFlags(pub u8);

impl StatusFlags {
    pub const RX_FIFO_FULL: u8 = 1 << 0;
    pub const TX_FIFO_FULL: u8 = 1 << 1;
    pub const ERROR_WARNING: u8 = 1 << 2;
    pub const DATA_OVERRUN: u8 = 1 << 3;
    pub const ERROR_PASSIVE: u8 = 1 << 5;
    pub const ARBITRATION_LOST: u8 = 1 << 6;
    /// The SJA1000's bus-error interrupt; an adapter reports bus-off with it.
    pub const BUS_ERROR: u8 = 1 << 7;

    pub fn has(self, bit: u8) -> bool {
        self.0 & bit != 0
    }
}

/// What the host asks of the adapter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    Bitrate(Bitrate),
    /// `sxxyy`: the SJA1000's bus timing registers BTR0, BTR1.
    BitTiming {
        btr0: u8,
        btr1: u8,
    },
    Open,
    ListenOnly,
    Close,
    Transmit(CanFrame),
    ReadStatus,
    Version,
    SerialNumber,
    Timestamps(bool),
}

/// What the adapter says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reply {
    /// A bare CR: the command was carried out.
    Ok,
    /// BEL: the command was refused.
    Refused,
    /// `z` (base) or `Z` (extended): a transmit command was queued.
    Queued {
        extended: bool,
    },
    /// A frame from the bus, with the timestamp when `Z1` is on.
    Received {
        frame: CanFrame,
        timestamp_ms: Option<u16>,
    },
    Status(StatusFlags),
    Version {
        hardware: u8,
        software: u8,
    },
    SerialNumber([u8; 4]),
}

/// A line that is not valid slcan.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SlcanError {
    #[error("slcan line longer than {MAX_LINE} characters dropped")]
    Overlong,
    #[error("slcan line {line}: {reason}")]
    Malformed { line: String, reason: &'static str },
}

/// One terminated line: its body and whether BEL (not CR) ended it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Line {
    pub body: Vec<u8>,
    pub bell: bool,
}

/// Shows a line for an error message: printable ASCII as is, anything else escaped, at most 40 bytes.
fn show(body: &[u8]) -> String {
    let mut s: String = body
        .iter()
        .take(40)
        .flat_map(|b| std::ascii::escape_default(*b))
        .map(char::from)
        .collect();
    if body.len() > 40 {
        s.push_str("...");
    }
    format!("\"{s}\"")
}

fn malformed(body: &[u8], reason: &'static str) -> SlcanError {
    SlcanError::Malformed {
        line: show(body),
        reason,
    }
}

fn hex_digit(b: u8) -> Option<u32> {
    (b as char).to_digit(16)
}

fn hex(body: &[u8], digits: &[u8]) -> Result<u32, SlcanError> {
    digits.iter().try_fold(0u32, |acc, &d| {
        hex_digit(d)
            .map(|v| (acc << 4) | v)
            .ok_or_else(|| malformed(body, "not a hex digit"))
    })
}

const HEX: &[u8; 16] = b"0123456789ABCDEF";

fn push_hex(out: &mut Vec<u8>, value: u32, digits: usize) {
    for i in (0..digits).rev() {
        out.push(HEX[((value >> (4 * i)) & 0xF) as usize]);
    }
}

/// `tiiil<dd..>`, `Tiiiiiiiil<dd..>`, `riiil`, `Riiiiiiiil`, then `tttt` if `timestamp_ms`.
fn encode_frame(frame: &CanFrame, timestamp_ms: Option<u16>, out: &mut Vec<u8>) {
    let (letter, digits) = match (frame.id().is_extended(), frame.is_remote()) {
        (false, false) => (b't', 3),
        (true, false) => (b'T', 8),
        (false, true) => (b'r', 3),
        (true, true) => (b'R', 8),
    };
    out.push(letter);
    push_hex(out, frame.id().raw(), digits);
    out.push(HEX[frame.len()]);
    for &b in frame.data() {
        push_hex(out, b.into(), 2);
    }
    if let Some(ts) = timestamp_ms {
        push_hex(out, ts.into(), 4);
    }
}

/// The frame of a `t`/`T`/`r`/`R` line and the timestamp that may follow it.
fn parse_frame(body: &[u8]) -> Result<(CanFrame, Option<u16>), SlcanError> {
    let (extended, remote) = match body.first() {
        Some(b't') => (false, false),
        Some(b'T') => (true, false),
        Some(b'r') => (false, true),
        Some(b'R') => (true, true),
        _ => return Err(malformed(body, "not a frame")),
    };
    let id_digits = if extended { 8 } else { 3 };
    if body.len() < 1 + id_digits + 1 {
        return Err(malformed(body, "frame line too short"));
    }
    let raw = hex(body, &body[1..=id_digits])?;
    let id = if extended {
        CanId::extended(raw)
    } else {
        CanId::standard(raw as u16)
    }
    .map_err(|_| malformed(body, "identifier out of range"))?;
    let dlc = hex(body, &body[1 + id_digits..2 + id_digits])?;
    if dlc > 8 {
        return Err(malformed(body, "data length code above 8"));
    }
    let data_start = 2 + id_digits;
    let data_digits = if remote { 0 } else { 2 * dlc as usize };
    let rest = body.len() - data_start;
    let timestamp_ms = match rest.checked_sub(data_digits) {
        Some(0) => None,
        Some(4) => {
            let ts = hex(body, &body[data_start + data_digits..])? as u16;
            if ts >= TIMESTAMP_WRAP_MS {
                return Err(malformed(body, "timestamp at or above 60000 ms"));
            }
            Some(ts)
        }
        _ => return Err(malformed(body, "data length differs from the length code")),
    };
    let frame = if remote {
        CanFrame::remote(id, dlc as u8)
    } else {
        let mut data = [0u8; 8];
        for (i, d) in data.iter_mut().take(dlc as usize).enumerate() {
            let at = data_start + 2 * i;
            *d = hex(body, &body[at..at + 2])? as u8;
        }
        CanFrame::new(id, &data[..dlc as usize])
    }
    .map_err(|_: CanError| malformed(body, "invalid frame"))?;
    Ok((frame, timestamp_ms))
}

impl Command {
    /// The command's line, CR included.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(MAX_LINE + 1);
        match self {
            Command::Bitrate(r) => {
                out.push(b'S');
                out.push(b'0' + r.code());
            }
            Command::BitTiming { btr0, btr1 } => {
                out.push(b's');
                push_hex(&mut out, (*btr0).into(), 2);
                push_hex(&mut out, (*btr1).into(), 2);
            }
            Command::Open => out.push(b'O'),
            Command::ListenOnly => out.push(b'L'),
            Command::Close => out.push(b'C'),
            Command::Transmit(frame) => encode_frame(frame, None, &mut out),
            Command::ReadStatus => out.push(b'F'),
            Command::Version => out.push(b'V'),
            Command::SerialNumber => out.push(b'N'),
            Command::Timestamps(on) => {
                out.push(b'Z');
                out.push(if *on { b'1' } else { b'0' });
            }
        }
        out.push(CR);
        out
    }

    /// The command of one line. An empty line (hosts send bare CRs to flush the adapter's input)
    /// is `None`.
    pub fn parse(line: &Line) -> Result<Option<Self>, SlcanError> {
        let body = line.body.as_slice();
        if line.bell {
            return Err(malformed(body, "a host line ended by BEL"));
        }
        let Some(&first) = body.first() else {
            return Ok(None);
        };
        let exact = |cmd: Command| {
            if body.len() == 1 {
                Ok(Some(cmd))
            } else {
                Err(malformed(body, "trailing characters"))
            }
        };
        match first {
            b'S' => {
                if body.len() != 2 {
                    return Err(malformed(body, "expected Sn"));
                }
                let code = body[1].wrapping_sub(b'0');
                Bitrate::from_code(code)
                    .map(|r| Some(Command::Bitrate(r)))
                    .ok_or_else(|| malformed(body, "bit rate code outside S0..S8"))
            }
            b's' => {
                if body.len() != 5 {
                    return Err(malformed(body, "expected sxxyy"));
                }
                Ok(Some(Command::BitTiming {
                    btr0: hex(body, &body[1..3])? as u8,
                    btr1: hex(body, &body[3..5])? as u8,
                }))
            }
            b'O' => exact(Command::Open),
            b'L' => exact(Command::ListenOnly),
            b'C' => exact(Command::Close),
            b'F' => exact(Command::ReadStatus),
            b'V' => exact(Command::Version),
            b'N' => exact(Command::SerialNumber),
            b'Z' => match body {
                [_, b'0'] => Ok(Some(Command::Timestamps(false))),
                [_, b'1'] => Ok(Some(Command::Timestamps(true))),
                _ => Err(malformed(body, "expected Z0 or Z1")),
            },
            b't' | b'T' | b'r' | b'R' => match parse_frame(body)? {
                (frame, None) => Ok(Some(Command::Transmit(frame))),
                (_, Some(_)) => Err(malformed(body, "a transmit command carries no timestamp")),
            },
            _ => Err(malformed(body, "unknown command")),
        }
    }
}

impl Reply {
    /// The reply's bytes, terminator included.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(MAX_LINE + 1);
        match self {
            Reply::Ok => {}
            Reply::Refused => return vec![BEL],
            Reply::Queued { extended } => out.push(if *extended { b'Z' } else { b'z' }),
            Reply::Received {
                frame,
                timestamp_ms,
            } => encode_frame(frame, *timestamp_ms, &mut out),
            Reply::Status(flags) => {
                out.push(b'F');
                push_hex(&mut out, flags.0.into(), 2);
            }
            Reply::Version { hardware, software } => {
                out.push(b'V');
                push_hex(&mut out, (*hardware).into(), 2);
                push_hex(&mut out, (*software).into(), 2);
            }
            Reply::SerialNumber(sn) => {
                out.push(b'N');
                out.extend_from_slice(sn);
            }
        }
        out.push(CR);
        out
    }

    /// The reply of one line.
    pub fn parse(line: &Line) -> Result<Self, SlcanError> {
        let body = line.body.as_slice();
        if line.bell {
            return if body.is_empty() {
                Ok(Reply::Refused)
            } else {
                Err(malformed(body, "characters before BEL"))
            };
        }
        match body {
            [] => Ok(Reply::Ok),
            [b'z'] => Ok(Reply::Queued { extended: false }),
            [b'Z'] => Ok(Reply::Queued { extended: true }),
            [b'F', a, b] => Ok(Reply::Status(StatusFlags(hex(body, &[*a, *b])? as u8))),
            [b'V', d @ ..] if d.len() == 4 => Ok(Reply::Version {
                hardware: hex(body, &d[..2])? as u8,
                software: hex(body, &d[2..])? as u8,
            }),
            [b'N', a, b, c, d] => {
                let sn = [*a, *b, *c, *d];
                if sn.iter().all(u8::is_ascii_alphanumeric) {
                    Ok(Reply::SerialNumber(sn))
                } else {
                    Err(malformed(body, "serial number not alphanumeric"))
                }
            }
            [b't' | b'T' | b'r' | b'R', ..] => {
                let (frame, timestamp_ms) = parse_frame(body)?;
                Ok(Reply::Received {
                    frame,
                    timestamp_ms,
                })
            }
            _ => Err(malformed(body, "unknown reply")),
        }
    }
}

/// Splits a byte stream into lines ended by CR or BEL, in arbitrary pieces.
#[derive(Default)]
pub struct Decoder {
    buf: Vec<u8>,
    /// Inside a line that grew past [`MAX_LINE`]: dropped up to its terminator.
    skipping: bool,
    /// Bytes pushed and not yet split.
    pending: std::collections::VecDeque<u8>,
}

impl Decoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        self.pending.extend(bytes);
    }

    /// Bytes held (at most [`MAX_LINE`] of a line plus what was pushed and not yet split).
    pub fn buffered(&self) -> usize {
        self.buf.len() + self.pending.len()
    }

    /// The next complete line, or an error for an overlong one; `None` when more bytes are needed.
    pub fn next_line(&mut self) -> Option<Result<Line, SlcanError>> {
        while let Some(b) = self.pending.pop_front() {
            if b == CR || b == BEL {
                let body = std::mem::take(&mut self.buf);
                if std::mem::take(&mut self.skipping) {
                    return Some(Err(SlcanError::Overlong));
                }
                return Some(Ok(Line {
                    body,
                    bell: b == BEL,
                }));
            }
            if self.skipping {
                continue;
            }
            if self.buf.len() == MAX_LINE {
                self.buf.clear();
                self.skipping = true;
                continue;
            }
            self.buf.push(b);
        }
        None
    }
}

impl fmt::Display for Line {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", show(&self.body))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn line(s: &[u8]) -> Line {
        Line {
            body: s.to_vec(),
            bell: false,
        }
    }

    fn lines(bytes: &[u8]) -> Vec<Result<Line, SlcanError>> {
        let mut d = Decoder::new();
        d.push(bytes);
        std::iter::from_fn(|| d.next_line()).collect()
    }

    #[test]
    fn the_manuals_examples() {
        // CAN232 manual: "t10021133" sends id 0x100, 2 bytes 0x11 0x33; "T0000010021133" the same
        // with an extended id; "r1000" a remote frame; S4 is 125 kbit/s; "V1013" version 10/13.
        let f = CanFrame::new(CanId::Standard(0x100), &[0x11, 0x33]).unwrap();
        assert_eq!(Command::Transmit(f).encode(), b"t10021133\r");
        assert_eq!(
            Command::parse(&line(b"t10021133")).unwrap(),
            Some(Command::Transmit(f))
        );
        let x = CanFrame::new(CanId::Extended(0x100), &[0x11, 0x33]).unwrap();
        assert_eq!(Command::Transmit(x).encode(), b"T0000010021133\r");
        let r = CanFrame::remote(CanId::Standard(0x100), 0).unwrap();
        assert_eq!(Command::Transmit(r).encode(), b"r1000\r");
        assert_eq!(
            Command::parse(&line(b"S4")).unwrap(),
            Some(Command::Bitrate(Bitrate::K125))
        );
        assert_eq!(
            Reply::parse(&line(b"V1013")).unwrap(),
            Reply::Version {
                hardware: 0x10,
                software: 0x13
            }
        );
        assert_eq!(Bitrate::from_bps(1_000_000), Some(Bitrate::M1));
        assert_eq!(Command::Bitrate(Bitrate::M1).encode(), b"S8\r");
    }

    #[test]
    fn received_frames_with_and_without_timestamps() {
        let f = CanFrame::new(CanId::Standard(0x581), &[0x43, 0, 0x10, 0, 0x92, 1, 2, 0]).unwrap();
        let with = Reply::Received {
            frame: f,
            timestamp_ms: Some(59_999),
        };
        let bytes = with.encode();
        assert_eq!(bytes, b"t58184300100092010200EA5F\r");
        let got = lines(&bytes);
        assert_eq!(Reply::parse(got[0].as_ref().unwrap()).unwrap(), with);
        // Lower-case hex is accepted.
        assert!(matches!(
            Reply::parse(&line(b"t58120a0b")),
            Ok(Reply::Received {
                timestamp_ms: None,
                ..
            })
        ));
        assert!(matches!(
            Reply::parse(&line(b"t5812000bEA60")),
            Err(SlcanError::Malformed { .. })
        ));
    }

    #[test]
    fn replies_ok_bel_queued_status() {
        let got: Vec<Reply> = lines(b"\r\x07z\rZ\rF84\r")
            .into_iter()
            .map(|l| Reply::parse(&l.unwrap()).unwrap())
            .collect();
        assert_eq!(
            got,
            vec![
                Reply::Ok,
                Reply::Refused,
                Reply::Queued { extended: false },
                Reply::Queued { extended: true },
                Reply::Status(StatusFlags(0x84)),
            ]
        );
        assert!(StatusFlags(0x84).has(StatusFlags::BUS_ERROR));
        assert!(StatusFlags(0x84).has(StatusFlags::ERROR_WARNING));
    }

    #[test]
    fn bad_lines_are_named_errors() {
        for (bad, why) in [
            (&b"t1002113"[..], "data length differs from the length code"),
            (b"t8000", "identifier out of range"),
            (b"t1009", "data length code above 8"),
            (b"t10G0", "not a hex digit"),
            (b"S9", "bit rate code outside S0..S8"),
            (b"Ox", "trailing characters"),
            (b"q", "unknown command"),
            (b"t10", "frame line too short"),
        ] {
            match Command::parse(&line(bad)) {
                Err(SlcanError::Malformed { reason, .. }) => assert_eq!(reason, why, "{bad:?}"),
                other => panic!("{bad:?}: {other:?}"),
            }
        }
        assert_eq!(Command::parse(&line(b"")).unwrap(), None);
    }

    #[test]
    fn an_overlong_line_is_dropped_and_the_next_one_survives() {
        let mut bytes = vec![b'A'; 200];
        bytes.extend_from_slice(b"\rt1000\r");
        let got = lines(&bytes);
        assert_eq!(got[0], Err(SlcanError::Overlong));
        assert_eq!(got[1].as_ref().unwrap().body, b"t1000");
        let mut d = Decoder::new();
        d.push(&[b'x'; 100]);
        assert!(d.next_line().is_none());
        assert!(d.buffered() <= MAX_LINE + 1);
    }

    #[test]
    fn random_frames_round_trip_in_random_pieces() {
        let mut rng = ChaCha8Rng::seed_from_u64(19);
        let mut stream = Vec::new();
        let mut sent = Vec::new();
        for _ in 0..2000 {
            let extended = rng.random_bool(0.3);
            let id = if extended {
                CanId::Extended(rng.random_range(0..=crate::can::MAX_EXTENDED_ID))
            } else {
                CanId::Standard(rng.random_range(0..=crate::can::MAX_STANDARD_ID))
            };
            let len = rng.random_range(0..=8usize);
            let frame = if rng.random_bool(0.1) {
                CanFrame::remote(id, len as u8).unwrap()
            } else {
                let data: Vec<u8> = (0..len).map(|_| rng.random()).collect();
                CanFrame::new(id, &data).unwrap()
            };
            let ts = rng
                .random_bool(0.5)
                .then(|| rng.random_range(0..TIMESTAMP_WRAP_MS));
            let reply = Reply::Received {
                frame,
                timestamp_ms: ts,
            };
            stream.extend(reply.encode());
            sent.push(reply);
        }
        let mut d = Decoder::new();
        let mut got = Vec::new();
        let mut at = 0;
        while at < stream.len() {
            let n = rng.random_range(1..=40).min(stream.len() - at);
            d.push(&stream[at..at + n]);
            at += n;
            while let Some(l) = d.next_line() {
                got.push(Reply::parse(&l.unwrap()).unwrap());
            }
        }
        assert_eq!(got, sent);
    }
}
