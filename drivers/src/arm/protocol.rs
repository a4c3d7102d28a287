//! The arm's serial wire protocol: frames, their checksum, the messages, and a streaming decoder.
//!
//! `PROTOCOL.md` beside this file is the specification; this module is its one implementation, used by
//! the host driver ([`super::serial`]) and by the emulated controller firmware alike, so the two ends
//! cannot drift apart. Everything here is pure: bytes in, values out, no I/O and no clock.
//!
//! A frame is `AA 55 | len | seq (LE u16) | type | payload (len bytes) | CRC-16/CCITT-FALSE (BE)`, the CRC
//! taken over `len .. payload`. The decoder never trusts a length or a payload it has not checked: a
//! corrupted, truncated or oversize frame is reported and skipped, and decoding resumes at the next start
//! marker after the bad frame's first byte, so one bad frame costs no good frame after it.

use super::{Joints, MotionLimits, MotionStatus, RejectCode};
use crate::effector::ToolAction;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

/// The two bytes that open every frame.
pub const START: [u8; 2] = [0xAA, 0x55];
/// Protocol version spoken by this implementation (the `Hello` handshake checks it).
pub const VERSION: u16 = 1;
/// Largest payload a frame may carry; a length byte above it marks the frame as garbage.
pub const MAX_PAYLOAD: usize = 240;
/// Start marker, length, sequence number, message type.
pub const HEADER_LEN: usize = 6;
/// Trailing checksum.
pub const CRC_LEN: usize = 2;
/// The longest frame on the wire.
pub const MAX_FRAME: usize = HEADER_LEN + MAX_PAYLOAD + CRC_LEN;
/// Sequence number of frames that answer nothing and expect no answer (heartbeats, the state stream).
pub const UNSOLICITED: u16 = 0;

/// CRC-16/CCITT-FALSE: polynomial 0x1021, initial value 0xFFFF, no reflection, no final XOR
/// (check value 0x29B1 for the ASCII bytes "123456789").
pub fn crc16_ccitt_false(data: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &byte in data {
        crc ^= u16::from(byte) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// One checked frame: its sequence number, message type and payload.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Frame {
    pub seq: u16,
    pub kind: u8,
    pub payload: Vec<u8>,
}

impl Frame {
    /// The frame's bytes on the wire. Payloads are built by this module and never exceed
    /// [`MAX_PAYLOAD`]; a longer one is a programming error and is refused rather than truncated.
    pub fn encode(&self) -> Result<Vec<u8>, FrameError> {
        let len = self.payload.len();
        if len > MAX_PAYLOAD {
            return Err(FrameError::Oversize { len });
        }
        let mut out = Vec::with_capacity(HEADER_LEN + len + CRC_LEN);
        out.extend_from_slice(&START);
        out.push(len as u8);
        out.extend_from_slice(&self.seq.to_le_bytes());
        out.push(self.kind);
        out.extend_from_slice(&self.payload);
        let crc = crc16_ccitt_false(&out[START.len()..]);
        out.extend_from_slice(&crc.to_be_bytes());
        Ok(out)
    }
}

/// Why bytes that began like a frame were dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The checksum did not match; `seq` is the header's (unverified) sequence number, which a
    /// controller echoes in its bad-checksum nack as a hint to retransmit.
    #[error("bad checksum (header seq {seq})")]
    BadChecksum { seq: u16 },
    #[error("length {len} exceeds the largest payload {MAX_PAYLOAD}")]
    Oversize { len: usize },
}

/// Counters of what the decoder threw away.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecoderStats {
    pub frames: u64,
    pub bad_checksum: u64,
    pub oversize: u64,
    /// Bytes skipped while looking for a start marker.
    pub garbage_bytes: u64,
}

/// Turns a byte stream, delivered in pieces of any size, into checked frames.
///
/// Memory is bounded: bytes are kept only while they may still be part of a frame, at most
/// [`MAX_FRAME`] of them plus whatever the caller pushed since its last drain.
#[derive(Debug, Default)]
pub struct Decoder {
    buf: Vec<u8>,
    stats: DecoderStats,
}

