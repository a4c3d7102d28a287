//! The host's side of one CiA 402 drive, over the master's SDOs: read the state, walk the state
//! machine to operation enabled, quick stop, select the mode, and a profile position move with the
//! set-point handshake of CiA 402-2 §12.2 (new set-point, set-point acknowledge, target reached).
//! Configuration-time services: cyclic motion goes by PDO ([`super::master::Master::send_rpdo`]).

use super::NodeId;
use super::cia402::{Mode, State, command_toward, control, objects, status};
use super::master::{Master, MasterError};
use crate::can::CanBus;
use std::time::{Duration, Instant};

/// How long a drive may take for one state change or a set-point acknowledge.
pub const STEP_TIMEOUT: Duration = Duration::from_millis(500);

fn drive_error(node: NodeId, message: String) -> MasterError {
    MasterError::Drive { node, message }
}

/// The statusword and the state it reports.
pub fn state<B: CanBus>(m: &mut Master<B>, node: NodeId) -> Result<(u16, State), MasterError> {
    let sw: u16 = m.read(node, objects::STATUSWORD, 0)?;
    let s = State::from_statusword(sw).ok_or_else(|| {
        drive_error(
            node,
            format!("statusword 0x{sw:04X} (0x6041) is no CiA 402 state"),
        )
    })?;
    Ok((sw, s))
}

/// Polls the statusword until `done(sw)` or `timeout`; the last statusword either way.
fn wait_status<B: CanBus>(
    m: &mut Master<B>,
    node: NodeId,
    timeout: Duration,
    done: impl Fn(u16) -> bool,
) -> Result<(bool, u16), MasterError> {
    let deadline = Instant::now() + timeout;
    loop {
        let sw: u16 = m.read(node, objects::STATUSWORD, 0)?;
        if done(sw) {
            return Ok((true, sw));
        }
        if Instant::now() >= deadline {
            return Ok((false, sw));
        }
        m.process_until(Instant::now() + Duration::from_millis(2))?;
    }
}

/// Takes the drive to operation enabled (resetting a fault on the way); a drive that stays in
/// fault is an error naming its error code (0x603F).
pub fn enable<B: CanBus>(m: &mut Master<B>, node: NodeId) -> Result<(), MasterError> {
    let mut fault_resets = 0;
    for _ in 0..12 {
        let (_, s) = state(m, node)?;
        if s == State::OperationEnabled {
            return Ok(());
        }
        if s == State::Fault {
            fault_resets += 1;
            if fault_resets > 2 {
                let code: u16 = m.read(node, objects::ERROR_CODE, 0)?;
                return Err(drive_error(
                    node,
                    format!(
                        "stays in fault after fault reset: error code 0x{code:04X} ({})",
                        super::emcy::describe(code)
                    ),
                ));
            }
            // Fault reset acts on a rising edge of bit 7.
            m.write(node, objects::CONTROLWORD, 0, control::DISABLE_VOLTAGE)?;
        }
        match command_toward(s) {
            Some(cw) => {
                m.write(node, objects::CONTROLWORD, 0, cw)?;
                wait_status(m, node, STEP_TIMEOUT, |sw| {
                    State::from_statusword(sw) != Some(s)
                })?;
            }
            None => {
                wait_status(m, node, STEP_TIMEOUT, |sw| {
                    State::from_statusword(sw) != Some(s)
                })?;
            }
        }
    }
    let (sw, s) = state(m, node)?;
    Err(drive_error(
        node,
        format!("did not reach operation enabled: {s:?} (statusword 0x{sw:04X})"),
    ))
}

/// Quick stop (controlword 0x0002): the drive decelerates at 0x6085 and leaves operation enabled.
pub fn quick_stop<B: CanBus>(m: &mut Master<B>, node: NodeId) -> Result<(), MasterError> {
    m.write(node, objects::CONTROLWORD, 0, control::QUICK_STOP)
}

/// Selects the mode of operation and waits for the drive to display it (0x6061).
pub fn set_mode<B: CanBus>(m: &mut Master<B>, node: NodeId, mode: Mode) -> Result<(), MasterError> {
    m.write(node, objects::MODES_OF_OPERATION, 0, mode.code())?;
    let deadline = Instant::now() + STEP_TIMEOUT;
    loop {
        let shown: i8 = m.read(node, objects::MODES_OF_OPERATION_DISPLAY, 0)?;
        if shown == mode.code() {
            return Ok(());
        }
        if Instant::now() >= deadline {
            return Err(drive_error(
                node,
                format!("mode {mode:?} not taken: 0x6061 shows {shown}"),
            ));
        }
        m.process_until(Instant::now() + Duration::from_millis(2))?;
    }
}

/// Profile parameters of a move, in drive units (counts, counts/s, counts/s²).
#[derive(Clone, Copy, Debug)]
pub struct Profile {
    pub velocity: u32,
    pub acceleration: u32,
    pub deceleration: u32,
}

/// Starts an absolute profile position move to `target` (the drive in mode 1 and operation
/// enabled), with the set-point handshake; returns once the drive has acknowledged it.
pub fn profile_move<B: CanBus>(
    m: &mut Master<B>,
    node: NodeId,
    target: i32,
    profile: Profile,
) -> Result<(), MasterError> {
    m.write(node, objects::PROFILE_VELOCITY, 0, profile.velocity)?;
    m.write(node, objects::PROFILE_ACCELERATION, 0, profile.acceleration)?;
    m.write(node, objects::PROFILE_DECELERATION, 0, profile.deceleration)?;
    m.write(node, objects::TARGET_POSITION, 0, target)?;
    let start =
        control::ENABLE_OPERATION | control::NEW_SET_POINT | control::CHANGE_SET_IMMEDIATELY;
    m.write(node, objects::CONTROLWORD, 0, start)?;
    let (acked, sw) = wait_status(m, node, STEP_TIMEOUT, |sw| sw & status::OMS_12 != 0)?;
    if !acked {
        return Err(drive_error(
            node,
            format!("set-point {target} not acknowledged (statusword 0x{sw:04X})"),
        ));
    }
    m.write(node, objects::CONTROLWORD, 0, control::ENABLE_OPERATION)
}

/// Waits for target reached (statusword bit 10) after a profile move; a fault on the way is an error.
pub fn wait_target_reached<B: CanBus>(
    m: &mut Master<B>,
    node: NodeId,
    timeout: Duration,
) -> Result<(), MasterError> {
    let (done, sw) = wait_status(m, node, timeout, |sw| {
        sw & status::TARGET_REACHED != 0 || sw & status::FAULT != 0
    })?;
    if sw & status::FAULT != 0 {
        let code: u16 = m.read(node, objects::ERROR_CODE, 0)?;
        return Err(drive_error(
            node,
            format!(
                "fault during the move: error code 0x{code:04X} ({})",
                super::emcy::describe(code)
            ),
        ));
    }
    if !done {
        return Err(drive_error(
            node,
            format!("target not reached within {timeout:?} (statusword 0x{sw:04X})"),
        ));
    }
    Ok(())
}
