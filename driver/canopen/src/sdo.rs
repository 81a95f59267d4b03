//! Expedited SDO transfers (CiA 301, 7.2.4.3): up to 4 bytes per request, which is all
//! this rig's objects need. The client side runs the driver's start-up; the codec also
//! serves the simulator's SDO server.

use std::fmt;
use std::time::{Duration, Instant};

use crate::bus::{Bus, BusError, Incoming};
use crate::cob;
use crate::frame::Frame;
use crate::od::Address;

/// An SDO abort code (CiA 301, table 22).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct AbortCode(pub u32);

impl AbortCode {
    /// SDO protocol timed out.
    pub const TIMEOUT: Self = Self(0x0504_0000);
    /// Client/server command specifier not valid or unknown.
    pub const COMMAND_SPECIFIER: Self = Self(0x0504_0001);
    /// Attempt to read a write-only object.
    pub const WRITE_ONLY: Self = Self(0x0601_0001);
    /// Attempt to write a read-only object.
    pub const READ_ONLY: Self = Self(0x0601_0002);
    /// Object cannot be mapped to the PDO (CiA 301 PDO mapping, step 3).
    pub const CANNOT_MAP: Self = Self(0x0604_0041);
    /// The number and length of the objects to be mapped would exceed the PDO length
    /// (CiA 301 PDO mapping, step 4).
    pub const MAPPING_TOO_LONG: Self = Self(0x0604_0042);
    /// Object does not exist in the object dictionary.
    pub const NO_OBJECT: Self = Self(0x0602_0000);
    /// Data type does not match, length of service parameter does not match.
    pub const LENGTH_MISMATCH: Self = Self(0x0607_0010);
    /// Sub-index does not exist.
    pub const NO_SUBINDEX: Self = Self(0x0609_0011);
    /// Invalid value for parameter (download only).
    pub const INVALID_VALUE: Self = Self(0x0609_0030);
    /// General error.
    pub const GENERAL: Self = Self(0x0800_0000);
    /// Data cannot be transferred because of the present device state.
    pub const DEVICE_STATE: Self = Self(0x0800_0022);

    /// The standard's text for the code.
    pub fn description(self) -> &'static str {
        match self.0 {
            0x0503_0000 => "toggle bit not alternated",
            0x0504_0000 => "SDO protocol timed out",
            0x0504_0001 => "client/server command specifier not valid or unknown",
            0x0504_0005 => "out of memory",
            0x0601_0000 => "unsupported access to an object",
            0x0601_0001 => "attempt to read a write-only object",
            0x0601_0002 => "attempt to write a read-only object",
            0x0602_0000 => "object does not exist in the object dictionary",
            0x0604_0041 => "object cannot be mapped to the PDO",
            0x0604_0042 => {
                "the number and length of the objects to be mapped would exceed the PDO length"
            }
            0x0604_0043 => "general parameter incompatibility",
            0x0606_0000 => "access failed due to a hardware error",
            0x0607_0010 => "data type does not match, length of service parameter does not match",
            0x0607_0012 => "data type does not match, length of service parameter too high",
            0x0607_0013 => "data type does not match, length of service parameter too low",
            0x0609_0011 => "sub-index does not exist",
            0x0609_0030 => "invalid value for parameter",
            0x0609_0031 => "value of parameter written too high",
            0x0609_0032 => "value of parameter written too low",
            0x0800_0000 => "general error",
            0x0800_0020 => "data cannot be transferred or stored to the application",
            0x0800_0021 => "data cannot be transferred because of local control",
            0x0800_0022 => "data cannot be transferred because of the present device state",
            _ => "unknown abort code",
        }
    }
}

impl fmt::Display for AbortCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:#010x} ({})", self.0, self.description())
    }
}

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
    /// Expedited download (write).
    Download(Address, Value),
    /// Upload (read) initiate.
    Upload(Address),
    /// Anything else (segmented, block, malformed): the server aborts with
    /// [`AbortCode::COMMAND_SPECIFIER`].
    Unsupported(Address),
    /// The client aborts.
    Abort(Address, AbortCode),
}

/// A response from server to client (COB-ID 0x580 + node).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Response {
    /// Download confirmed (0x60).
    Downloaded(Address),
    /// Expedited upload data.
    Uploaded(Address, Value),
    /// Transfer aborted (0x80).
    Abort(Address, AbortCode),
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
            Self::Upload(a) => {
                b[0] = 0x40;
                put_address(&mut b, *a);
            }
            Self::Unsupported(a) => {
                b[0] = 0x21; // download initiate, segmented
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
        if d.len() != 8 {
            return None;
        }
        let a = address(d);
        Some(match d[0] >> 5 {
            1 => match value_of(d[0], d) {
                Some(v) => Self::Download(a, v),
                None => Self::Unsupported(a),
            },
            2 => Self::Upload(a),
            4 => Self::Abort(a, AbortCode(u32::from_le_bytes([d[4], d[5], d[6], d[7]]))),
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
            Self::Uploaded(a, v) => {
                b[0] = expedited(0x43, v);
                put_address(&mut b, *a);
                b[4..4 + v.bytes().len()].copy_from_slice(v.bytes());
            }
            Self::Abort(a, code) => {
                b[0] = 0x80;
                put_address(&mut b, *a);
                b[4..].copy_from_slice(&code.0.to_le_bytes());
            }
        }
        Frame::from_array(cob::sdo_tx(node), b)
    }

    /// Decodes a response payload (the client side).
    pub fn decode(d: &[u8]) -> Option<Self> {
        if d.len() != 8 {
            return None;
        }
        let a = address(d);
        match d[0] >> 5 {
            3 => Some(Self::Downloaded(a)),
            2 => value_of(d[0], d).map(|v| Self::Uploaded(a, v)),
            4 => Some(Self::Abort(
                a,
                AbortCode(u32::from_le_bytes([d[4], d[5], d[6], d[7]])),
            )),
            _ => None,
        }
    }
}

