//! The CiA 402 drive state machine (IEC 61800-7-201, "device control"): states decoded
//! from the statusword 0x6041, commands encoded in the controlword 0x6040, and the
//! transitions a drive makes, which the simulator runs and the driver follows.

use std::fmt;

/// A drive state of the CiA 402 state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum State {
    /// Not ready to switch on (initialising).
    NotReadyToSwitchOn,
    /// Switch on disabled (no high voltage to the motor allowed).
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on (power stage on, not tracking).
    SwitchedOn,
    /// Operation enabled: the drive tracks its target.
    OperationEnabled,
    /// Quick stop active: decelerating or held at zero.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault.
    Fault,
}

impl State {
    /// Decodes a statusword with the standard masks (0x4F for the states with bit 5
    /// "don't care", 0x6F for the others).
    pub fn from_statusword(sw: u16) -> Option<Self> {
        Some(match (sw & 0x4F, sw & 0x6F) {
            (0x00, _) => Self::NotReadyToSwitchOn,
            (0x40, _) => Self::SwitchOnDisabled,
            (0x0F, _) => Self::FaultReactionActive,
            (0x08, _) => Self::Fault,
            (_, 0x21) => Self::ReadyToSwitchOn,
            (_, 0x23) => Self::SwitchedOn,
            (_, 0x27) => Self::OperationEnabled,
            (_, 0x07) => Self::QuickStopActive,
            _ => return None,
        })
    }

    /// The state bits of the statusword (bits 0-3, 5, 6), plus bit 4 "voltage enabled"
    /// in the powered states.
    pub fn statusword_bits(self) -> u16 {
        match self {
            Self::NotReadyToSwitchOn => 0x00,
            Self::SwitchOnDisabled => 0x40,
            Self::ReadyToSwitchOn => 0x21,
            Self::SwitchedOn => 0x33,
            Self::OperationEnabled => 0x37,
            Self::QuickStopActive => 0x17,
            Self::FaultReactionActive => 0x0F,
            Self::Fault => 0x08,
        }
    }

    /// The controlword a master sends to move one step towards Operation enabled
    /// (`None` in Fault: that needs an explicit fault reset by the operator).
    pub fn next_towards_enabled(self) -> Option<u16> {
        match self {
            Self::NotReadyToSwitchOn | Self::FaultReactionActive | Self::Fault => None,
            Self::SwitchOnDisabled => Some(Controlword::SHUTDOWN),
            Self::ReadyToSwitchOn => Some(Controlword::SWITCH_ON),
            Self::SwitchedOn | Self::OperationEnabled => Some(Controlword::ENABLE_OPERATION),
            // Leave quick stop through Switch on disabled (quick stop option code 2/6).
            Self::QuickStopActive => Some(Controlword::DISABLE_VOLTAGE),
        }
    }
}

impl fmt::Display for State {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::NotReadyToSwitchOn => "not ready to switch on",
            Self::SwitchOnDisabled => "switch on disabled",
            Self::ReadyToSwitchOn => "ready to switch on",
            Self::SwitchedOn => "switched on",
            Self::OperationEnabled => "operation enabled",
            Self::QuickStopActive => "quick stop active",
            Self::FaultReactionActive => "fault reaction active",
            Self::Fault => "fault",
        })
    }
}

/// Statusword bit 9: remote (the drive follows the bus).
pub const STATUSWORD_REMOTE: u16 = 1 << 9;

/// Statusword bit 10, target reached: in Quick stop active, the drive has halted.
pub const STATUSWORD_TARGET_REACHED: u16 = 1 << 10;
/// Statusword bit 7: warning.
pub const STATUSWORD_WARNING: u16 = 1 << 7;

/// Controlword commands (device control commands of CiA 402).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Controlword;

impl Controlword {
    /// Shutdown: to Ready to switch on.
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on: to Switched on.
    pub const SWITCH_ON: u16 = 0x0007;
    /// Enable operation: to Operation enabled.
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Quick stop.
    pub const QUICK_STOP: u16 = 0x0002;
    /// Disable voltage: to Switch on disabled.
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Fault reset (acts on the rising edge of bit 7).
    pub const FAULT_RESET: u16 = 0x0080;
}

/// A decoded device control command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Shutdown.
    Shutdown,
    /// Switch on (also "disable operation").
    SwitchOn,
    /// Enable operation.
    EnableOperation,
    /// Quick stop.
    QuickStop,
    /// Disable voltage.
    DisableVoltage,
    /// Bit 7 set (a reset on its rising edge).
    FaultReset,
    /// A bit pattern that is no command.
    None,
}