impl Decoder {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Bytes held for a frame not yet complete; below [`MAX_FRAME`] once `next_frame` returned `None`.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// Appends received bytes; call [`Decoder::next_frame`] until it returns `None` afterwards.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next complete frame or rejection, or `None` when more bytes are needed.
    pub fn next_frame(&mut self) -> Option<Result<Frame, FrameError>> {
        let Some(at) = find_start(&self.buf) else {
            // Keep a trailing first marker byte: its second byte may be in the next read.
            let keep = usize::from(self.buf.last() == Some(&START[0]));
            self.discard(self.buf.len() - keep);
            return None;
        };
        self.discard(at);
        if self.buf.len() < HEADER_LEN {
            return None;
        }
        let len = usize::from(self.buf[2]);
        if len > MAX_PAYLOAD {
            self.stats.oversize += 1;
            self.discard(1);
            return Some(Err(FrameError::Oversize { len }));
        }
        let total = HEADER_LEN + len + CRC_LEN;
        if self.buf.len() < total {
            return None;
        }
        let seq = u16::from_le_bytes([self.buf[3], self.buf[4]]);
        let body_end = HEADER_LEN + len;
        let sent = u16::from_be_bytes([self.buf[body_end], self.buf[body_end + 1]]);
        if crc16_ccitt_false(&self.buf[START.len()..body_end]) != sent {
            self.stats.bad_checksum += 1;
            // Resynchronise inside the bad frame: a truncated frame may be followed by a good one.
            self.discard(1);
            return Some(Err(FrameError::BadChecksum { seq }));
        }
        let frame = Frame {
            seq,
            kind: self.buf[5],
            payload: self.buf[HEADER_LEN..body_end].to_vec(),
        };
        self.buf.drain(..total);
        self.stats.frames += 1;
        Some(Ok(frame))
    }

    fn discard(&mut self, n: usize) {
        if n > 0 {
            self.stats.garbage_bytes += n as u64;
            self.buf.drain(..n);
        }
    }
}

fn find_start(buf: &[u8]) -> Option<usize> {
    buf.windows(2).position(|w| w == START)
}

/// Message types, host to controller.
mod host_kind {
    pub const HELLO: u8 = 0x01;
    pub const ENABLE: u8 = 0x02;
    pub const HOME: u8 = 0x03;
    pub const MOVE_JOINTS: u8 = 0x04;
    pub const MOVE_LINEAR: u8 = 0x05;
    pub const STOP: u8 = 0x06;
    pub const PROTECTIVE_STOP: u8 = 0x07;
    pub const RESET: u8 = 0x08;
    pub const TOOL: u8 = 0x09;
    pub const HEARTBEAT: u8 = 0x0A;
    pub const QUERY: u8 = 0x0B;
}

/// Message types, controller to host.
mod ctrl_kind {
    pub const ACK: u8 = 0x81;
    pub const NACK: u8 = 0x82;
    pub const WELCOME: u8 = 0x83;
    pub const STATE: u8 = 0x84;
}

/// Why a checked frame's payload is not a valid message.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum MessageError {
    #[error("unknown message type 0x{0:02x}")]
    UnknownType(u8),
    #[error("message type 0x{kind:02x}: payload of {got} bytes, expected {expected}")]
    Length {
        kind: u8,
        got: usize,
        expected: usize,
    },
    #[error("bad value: {0}")]
    BadValue(String),
}

impl MessageError {
    /// The nack code a controller answers this error with.
    pub fn reject_code(&self) -> RejectCode {
        match self {
            MessageError::UnknownType(_) => RejectCode::UnknownMessage,
            MessageError::Length { .. } | MessageError::BadValue(_) => RejectCode::InvalidArgument,
        }
    }
}

/// What the tool is told, including the probe's power.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ToolCommand {
    Action(ToolAction),
    ProbeOn,
    ProbeOff,
}

/// A message from the host to the controller.
#[derive(Clone, Debug, PartialEq)]
pub enum HostMsg {
    Hello {
        version: u16,
    },
    Enable,
    Home,
    MoveJoints {
        target: Joints,
        limits: MotionLimits,
    },
    /// `target` is the TCP pose in the base frame.
    MoveLinear {
        target: Isometry3<f64>,
        limits: MotionLimits,
    },
    Stop,
    ProtectiveStop,
    Reset,
    Tool(ToolCommand),
    Heartbeat,
    Query,
}

/// The tool's progress, as the state stream reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ToolState {
    Idle,
    Busy(ToolAction),
    Done(ToolAction),
    /// The action ended without success: nothing in the jaws, nothing under the blade. The
    /// controller knows only that it failed; why is for its own log.
    Failed(ToolAction),
}

