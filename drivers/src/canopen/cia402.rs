//! The CiA 402 drive profile (CiA 402-2, IEC 61800-7-201): the power drive system's state machine
//! (§6.2: statusword 0x6041 decoding in Table 30, controlword 0x6040 commands in Table 29, the
//! transitions of Figure 8), the objects this master uses, and the two modes of operation it drives:
//! profile position (mode 1, §12) and cyclic synchronous position (mode 8, §15). The transition
//! function is the one the emulated drives run; the host side asks [`command_toward`] for the next
//! controlword on the way to "operation enabled".

/// Objects of CiA 402-2 used here.
pub mod objects {
    pub const ERROR_CODE: u16 = 0x603F;
    pub const CONTROLWORD: u16 = 0x6040;
    pub const STATUSWORD: u16 = 0x6041;
    pub const QUICK_STOP_OPTION: u16 = 0x605A;
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
    pub const POSITION_DEMAND: u16 = 0x6062;
    pub const POSITION_ACTUAL: u16 = 0x6064;
    pub const FOLLOWING_ERROR_WINDOW: u16 = 0x6065;
    pub const VELOCITY_ACTUAL: u16 = 0x606C;
    pub const TARGET_POSITION: u16 = 0x607A;
    pub const SOFTWARE_POSITION_LIMIT: u16 = 0x607D;
    pub const PROFILE_VELOCITY: u16 = 0x6081;
    pub const PROFILE_ACCELERATION: u16 = 0x6083;
    pub const PROFILE_DECELERATION: u16 = 0x6084;
    pub const QUICK_STOP_DECELERATION: u16 = 0x6085;
    pub const INTERPOLATION_PERIOD: u16 = 0x60C2;
    pub const FOLLOWING_ERROR_ACTUAL: u16 = 0x60F4;
}

/// Modes of operation (0x6060), Table 34.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    ProfilePosition,
    CyclicSynchronousPosition,
}

impl Mode {
    pub fn code(self) -> i8 {
        match self {
            Mode::ProfilePosition => 1,
            Mode::CyclicSynchronousPosition => 8,
        }
    }

    pub fn from_code(c: i8) -> Option<Self> {
        match c {
            1 => Some(Mode::ProfilePosition),
            8 => Some(Mode::CyclicSynchronousPosition),
            _ => None,
        }
    }
}

/// The states of the power drive system, Figure 8.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum State {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

/// Statusword bits, Table 30 and the mode-specific bits of §12.3 / §15.3.
pub mod status {
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    pub const SWITCHED_ON: u16 = 1 << 1;
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    pub const FAULT: u16 = 1 << 3;
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    pub const QUICK_STOP: u16 = 1 << 5;
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    pub const WARNING: u16 = 1 << 7;
    pub const REMOTE: u16 = 1 << 9;
    pub const TARGET_REACHED: u16 = 1 << 10;
    pub const INTERNAL_LIMIT: u16 = 1 << 11;
    /// Profile position: set-point acknowledge; cyclic synchronous position: drive follows the
    /// command value.
    pub const OMS_12: u16 = 1 << 12;
    /// Position modes: following error.
    pub const FOLLOWING_ERROR: u16 = 1 << 13;
}

/// Controlword commands, Table 29, and the profile position bits of §12.2.
pub mod control {
    pub const SHUTDOWN: u16 = 0x0006;
    pub const SWITCH_ON: u16 = 0x0007;
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    pub const QUICK_STOP: u16 = 0x0002;
    pub const DISABLE_OPERATION: u16 = 0x0007;
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Fault reset acts on the rising edge of bit 7.
    pub const FAULT_RESET: u16 = 0x0080;
    /// Profile position: new set-point.
    pub const NEW_SET_POINT: u16 = 1 << 4;
    /// Profile position: change set immediately.
    pub const CHANGE_SET_IMMEDIATELY: u16 = 1 << 5;
    /// Profile position: the target is relative.
    pub const RELATIVE: u16 = 1 << 6;
    pub const HALT: u16 = 1 << 8;
}

impl State {
    /// The state a statusword reports (Table 30); `None` for a combination the table does not have.
    pub fn from_statusword(sw: u16) -> Option<Self> {
        Some(match (sw & 0x4F, sw & 0x6F) {
            (0x00, _) => State::NotReadyToSwitchOn,
            (0x40, _) => State::SwitchOnDisabled,
            (_, 0x21) => State::ReadyToSwitchOn,
            (_, 0x23) => State::SwitchedOn,
            (_, 0x27) => State::OperationEnabled,
            (_, 0x07) => State::QuickStopActive,
            (0x0F, _) => State::FaultReactionActive,
            (0x08, _) => State::Fault,
            _ => return None,
        })
    }

    /// The statusword bits 0..6 of the state (bit 4 "voltage enabled" set from ready to switch on
    /// up to operation enabled, as a drive with its DC link powered reports).
    pub fn statusword_bits(self) -> u16 {
        match self {
            State::NotReadyToSwitchOn => 0x0000,
            State::SwitchOnDisabled => 0x0040,
            State::ReadyToSwitchOn => 0x0031,
            State::SwitchedOn => 0x0033,
            State::OperationEnabled => 0x0037,
            State::QuickStopActive => 0x0017,
            State::FaultReactionActive => 0x001F,
            State::Fault => 0x0018,
        }
    }

    /// Power is on the motor: the drive follows set-points or decelerates under control.
    pub fn powered(self) -> bool {
        matches!(
            self,
            State::OperationEnabled | State::QuickStopActive | State::FaultReactionActive
        )
    }
}

