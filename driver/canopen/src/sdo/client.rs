//! The SDO client (CiA 301, 7.2.4): one transfer at a time, expedited when the data
//! fits in 4 bytes, segmented otherwise (or when the server chooses it for an upload).
//! A transfer the client gives up on is aborted on the bus (0x80): on a timeout with
//! 0x05040000, on a protocol error with its code (a toggle bit not alternated
//! 0x05030000, an unexpected command specifier 0x05040001, a length that does not match
//! 0x06070010, a transfer beyond [`MAX_TRANSFER`] 0x05040005), so that the server does
//! not wait for a segment that never comes.

use std::time::{Duration, Instant};

use super::segmented::{MAX_TRANSFER, SEGMENT_BYTES, Segment};
use super::{AbortCode, Request, Response, Value};
use crate::bus::{Bus, BusError, Incoming};
use crate::cob;
use crate::od::Address;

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
    /// No response in time; the client aborted the transfer on the bus (0x05040000).
    #[error("node {node}: no SDO response to the {access} of {index:#06x}:{sub:02x} within {timeout:?}, so the transfer was aborted (0x05040000, SDO protocol timed out): is the node on the bus and in pre-operational or operational?", index = addr.index, sub = addr.sub)]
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
    /// The server broke the protocol; the client aborted the transfer with `code`.
    #[error("node {node}: SDO {access} of {index:#06x}:{sub:02x}: {what}, so the client aborted the transfer with {code}: the node's SDO server does not follow CiA 301 (check its firmware, or that no other client talks to node {node})", index = addr.index, sub = addr.sub)]
    Protocol {
        /// Node id.
        node: u8,
        /// The object.
        addr: Address,
        /// `read` or `write`.
        access: &'static str,
        /// The abort code sent.
        code: AbortCode,
        /// What the server did.
        what: String,
    },
    /// A read expecting a number of 1 to 4 bytes got another length.
    #[error("node {node}: SDO read of {index:#06x}:{sub:02x} returned {len} bytes where a number of 1 to 4 bytes was expected: is it the object meant (a string or domain reads otherwise)?", index = addr.index, sub = addr.sub)]
    Size {
        /// Node id.
        node: u8,
        /// The object.
        addr: Address,
        /// The bytes received.
        len: usize,
    },
    /// The transport failed.
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// A blocking SDO client for one transfer at a time. Frames that are not the awaited
/// response (heartbeats, EMCY, boot-ups, a late answer naming another object) go to
/// `other`, so nothing is lost while waiting.
#[derive(Debug, Clone, Copy)]
pub struct SdoClient {
    /// How long to wait for each response (each segment's, for a segmented transfer).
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

/// Which part of a transfer a response answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// The initiate: only a response naming the object is the server's answer.
    Initiate,
    /// A segment: every response of the node's SDO channel is.
    Segment,
}

/// One transfer in progress: the node, the object and how to abort it.
struct Transfer<'a> {
    client: &'a SdoClient,
    bus: &'a mut dyn Bus,
    node: u8,
    addr: Address,
    access: &'static str,
}

