//! The segments of a segmented SDO transfer (CiA 301, 7.2.4.3.4 to .9): after an
//! initiate without the expedited bit, the data goes in segments of up to 7 bytes, each
//! with a toggle bit `t` that alternates from 0, the number `n` of bytes of the 7 that
//! carry no data, and the `c` bit on the last segment.
//!
//! Command bytes: download segment request `000t nnnc`, its response `001t 0000`;
//! upload segment request `011t 0000`, its response `000t nnnc`.

/// Data bytes a segment carries at most.
pub const SEGMENT_BYTES: usize = 7;

/// The longest transfer this crate's client and the simulator's server take, bytes: far
/// more than any device name or version string, and a bound on what a misbehaving node
/// can make the client allocate (beyond: abort 0x05040005, out of memory).
pub const MAX_TRANSFER: usize = 64 * 1024;

/// One segment's data: up to 7 bytes, its toggle bit and whether it is the last.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Segment {
    /// The toggle bit `t`: 0 on the first segment, alternating after.
    pub toggle: bool,
    /// The `c` bit: no more segments follow.
    pub last: bool,
    data: [u8; SEGMENT_BYTES],
    len: u8,
}

impl Segment {
    /// A segment of `data` (at most 7 bytes; `None` beyond).
    pub fn new(toggle: bool, data: &[u8], last: bool) -> Option<Self> {
        if data.len() > SEGMENT_BYTES {
            return None;
        }
        let mut d = [0; SEGMENT_BYTES];
        d[..data.len()].copy_from_slice(data);
        Some(Self {
            toggle,
            last,
            data: d,
            len: data.len() as u8,
        })
    }

    /// The data bytes (`7 - n` of them).
    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    /// The 8-byte payload with command specifier `cs` (0 for a download segment
    /// request and an upload segment response).
    pub(crate) fn payload(&self, cs: u8) -> [u8; 8] {
        let n = SEGMENT_BYTES as u8 - self.len;
        let mut b = [0; 8];
        b[0] = cs << 5 | u8::from(self.toggle) << 4 | n << 1 | u8::from(self.last);
        b[1..].copy_from_slice(&self.data);
        b
    }

    /// Decodes an 8-byte segment payload (its command specifier already checked).
    pub(crate) fn decode(d: &[u8; 8]) -> Self {
        let n = (d[0] >> 1) & 0x7;
        let len = SEGMENT_BYTES as u8 - n;
        let mut data = [0; SEGMENT_BYTES];
        data.copy_from_slice(&d[1..]);
        Self {
            toggle: d[0] & 0x10 != 0,
            last: d[0] & 0x01 != 0,
            data,
            len,
        }
    }
}

/// The toggle-only command byte of a download segment response (`cs` 1) or an upload
/// segment request (`cs` 3).
pub(crate) fn toggle_byte(cs: u8, toggle: bool) -> u8 {
    cs << 5 | u8::from(toggle) << 4
}

#[cfg(test)]
mod tests {
    use super::*;

    /// CiA 301's layout: 7 data bytes with n = 0 and c = 0; a last segment of 3 bytes
    /// with n = 4 and c = 1, toggle set: 0x19.
    #[test]
    fn segments_carry_the_toggle_the_unused_count_and_the_last_bit() {
        let s = Segment::new(false, b"vcan-si", false).unwrap();
        assert_eq!(
            s.payload(0),
            [0x00, b'v', b'c', b'a', b'n', b'-', b's', b'i']
        );
        let s = Segment::new(true, b"abc", true).unwrap();
        let p = s.payload(0);
        assert_eq!(p, [0x19, b'a', b'b', b'c', 0, 0, 0, 0]);
        assert_eq!(Segment::decode(&p), s);
        assert_eq!(Segment::decode(&p).data(), b"abc");
        assert!(Segment::new(false, b"12345678", false).is_none());
        assert_eq!(toggle_byte(3, true), 0x70);
        assert_eq!(toggle_byte(1, false), 0x20);
    }
}