/// What a controlword commands (Table 29), by its bits 7, 3, 2, 1, 0.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    Shutdown,
    /// Also "disable operation" (the same bits).
    SwitchOn,
    DisableVoltage,
    QuickStop,
    /// Also "switch on + enable operation" (the same bits).
    EnableOperation,
    FaultReset,
}

/// The command of a controlword, given the previous one (fault reset is an edge on bit 7).
pub fn decode_command(cw: u16, previous: u16) -> Option<Command> {
    if cw & 0x80 != 0 {
        return (previous & 0x80 == 0).then_some(Command::FaultReset);
    }
    let low = cw & 0x0F;
    Some(match low {
        _ if low & 0b0010 == 0 => Command::DisableVoltage,
        _ if low & 0b0110 == 0b0010 => Command::QuickStop,
        0b0110 | 0b1110 => Command::Shutdown,
        0b0111 => Command::SwitchOn,
        0b1111 => Command::EnableOperation,
        _ => return None,
    })
}

/// The drive's next state on `cmd` (Figure 8, transitions 2..16). Not ready to switch on leaves by
/// itself (transition 1), fault reaction by itself (14): the drive's own doing, not a command's.
pub fn transition(state: State, cmd: Command) -> State {
    use Command as C;
    use State as S;
    match (state, cmd) {
        (S::SwitchOnDisabled, C::Shutdown) => S::ReadyToSwitchOn, // 2
        (S::ReadyToSwitchOn, C::SwitchOn) => S::SwitchedOn,       // 3
        (S::ReadyToSwitchOn, C::EnableOperation) => S::OperationEnabled, // 3 + 4
        (S::SwitchedOn, C::EnableOperation) => S::OperationEnabled, // 4
        (S::OperationEnabled, C::SwitchOn) => S::SwitchedOn,      // 5
        (S::SwitchedOn, C::Shutdown) | (S::OperationEnabled, C::Shutdown) => S::ReadyToSwitchOn, // 6, 8
        (S::ReadyToSwitchOn | S::SwitchedOn | S::OperationEnabled, C::DisableVoltage) => {
            S::SwitchOnDisabled // 7, 9, 10
        }
        (S::ReadyToSwitchOn | S::SwitchedOn, C::QuickStop) => S::SwitchOnDisabled, // 7, 10
        (S::OperationEnabled, C::QuickStop) => S::QuickStopActive,                 // 11
        (S::QuickStopActive, C::DisableVoltage) => S::SwitchOnDisabled,            // 12
        (S::Fault, C::FaultReset) => S::SwitchOnDisabled,                          // 15
        (s, _) => s,
    }
}

/// The next controlword on the way from `state` to operation enabled; `None` when there, or when
/// only the drive can move on (not ready to switch on, fault reaction active).
pub fn command_toward(state: State) -> Option<u16> {
    match state {
        State::Fault => Some(control::FAULT_RESET),
        State::SwitchOnDisabled => Some(control::SHUTDOWN),
        State::ReadyToSwitchOn => Some(control::SWITCH_ON),
        State::SwitchedOn => Some(control::ENABLE_OPERATION),
        State::QuickStopActive => Some(control::DISABLE_VOLTAGE),
        State::OperationEnabled | State::NotReadyToSwitchOn | State::FaultReactionActive => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [State; 8] = [
        State::NotReadyToSwitchOn,
        State::SwitchOnDisabled,
        State::ReadyToSwitchOn,
        State::SwitchedOn,
        State::OperationEnabled,
        State::QuickStopActive,
        State::FaultReactionActive,
        State::Fault,
    ];

    #[test]
    fn statuswords_decode_to_their_state() {
        for s in ALL {
            // Bits above 6 (warning, remote, target reached ...) do not change the state.
            assert_eq!(
                State::from_statusword(s.statusword_bits() | 0x0680),
                Some(s)
            );
        }
        // Typical drive values: 0x0250 switch on disabled, 0x0237 operation enabled, 0x0218 fault.
        assert_eq!(
            State::from_statusword(0x0250),
            Some(State::SwitchOnDisabled)
        );
        assert_eq!(
            State::from_statusword(0x1637),
            Some(State::OperationEnabled)
        );
        assert_eq!(State::from_statusword(0x0218), Some(State::Fault));
    }

    #[test]
    fn the_host_reaches_operation_enabled_from_every_state_the_host_can_leave() {
        for start in ALL {
            let mut s = start;
            let mut prev = 0u16;
            for _ in 0..6 {
                let Some(cw) = command_toward(s) else { break };
                let cmd = decode_command(cw, prev).unwrap();
                s = transition(s, cmd);
                prev = cw;
            }
            let expect = match start {
                State::NotReadyToSwitchOn | State::FaultReactionActive => start,
                _ => State::OperationEnabled,
            };
            assert_eq!(s, expect, "from {start:?}");
        }
    }

    #[test]
    fn commands_of_table_29() {
        assert_eq!(decode_command(0x06, 0), Some(Command::Shutdown));
        assert_eq!(decode_command(0x07, 0), Some(Command::SwitchOn));
        assert_eq!(decode_command(0x0F, 0), Some(Command::EnableOperation));
        assert_eq!(decode_command(0x1F, 0), Some(Command::EnableOperation));
        assert_eq!(decode_command(0x02, 0), Some(Command::QuickStop));
        assert_eq!(decode_command(0x0B, 0), Some(Command::QuickStop));
        assert_eq!(decode_command(0x00, 0), Some(Command::DisableVoltage));
        assert_eq!(decode_command(0x80, 0), Some(Command::FaultReset));
        assert_eq!(decode_command(0x80, 0x80), None);
        assert_eq!(
            transition(State::OperationEnabled, Command::QuickStop),
            State::QuickStopActive
        );
        assert_eq!(
            transition(State::Fault, Command::EnableOperation),
            State::Fault
        );
    }
}
