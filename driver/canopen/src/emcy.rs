//! Emergency messages (CiA 301, 7.2.7): error code, error register, 5 vendor bytes.

use crate::frame::Frame;

/// An EMCY message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Emcy {
    /// Emergency error code (0x0000: error reset / no error).
    pub code: u16,
    /// Error register 0x1001.
    pub register: u8,
    /// Manufacturer-specific bytes.
    pub vendor: [u8; 5],
}

impl Emcy {
    /// Drive over-current (CiA 402 0x2310).
    pub const OVERCURRENT: u16 = 0x2310;
    /// Following/velocity error too large (CiA 402 0x8611).
    pub const FOLLOWING_ERROR: u16 = 0x8611;
    /// Sync or RPDO timeout, "communication: RPDO timeout" (CiA 301 0x8250).
    pub const RPDO_TIMEOUT: u16 = 0x8250;
    /// Heartbeat consumer timeout (CiA 301 0x8130, life guard / heartbeat error).
    pub const HEARTBEAT: u16 = 0x8130;

    /// Encodes with COB-ID `cob`.
    pub fn frame(&self, cob: u16) -> Frame {
        let c = self.code.to_le_bytes();
        let v = self.vendor;
        Frame::from_array(
            cob,
            [c[0], c[1], self.register, v[0], v[1], v[2], v[3], v[4]],
        )
    }

    /// Decodes an 8-byte payload.
    pub fn decode(d: &[u8]) -> Option<Self> {
        (d.len() == 8).then(|| Self {
            code: u16::from_le_bytes([d[0], d[1]]),
            register: d[2],
            vendor: [d[3], d[4], d[5], d[6], d[7]],
        })
    }

    /// The error-code class of CiA 301 table 21 (by the high byte), or the exact
    /// meaning for the codes this rig uses.
    pub fn description(&self) -> &'static str {
        match self.code {
            0x0000 => "error reset or no error",
            Self::OVERCURRENT => "continuous over-current (device output side)",
            Self::FOLLOWING_ERROR => "velocity following error",
            Self::RPDO_TIMEOUT => "RPDO timeout",
            Self::HEARTBEAT => "life guard or heartbeat error",
            c => match c >> 8 {
                0x10 => "generic error",
                0x20..=0x2F => "current",
                0x30..=0x3F => "voltage",
                0x40..=0x4F => "temperature",
                0x50 => "device hardware",
                0x60..=0x6F => "device software",
                0x70 => "additional modules",
                0x80..=0x8F => "monitoring / communication",
                0x90 => "external error",
                0xF0 => "additional functions",
                0xFF => "device specific",
                _ => "unknown error code",
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_names_the_class() {
        let e = Emcy {
            code: Emcy::RPDO_TIMEOUT,
            register: 0x11,
            vendor: [1, 2, 3, 4, 5],
        };
        assert_eq!(e.frame(0x81).to_string(), "081#5082110102030405");
        assert_eq!(Emcy::decode(e.frame(0x81).data()), Some(e));
        assert_eq!(e.description(), "RPDO timeout");
        let t = Emcy {
            code: 0x4210,
            register: 0x09,
            vendor: [0; 5],
        };
        assert_eq!(t.description(), "temperature");
    }
}
