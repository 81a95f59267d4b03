//! Property tests of the socket protocol: a stream of lines (valid commands, garbage,
//! oversize lines that may end in a valid command) cut into arbitrary writes.
//!
//! - [`CommandLines`] and [`decode`](super::decode), whatever the chunking: never a
//!   panic; one line out per line in; a valid command on its own line comes out once,
//!   whole, as itself; an oversize line is one error, and the command at its end never
//!   runs; garbage never decodes to a command; an unterminated tail is never a line.
//! - The client task on a real socket pair, with telemetry broadcast every millisecond
//!   while the writes come in pieces and pauses: the service receives exactly the
//!   valid commands, in order, and every line gets one reply.
//!
//! Cases: `PROPTEST_CASES` (default 256) for the reader; for the client task, whose
//! cases take tens of ms, a quarter of it (default 24). Failures found are kept in `proptest-regressions/`.

use std::sync::Arc;
use std::time::Duration;

use proptest::prelude::*;
use proptest::test_runner::{Config, FileFailurePersistence};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::UnixStream;
use tokio::sync::{broadcast, mpsc};

use super::command_lines::{CommandLines, Line};
use super::{CommandRequest, client, decode};
use crate::protocol::{ClientCommand, MAX_COMMAND_BYTES, ServerMessage};

/// `PROPTEST_CASES / divisor` cases when it is set (at least one), else `default_cases`.
fn config(default_cases: u32, divisor: u32) -> Config {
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

/// Runs the client task on a socket pair with telemetry every millisecond, writes
/// `pieces` with `pauses_us` between them, and returns the commands the service got and
/// the replies the client read.
fn over_the_socket(
    pieces: Vec<Vec<u8>>,
    pauses_us: Vec<u64>,
    lines: usize,
) -> (Vec<ClientCommand>, usize) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap_or_else(|e| panic!("runtime: {e}"));
    rt.block_on(async move {
        let (ours, theirs) = UnixStream::pair().unwrap_or_else(|e| panic!("pair: {e}"));
        let (telemetry, rx) = broadcast::channel(64);
        let (commands, mut service) = mpsc::channel::<CommandRequest>(16);
        let hello = Arc::new(r#"{"type":"hello"}"#.to_string());
        let task = tokio::spawn(client(theirs, hello, rx, commands));
        let spam = tokio::spawn(async move {
            loop {
                let _ = telemetry.send(Arc::new(r#"{"type":"status"}"#.to_string()));
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        });
        let got = tokio::spawn(async move {
            let mut got = Vec::new();
            while let Some((cmd, reply)) = service.recv().await {
                got.push(cmd);
                let _ = reply.send(Ok(()));
            }
            got
        });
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
        (got.await.unwrap_or_default(), replied)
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
        let (got, replied) = over_the_socket(pieces, pauses_us, segments.len());
        let want: Vec<ClientCommand> = segments
            .iter()
            .filter_map(|s| match s {
                Segment::Command(c, _) => Some(*c),
                _ => None,
            })
            .collect();
        prop_assert_eq!(got, want, "the service must get exactly the valid commands, in order");
        prop_assert_eq!(replied, segments.len(), "one reply per line");
    }
}
