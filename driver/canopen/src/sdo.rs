//! SDO transfers (CiA 301, 7.2.4): expedited (up to 4 bytes in the initiate),
//! segmented (7-byte segments with a toggle bit, [`segmented`]) and abort (0x80 with a
//! 4-byte [`AbortCode`]). The codec serves the driver's client ([`SdoClient`]) and the
//! simulator's server; block transfers are not implemented (a server answers them with
//! abort 0x05040001, command specifier unknown).

mod abort;
mod client;
pub mod segmented;

pub use abort::AbortCode;
pub use client::{SdoClient, SdoError};
pub use segmented::{MAX_TRANSFER, SEGMENT_BYTES, Segment};

use crate::cob;
use crate::frame::Frame;
use crate::od::Address;

/// Up to four little-endian bytes of an expedited transfer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Value {
    bytes: [u8; 4],
    len: u8,
}

impl Value {
    /// From raw bytes (1..=4).
    pub fn from_bytes(b: &[u8]) -> Option<Self> {
        if b.is_empty() || b.len() > 4 {
            return None;
        }
        let mut bytes = [0; 4];
        bytes[..b.len()].copy_from_slice(b);
        Some(Self {
            bytes,
            len: b.len() as u8,
        })
    }
    /// An `i8`.
    pub fn i8(v: i8) -> Self {
        Self::from_bytes(&v.to_le_bytes()).expect("1 byte")
    }
    /// A `u8`.
    pub fn u8(v: u8) -> Self {
        Self::from_bytes(&[v]).expect("1 byte")
    }
    /// A `u16`.
    pub fn u16(v: u16) -> Self {
        Self::from_bytes(&v.to_le_bytes()).expect("2 bytes")
    }
    /// A `u32`.
    pub fn u32(v: u32) -> Self {
        Self::from_bytes(&v.to_le_bytes()).expect("4 bytes")
    }
    /// An `i32`.
    pub fn i32(v: i32) -> Self {
        Self::from_bytes(&v.to_le_bytes()).expect("4 bytes")
    }
    /// The bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.bytes[..self.len as usize]
    }
    /// Zero-extended to `u32` (the server may send fewer bytes than 4).
    pub fn as_u32(&self) -> u32 {
        u32::from_le_bytes(self.bytes)
    }
    /// Sign-extended from its own width.
    pub fn as_i64(&self) -> i64 {
        match self.len {
            1 => i64::from(self.bytes[0] as i8),
            2 => i64::from(i16::from_le_bytes([self.bytes[0], self.bytes[1]])),
            _ => i64::from(i32::from_le_bytes(self.bytes)),
        }
    }
}

/// A request from client to server (COB-ID 0x600 + node).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// Expedited download (write) initiate, data in the request (`001 0 nn 1 1`).
    Download(Address, Value),
    /// Segmented download initiate (`001 0 00 0 s`): the data follows in
    /// [`Request::DownloadSegment`]s; the size in bytes when indicated (`s` = 1).
    DownloadInitiate(Address, Option<u32>),
    /// A download segment (`000 t nnn c`).
    DownloadSegment(Segment),
    /// Upload (read) initiate (`010 00000`).
    Upload(Address),
    /// Upload segment request (`011 t 0000`).
    UploadSegment {
        /// The toggle bit: 0 on the first request, alternating after.
        toggle: bool,
    },
    /// Anything else (block transfers, an unknown command specifier): the server aborts
    /// with [`AbortCode::COMMAND_SPECIFIER`]. Encoded as a block download initiate.
    Unsupported(Address),
    /// The client aborts (`100 00000`, the 4-byte code in bytes 4..8).
    Abort(Address, AbortCode),
}