impl Transfer<'_> {
    /// Sends `req` and waits for the server's answer to it.
    fn exchange(
        &mut self,
        req: Request,
        phase: Phase,
        other: &mut dyn FnMut(Incoming),
    ) -> Result<Response, SdoError> {
        self.bus.send(&req.frame(self.node))?;
        let deadline = Instant::now() + self.client.timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let Some(incoming) = self.bus.recv(left)? else {
                self.send_abort(AbortCode::TIMEOUT)?;
                return Err(SdoError::Timeout {
                    node: self.node,
                    addr: self.addr,
                    access: self.access,
                    timeout: self.client.timeout,
                });
            };
            let Incoming::Frame(f) = incoming else {
                other(incoming);
                continue;
            };
            if f.id() != cob::sdo_tx(self.node) {
                other(incoming);
                continue;
            }
            let resp = Response::decode(f.data());
            match (resp, phase) {
                (Some(Response::Abort(a, code)), _) if a == self.addr => {
                    return Err(SdoError::Abort {
                        node: self.node,
                        addr: self.addr,
                        access: self.access,
                        code,
                    });
                }
                (Some(r), Phase::Initiate) if r.address() == Some(self.addr) => return Ok(r),
                (
                    Some(r @ (Response::UploadSegment(_) | Response::DownloadSegmentAck { .. })),
                    Phase::Segment,
                ) => {
                    return Ok(r);
                }
                (Some(r), Phase::Segment) if r.address() == Some(self.addr) => {
                    return Err(self.protocol(
                        AbortCode::COMMAND_SPECIFIER,
                        format!("the node answered a segment with {r:?}"),
                    ));
                }
                (None, Phase::Segment) => {
                    return Err(self.protocol(
                        AbortCode::COMMAND_SPECIFIER,
                        format!("the node answered a segment with an unknown frame {f}"),
                    ));
                }
                // A late answer to an earlier transfer, or another object's.
                _ => other(incoming),
            }
        }
    }

    fn send_abort(&mut self, code: AbortCode) -> Result<(), BusError> {
        self.bus
            .send(&Request::Abort(self.addr, code).frame(self.node))
    }

    /// Aborts the transfer with `code` and says why.
    fn protocol(&mut self, code: AbortCode, what: String) -> SdoError {
        if let Err(e) = self.send_abort(code) {
            return e.into();
        }
        SdoError::Protocol {
            node: self.node,
            addr: self.addr,
            access: self.access,
            code,
            what,
        }
    }

    fn unexpected(&mut self, r: Response) -> SdoError {
        self.protocol(
            AbortCode::COMMAND_SPECIFIER,
            format!("the node answered the {} initiate with {r:?}", self.access),
        )
    }

    /// The segments of an upload the server initiated as segmented (`size` when it
    /// indicated one).
    fn upload_segments(
        &mut self,
        size: Option<u32>,
        other: &mut dyn FnMut(Incoming),
    ) -> Result<Vec<u8>, SdoError> {
        if let Some(n) = size
            && n as usize > MAX_TRANSFER
        {
            return Err(self.protocol(
                AbortCode::OUT_OF_MEMORY,
                format!(
                    "the node announced {n} bytes, more than the {MAX_TRANSFER} this client takes"
                ),
            ));
        }
        let mut data = Vec::with_capacity(size.map_or(SEGMENT_BYTES, |n| n as usize));
        let mut toggle = false;
        loop {
            let r = self.exchange(Request::UploadSegment { toggle }, Phase::Segment, other)?;
            let Response::UploadSegment(s) = r else {
                return Err(self.protocol(
                    AbortCode::COMMAND_SPECIFIER,
                    format!("the node answered an upload segment request with {r:?}"),
                ));
            };
            if s.toggle != toggle {
                return Err(self.protocol(
                    AbortCode::TOGGLE,
                    format!(
                        "segment {} came with toggle bit {} where {} was due",
                        data.len() / SEGMENT_BYTES + 1,
                        u8::from(s.toggle),
                        u8::from(toggle)
                    ),
                ));
            }
            data.extend_from_slice(s.data());
            if data.len() > MAX_TRANSFER {
                return Err(self.protocol(
                    AbortCode::OUT_OF_MEMORY,
                    format!("the node sent more than the {MAX_TRANSFER} bytes this client takes"),
                ));
            }
            if let Some(n) = size
                && data.len() > n as usize
            {
                return Err(self.protocol(
                    AbortCode::LENGTH_MISMATCH,
                    format!("the node sent more than the {n} bytes it announced"),
                ));
            }
            if s.last {
                if let Some(n) = size
                    && data.len() != n as usize
                {
                    return Err(self.protocol(
                        AbortCode::LENGTH_MISMATCH,
                        format!("the node sent {} bytes where it announced {n}", data.len()),
                    ));
                }
                return Ok(data);
            }
            toggle = !toggle;
        }
    }

    /// The segments of a download, after the server confirmed the initiate.
    fn download_segments(
        &mut self,
        data: &[u8],
        other: &mut dyn FnMut(Incoming),
    ) -> Result<(), SdoError> {
        let mut toggle = false;
        let chunks = data.len().div_ceil(SEGMENT_BYTES).max(1);
        for i in 0..chunks {
            let end = ((i + 1) * SEGMENT_BYTES).min(data.len());
            let chunk = &data[(i * SEGMENT_BYTES).min(data.len())..end];
            let seg = Segment::new(toggle, chunk, i + 1 == chunks).expect("at most 7 bytes");
            match self.exchange(Request::DownloadSegment(seg), Phase::Segment, other)? {
                Response::DownloadSegmentAck { toggle: t } if t == toggle => {}
                Response::DownloadSegmentAck { toggle: t } => {
                    return Err(self.protocol(
                        AbortCode::TOGGLE,
                        format!(
                            "segment {} was confirmed with toggle bit {} where {} was due",
                            i + 1,
                            u8::from(t),
                            u8::from(toggle)
                        ),
                    ));
                }
                r => {
                    return Err(self.protocol(
                        AbortCode::COMMAND_SPECIFIER,
                        format!("the node answered a download segment with {r:?}"),
                    ));
                }
            }
            toggle = !toggle;
        }
        Ok(())
    }
}