/// Why an SDO transfer failed.
#[derive(Debug, thiserror::Error)]
pub enum SdoError {
    /// The server aborted the transfer.
    #[error("node {node}: SDO {access} of {index:#06x}:{sub:02x} aborted: {code}", index = addr.index, sub = addr.sub)]
    Abort {
        /// Node id.
        node: u8,
        /// The object.
        addr: Address,
        /// `read` or `write`.
        access: &'static str,
        /// The abort code.
        code: AbortCode,
    },
    /// No response in time.
    #[error("node {node}: no SDO response to the {access} of {index:#06x}:{sub:02x} within {timeout:?} (is the node on the bus and in pre-operational or operational?)", index = addr.index, sub = addr.sub)]
    Timeout {
        /// Node id.
        node: u8,
        /// The object.
        addr: Address,
        /// `read` or `write`.
        access: &'static str,
        /// The timeout.
        timeout: Duration,
    },
    /// The transport failed.
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// A blocking expedited SDO client for one transfer at a time. Frames that are not the
/// awaited response (heartbeats, EMCY, boot-ups) go to `other`, so nothing is lost
/// while waiting.
#[derive(Debug, Clone, Copy)]
pub struct SdoClient {
    /// How long to wait for each response.
    pub timeout: Duration,
}

impl Default for SdoClient {
    /// 500 ms: generous for a real drive (a few ms) and for a slow emulated guest.
    fn default() -> Self {
        Self {
            timeout: Duration::from_millis(500),
        }
    }
}

impl SdoClient {
    /// Writes `value` to `addr` on `node`.
    pub fn write(
        &self,
        bus: &mut dyn Bus,
        node: u8,
        addr: Address,
        value: Value,
        other: &mut dyn FnMut(Incoming),
    ) -> Result<(), SdoError> {
        match self.transfer(bus, node, Request::Download(addr, value), "write", other)? {
            Response::Downloaded(_) => Ok(()),
            _ => unreachable!("transfer matches the response to the request"),
        }
    }

    /// Reads `addr` from `node`.
    pub fn read(
        &self,
        bus: &mut dyn Bus,
        node: u8,
        addr: Address,
        other: &mut dyn FnMut(Incoming),
    ) -> Result<Value, SdoError> {
        match self.transfer(bus, node, Request::Upload(addr), "read", other)? {
            Response::Uploaded(_, v) => Ok(v),
            _ => unreachable!("transfer matches the response to the request"),
        }
    }

    fn transfer(
        &self,
        bus: &mut dyn Bus,
        node: u8,
        req: Request,
        access: &'static str,
        other: &mut dyn FnMut(Incoming),
    ) -> Result<Response, SdoError> {
        let addr = match req {
            Request::Download(a, _) | Request::Upload(a) | Request::Unsupported(a) => a,
            Request::Abort(a, _) => a,
        };
        bus.send(&req.frame(node))?;
        let deadline = Instant::now() + self.timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let Some(incoming) = bus.recv(left)? else {
                return Err(SdoError::Timeout {
                    node,
                    addr,
                    access,
                    timeout: self.timeout,
                });
            };
            let resp = match incoming {
                Incoming::Frame(f) if f.id() == cob::sdo_tx(node) => Response::decode(f.data()),
                _ => None,
            };
            let matches = |a: Address| a == addr;
            match (resp, req) {
                (Some(Response::Abort(a, code)), _) if matches(a) => {
                    return Err(SdoError::Abort {
                        node,
                        addr,
                        access,
                        code,
                    });
                }
                (Some(r @ Response::Downloaded(a)), Request::Download(..)) if matches(a) => {
                    return Ok(r);
                }
                (Some(r @ Response::Uploaded(a, _)), Request::Upload(_)) if matches(a) => {
                    return Ok(r);
                }
                _ => other(incoming),
            }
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
        // A segmented download initiate is not supported by an expedited-only server.
        let seg = [0x21, 0x00, 0x10, 0x00, 10, 0, 0, 0];
        assert!(matches!(
            Request::decode(&seg),
            Some(Request::Unsupported(_))
        ));
    }

    #[test]
    fn abort_codes_read_as_the_standard_says() {
        assert_eq!(
            AbortCode(0x0609_0030).to_string(),
            "0x06090030 (invalid value for parameter)"
        );
    }
}
