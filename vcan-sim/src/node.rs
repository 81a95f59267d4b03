//! What both simulated nodes share as CANopen slaves (CiA 301): the NMT state machine,
//! boot-up and heartbeat (0x700 + id), and the SDO server (0x600 + id in, 0x580 + id
//! out; expedited and segmented, [`crate::sdo_server`]) over a [`Dictionary`].

use std::time::{Duration, Instant};

use sea_canopen::cob;
use sea_canopen::frame::Frame;
use sea_canopen::nmt::{NmtCommand, NmtState};
use sea_canopen::od::{self, Address};
use sea_canopen::sdo::{AbortCode, Request, Response};

use crate::dictionary::Dictionary;
use crate::sdo_server::{SdoServer, Served};

pub use sea_rig::NodeRole;

/// What an NMT command asks of the application beyond the NMT state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reset {
    /// Nothing.
    None,
    /// Reset communication: the communication objects (0x1000..0x1FFF) were restored
    /// and the boot-up sent.
    Communication,
    /// Reset node: the whole dictionary was restored and the boot-up sent; the
    /// application restarts too.
    Node,
}

/// A CANopen slave: node id, NMT state, dictionary, heartbeat schedule.
#[derive(Debug, Clone)]
pub struct Node {
    /// Node id.
    pub id: u8,
    /// NMT state.
    pub nmt: NmtState,
    /// The object dictionary.
    pub od: Dictionary,
    /// When the next heartbeat is due (wall clock), `None` when 0x1017 is 0.
    heartbeat_due: Option<Instant>,
    /// Whether an injected fault stopped the heartbeat; it stays scheduled, so that it
    /// resumes on its period. NMT resets do not end it.
    pub heartbeat_muted: bool,
    /// The SDO server's transfer in progress.
    sdo_server: SdoServer,
}

impl Node {
    /// A node that has not booted yet (call [`Node::boot`]).
    pub fn new(id: u8, od: Dictionary) -> Self {
        Self {
            id,
            nmt: NmtState::BootUp,
            od,
            heartbeat_due: None,
            heartbeat_muted: false,
            sdo_server: SdoServer::default(),
        }
    }

    /// Boots: pre-operational, heartbeat rescheduled, returns the boot-up frame.
    pub fn boot(&mut self, now: Instant) -> Frame {
        self.nmt = NmtState::PreOperational;
        self.schedule_heartbeat(now);
        NmtState::BootUp.heartbeat(self.id)
    }

    /// Applies an NMT command addressed to `target`; returns the reset it asked for and
    /// the boot-up frame to send after a reset.
    pub fn nmt(&mut self, cmd: NmtCommand, target: u8, now: Instant) -> (Reset, Option<Frame>) {
        if !NmtCommand::addresses(target, self.id) {
            return (Reset::None, None);
        }
        match cmd {
            NmtCommand::Start => self.nmt = NmtState::Operational,
            NmtCommand::Stop => self.nmt = NmtState::Stopped,
            NmtCommand::EnterPreOperational => self.nmt = NmtState::PreOperational,
            NmtCommand::ResetCommunication => {
                self.od.reset(0x1000..=0x1FFF);
                return (Reset::Communication, Some(self.boot(now)));
            }
            NmtCommand::ResetNode => {
                self.od.reset(0x0000..=0xFFFF);
                return (Reset::Node, Some(self.boot(now)));
            }
        }
        (Reset::None, None)
    }

    /// Producer heartbeat time 0x1017, ms.
    pub fn heartbeat_ms(&self) -> u16 {
        self.od.get(od::PRODUCER_HEARTBEAT_MS).unwrap_or(0) as u16
    }

    /// Restarts the heartbeat period from `now` (after boot or a write of 0x1017).
    pub fn schedule_heartbeat(&mut self, now: Instant) {
        let ms = self.heartbeat_ms();
        self.heartbeat_due = (ms > 0).then(|| now + Duration::from_millis(ms.into()));
    }