impl SdoClient {
    fn transfer<'a>(
        &'a self,
        bus: &'a mut dyn Bus,
        node: u8,
        addr: Address,
        access: &'static str,
    ) -> Transfer<'a> {
        Transfer {
            client: self,
            bus,
            node,
            addr,
            access,
        }
    }

    /// Writes `value` to `addr` on `node` (expedited).
    pub fn write(
        &self,
        bus: &mut dyn Bus,
        node: u8,
        addr: Address,
        value: Value,
        other: &mut dyn FnMut(Incoming),
    ) -> Result<(), SdoError> {
        self.write_bytes(bus, node, addr, value.bytes(), other)
    }

    /// Writes `data` to `addr` on `node`: expedited when it is 1 to 4 bytes, segmented
    /// otherwise (size indicated, then 7-byte segments with alternating toggle bits, the
    /// last with `c` set).
    pub fn write_bytes(
        &self,
        bus: &mut dyn Bus,
        node: u8,
        addr: Address,
        data: &[u8],
        other: &mut dyn FnMut(Incoming),
    ) -> Result<(), SdoError> {
        let mut t = self.transfer(bus, node, addr, "write");
        if let Some(v) = Value::from_bytes(data) {
            return match t.exchange(Request::Download(addr, v), Phase::Initiate, other)? {
                Response::Downloaded(_) => Ok(()),
                r => Err(t.unexpected(r)),
            };
        }
        let size = Some(data.len() as u32);
        match t.exchange(
            Request::DownloadInitiate(addr, size),
            Phase::Initiate,
            other,
        )? {
            Response::Downloaded(_) => t.download_segments(data, other),
            r => Err(t.unexpected(r)),
        }
    }

    /// Reads `addr` from `node`: a number of 1 to 4 bytes (otherwise
    /// [`SdoError::Size`]), expedited or segmented as the server answers.
    pub fn read(
        &self,
        bus: &mut dyn Bus,
        node: u8,
        addr: Address,
        other: &mut dyn FnMut(Incoming),
    ) -> Result<Value, SdoError> {
        let data = self.read_bytes(bus, node, addr, other)?;
        Value::from_bytes(&data).ok_or(SdoError::Size {
            node,
            addr,
            len: data.len(),
        })
    }

    /// Reads `addr` from `node`, as many bytes as it holds: expedited or segmented as
    /// the server answers.
    pub fn read_bytes(
        &self,
        bus: &mut dyn Bus,
        node: u8,
        addr: Address,
        other: &mut dyn FnMut(Incoming),
    ) -> Result<Vec<u8>, SdoError> {
        let mut t = self.transfer(bus, node, addr, "read");
        match t.exchange(Request::Upload(addr), Phase::Initiate, other)? {
            Response::Uploaded(_, v) => Ok(v.bytes().to_vec()),
            Response::UploadInitiate(_, size) => t.upload_segments(size, other),
            r => Err(t.unexpected(r)),
        }
    }

    /// Reads a VISIBLE_STRING (CiA 301 data type 0x0009, such as 0x1008 device name or
    /// 0x100A software version): the bytes up to a NUL, if any, as text (bytes that are
    /// not UTF-8 shown as U+FFFD).
    pub fn read_string(
        &self,
        bus: &mut dyn Bus,
        node: u8,
        addr: Address,
        other: &mut dyn FnMut(Incoming),
    ) -> Result<String, SdoError> {
        let data = self.read_bytes(bus, node, addr, other)?;
        let end = data.iter().position(|b| *b == 0).unwrap_or(data.len());
        Ok(String::from_utf8_lossy(&data[..end]).into_owned())
    }
}