/// A response from server to client (COB-ID 0x580 + node).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Response {
    /// Download initiate confirmed (0x60), expedited or segmented.
    Downloaded(Address),
    /// A download segment confirmed (`001 t 0000`).
    DownloadSegmentAck {
        /// The toggle bit of the segment confirmed.
        toggle: bool,
    },
    /// Expedited upload data (`010 0 nn 1 s`).
    Uploaded(Address, Value),
    /// Segmented upload initiate (`010 0 00 0 s`): the data follows in segments; its
    /// size in bytes when indicated.
    UploadInitiate(Address, Option<u32>),
    /// An upload segment (`000 t nnn c`).
    UploadSegment(Segment),
    /// Transfer aborted (0x80).
    Abort(Address, AbortCode),
}

impl Response {
    /// The object the response names: `None` for a segment's (segments carry none).
    pub fn address(&self) -> Option<Address> {
        match self {
            Self::Downloaded(a)
            | Self::Uploaded(a, _)
            | Self::UploadInitiate(a, _)
            | Self::Abort(a, _) => Some(*a),
            Self::DownloadSegmentAck { .. } | Self::UploadSegment(_) => None,
        }
    }
}

fn address(d: &[u8]) -> Address {
    Address {
        index: u16::from_le_bytes([d[1], d[2]]),
        sub: d[3],
    }
}

fn put_address(buf: &mut [u8; 8], a: Address) {
    buf[1..3].copy_from_slice(&a.index.to_le_bytes());
    buf[3] = a.sub;
}

/// Expedited command byte with size indicated: `base | (4 - n) << 2`.
fn expedited(base: u8, v: &Value) -> u8 {
    base | ((4 - v.len) << 2)
}

/// The size of a segmented initiate (bytes 4..8) when `s` (bit 0) indicates it.
fn size_of(d: &[u8]) -> Option<u32> {
    (d[0] & 0x01 != 0).then(|| u32::from_le_bytes([d[4], d[5], d[6], d[7]]))
}

fn put_size(buf: &mut [u8; 8], size: Option<u32>) {
    if let Some(n) = size {
        buf[0] |= 0x01;
        buf[4..].copy_from_slice(&n.to_le_bytes());
    }
}

fn value_of(cmd: u8, d: &[u8]) -> Option<Value> {
    // e = 1 (expedited); s = 1: n = 4 - bits 3..2; s = 0: size unspecified, 4 bytes.
    if cmd & 0x02 == 0 {
        return None;
    }
    let n = if cmd & 0x01 != 0 {
        4 - ((cmd >> 2) & 0x3)
    } else {
        4
    };
    Value::from_bytes(&d[4..4 + n as usize])
}

fn code_of(d: &[u8]) -> AbortCode {
    AbortCode(u32::from_le_bytes([d[4], d[5], d[6], d[7]]))
}

impl Request {
    /// The request frame to node `node`.
    pub fn frame(&self, node: u8) -> Frame {
        let mut b = [0u8; 8];
        match self {
            Self::Download(a, v) => {
                b[0] = expedited(0x23, v);
                put_address(&mut b, *a);
                b[4..4 + v.bytes().len()].copy_from_slice(v.bytes());
            }
            Self::DownloadInitiate(a, size) => {
                b[0] = 0x20;
                put_address(&mut b, *a);
                put_size(&mut b, *size);
            }
            Self::DownloadSegment(s) => b = s.payload(0),
            Self::Upload(a) => {
                b[0] = 0x40;
                put_address(&mut b, *a);
            }
            Self::UploadSegment { toggle } => b[0] = segmented::toggle_byte(3, *toggle),
            Self::Unsupported(a) => {
                b[0] = 0xC0; // block download initiate
                put_address(&mut b, *a);
            }
            Self::Abort(a, code) => {
                b[0] = 0x80;
                put_address(&mut b, *a);
                b[4..].copy_from_slice(&code.0.to_le_bytes());
            }
        }
        Frame::from_array(cob::sdo_rx(node), b)
    }

    /// Decodes a request payload (the server side). `None` if it is not 8 bytes.
    pub fn decode(d: &[u8]) -> Option<Self> {
        let d: &[u8; 8] = d.try_into().ok()?;
        let a = address(d);
        Some(match d[0] >> 5 {
            0 => Self::DownloadSegment(Segment::decode(d)),
            1 => match value_of(d[0], d) {
                Some(v) => Self::Download(a, v),
                None => Self::DownloadInitiate(a, size_of(d)),
            },
            2 => Self::Upload(a),
            3 => Self::UploadSegment {
                toggle: d[0] & 0x10 != 0,
            },
            4 => Self::Abort(a, code_of(d)),
            _ => Self::Unsupported(a),
        })
    }
}