    /// The heartbeat frame if one is due at `now` and not muted (and schedules the next,
    /// at an absolute period from the last so that heartbeats do not drift).
    pub fn heartbeat(&mut self, now: Instant) -> Option<Frame> {
        let due = self.heartbeat_due?;
        if now < due {
            return None;
        }
        let period = Duration::from_millis(self.heartbeat_ms().into());
        let mut next = due + period;
        if next <= now {
            // Far behind (a stalled host): restart the period rather than bursting.
            next = now + period;
        }
        self.heartbeat_due = Some(next);
        (!self.heartbeat_muted).then(|| self.nmt.heartbeat(self.id))
    }

    /// When the next heartbeat is due.
    pub fn heartbeat_due(&self) -> Option<Instant> {
        self.heartbeat_due
    }

    /// Whether PDOs run (NMT operational).
    pub fn operational(&self) -> bool {
        self.nmt == NmtState::Operational
    }

    /// Serves an SDO request payload ([`SdoServer`]: expedited and segmented). Reads
    /// are answered from the dictionary; a write that passes the dictionary's checks
    /// (entry, access, size, then the CiA 301 / 402 rules of
    /// [`Dictionary::check_rules`]: PDO parameters and mapping, option codes) is handed
    /// to `apply` (the device's own checks and side effects), then stored. Returns the
    /// response frame and what was served, or `None` when no response is due: the node
    /// is stopped (CiA 301: no SDO in Stopped) or the client aborted.
    pub fn sdo(
        &mut self,
        data: &[u8],
        mut apply: impl FnMut(&mut Dictionary, Address, i64) -> Result<(), AbortCode>,
    ) -> Option<(Frame, Served)> {
        if self.nmt == NmtState::Stopped {
            return None;
        }
        let Some(req) = Request::decode(data) else {
            // Not 8 bytes: answer an abort at whatever address the bytes hold.
            let mut b = [0u8; 8];
            b[..data.len().min(4)].copy_from_slice(&data[..data.len().min(4)]);
            let addr = Address {
                index: u16::from_le_bytes([b[1], b[2]]),
                sub: b[3],
            };
            let served = Served {
                response: Response::Abort(addr, AbortCode::COMMAND_SPECIFIER),
                written: None,
            };
            return Some((served.response.frame(self.id), served));
        };
        let size_indicated = data[0] & 0x01 != 0;
        let served = self
            .sdo_server
            .serve(&mut self.od, req, size_indicated, &mut apply)?;
        Some((served.response.frame(self.id), served))
    }

