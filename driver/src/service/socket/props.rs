//! Property tests of the socket protocol: a stream of lines (valid commands, garbage,
//! oversize lines that may end in a valid command) cut into arbitrary writes.
//!
//! - [`CommandLines`] and [`decode`](super::decode), whatever the chunking: never a
//!   panic; one line out per line in; a valid command on its own line comes out once,
//!   whole, as itself; an oversize line is one error, and the command at its end never
//!   runs; garbage never decodes to a command; an unterminated tail is never a line.
//! - The client task on a real socket pair, with telemetry broadcast every millisecond
//!   while the writes come in pieces and pauses: the service receives exactly the
//!   valid commands, in order (the e-stops go to the loop's own line instead), and
//!   every line gets one reply.
//! - Several clients at once, slow, stalled, flooding and well-behaved: every e-stop is
//!   executed, a stalled client's while it still reads nothing, within one loop cycle
//!   of being read; a client's answer is its reply, or a `bye` saying it was closed for
//!   not reading its replies, never silence.
//!
//! Cases: `PROPTEST_CASES` (default 256) for the reader; for the client task, whose
//! cases take tens of ms, a quarter of it (default 24); for the adversarial clients,
//! whose cases take seconds to minutes, 4 (1 when `PROPTEST_CASES` is set: CI's longer
//! run is for the cheap properties). Failures found are
//! kept in `proptest-regressions/`.

use std::sync::Arc;
use std::time::Duration;

use proptest::prelude::*;
use proptest::test_runner::{Config, FileFailurePersistence};
use std::sync::atomic::Ordering;

use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::UnixStream;
use tokio::sync::{broadcast, mpsc};

use super::command_lines::{CommandLines, Line};
use super::connection::{client, decode};
use super::{CommandRequest, Shared, SocketLimits};
use crate::control_loop::{EstopLine, LoopCounters};
use crate::protocol::{ClientCommand, MAX_COMMAND_BYTES, ServerMessage};

/// `PROPTEST_CASES / divisor` cases when it is set (at least one), else `default_cases`.
pub(super) fn config(default_cases: u32, divisor: u32) -> Config {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse::<u32>().ok())
        .map_or(default_cases, |n| (n / divisor).max(1));
    Config {
        cases,
        failure_persistence: Some(Box::new(FileFailurePersistence::SourceParallel(
            "proptest-regressions",
        ))),
        ..Config::default()
    }
}

/// One line of the stream (its newline is added when the stream is built).
#[derive(Debug, Clone)]
enum Segment {
    /// A valid command, as JSON with some whitespace around it.
    Command(ClientCommand, String),
    /// Not a command.
    Garbage(Vec<u8>),
    /// Longer than the limit, perhaps ending in a valid command that must never run.
    Oversize(Vec<u8>),
}

fn command() -> impl Strategy<Value = ClientCommand> {
    let id = proptest::option::of(any::<u64>());
    prop_oneof![
        id.clone().prop_map(|id| ClientCommand::Enable { id }),
        id.clone().prop_map(|id| ClientCommand::Stop { id }),
        id.clone().prop_map(|id| ClientCommand::Estop { id }),
        id.clone().prop_map(|id| ClientCommand::Reset { id }),
        (id.clone(), any::<u8>()).prop_map(|(id, index)| ClientCommand::Controller { id, index }),
        (id.clone(), any::<bool>()).prop_map(|(id, on)| ClientCommand::Record { id, on }),
        id.clone().prop_map(|id| ClientCommand::Status { id }),
    ]
}

