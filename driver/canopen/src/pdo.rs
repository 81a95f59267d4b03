//! The rig's process data objects, as mapped in the EDS files under `vcan-sim/`.

use std::fmt;

use crate::frame::Frame;
use crate::od::{self, Address};

/// One PDO mapping entry (CiA 301 7.4.8.10 / 7.4.8.11, sub-indices 1..=64 of 0x1600..
/// and 0x1A00..): the mapped object and its length in bits, carried as the UNSIGNED32
/// `index << 16 | sub-index << 8 | length`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Mapped {
    /// The mapped object.
    pub addr: Address,
    /// Its length in bits.
    pub bits: u8,
}

impl Mapped {
    /// `index:sub` of `bits` bits.
    pub const fn new(index: u16, sub: u8, bits: u8) -> Self {
        Self {
            addr: Address { index, sub },
            bits,
        }
    }

    /// The mapping entry value `index << 16 | sub << 8 | bits`.
    pub const fn value(self) -> u32 {
        (self.addr.index as u32) << 16 | (self.addr.sub as u32) << 8 | self.bits as u32
    }

    /// The entry of a mapping value.
    pub const fn from_value(v: u32) -> Self {
        Self::new((v >> 16) as u16, (v >> 8) as u8, v as u8)
    }
}

impl fmt::Display for Mapped {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{:#06x}:{:02x} ({} bits)",
            self.addr.index, self.addr.sub, self.bits
        )
    }
}

/// Drive TPDO1's mapping as [`DriveTpdo1`] decodes it: 0x6041 (16 bits), 0x6064 (32).
pub const DRIVE_TPDO1_MAPPING: [Mapped; 2] = [
    Mapped::new(od::STATUSWORD.index, 0, 16),
    Mapped::new(od::POSITION_ACTUAL.index, 0, 32),
];
/// Drive TPDO2's mapping as [`DriveTpdo2`] decodes it: 0x606C (32 bits).
pub const DRIVE_TPDO2_MAPPING: [Mapped; 1] = [Mapped::new(od::VELOCITY_ACTUAL.index, 0, 32)];
/// Drive RPDO1's mapping as [`DriveRpdo1`] encodes it: 0x6040 (16 bits), 0x60FF (32).
pub const DRIVE_RPDO1_MAPPING: [Mapped; 2] = [
    Mapped::new(od::CONTROLWORD.index, 0, 16),
    Mapped::new(od::TARGET_VELOCITY.index, 0, 32),
];
/// Encoder TPDO1's mapping as [`EncoderTpdo1`] decodes it: 0x6004 (32 bits).
pub const ENCODER_TPDO1_MAPPING: [Mapped; 1] = [Mapped::new(od::ENCODER_POSITION.index, 0, 32)];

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

    #[test]
    fn mapping_entries_are_index_sub_bits() {
        assert_eq!(DRIVE_TPDO1_MAPPING[1].value(), 0x6064_0020);
        assert_eq!(Mapped::from_value(0x6041_0010), DRIVE_TPDO1_MAPPING[0]);
        assert_eq!(
            Mapped::new(0x1018, 4, 32).to_string(),
            "0x1018:04 (32 bits)"
        );
        // The layouts' lengths are the codecs' payloads.
        let bytes = |m: &[Mapped]| m.iter().map(|e| usize::from(e.bits) / 8).sum::<usize>();
        assert_eq!(bytes(&DRIVE_TPDO1_MAPPING), DriveTpdo1::LEN);
        assert_eq!(bytes(&DRIVE_TPDO2_MAPPING), DriveTpdo2::LEN);
        assert_eq!(bytes(&DRIVE_RPDO1_MAPPING), DriveRpdo1::LEN);
        assert_eq!(bytes(&ENCODER_TPDO1_MAPPING), EncoderTpdo1::LEN);
    }
}