#[cfg(test)]
mod tests {
    use std::thread;

    use super::*;
    use crate::bus::MemoryBus;
    use crate::frame::Frame;

    const NAME: Address = Address {
        index: 0x1008,
        sub: 0,
    };

    fn client() -> SdoClient {
        SdoClient {
            timeout: Duration::from_millis(100),
        }
    }

    /// The next SDO request to node 1 on `bus` (other frames skipped).
    fn next_request(bus: &mut dyn Bus) -> Option<Request> {
        loop {
            match bus.recv(Duration::from_millis(500)).unwrap()? {
                Incoming::Frame(f) if f.id() == cob::sdo_rx(1) => return Request::decode(f.data()),
                _ => {}
            }
        }
    }

    fn answer(bus: &mut dyn Bus, r: Response) {
        bus.send(&r.frame(1)).unwrap();
    }

    /// A server that never answers: after the timeout the client sends abort
    /// 0x05040000 at the object, which a third endpoint sees on the bus.
    #[test]
    fn a_timeout_is_aborted_on_the_bus() {
        let mut ends = MemoryBus::with_endpoints(3);
        let mut observer = ends.pop().unwrap();
        let _silent_server = ends.pop().unwrap();
        let mut ours = ends.pop().unwrap();
        let started = Instant::now();
        let e = client().read(&mut ours, 1, NAME, &mut |_| {}).unwrap_err();
        assert!(started.elapsed() >= Duration::from_millis(100));
        assert!(matches!(e, SdoError::Timeout { node: 1, .. }), "{e:?}");
        assert!(e.to_string().contains("aborted (0x05040000"), "{e}");
        let seen: Vec<Frame> = std::iter::from_fn(|| match observer.recv(Duration::ZERO) {
            Ok(Some(Incoming::Frame(f))) => Some(f),
            _ => None,
        })
        .collect();
        let seen: Vec<String> = seen.iter().map(Frame::to_string).collect();
        assert_eq!(seen, ["601#4008100000000000", "601#8008100000000405"]);
    }