/// One state-stream sample (also the answer to `Query`).
#[derive(Clone, Debug, PartialEq)]
pub struct WireState {
    /// Controller time, seconds since boot.
    pub stamp_s: f64,
    pub joints: Joints,
    pub joint_velocities: Joints,
    /// TCP pose in the base frame.
    pub tcp: Isometry3<f64>,
    pub motion: MotionStatus,
    pub tool: ToolState,
    /// Latched fault code; 0 is none.
    pub fault: u16,
    pub estop: bool,
    pub protective_stop: bool,
    pub probe_contact: bool,
    pub homed: bool,
    pub enabled: bool,
    pub probe_on: bool,
    /// Sequence number of the move (or home) that `motion` is about; 0 before the first.
    pub motion_seq: u16,
    /// Commands applied since the last `Hello` (each sequence number counted once, retries not).
    pub handled: u32,
}

/// A message from the controller to the host.
#[derive(Clone, Debug, PartialEq)]
pub enum CtrlMsg {
    Ack,
    /// The command was refused; `code` is a [`RejectCode`] value (kept raw: a newer controller may
    /// send a code this host does not know).
    Nack {
        code: u16,
    },
    /// The answer to `Hello`: the controller's protocol version and state-stream rate.
    Welcome {
        version: u16,
        state_hz: u16,
    },
    State(Box<WireState>),
}

impl RejectCode {
    /// The code for a wire value, if this build knows it.
    pub fn from_wire(code: u16) -> Option<RejectCode> {
        use RejectCode::*;
        [
            OutsideJointLimits,
            OutsideWorkspace,
            Unreachable,
            NotHomed,
            Busy,
            EStopLatched,
            Fault,
            BadChecksum,
            UnknownMessage,
            InvalidArgument,
            ProtectiveStop,
        ]
        .into_iter()
        .find(|c| *c as u16 == code)
    }
}

/// Little-endian payload writer.
#[derive(Default)]
struct Writer(Vec<u8>);

impl Writer {
    fn u8(&mut self, v: u8) -> &mut Self {
        self.0.push(v);
        self
    }
    fn u16(&mut self, v: u16) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u32(&mut self, v: u32) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn f64s(&mut self, vs: &[f64]) -> &mut Self {
        for v in vs {
            self.0.extend_from_slice(&v.to_le_bytes());
        }
        self
    }
    fn pose(&mut self, p: &Isometry3<f64>) -> &mut Self {
        let t = p.translation.vector;
        let q = p.rotation.quaternion();
        self.f64s(&[t.x, t.y, t.z, q.w, q.i, q.j, q.k])
    }
}

/// Little-endian payload reader over a payload whose length was checked up front.
struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let (head, rest) = self.0.split_at(N);
        self.0 = rest;
        head.try_into().expect("split_at gave N bytes")
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
    fn joints(&mut self) -> Joints {
        std::array::from_fn(|_| self.f64())
    }
    /// A pose whose quaternion is finite and of unit norm (within 1e-6): anything else is refused,
    /// not normalised, since it means the sender computed something wrong.
    fn pose(&mut self) -> Result<Isometry3<f64>, MessageError> {
        let [x, y, z, w, i, j, k] = std::array::from_fn(|_| self.f64());
        if ![x, y, z, w, i, j, k].iter().all(|v| v.is_finite()) {
            return Err(MessageError::BadValue("pose is not finite".into()));
        }
        let q = Quaternion::new(w, i, j, k);
        if (q.norm() - 1.0).abs() > 1e-6 {
            return Err(MessageError::BadValue(format!(
                "orientation quaternion has norm {}",
                q.norm()
            )));
        }
        Ok(Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_quaternion(q),
        ))
    }
}

fn expect_len(frame: &Frame, expected: usize) -> Result<Reader<'_>, MessageError> {
    if frame.payload.len() == expected {
        Ok(Reader(&frame.payload))
    } else {
        Err(MessageError::Length {
            kind: frame.kind,
            got: frame.payload.len(),
            expected,
        })
    }
}

const LIMITS_LEN: usize = 16;
const POSE_LEN: usize = 56;
const STATE_LEN: usize = 8 + 48 + 48 + POSE_LEN + 1 + 1 + 2 + 1 + 2 + 4;

fn tool_action_code(a: ToolAction) -> u8 {
    match a {
        ToolAction::Grasp => 1,
        ToolAction::Release => 2,
        ToolAction::Cut => 3,
    }
}

