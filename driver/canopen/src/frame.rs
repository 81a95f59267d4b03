//! A classic CAN 2.0A data frame: 11-bit identifier, up to 8 data bytes.

use std::fmt;

/// The largest standard (11-bit) identifier.
pub const MAX_STANDARD_ID: u16 = 0x7FF;

/// A CAN data frame with a standard identifier (CANopen uses only these). `Copy` and
/// fixed-size, so the control loop moves frames without allocating.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Frame {
    id: u16,
    len: u8,
    data: [u8; 8],
}

/// Why a frame could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The identifier does not fit in 11 bits.
    #[error("CAN id {0:#x} is not a standard 11-bit identifier (at most 0x7FF)")]
    Id(u32),
    /// More than 8 data bytes.
    #[error("a classic CAN frame carries at most 8 data bytes, got {0}")]
    Len(usize),
}

impl Frame {
    /// A frame with identifier `id` and payload `data`.
    pub fn new(id: u16, data: &[u8]) -> Result<Self, FrameError> {
        if id > MAX_STANDARD_ID {
            return Err(FrameError::Id(id.into()));
        }
        if data.len() > 8 {
            return Err(FrameError::Len(data.len()));
        }
        let mut buf = [0u8; 8];
        buf[..data.len()].copy_from_slice(data);
        Ok(Self {
            id,
            len: data.len() as u8,
            data: buf,
        })
    }

    /// A frame from a payload whose size is known to be valid at compile time.
    pub fn from_array<const N: usize>(id: u16, data: [u8; N]) -> Self {
        const { assert!(N <= 8) };
        Self::new(id & MAX_STANDARD_ID, &data).expect("id masked, length checked")
    }

    /// The 11-bit identifier (COB-ID).
    pub fn id(&self) -> u16 {
        self.id
    }

    /// The payload.
    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }

    /// Bits on the wire, worst case with stuff bits (standard frame: 47 + 8 n, plus up
    /// to (34 + 8 n - 1) / 4 stuff bits). Used for bus-load figures.
    pub fn wire_bits_max(&self) -> u32 {
        let n = u32::from(self.len);
        47 + 8 * n + (34 + 8 * n - 1) / 4
    }

    /// Bits on the wire without stuff bits.
    pub fn wire_bits_min(&self) -> u32 {
        47 + 8 * u32::from(self.len)
    }
}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

impl fmt::Display for Frame {
    /// candump's notation: `181#2700D0070000`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:03X}#", self.id)?;
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_extended_ids_and_long_payloads() {
        assert_eq!(Frame::new(0x800, &[]), Err(FrameError::Id(0x800)));
        assert_eq!(Frame::new(0x100, &[0; 9]), Err(FrameError::Len(9)));
    }

    #[test]
    fn displays_like_candump() {
        let f = Frame::new(0x181, &[0x27, 0x00, 0xD0, 0x07]).unwrap();
        assert_eq!(f.to_string(), "181#2700D007");
        assert_eq!(f.data(), &[0x27, 0x00, 0xD0, 0x07]);
    }

    /// Bosch CAN 2.0 spec: an 8-byte standard frame is 111 bits unstuffed and at most
    /// 135 with stuffing (the 111-135 us at 1 Mbit/s).
    #[test]
    fn wire_bits_of_an_eight_byte_frame() {
        let f = Frame::new(0x201, &[0; 8]).unwrap();
        assert_eq!((f.wire_bits_min(), f.wire_bits_max()), (111, 135));
    }
}