    /// The EMCY COB-ID of this node.
    pub fn emcy_cob(&self) -> u16 {
        cob::emcy(self.id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sea_canopen::sdo::Value;
    use sea_rig::Rig;

    fn node() -> Node {
        let mut n = Node::new(2, Dictionary::encoder(&Rig::default()));
        n.boot(Instant::now());
        n
    }

    fn ok(_: &mut Dictionary, _: Address, _: i64) -> Result<(), AbortCode> {
        Ok(())
    }

    #[test]
    fn nmt_follows_commands_addressed_to_it_or_to_all() {
        let mut n = node();
        let now = Instant::now();
        assert_eq!(n.nmt, NmtState::PreOperational);
        n.nmt(NmtCommand::Start, 3, now);
        assert_eq!(n.nmt, NmtState::PreOperational, "addressed to node 3");
        n.nmt(NmtCommand::Start, 0, now);
        assert!(n.operational());
        n.nmt(NmtCommand::Stop, 2, now);
        assert_eq!(n.nmt, NmtState::Stopped);
        let (reset, boot) = n.nmt(NmtCommand::ResetCommunication, 2, now);
        assert_eq!(reset, Reset::Communication);
        assert_eq!(boot.unwrap().to_string(), "702#00");
        assert_eq!(n.nmt, NmtState::PreOperational);
    }

    #[test]
    fn heartbeats_follow_0x1017_and_stop_at_zero() {
        let mut n = node();
        let t0 = Instant::now();
        assert_eq!(
            n.heartbeat(t0 + Duration::from_secs(10)),
            None,
            "off by default"
        );
        let req = Request::Download(od::PRODUCER_HEARTBEAT_MS, Value::u16(100)).frame(2);
        let (resp, served) = n.sdo(req.data(), ok).unwrap();
        assert_eq!((resp.id(), served.abort()), (0x582, None));
        assert_eq!(served.written, Some(od::PRODUCER_HEARTBEAT_MS));
        n.schedule_heartbeat(t0);
        assert_eq!(n.heartbeat(t0 + Duration::from_millis(99)), None);
        let hb = n.heartbeat(t0 + Duration::from_millis(100)).unwrap();
        assert_eq!(hb.to_string(), "702#7F");
        assert_eq!(n.heartbeat_due(), Some(t0 + Duration::from_millis(200)));
        n.heartbeat_muted = true;
        assert_eq!(n.heartbeat(t0 + Duration::from_millis(200)), None, "muted");
        assert_eq!(
            n.heartbeat_due(),
            Some(t0 + Duration::from_millis(300)),
            "still on its period"
        );
        n.heartbeat_muted = false;
        assert!(n.heartbeat(t0 + Duration::from_millis(300)).is_some());
    }

    #[test]
    fn sdo_misuse_is_answered_with_aborts_not_panics() {
        let mut n = node();
        let abort = |n: &mut Node, data: &[u8]| n.sdo(data, ok).unwrap().1.abort();
        // A segmented download of a read-only object; a block download; a segment
        // outside any transfer.
        let seg = [0x21, 0x04, 0x60, 0x00, 4, 0, 0, 0];
        assert_eq!(abort(&mut n, &seg), Some(AbortCode::READ_ONLY));
        let block = [0xC2, 0x04, 0x60, 0x00, 4, 0, 0, 0];
        assert_eq!(abort(&mut n, &block), Some(AbortCode::COMMAND_SPECIFIER));
        let stray = Request::UploadSegment { toggle: false }.frame(2);
        assert_eq!(
            abort(&mut n, stray.data()),
            Some(AbortCode::COMMAND_SPECIFIER)
        );
        assert_eq!(abort(&mut n, &[0x40]), Some(AbortCode::COMMAND_SPECIFIER));
        let write_ro = Request::Download(od::ENCODER_POSITION, Value::i32(1)).frame(2);
        assert_eq!(abort(&mut n, write_ro.data()), Some(AbortCode::READ_ONLY));
        let refuse = |_: &mut Dictionary, _: Address, _: i64| Err(AbortCode::INVALID_VALUE);
        let hb = Request::Download(od::PRODUCER_HEARTBEAT_MS, Value::u16(5)).frame(2);
        assert_eq!(
            n.sdo(hb.data(), refuse).unwrap().1.abort(),
            Some(AbortCode::INVALID_VALUE)
        );
        assert_eq!(n.heartbeat_ms(), 0, "a refused write stores nothing");
        n.nmt = NmtState::Stopped;
        assert_eq!(n.sdo(hb.data(), ok), None, "no SDO in Stopped");
    }
}

#[cfg(test)]
mod segmented_tests {
    use sea_canopen::sdo::{Segment, Value};
    use sea_rig::Rig;

    use super::*;
    use crate::dictionary::{DEVICE_NAME, DRIVE_NAME, TEST_STRING};

    fn drive() -> Node {
        let mut n = Node::new(1, Dictionary::drive(&Rig::default()));
        n.boot(Instant::now());
        n
    }

    fn serve(n: &mut Node, req: Request) -> Response {
        let f = req.frame(1);
        let (frame, served) = n.sdo(f.data(), |_, _, _| Ok(())).expect("an answer");
        assert_eq!(Response::decode(frame.data()), Some(served.response));
        served.response
    }

    /// The device name (28 bytes) goes in an initiate with its size and four segments
    /// of 7 bytes, toggling from 0, the last with c = 1 and n = 0.
    #[test]
    fn the_device_name_is_uploaded_in_segments() {
        let mut n = drive();
        let len = DRIVE_NAME.len() as u32;
        assert_eq!(
            serve(&mut n, Request::Upload(DEVICE_NAME)),
            Response::UploadInitiate(DEVICE_NAME, Some(len))
        );
        let mut got = Vec::new();
        let mut toggle = false;
        loop {
            let Response::UploadSegment(s) = serve(&mut n, Request::UploadSegment { toggle })
            else {
                panic!("a segment");
            };
            assert_eq!(s.toggle, toggle);
            got.extend_from_slice(s.data());
            if s.last {
                break;
            }
            toggle = !toggle;
        }
        assert_eq!(got, DRIVE_NAME.as_bytes());
        assert!(!n.sdo_server.in_transfer(), "the transfer ended");
    }

    /// A repeated toggle bit is aborted with 0x05030000 and ends the transfer.
    #[test]
    fn a_toggle_not_alternated_is_aborted() {
        let mut n = drive();
        serve(&mut n, Request::Upload(DEVICE_NAME));
        serve(&mut n, Request::UploadSegment { toggle: false });
        assert_eq!(
            serve(&mut n, Request::UploadSegment { toggle: false }),
            Response::Abort(DEVICE_NAME, AbortCode::TOGGLE)
        );
        assert!(!n.sdo_server.in_transfer());
        // An abort from the client ends a transfer without an answer.
        serve(&mut n, Request::Upload(DEVICE_NAME));
        let f = Request::Abort(DEVICE_NAME, AbortCode::TIMEOUT).frame(1);
        assert!(n.sdo(f.data(), |_, _, _| Ok(())).is_none());
        assert!(!n.sdo_server.in_transfer());
    }

    /// A 17-byte string written in three segments is stored; a write of a const string
    /// and one beyond 64 bytes are refused.
    #[test]
    fn a_string_is_downloaded_in_segments() {
        let mut n = drive();
        let text = b"rig 3, left hand";
        assert_eq!(
            serve(
                &mut n,
                Request::DownloadInitiate(TEST_STRING, Some(text.len() as u32))
            ),
            Response::Downloaded(TEST_STRING)
        );
        for (i, chunk) in text.chunks(7).enumerate() {
            let toggle = i % 2 == 1;
            let last = (i + 1) * 7 >= text.len();
            let seg = Segment::new(toggle, chunk, last).unwrap();
            assert_eq!(
                serve(&mut n, Request::DownloadSegment(seg)),
                Response::DownloadSegmentAck { toggle }
            );
        }
        assert_eq!(n.od.text(TEST_STRING), Some(&text[..]));
        assert_eq!(
            serve(&mut n, Request::DownloadInitiate(DEVICE_NAME, Some(3))),
            Response::Abort(DEVICE_NAME, AbortCode::READ_ONLY)
        );
        assert_eq!(
            serve(&mut n, Request::DownloadInitiate(TEST_STRING, Some(65))),
            Response::Abort(TEST_STRING, AbortCode::LENGTH_TOO_HIGH)
        );
        // An expedited write of a short string is a string too.
        let v = Value::from_bytes(b"ok").unwrap();
        assert_eq!(
            serve(&mut n, Request::Download(TEST_STRING, v)),
            Response::Downloaded(TEST_STRING)
        );
        assert_eq!(n.od.text(TEST_STRING), Some(&b"ok"[..]));
    }

    /// EMCY codes go into 0x1003, newest first; 0x603F holds the last; writing 0 to
    /// 0x1003:00 clears the history; sub-indices beyond the count have no data.
    #[test]
    fn the_error_history_records_the_newest_first() {
        use crate::dictionary::{ERROR_CODE, ERROR_HISTORY};
        let at = |sub| Address {
            index: ERROR_HISTORY,
            sub,
        };
        let mut n = drive();
        assert_eq!(n.od.read(at(1)), Err(AbortCode::NO_DATA));
        n.od.record_error(0x2310);
        n.od.record_error(0x8611);
        assert_eq!(n.od.read(at(0)), Ok(Value::u8(2)));
        assert_eq!(n.od.read(at(1)), Ok(Value::u32(0x8611)));
        assert_eq!(n.od.read(at(2)), Ok(Value::u32(0x2310)));
        assert_eq!(n.od.read(ERROR_CODE), Ok(Value::u16(0x8611)));
        assert_eq!(
            serve(&mut n, Request::Download(at(0), Value::u8(1))),
            Response::Abort(at(0), AbortCode::INVALID_VALUE)
        );
        assert_eq!(
            serve(&mut n, Request::Download(at(0), Value::u8(0))),
            Response::Downloaded(at(0))
        );
        assert_eq!(n.od.read(at(0)), Ok(Value::u8(0)));
        assert_eq!(n.od.read(at(1)), Err(AbortCode::NO_DATA));
        for _ in 0..10 {
            n.od.record_error(0x8250);
        }
        assert_eq!(n.od.read(at(0)), Ok(Value::u8(8)), "at most 8 kept");
    }
}