fn tool_action(code: u8) -> Result<ToolAction, MessageError> {
    match code {
        1 => Ok(ToolAction::Grasp),
        2 => Ok(ToolAction::Release),
        3 => Ok(ToolAction::Cut),
        c => Err(MessageError::BadValue(format!("tool action {c}"))),
    }
}

impl HostMsg {
    fn kind(&self) -> u8 {
        use host_kind::*;
        match self {
            HostMsg::Hello { .. } => HELLO,
            HostMsg::Enable => ENABLE,
            HostMsg::Home => HOME,
            HostMsg::MoveJoints { .. } => MOVE_JOINTS,
            HostMsg::MoveLinear { .. } => MOVE_LINEAR,
            HostMsg::Stop => STOP,
            HostMsg::ProtectiveStop => PROTECTIVE_STOP,
            HostMsg::Reset => RESET,
            HostMsg::Tool(_) => TOOL,
            HostMsg::Heartbeat => HEARTBEAT,
            HostMsg::Query => QUERY,
        }
    }

    /// The frame carrying this message with sequence number `seq`.
    pub fn to_frame(&self, seq: u16) -> Frame {
        let mut w = Writer::default();
        match self {
            HostMsg::Hello { version } => {
                w.u16(*version);
            }
            HostMsg::MoveJoints { target, limits } => {
                w.f64s(target).f64s(&[limits.velocity, limits.acceleration]);
            }
            HostMsg::MoveLinear { target, limits } => {
                w.pose(target).f64s(&[limits.velocity, limits.acceleration]);
            }
            HostMsg::Tool(cmd) => {
                w.u8(match cmd {
                    ToolCommand::Action(a) => tool_action_code(*a),
                    ToolCommand::ProbeOn => 0x10,
                    ToolCommand::ProbeOff => 0x11,
                });
            }
            HostMsg::Enable
            | HostMsg::Home
            | HostMsg::Stop
            | HostMsg::ProtectiveStop
            | HostMsg::Reset
            | HostMsg::Heartbeat
            | HostMsg::Query => {}
        }
        Frame {
            seq,
            kind: self.kind(),
            payload: w.0,
        }
    }

    /// The message in a checked frame.
    pub fn from_frame(frame: &Frame) -> Result<HostMsg, MessageError> {
        use host_kind::*;
        let limits = |r: &mut Reader| MotionLimits {
            velocity: r.f64(),
            acceleration: r.f64(),
        };
        Ok(match frame.kind {
            HELLO => HostMsg::Hello {
                version: expect_len(frame, 2)?.u16(),
            },
            MOVE_JOINTS => {
                let mut r = expect_len(frame, 48 + LIMITS_LEN)?;
                let target = r.joints();
                HostMsg::MoveJoints {
                    target,
                    limits: limits(&mut r),
                }
            }
            MOVE_LINEAR => {
                let mut r = expect_len(frame, POSE_LEN + LIMITS_LEN)?;
                let target = r.pose()?;
                HostMsg::MoveLinear {
                    target,
                    limits: limits(&mut r),
                }
            }
            TOOL => HostMsg::Tool(match expect_len(frame, 1)?.u8() {
                0x10 => ToolCommand::ProbeOn,
                0x11 => ToolCommand::ProbeOff,
                c => ToolCommand::Action(tool_action(c)?),
            }),
            kind => {
                let msg = match kind {
                    ENABLE => HostMsg::Enable,
                    HOME => HostMsg::Home,
                    STOP => HostMsg::Stop,
                    PROTECTIVE_STOP => HostMsg::ProtectiveStop,
                    RESET => HostMsg::Reset,
                    HEARTBEAT => HostMsg::Heartbeat,
                    QUERY => HostMsg::Query,
                    other => return Err(MessageError::UnknownType(other)),
                };
                expect_len(frame, 0)?;
                msg
            }
        })
    }
}

fn motion_code(m: MotionStatus) -> u8 {
    match m {
        MotionStatus::Idle => 0,
        MotionStatus::Moving => 1,
        MotionStatus::Settled => 2,
        MotionStatus::Stopped => 3,
    }
}

fn motion_status(code: u8) -> Result<MotionStatus, MessageError> {
    Ok(match code {
        0 => MotionStatus::Idle,
        1 => MotionStatus::Moving,
        2 => MotionStatus::Settled,
        3 => MotionStatus::Stopped,
        c => return Err(MessageError::BadValue(format!("motion status {c}"))),
    })
}

