//! NMT node control (COB-ID 0x000) and the NMT states a heartbeat reports (CiA 301, 7.2.8).

use crate::cob;
use crate::frame::Frame;

/// An NMT command from the master.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum NmtCommand {
    /// Enter Operational (PDOs run).
    Start = 0x01,
    /// Enter Stopped.
    Stop = 0x02,
    /// Enter Pre-operational (SDO only).
    EnterPreOperational = 0x80,
    /// Reset the application.
    ResetNode = 0x81,
    /// Reset communication: the node sends boot-up again.
    ResetCommunication = 0x82,
}

impl NmtCommand {
    /// The command frame for node `id` (0: all nodes).
    pub fn frame(self, id: u8) -> Frame {
        Frame::from_array(cob::NMT, [self as u8, id])
    }

    /// Decodes an NMT frame into (command, addressed node id).
    pub fn decode(f: &Frame) -> Option<(Self, u8)> {
        if f.id() != cob::NMT || f.data().len() != 2 {
            return None;
        }
        let cmd = match f.data()[0] {
            0x01 => Self::Start,
            0x02 => Self::Stop,
            0x80 => Self::EnterPreOperational,
            0x81 => Self::ResetNode,
            0x82 => Self::ResetCommunication,
            _ => return None,
        };
        Some((cmd, f.data()[1]))
    }

    /// Whether a command addressed to `target` concerns node `id`.
    pub fn addresses(target: u8, id: u8) -> bool {
        target == 0 || target == id
    }
}

/// The NMT state of a node as its heartbeat reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NmtState {
    /// Boot-up message (0x00): the node has just (re)started.
    BootUp,
    /// Stopped (0x04).
    Stopped,
    /// Operational (0x05).
    Operational,
    /// Pre-operational (0x7F).
    PreOperational,
}

impl NmtState {
    /// The heartbeat byte.
    pub fn code(self) -> u8 {
        match self {
            Self::BootUp => 0x00,
            Self::Stopped => 0x04,
            Self::Operational => 0x05,
            Self::PreOperational => 0x7F,
        }
    }

    /// The heartbeat (or boot-up) frame of node `id` in this state.
    pub fn heartbeat(self, id: u8) -> Frame {
        Frame::from_array(cob::heartbeat(id), [self.code()])
    }

    /// Decodes a heartbeat frame into (node id, state).
    pub fn decode(f: &Frame) -> Option<(u8, Self)> {
        let id = f.id().checked_sub(0x700)?;
        if !(1..=127).contains(&id) || f.data().len() != 1 {
            return None;
        }
        // The toggle bit (0x80) is only used by node guarding.
        let state = match f.data()[0] & 0x7F {
            0x00 => Self::BootUp,
            0x04 => Self::Stopped,
            0x05 => Self::Operational,
            0x7F => Self::PreOperational,
            _ => return None,
        };
        Some((id as u8, state))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn command_and_heartbeat_frames_round_trip() {
        let f = NmtCommand::ResetCommunication.frame(0);
        assert_eq!(f.to_string(), "000#8200");
        assert_eq!(
            NmtCommand::decode(&f),
            Some((NmtCommand::ResetCommunication, 0))
        );
        let hb = NmtState::Operational.heartbeat(2);
        assert_eq!(hb.to_string(), "702#05");
        assert_eq!(NmtState::decode(&hb), Some((2, NmtState::Operational)));
        assert_eq!(
            NmtState::decode(&Frame::from_array(0x701, [0x00])),
            Some((1, NmtState::BootUp))
        );
        assert_eq!(NmtState::decode(&Frame::from_array(0x701, [0x33])), None);
        assert!(NmtCommand::addresses(0, 5) && NmtCommand::addresses(5, 5));
        assert!(!NmtCommand::addresses(4, 5));
    }
}