    /// A segmented upload of 17 bytes in three segments (7, 7, 3 with n = 4 and c = 1),
    /// and a segmented download of 9 bytes in two, against a scripted server that checks
    /// every toggle bit.
    #[test]
    fn segmented_upload_and_download_follow_the_toggle() {
        let (mut ours, mut server) = MemoryBus::pair();
        let name = b"SEA drive, rev. 3";
        let srv = thread::spawn(move || {
            assert_eq!(next_request(&mut server), Some(Request::Upload(NAME)));
            answer(
                &mut server,
                Response::UploadInitiate(NAME, Some(name.len() as u32)),
            );
            for (i, chunk) in name.chunks(7).enumerate() {
                let toggle = i % 2 == 1;
                assert_eq!(
                    next_request(&mut server),
                    Some(Request::UploadSegment { toggle })
                );
                let last = (i + 1) * 7 >= name.len();
                answer(
                    &mut server,
                    Response::UploadSegment(Segment::new(toggle, chunk, last).unwrap()),
                );
            }
            let at = Address {
                index: 0x2001,
                sub: 0,
            };
            assert_eq!(
                next_request(&mut server),
                Some(Request::DownloadInitiate(at, Some(9)))
            );
            answer(&mut server, Response::Downloaded(at));
            let mut got = Vec::new();
            for toggle in [false, true] {
                let Some(Request::DownloadSegment(s)) = next_request(&mut server) else {
                    panic!("a download segment");
                };
                assert_eq!(s.toggle, toggle);
                assert_eq!(s.last, toggle, "the second is the last");
                got.extend_from_slice(s.data());
                answer(&mut server, Response::DownloadSegmentAck { toggle });
            }
            got
        });
        let c = client();
        let text = c.read_string(&mut ours, 1, NAME, &mut |_| {}).unwrap();
        assert_eq!(text, "SEA drive, rev. 3");
        let at = Address {
            index: 0x2001,
            sub: 0,
        };
        c.write_bytes(&mut ours, 1, at, b"123456789", &mut |_| {})
            .unwrap();
        assert_eq!(srv.join().unwrap(), b"123456789");
    }

    /// A server that repeats the toggle bit, and one that answers an upload segment with
    /// a download confirmation: the client aborts with 0x05030000 and 0x05040001 and
    /// says what the node did.
    #[test]
    fn protocol_errors_are_aborted_with_their_codes() {
        for (bad, code, says) in [
            (
                Response::UploadSegment(Segment::new(false, b"again", false).unwrap()),
                AbortCode::TOGGLE,
                "segment 2 came with toggle bit 0 where 1 was due",
            ),
            (
                Response::Downloaded(NAME),
                AbortCode::COMMAND_SPECIFIER,
                "the node answered a segment with Downloaded",
            ),
        ] {
            let (mut ours, mut server) = MemoryBus::pair();
            let srv = thread::spawn(move || {
                next_request(&mut server);
                answer(&mut server, Response::UploadInitiate(NAME, None));
                next_request(&mut server);
                answer(
                    &mut server,
                    Response::UploadSegment(Segment::new(false, b"SEA dri", false).unwrap()),
                );
                next_request(&mut server);
                answer(&mut server, bad);
                next_request(&mut server)
            });
            let e = client()
                .read_bytes(&mut ours, 1, NAME, &mut |_| {})
                .unwrap_err();
            assert!(
                matches!(&e, SdoError::Protocol { code: c, .. } if *c == code),
                "{e:?}"
            );
            assert!(e.to_string().contains(says), "{e}");
            assert_eq!(srv.join().unwrap(), Some(Request::Abort(NAME, code)));
        }
    }

    /// An expedited answer of more than 4 bytes cannot be: a read of a number that gets
    /// a 10-byte segmented answer is a size error, not a truncated value.
    #[test]
    fn a_number_read_that_gets_a_string_is_a_size_error() {
        let (mut ours, mut server) = MemoryBus::pair();
        let srv = thread::spawn(move || {
            next_request(&mut server);
            answer(&mut server, Response::UploadInitiate(NAME, Some(10)));
            next_request(&mut server);
            answer(
                &mut server,
                Response::UploadSegment(Segment::new(false, b"0123456", false).unwrap()),
            );
            next_request(&mut server);
            answer(
                &mut server,
                Response::UploadSegment(Segment::new(true, b"789", true).unwrap()),
            );
        });
        let e = client().read(&mut ours, 1, NAME, &mut |_| {}).unwrap_err();
        assert!(matches!(e, SdoError::Size { len: 10, .. }), "{e:?}");
        srv.join().unwrap();
    }
}