fn tool_state_code(t: ToolState) -> u8 {
    match t {
        ToolState::Idle => 0,
        ToolState::Busy(a) => 0x10 | tool_action_code(a),
        ToolState::Done(a) => 0x20 | tool_action_code(a),
        ToolState::Failed(a) => 0x30 | tool_action_code(a),
    }
}

fn tool_state(code: u8) -> Result<ToolState, MessageError> {
    Ok(match code >> 4 {
        0 if code == 0 => ToolState::Idle,
        1 => ToolState::Busy(tool_action(code & 0x0F)?),
        2 => ToolState::Done(tool_action(code & 0x0F)?),
        3 => ToolState::Failed(tool_action(code & 0x0F)?),
        _ => return Err(MessageError::BadValue(format!("tool state 0x{code:02x}"))),
    })
}

/// Bits of the state flags byte.
mod flag {
    pub const ESTOP: u8 = 1 << 0;
    pub const PROTECTIVE_STOP: u8 = 1 << 1;
    pub const PROBE_CONTACT: u8 = 1 << 2;
    pub const HOMED: u8 = 1 << 3;
    pub const ENABLED: u8 = 1 << 4;
    pub const PROBE_ON: u8 = 1 << 5;
}

impl CtrlMsg {
    fn kind(&self) -> u8 {
        match self {
            CtrlMsg::Ack => ctrl_kind::ACK,
            CtrlMsg::Nack { .. } => ctrl_kind::NACK,
            CtrlMsg::Welcome { .. } => ctrl_kind::WELCOME,
            CtrlMsg::State(_) => ctrl_kind::STATE,
        }
    }

    /// The frame carrying this message with sequence number `seq` (the answered command's, or
    /// [`UNSOLICITED`] for the state stream).
    pub fn to_frame(&self, seq: u16) -> Frame {
        let mut w = Writer::default();
        match self {
            CtrlMsg::Ack => {}
            CtrlMsg::Nack { code } => {
                w.u16(*code);
            }
            CtrlMsg::Welcome { version, state_hz } => {
                w.u16(*version).u16(*state_hz);
            }
            CtrlMsg::State(s) => {
                let flags = [
                    (s.estop, flag::ESTOP),
                    (s.protective_stop, flag::PROTECTIVE_STOP),
                    (s.probe_contact, flag::PROBE_CONTACT),
                    (s.homed, flag::HOMED),
                    (s.enabled, flag::ENABLED),
                    (s.probe_on, flag::PROBE_ON),
                ]
                .iter()
                .filter(|(on, _)| *on)
                .fold(0u8, |acc, (_, bit)| acc | bit);
                w.f64s(&[s.stamp_s])
                    .f64s(&s.joints)
                    .f64s(&s.joint_velocities)
                    .pose(&s.tcp)
                    .u8(motion_code(s.motion))
                    .u8(tool_state_code(s.tool))
                    .u16(s.fault)
                    .u8(flags)
                    .u16(s.motion_seq)
                    .u32(s.handled);
            }
        }
        Frame {
            seq,
            kind: self.kind(),
            payload: w.0,
        }
    }