impl Response {
    /// The response frame from node `node`.
    pub fn frame(&self, node: u8) -> Frame {
        let mut b = [0u8; 8];
        match self {
            Self::Downloaded(a) => {
                b[0] = 0x60;
                put_address(&mut b, *a);
            }
            Self::DownloadSegmentAck { toggle } => b[0] = segmented::toggle_byte(1, *toggle),
            Self::Uploaded(a, v) => {
                b[0] = expedited(0x43, v);
                put_address(&mut b, *a);
                b[4..4 + v.bytes().len()].copy_from_slice(v.bytes());
            }
            Self::UploadInitiate(a, size) => {
                b[0] = 0x40;
                put_address(&mut b, *a);
                put_size(&mut b, *size);
            }
            Self::UploadSegment(s) => b = s.payload(0),
            Self::Abort(a, code) => {
                b[0] = 0x80;
                put_address(&mut b, *a);
                b[4..].copy_from_slice(&code.0.to_le_bytes());
            }
        }
        Frame::from_array(cob::sdo_tx(node), b)
    }

    /// Decodes a response payload (the client side): `None` if it is not 8 bytes or
    /// its command specifier is none of a response's (5..=7: block transfers).
    pub fn decode(d: &[u8]) -> Option<Self> {
        let d: &[u8; 8] = d.try_into().ok()?;
        let a = address(d);
        match d[0] >> 5 {
            0 => Some(Self::UploadSegment(Segment::decode(d))),
            1 => Some(Self::DownloadSegmentAck {
                toggle: d[0] & 0x10 != 0,
            }),
            2 => Some(match value_of(d[0], d) {
                Some(v) => Self::Uploaded(a, v),
                None => Self::UploadInitiate(a, size_of(d)),
            }),
            3 => Some(Self::Downloaded(a)),
            4 => Some(Self::Abort(a, code_of(d))),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::od;

    /// Command bytes from CiA 301 (and the summary): 0x2F/0x2B/0x23 for 1/2/4
    /// byte downloads, 0x40 upload request, 0x60 download reply, 0x4F/0x4B/0x43 upload
    /// replies, 0x80 abort.
    #[test]
    fn command_bytes_follow_cia_301() {
        let f = Request::Download(od::MODES_OF_OPERATION, Value::i8(9)).frame(1);
        assert_eq!(f.to_string(), "601#2F60600009000000");
        let f = Request::Download(od::PRODUCER_HEARTBEAT_MS, Value::u16(100)).frame(2);
        assert_eq!(f.to_string(), "602#2B17100064000000");
        let f = Request::Download(od::CONSUMER_HEARTBEAT_1, Value::u32(0x7F0014)).frame(1);
        assert_eq!(f.to_string(), "601#2316100114007F00");
        assert_eq!(
            Request::Upload(od::VENDOR_ID).frame(1).to_string(),
            "601#4018100100000000"
        );
        let r = Response::Uploaded(od::MODES_OF_OPERATION_DISPLAY, Value::i8(9)).frame(1);
        assert_eq!(r.to_string(), "581#4F61600009000000");
        let r = Response::Abort(od::TARGET_VELOCITY, AbortCode::NO_OBJECT).frame(1);
        assert_eq!(r.to_string(), "581#80FF600000000206");
    }

    #[test]
    fn requests_and_responses_round_trip() {
        for req in [
            Request::Download(od::CONTROLWORD, Value::u16(0x0F)),
            Request::Download(od::VENDOR_ID, Value::u32(0xDEAD_BEEF)),
            Request::Upload(od::STATUSWORD),
            Request::Abort(od::STATUSWORD, AbortCode::TIMEOUT),
        ] {
            assert_eq!(Request::decode(req.frame(1).data()), Some(req));
        }
        for resp in [
            Response::Downloaded(od::CONTROLWORD),
            Response::Uploaded(od::POSITION_ACTUAL, Value::i32(-5)),
            Response::Uploaded(od::STATUSWORD, Value::u16(0x0237)),
            Response::Abort(od::SERIAL, AbortCode::READ_ONLY),
        ] {
            assert_eq!(Response::decode(resp.frame(1).data()), Some(resp));
        }
        assert_eq!(Value::i32(-5).as_i64(), -5);
        assert_eq!(Value::i8(-1).as_i64(), -1);
        assert_eq!(Value::u16(0xFFFF).as_u32(), 0xFFFF);
        // A segmented download initiate with the size indicated, and one without.
        let seg = [0x21, 0x08, 0x10, 0x00, 10, 0, 0, 0];
        assert_eq!(
            Request::decode(&seg),
            Some(Request::DownloadInitiate(at(0x1008, 0), Some(10)))
        );
        assert_eq!(
            Request::decode(&[0x20, 0x08, 0x10, 0x00, 0, 0, 0, 0]),
            Some(Request::DownloadInitiate(at(0x1008, 0), None))
        );
        // Block transfers (command specifiers 5 and 6) are not implemented.
        let block = [0xC2, 0x08, 0x10, 0x00, 10, 0, 0, 0];
        assert!(matches!(
            Request::decode(&block),
            Some(Request::Unsupported(_))
        ));
        assert_eq!(Response::decode(&[0xA0, 0, 0, 0, 0, 0, 0, 0]), None);
    }

    fn at(index: u16, sub: u8) -> Address {
        Address { index, sub }
    }

    /// The segmented frames of CiA 301 7.2.4.3: initiate upload response 0x41 with the
    /// size, upload segment request 0x60 / 0x70, download segment response 0x20 / 0x30,
    /// and a segment whose last 4 of 7 bytes are unused (n = 4, c = 1: 0x09).
    #[test]
    fn segmented_command_bytes_follow_cia_301() {
        let r = Response::UploadInitiate(at(0x1008, 0), Some(28)).frame(1);
        assert_eq!(r.to_string(), "581#410810001C000000");
        assert_eq!(
            Request::UploadSegment { toggle: false }
                .frame(1)
                .to_string(),
            "601#6000000000000000"
        );
        assert_eq!(
            Request::UploadSegment { toggle: true }.frame(1).to_string(),
            "601#7000000000000000"
        );
        assert_eq!(
            Response::DownloadSegmentAck { toggle: true }
                .frame(1)
                .to_string(),
            "581#3000000000000000"
        );
        let seg = Segment::new(false, b"402", true).unwrap();
        assert_eq!(
            Response::UploadSegment(seg).frame(1).to_string(),
            "581#0934303200000000"
        );
        assert_eq!(
            Request::DownloadInitiate(at(0x2001, 0), Some(9))
                .frame(1)
                .to_string(),
            "601#2101200009000000"
        );
        for resp in [
            Response::UploadInitiate(at(0x1008, 0), Some(28)),
            Response::UploadInitiate(at(0x1008, 0), None),
            Response::UploadSegment(seg),
            Response::DownloadSegmentAck { toggle: false },
        ] {
            assert_eq!(Response::decode(resp.frame(1).data()), Some(resp));
        }
        for req in [
            Request::DownloadInitiate(at(0x2001, 0), Some(9)),
            Request::DownloadSegment(Segment::new(true, b"1234567", false).unwrap()),
            Request::UploadSegment { toggle: true },
        ] {
            assert_eq!(Request::decode(req.frame(1).data()), Some(req));
        }
    }

    #[test]
    fn abort_codes_read_as_the_standard_says() {
        assert_eq!(
            AbortCode(0x0609_0030).to_string(),
            "0x06090030 (invalid value for parameter)"
        );
        assert_eq!(
            AbortCode::TOGGLE.to_string(),
            "0x05030000 (toggle bit not alternated)"
        );
        assert_eq!(AbortCode::NO_DATA.description(), "no data available");
    }
}