/// Lines that must never decode to a command: near misses of the JSON, then bytes.
const NEAR_MISSES: &[&str] = &[
    "",
    "   ",
    "{}",
    "null",
    "\"stop\"",
    "stop",
    "[{\"cmd\":\"stop\"}]",
    "{\"cmd\":\"stop\"}{\"cmd\":\"estop\"}",
    "{\"cmd\":\"stop\"} x",
    "{\"cmd\":\"stop\"",
    "{\"cmd\":\"es",
    "top\"}",
    "{\"cmd\":\"STOP\"}",
    "{\"CMD\":\"stop\"}",
    "{\"cmd\":\"launch\"}",
    "{\"cmd\":\"stop\",\"force\":true}",
    "{\"cmd\":\"controller\"}",
    "{\"cmd\":\"controller\",\"index\":256}",
    "{\"cmd\":\"controller\",\"index\":-1}",
    "{\"cmd\":\"controller\",\"index\":\"1\"}",
    "{\"cmd\":\"record\",\"on\":1}",
    "{\"cmd\":\"enable\",\"id\":-1}",
    "{\"cmd\":\"enable\",\"id\":1e3}",
    "{\"cmd\":\"enable\",\"id\":18446744073709551616}",
    "{\"cmd\":\"estop\",\"cmd\":\"enable\"}",
];

fn garbage() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        proptest::sample::select(NEAR_MISSES).prop_map(|s| s.as_bytes().to_vec()),
        // Arbitrary bytes that cannot open JSON.
        prop::collection::vec(
            any::<u8>().prop_filter("no newline", |b| *b != b'\n'),
            0..300
        )
        .prop_map(|mut v| {
            v.insert(0, b'#');
            v
        }),
    ]
}

fn oversize() -> impl Strategy<Value = Vec<u8>> {
    (
        MAX_COMMAND_BYTES + 1..MAX_COMMAND_BYTES * 5,
        proptest::sample::select(&[b'x', b' ', b'{', 0xff][..]),
        proptest::option::of(command()),
    )
        .prop_map(|(n, fill, tail)| {
            let tail = tail
                .map(|c| serde_json::to_string(&c).unwrap_or_default())
                .unwrap_or_default();
            let mut v = vec![fill; n.saturating_sub(tail.len()).max(MAX_COMMAND_BYTES + 1)];
            v.extend_from_slice(tail.as_bytes());
            v
        })
}

fn segment() -> impl Strategy<Value = Segment> {
    prop_oneof![
        4 => (command(), "[ \t]{0,3}", "[ \t\r]{0,3}").prop_map(|(c, pre, post)| {
            let json = serde_json::to_string(&c).unwrap_or_default();
            Segment::Command(c, format!("{pre}{json}{post}"))
        }),
        3 => garbage().prop_map(Segment::Garbage),
        1 => oversize().prop_map(Segment::Oversize),
    ]
}

impl Segment {
    fn bytes(&self) -> Vec<u8> {
        let mut v = match self {
            Segment::Command(_, text) => text.as_bytes().to_vec(),
            Segment::Garbage(b) | Segment::Oversize(b) => b.clone(),
        };
        v.push(b'\n');
        v
    }
}

/// The stream: every segment with its newline, then an unterminated tail.
fn stream(segments: &[Segment], tail: &[u8]) -> Vec<u8> {
    let mut v: Vec<u8> = segments.iter().flat_map(Segment::bytes).collect();
    v.extend_from_slice(tail);
    v
}

/// `bytes` cut at the given lengths (cycled), the rest in one piece.
fn chunks<'a>(bytes: &'a [u8], cuts: &[usize]) -> Vec<&'a [u8]> {
    let mut out = Vec::new();
    let mut rest = bytes;
    for &n in cuts
        .iter()
        .cycle()
        .take(if cuts.is_empty() { 0 } else { 10_000 })
    {
        if rest.is_empty() {
            break;
        }
        let (a, b) = rest.split_at(n.min(rest.len()));
        out.push(a);
        rest = b;
    }
    if !rest.is_empty() {
        out.push(rest);
    }
    out
}