    /// The message in a checked frame.
    pub fn from_frame(frame: &Frame) -> Result<CtrlMsg, MessageError> {
        Ok(match frame.kind {
            ctrl_kind::ACK => {
                expect_len(frame, 0)?;
                CtrlMsg::Ack
            }
            ctrl_kind::NACK => CtrlMsg::Nack {
                code: expect_len(frame, 2)?.u16(),
            },
            ctrl_kind::WELCOME => {
                let mut r = expect_len(frame, 4)?;
                CtrlMsg::Welcome {
                    version: r.u16(),
                    state_hz: r.u16(),
                }
            }
            ctrl_kind::STATE => {
                let mut r = expect_len(frame, STATE_LEN)?;
                let stamp_s = r.f64();
                let joints = r.joints();
                let joint_velocities = r.joints();
                let tcp = r.pose()?;
                let motion = motion_status(r.u8())?;
                let tool = tool_state(r.u8())?;
                let fault = r.u16();
                let flags = r.u8();
                CtrlMsg::State(Box::new(WireState {
                    stamp_s,
                    joints,
                    joint_velocities,
                    tcp,
                    motion,
                    tool,
                    fault,
                    estop: flags & flag::ESTOP != 0,
                    protective_stop: flags & flag::PROTECTIVE_STOP != 0,
                    probe_contact: flags & flag::PROBE_CONTACT != 0,
                    homed: flags & flag::HOMED != 0,
                    enabled: flags & flag::ENABLED != 0,
                    probe_on: flags & flag::PROBE_ON != 0,
                    motion_seq: r.u16(),
                    handled: r.u32(),
                }))
            }
            other => return Err(MessageError::UnknownType(other)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame_bytes(msg: &HostMsg, seq: u16) -> Vec<u8> {
        msg.to_frame(seq).encode().unwrap()
    }

    fn decode_all(d: &mut Decoder) -> Vec<Result<Frame, FrameError>> {
        std::iter::from_fn(|| d.next_frame()).collect()
    }

    fn limits() -> MotionLimits {
        MotionLimits {
            velocity: 0.5,
            acceleration: 1.5,
        }
    }

    fn sample_state() -> WireState {
        WireState {
            stamp_s: 12.5,
            joints: [0.1, -0.2, 0.3, -0.4, 0.5, -0.6],
            joint_velocities: [0.0, 0.01, 0.0, 0.0, -0.02, 0.0],
            tcp: Isometry3::from_parts(
                Translation3::new(0.4, -0.1, 0.6),
                UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
            ),
            motion: MotionStatus::Settled,
            tool: ToolState::Busy(ToolAction::Cut),
            fault: 0,
            estop: false,
            protective_stop: true,
            probe_contact: false,
            homed: true,
            enabled: true,
            probe_on: true,
            motion_seq: 77,
            handled: 1234,
        }
    }

    #[test]
    fn crc_check_value() {
        assert_eq!(crc16_ccitt_false(b"123456789"), 0x29B1);
        assert_eq!(crc16_ccitt_false(b""), 0xFFFF);
    }

    #[test]
    fn every_message_round_trips() {
        let host = [
            HostMsg::Hello { version: VERSION },
            HostMsg::Enable,
            HostMsg::Home,
            HostMsg::MoveJoints {
                target: [0.1, 0.2, -0.3, 1.0, -1.0, 2.0],
                limits: limits(),
            },
            HostMsg::MoveLinear {
                target: sample_state().tcp,
                limits: limits(),
            },
            HostMsg::Stop,
            HostMsg::ProtectiveStop,
            HostMsg::Reset,
            HostMsg::Tool(ToolCommand::Action(ToolAction::Grasp)),
            HostMsg::Tool(ToolCommand::ProbeOff),
            HostMsg::Heartbeat,
            HostMsg::Query,
        ];
        for m in host {
            let mut d = Decoder::new();
            d.push(&frame_bytes(&m, 9));
            let f = d.next_frame().unwrap().unwrap();
            assert_eq!(f.seq, 9);
            assert_eq!(HostMsg::from_frame(&f).unwrap(), m);
        }
        let ctrl = [
            CtrlMsg::Ack,
            CtrlMsg::Nack {
                code: RejectCode::NotHomed as u16,
            },
            CtrlMsg::Welcome {
                version: VERSION,
                state_hz: 125,
            },
            CtrlMsg::State(Box::new(sample_state())),
            CtrlMsg::State(Box::new(WireState {
                tool: ToolState::Failed(ToolAction::Grasp),
                ..sample_state()
            })),
        ];
        for m in ctrl {
            let f = m.to_frame(3);
            assert!(f.payload.len() <= MAX_PAYLOAD);
            let mut d = Decoder::new();
            d.push(&f.encode().unwrap());
            assert_eq!(
                CtrlMsg::from_frame(&d.next_frame().unwrap().unwrap()).unwrap(),
                m
            );
        }
    }

    #[test]
    fn byte_at_a_time_delivery_decodes_the_same() {
        let bytes = frame_bytes(&HostMsg::Query, 5);
        let mut d = Decoder::new();
        let mut got = Vec::new();
        for b in &bytes {
            d.push(std::slice::from_ref(b));
            got.extend(decode_all(&mut d));
        }
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].as_ref().unwrap().seq, 5);
    }

    #[test]
    fn garbage_before_between_and_after_frames_is_skipped() {
        let mut stream = vec![0x00, 0xAA, 0x13, 0x55, 0xFF, 0xAA];
        stream.extend(frame_bytes(&HostMsg::Home, 1));
        stream.extend([0x55, 0xAA, 0x01]);
        stream.extend(frame_bytes(&HostMsg::Reset, 2));
        stream.extend([0xAA]);
        let mut d = Decoder::new();
        d.push(&stream);
        let frames: Vec<_> = decode_all(&mut d)
            .into_iter()
            .filter_map(Result::ok)
            .collect();
        assert_eq!(frames.iter().map(|f| f.seq).collect::<Vec<_>>(), [1, 2]);
        assert!(d.stats().garbage_bytes >= 8);
    }

    #[test]
    fn truncated_frame_is_dropped_and_the_next_frame_survives() {
        let first = frame_bytes(
            &HostMsg::MoveJoints {
                target: [0.0; 6],
                limits: limits(),
            },
            1,
        );
        let mut stream = first[..first.len() - 10].to_vec();
        stream.extend(frame_bytes(&HostMsg::Stop, 2));
        // Enough trailing frames to complete the truncated frame's claimed length.
        for seq in 3..8 {
            stream.extend(frame_bytes(&HostMsg::Query, seq));
        }
        let mut d = Decoder::new();
        d.push(&stream);
        let out = decode_all(&mut d);
        assert!(matches!(out[0], Err(FrameError::BadChecksum { seq: 1 })));
        let seqs: Vec<_> = out
            .iter()
            .filter_map(|r| r.as_ref().ok())
            .map(|f| f.seq)
            .collect();
        assert_eq!(seqs, [2, 3, 4, 5, 6, 7]);
    }

    #[test]
    fn oversize_length_is_rejected_at_once_and_resyncs() {
        let mut stream = vec![0xAA, 0x55, 0xF5, 0x01, 0x00, 0x04];
        stream.extend(frame_bytes(&HostMsg::Enable, 4));
        let mut d = Decoder::new();
        d.push(&stream);
        let out = decode_all(&mut d);
        assert_eq!(out[0], Err(FrameError::Oversize { len: 0xF5 }));
        assert_eq!(out[1].as_ref().unwrap().seq, 4);
        assert_eq!(out.len(), 2);
        assert_eq!(d.buffered(), 0);
    }

    #[test]
    fn every_single_bit_flip_is_caught() {
        let bytes = frame_bytes(&HostMsg::Tool(ToolCommand::Action(ToolAction::Cut)), 300);
        for i in 0..bytes.len() * 8 {
            let mut b = bytes.clone();
            b[i / 8] ^= 1 << (i % 8);
            let mut d = Decoder::new();
            d.push(&b);
            assert!(
                decode_all(&mut d).iter().all(|r| r.is_err()),
                "bit {i} flipped yet a frame decoded"
            );
        }
    }

    #[test]
    fn oversize_payloads_are_refused_by_the_encoder() {
        let f = Frame {
            seq: 1,
            kind: 0x01,
            payload: vec![0; MAX_PAYLOAD + 1],
        };
        assert_eq!(
            f.encode(),
            Err(FrameError::Oversize {
                len: MAX_PAYLOAD + 1
            })
        );
    }

    #[test]
    fn bad_payloads_are_typed_errors_with_nack_codes() {
        let short = Frame {
            seq: 1,
            kind: 0x04,
            payload: vec![0; 10],
        };
        let e = HostMsg::from_frame(&short).unwrap_err();
        assert_eq!(e.reject_code(), RejectCode::InvalidArgument);
        let unknown = Frame {
            seq: 1,
            kind: 0x3F,
            payload: vec![],
        };
        assert_eq!(
            HostMsg::from_frame(&unknown).unwrap_err().reject_code(),
            RejectCode::UnknownMessage
        );
        // A non-unit quaternion is refused, not normalised.
        let mut f = HostMsg::MoveLinear {
            target: Isometry3::identity(),
            limits: limits(),
        }
        .to_frame(2);
        f.payload[24..32].copy_from_slice(&2.0f64.to_le_bytes());
        assert!(matches!(
            HostMsg::from_frame(&f),
            Err(MessageError::BadValue(_))
        ));
    }

    #[test]
    fn reject_codes_round_trip_through_the_wire_value() {
        for code in 0..20u16 {
            if let Some(c) = RejectCode::from_wire(code) {
                assert_eq!(c as u16, code);
            }
        }
        assert_eq!(RejectCode::from_wire(4), Some(RejectCode::NotHomed));
        assert_eq!(RejectCode::from_wire(999), None);
    }
}
