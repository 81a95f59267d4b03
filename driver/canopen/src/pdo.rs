//! The rig's process data objects, as mapped in the EDS files under `vcan-sim/`.

use crate::frame::Frame;

/// Drive TPDO1 (0x180 + drive id): statusword 0x6041 (u16) + position actual value
/// 0x6064 (i32, motor encoder increments).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveTpdo1 {
    /// Statusword.
    pub statusword: u16,
    /// Position actual value, increments.
    pub position_inc: i32,
}

/// Drive TPDO2 (0x280 + drive id): velocity actual value 0x606C (i32, motor rpm).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveTpdo2 {
    /// Velocity actual value, motor rpm.
    pub velocity_rpm: i32,
}

/// Encoder TPDO1 (0x180 + encoder id): position value 0x6004 (i32, micrometres).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EncoderTpdo1 {
    /// Handle position, micrometres.
    pub position_um: i32,
}

/// Drive RPDO1 (0x200 + drive id): controlword 0x6040 (u16) + target velocity 0x60FF
/// (i32, motor rpm).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveRpdo1 {
    /// Controlword.
    pub controlword: u16,
    /// Target velocity, motor rpm.
    pub target_rpm: i32,
}

fn i32_at(d: &[u8], at: usize) -> i32 {
    i32::from_le_bytes([d[at], d[at + 1], d[at + 2], d[at + 3]])
}

impl DriveTpdo1 {
    /// Payload length, bytes.
    pub const LEN: usize = 6;

    /// Encodes with COB-ID `cob`.
    pub fn frame(&self, cob: u16) -> Frame {
        let s = self.statusword.to_le_bytes();
        let p = self.position_inc.to_le_bytes();
        Frame::from_array(cob, [s[0], s[1], p[0], p[1], p[2], p[3]])
    }
    /// Decodes a 6-byte payload.
    pub fn decode(d: &[u8]) -> Option<Self> {
        (d.len() == Self::LEN).then(|| Self {
            statusword: u16::from_le_bytes([d[0], d[1]]),
            position_inc: i32_at(d, 2),
        })
    }
}

impl DriveTpdo2 {
    /// Payload length, bytes.
    pub const LEN: usize = 4;

    /// Encodes with COB-ID `cob`.
    pub fn frame(&self, cob: u16) -> Frame {
        Frame::from_array(cob, self.velocity_rpm.to_le_bytes())
    }
    /// Decodes a 4-byte payload.
    pub fn decode(d: &[u8]) -> Option<Self> {
        (d.len() == Self::LEN).then(|| Self {
            velocity_rpm: i32_at(d, 0),
        })
    }
}

impl EncoderTpdo1 {
    /// Payload length, bytes.
    pub const LEN: usize = 4;

    /// Encodes with COB-ID `cob`.
    pub fn frame(&self, cob: u16) -> Frame {
        Frame::from_array(cob, self.position_um.to_le_bytes())
    }
    /// Decodes a 4-byte payload.
    pub fn decode(d: &[u8]) -> Option<Self> {
        (d.len() == Self::LEN).then(|| Self {
            position_um: i32_at(d, 0),
        })
    }
}

impl DriveRpdo1 {
    /// Payload length, bytes.
    pub const LEN: usize = 6;

    /// Encodes with COB-ID `cob`.
    pub fn frame(&self, cob: u16) -> Frame {
        let c = self.controlword.to_le_bytes();
        let v = self.target_rpm.to_le_bytes();
        Frame::from_array(cob, [c[0], c[1], v[0], v[1], v[2], v[3]])
    }
    /// Decodes a 6-byte payload.
    pub fn decode(d: &[u8]) -> Option<Self> {
        (d.len() == Self::LEN).then(|| Self {
            controlword: u16::from_le_bytes([d[0], d[1]]),
            target_rpm: i32_at(d, 2),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payloads_are_little_endian_and_round_trip() {
        let t = DriveTpdo1 {
            statusword: 0x0637,
            position_inc: -2,
        };
        assert_eq!(t.frame(0x181).to_string(), "181#3706FEFFFFFF");
        assert_eq!(DriveTpdo1::decode(t.frame(0x181).data()), Some(t));
        let r = DriveRpdo1 {
            controlword: 0x000F,
            target_rpm: 1000,
        };
        assert_eq!(r.frame(0x201).to_string(), "201#0F00E8030000");
        assert_eq!(DriveRpdo1::decode(r.frame(0x201).data()), Some(r));
        let v = DriveTpdo2 { velocity_rpm: -300 };
        assert_eq!(DriveTpdo2::decode(v.frame(0x281).data()), Some(v));
        let e = EncoderTpdo1 { position_um: 7250 };
        assert_eq!(e.frame(0x182).to_string(), "182#521C0000");
        assert_eq!(EncoderTpdo1::decode(e.frame(0x182).data()), Some(e));
        // A wrong length is not a PDO of this mapping.
        assert_eq!(DriveTpdo1::decode(&[0; 4]), None);
    }
}