/// Checks the lines that came out against the segments that went in.
fn check_lines(segments: &[Segment], lines: &[Line]) -> Result<(), TestCaseError> {
    prop_assert_eq!(
        lines.len(),
        segments.len(),
        "one line out per line in: {:?}",
        lines
    );
    for (seg, line) in segments.iter().zip(lines) {
        match seg {
            Segment::Command(cmd, text) => {
                prop_assert_eq!(line, &Ok(text.trim_end().to_string()));
                prop_assert_eq!(decode(line), Ok(*cmd));
            }
            Segment::Garbage(bytes) => {
                let decoded = decode(line);
                prop_assert!(
                    decoded.is_err(),
                    "garbage {:?} decoded to {:?}",
                    String::from_utf8_lossy(bytes),
                    decoded
                );
            }
            Segment::Oversize(_) => {
                let e = line.as_ref().err();
                prop_assert!(
                    e.is_some_and(|e| e.contains("longer than 4096")),
                    "oversize line came out as {:?}",
                    line
                );
            }
        }
    }
    Ok(())
}

/// A valid command without its newline (or nothing): never a line, on the reader or
/// the socket.
fn tail() -> impl Strategy<Value = Vec<u8>> {
    proptest::option::of(command()).prop_map(|c| {
        c.map(|c| serde_json::to_vec(&c).unwrap_or_default())
            .unwrap_or_default()
    })
}

proptest! {
    #![proptest_config(config(256, 1))]

    #[test]
    fn the_reader_delivers_each_line_once_whatever_the_chunking(
        segments in prop::collection::vec(segment(), 0..12),
        tail in tail(),
        cuts in prop::collection::vec(1usize..6000, 0..40),
    ) {
        let bytes = stream(&segments, &tail);
        let mut reader = CommandLines::default();
        let mut lines = Vec::new();
        for piece in chunks(&bytes, &cuts) {
            reader.push(piece);
            lines.extend(std::iter::from_fn(|| reader.pop()));
        }
        check_lines(&segments, &lines)?;
    }

    #[test]
    fn arbitrary_bytes_never_panic_and_only_json_commands_come_out(
        bytes in prop::collection::vec(any::<u8>(), 0..10_000),
        cuts in prop::collection::vec(1usize..5000, 0..20),
    ) {
        let mut reader = CommandLines::default();
        let mut n = 0;
        for piece in chunks(&bytes, &cuts) {
            reader.push(piece);
            while let Some(line) = reader.pop() {
                n += 1;
                if let Ok(cmd) = decode(&line) {
                    // Only a line that is the command's JSON can be one.
                    let text = line.as_ref().map_err(|e| TestCaseError::fail(e.clone()))?;
                    let again: ClientCommand = serde_json::from_str(text)
                        .map_err(|e| TestCaseError::fail(e.to_string()))?;
                    prop_assert_eq!(again, cmd);
                }
            }
        }
        prop_assert_eq!(n, bytes.iter().filter(|&&b| b == b'\n').count());
    }
}

/// A stand-in for the control loop on the socket's side: one "cycle" a millisecond,
/// acting on the e-stop line as the loop does ([`EstopLine::take`]).
pub(super) fn fake_loop(counters: Arc<LoopCounters>) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let line = EstopLine::new(counters.clone());
        let mut seen = 0;
        loop {
            let cycle = counters.cycles.fetch_add(1, Ordering::SeqCst) + 1;
            line.take(&mut seen, cycle);
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    })
}

/// Limits for the tests: no status rate limit to trip over, nothing closed for being
/// slow within a case (a case may write its first line a byte at a time with pauses,
/// for longer than the 10 s a real client has).
pub(super) fn test_limits() -> SocketLimits {
    SocketLimits {
        status_per_s: 1_000_000,
        in_flight: 1_000,
        write_stall: Duration::from_secs(60),
        first_line: Duration::from_secs(600),
        ..SocketLimits::default()
    }
}

/// The service's stand-in: answers every command in order, `delay` after it came.
pub(super) fn fake_service(
    mut service: mpsc::Receiver<CommandRequest>,
    delay: Duration,
) -> tokio::task::JoinHandle<Vec<ClientCommand>> {
    tokio::spawn(async move {
        let mut got = Vec::new();
        while let Some(r) = service.recv().await {
            got.push(r.cmd);
            if !delay.is_zero() {
                tokio::time::sleep(delay).await;
            }
            r.reply.answer(Ok(()), None);
        }
        got
    })
}