impl Command {
    /// Decodes a controlword by the masks of CiA 402 table 30.
    pub fn decode(cw: u16) -> Self {
        if cw & 0x80 != 0 {
            Self::FaultReset
        } else if cw & 0x02 == 0 {
            Self::DisableVoltage
        } else if cw & 0x06 == 0x02 {
            Self::QuickStop
        } else if cw & 0x0F == 0x06 {
            Self::Shutdown
        } else if cw & 0x0F == 0x07 {
            Self::SwitchOn
        } else if cw & 0x0F == 0x0F {
            Self::EnableOperation
        } else {
            Self::None
        }
    }
}

/// The transition a drive makes on controlword `cw` (previous controlword `prev`, for
/// the fault reset edge). Internal events (initialisation done, a fault, the end of a
/// quick stop) are the drive's own business, not decided here.
pub fn transition(state: State, cw: u16, prev: u16) -> State {
    use State::*;
    match (state, Command::decode(cw)) {
        (Fault, Command::FaultReset) if prev & 0x80 == 0 => SwitchOnDisabled,
        (Fault | FaultReactionActive | NotReadyToSwitchOn, _) => state,
        (_, Command::DisableVoltage) => SwitchOnDisabled,
        (OperationEnabled, Command::QuickStop) => QuickStopActive,
        (ReadyToSwitchOn | SwitchedOn, Command::QuickStop) => SwitchOnDisabled,
        (QuickStopActive, _) => QuickStopActive,
        (SwitchOnDisabled, Command::Shutdown) => ReadyToSwitchOn,
        (SwitchedOn | OperationEnabled, Command::Shutdown) => ReadyToSwitchOn,
        (ReadyToSwitchOn, Command::SwitchOn) => SwitchedOn,
        (OperationEnabled, Command::SwitchOn) => SwitchedOn,
        (SwitchedOn, Command::EnableOperation) => OperationEnabled,
        _ => state,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The masks and values of the table (CiA 402, statusword states).
    #[test]
    fn statusword_states_decode_with_the_standard_masks() {
        let cases = [
            (0x0000, State::NotReadyToSwitchOn),
            (0x0040, State::SwitchOnDisabled),
            (0x0021, State::ReadyToSwitchOn),
            (0x0023, State::SwitchedOn),
            (0x0027, State::OperationEnabled),
            (0x0007, State::QuickStopActive),
            (0x000F, State::FaultReactionActive),
            (0x0008, State::Fault),
            // EPOS-style statuswords with voltage enabled, remote and target reached.
            (0x0637, State::OperationEnabled),
            (0x0240, State::SwitchOnDisabled),
            (0x0217, State::QuickStopActive),
        ];
        for (sw, want) in cases {
            assert_eq!(State::from_statusword(sw), Some(want), "{sw:#06x}");
        }
        for s in [
            State::NotReadyToSwitchOn,
            State::SwitchOnDisabled,
            State::ReadyToSwitchOn,
            State::SwitchedOn,
            State::OperationEnabled,
            State::QuickStopActive,
            State::FaultReactionActive,
            State::Fault,
        ] {
            let sw = s.statusword_bits() | STATUSWORD_REMOTE;
            assert_eq!(State::from_statusword(sw), Some(s));
        }
    }

    #[test]
    fn the_enable_sequence_and_the_stops() {
        let mut s = State::SwitchOnDisabled;
        let mut prev = 0;
        let mut steps = 0;
        while s != State::OperationEnabled {
            let cw = s.next_towards_enabled().unwrap();
            s = transition(s, cw, prev);
            prev = cw;
            steps += 1;
            assert!(steps <= 3, "stuck in {s}");
        }
        assert_eq!(steps, 3);
        assert_eq!(
            transition(s, Controlword::QUICK_STOP, prev),
            State::QuickStopActive
        );
        assert_eq!(
            transition(State::QuickStopActive, Controlword::ENABLE_OPERATION, 2),
            State::QuickStopActive
        );
        assert_eq!(
            transition(State::QuickStopActive, Controlword::DISABLE_VOLTAGE, 2),
            State::SwitchOnDisabled
        );
        assert_eq!(
            transition(s, Controlword::DISABLE_VOLTAGE, prev),
            State::SwitchOnDisabled
        );
    }

    #[test]
    fn fault_reset_needs_a_rising_edge() {
        let r = Controlword::FAULT_RESET;
        assert_eq!(transition(State::Fault, r, 0), State::SwitchOnDisabled);
        assert_eq!(transition(State::Fault, r, r), State::Fault);
        assert_eq!(
            transition(State::Fault, Controlword::ENABLE_OPERATION, 0),
            State::Fault
        );
        assert_eq!(State::Fault.next_towards_enabled(), None);
    }
}