pub(super) fn shared(
    commands: mpsc::Sender<CommandRequest>,
    counters: &Arc<LoopCounters>,
) -> Shared {
    Shared {
        hello: Arc::new(r#"{"type":"hello"}"#.to_string()),
        commands,
        estop: EstopLine::new(counters.clone()),
        limits: test_limits(),
    }
}

/// Runs the client task on a socket pair with telemetry every millisecond, writes
/// `pieces` with `pauses_us` between them, and returns the commands the service got,
/// the e-stops the loop acted on, and the replies the client read.
fn over_the_socket(
    pieces: Vec<Vec<u8>>,
    pauses_us: Vec<u64>,
    lines: usize,
) -> (Vec<ClientCommand>, u64, usize) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap_or_else(|e| panic!("runtime: {e}"));
    rt.block_on(async move {
        let (ours, theirs) = UnixStream::pair().unwrap_or_else(|e| panic!("pair: {e}"));
        let (telemetry, rx) = broadcast::channel(64);
        let (commands, service) = mpsc::channel::<CommandRequest>(16);
        let counters = Arc::new(LoopCounters::default());
        let lp = fake_loop(counters.clone());
        let task = tokio::spawn(client(theirs, rx, shared(commands, &counters)));
        let spam = tokio::spawn(async move {
            loop {
                let _ = telemetry.send(Arc::new(r#"{"type":"status"}"#.to_string()));
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        });
        let got = fake_service(service, Duration::ZERO);
        let (r, mut w) = ours.into_split();
        let replies = tokio::spawn(async move {
            let mut r = BufReader::new(r).lines();
            let mut n = 0;
            while n < lines {
                match tokio::time::timeout(Duration::from_secs(10), r.next_line()).await {
                    Ok(Ok(Some(l))) => {
                        if matches!(serde_json::from_str(&l), Ok(ServerMessage::Reply { .. })) {
                            n += 1;
                        }
                    }
                    _ => break,
                }
            }
            n
        });
        for (i, piece) in pieces.iter().enumerate() {
            if w.write_all(piece).await.is_err() {
                break;
            }
            let pause = pauses_us
                .get(i % pauses_us.len().max(1))
                .copied()
                .unwrap_or(0);
            if pause > 0 {
                tokio::time::sleep(Duration::from_micros(pause)).await;
            }
        }
        let replied = replies.await.unwrap_or(0);
        drop(w);
        let _ = task.await;
        spam.abort();
        lp.abort();
        let estops = EstopLine::new(counters.clone()).acted_on();
        (got.await.unwrap_or_default(), estops, replied)
    })
}

proptest! {
    #![proptest_config(config(24, 4))]

    #[test]
    fn the_client_task_runs_each_valid_command_once_whatever_the_writes(
        segments in prop::collection::vec(segment(), 1..8),
        tail in tail(),
        cuts in prop::collection::vec(1usize..3000, 1..12),
        pauses_us in prop::collection::vec(0u64..3000, 1..6),
    ) {
        let bytes = stream(&segments, &tail);
        let pieces: Vec<Vec<u8>> = chunks(&bytes, &cuts).into_iter().map(<[u8]>::to_vec).collect();
        let (got, estops, replied) = over_the_socket(pieces, pauses_us, segments.len());
        let valid: Vec<ClientCommand> = segments
            .iter()
            .filter_map(|s| match s {
                Segment::Command(c, _) => Some(*c),
                _ => None,
            })
            .collect();
        let (e_stops, want): (Vec<_>, Vec<_>) = valid
            .into_iter()
            .partition(|c| matches!(c, ClientCommand::Estop { .. }));
        prop_assert_eq!(got, want, "the service must get exactly the valid commands but the e-stops, in order");
        prop_assert_eq!(estops, e_stops.len() as u64, "each e-stop pulled the loop's line once");
        prop_assert_eq!(replied, segments.len(), "one reply per line");
    }
}
