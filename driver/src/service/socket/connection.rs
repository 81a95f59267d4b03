//! One client's connection: a reader and a writer that never wait on each other.
//!
//! The reader takes the client's lines as they come and acts on each at once: an
//! `estop` pulls the loop's [`EstopLine`] (no queue, no lock, nothing in front of it),
//! `view` is the connection's own, every other command goes to the service with the
//! moment it was read (so the service can refuse one that has gone stale). The writer
//! sends the hello, then the replies (first) and the telemetry broadcast; a client that
//! falls behind loses telemetry (told with `lagged`), never its commands, and one that
//! takes longer than [`SocketLimits::write_stall`] to take a line is closed with a
//! reason. Nothing the writer waits on can delay what the reader does.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::UnixStream;
use tokio::net::unix::{OwnedReadHalf, OwnedWriteHalf};
use tokio::sync::{broadcast, mpsc, oneshot};

use super::command_lines::{CommandLines, Line};
use crate::control_loop::EstopLine;
use crate::protocol::{ClientCommand, FIRST_LINE_S, ServerMessage};

/// What a connection may do and how long it may take: the socket's defence against
/// clients that are slow, silent, flooding or simply too many.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SocketLimits {
    /// Connections served at once; one more is answered with a `bye` and closed. Kept
    /// below the process's file limit ([`SocketLimits::within_file_limit`]).
    pub max_clients: usize,
    /// A new connection that has sent no whole line by then is closed.
    pub first_line: Duration,
    /// A client that takes longer than this to take one line is closed.
    pub write_stall: Duration,
    /// `status` commands answered per second and connection (a burst of as many).
    pub status_per_s: u32,
    /// Commands of one connection awaiting their answer at once.
    pub in_flight: usize,
    /// A command the service routes longer than this after it was read is refused as
    /// stale (an `estop` is never: it does not wait for the service).
    pub stale: Duration,
}

impl Default for SocketLimits {
    /// 16 clients (a dashboard or two at the rig, a logger, scripts), 10 s to say the
    /// first line, 5 s to take one, 10 status requests a second (the driver sends one
    /// every 100 ms anyway), 8 commands in flight, stale after 1 s.
    fn default() -> Self {
        Self {
            max_clients: 16,
            first_line: Duration::from_secs(FIRST_LINE_S),
            write_stall: Duration::from_secs(5),
            status_per_s: 10,
            in_flight: 8,
            stale: Duration::from_secs(1),
        }
    }
}

/// File descriptors the process keeps for itself beyond the clients' (the CAN socket,
/// the recording, the runtime's own, the reserve the accept loop holds).
pub const RESERVED_FDS: u64 = 32;

impl SocketLimits {
    /// The limits with `max_clients` lowered so that every client and
    /// [`RESERVED_FDS`] fit under a soft file limit of `nofile`; `Err` when not even one
    /// client does.
    pub fn within_file_limit(self, nofile: u64) -> Result<Self, String> {
        let room = nofile.saturating_sub(RESERVED_FDS);
        if room == 0 {
            return Err(format!(
                "the file limit (RLIMIT_NOFILE {nofile}) leaves no descriptor for a dashboard after the driver's {RESERVED_FDS}: raise it (systemd: LimitNOFILE=1024)"
            ));
        }
        Ok(Self {
            max_clients: self.max_clients.min(room as usize),
            ..self
        })
    }

    /// [`within_file_limit`](Self::within_file_limit) of this process's soft
    /// RLIMIT_NOFILE, with the warning to log when `max_clients` had to be lowered.
    pub fn fitted_to_process(self) -> Result<(Self, Option<String>), String> {
        use nix::sys::resource::{Resource, getrlimit};
        let (nofile, _) = getrlimit(Resource::RLIMIT_NOFILE)
            .map_err(|e| format!("cannot read the file limit (RLIMIT_NOFILE): {e}"))?;
        let fitted = self.within_file_limit(nofile)?;
        let warning = (fitted.max_clients < self.max_clients).then(|| {
            format!(
                "serving at most {} socket connections, not {}: the file limit is {nofile} (raise LimitNOFILE)",
                fitted.max_clients, self.max_clients
            )
        });
        Ok((fitted, warning))
    }
}

/// A command on its way to the service: the command, when it was read, and where its
/// answer goes.
#[derive(Debug)]
pub struct CommandRequest {
    /// The command.
    pub cmd: ClientCommand,
    /// When the connection read it.
    pub read_at: Instant,
    /// The way back.
    pub reply: Responder,
}

/// Replies a connection may owe its client before it is closed for not reading them.
pub const REPLY_QUEUE: usize = 256;

/// A connection's reply queue. Never silently short: a reply that finds it full marks
/// the connection, which is then closed with a reason.
#[derive(Debug, Clone)]
pub struct Replies {
    tx: mpsc::Sender<Arc<String>>,
    overflow: Arc<AtomicBool>,
}

impl Replies {
    /// The queue feeding `tx`.
    pub fn new(tx: mpsc::Sender<Arc<String>>) -> Self {
        Self {
            tx,
            overflow: Arc::new(AtomicBool::new(false)),
        }
    }

    fn push(&self, line: Arc<String>) {
        if let Err(mpsc::error::TrySendError::Full(_)) = self.tx.try_send(line) {
            self.overflow.store(true, Ordering::Release);
        }
    }

    fn overflowed(&self) -> Option<String> {
        self.overflow.load(Ordering::Acquire).then(|| {
            format!(
                "this client sent commands faster than it read their replies ({REPLY_QUEUE} unread): it is disconnected"
            )
        })
    }
}

/// Where a command's answer goes: the connection's reply queue. Dropped unanswered
/// (the service ended), it answers that the driver is shutting down.
#[derive(Debug)]
pub struct Responder {
    id: Option<u64>,
    read_cycle: Option<u64>,
    tx: Replies,
    in_flight: Arc<AtomicUsize>,
    answered: bool,
}

impl Responder {
    /// A responder answering into `tx`, counted in `in_flight` until answered.
    pub fn new(
        id: Option<u64>,
        read_cycle: Option<u64>,
        tx: Replies,
        in_flight: Arc<AtomicUsize>,
    ) -> Self {
        in_flight.fetch_add(1, Ordering::AcqRel);
        Self {
            id,
            read_cycle,
            tx,
            in_flight,
            answered: false,
        }
    }

    /// Answers; `done_cycle` is the loop's cycle in which the command took effect.
    pub fn answer(self, r: Result<(), String>, done_cycle: Option<u64>) {
        self.answer_after(None, r, done_cycle);
    }

    /// Answers with `line` (a `status`) sent just before the reply.
    pub fn answer_after(
        mut self,
        line: Option<Arc<String>>,
        r: Result<(), String>,
        done_cycle: Option<u64>,
    ) {
        self.answered = true;
        if let Some(l) = line {
            self.tx.push(l);
        }
        let reply = reply_line(self.id, r, self.read_cycle, done_cycle);
        self.tx.push(Arc::new(reply));
    }
}

impl Drop for Responder {
    fn drop(&mut self) {
        self.in_flight.fetch_sub(1, Ordering::AcqRel);
        if !self.answered {
            let reply = reply_line(
                self.id,
                Err("the driver is shutting down".into()),
                self.read_cycle,
                None,
            );
            self.tx.push(Arc::new(reply));
        }
    }
}

/// A `reply` line.
pub fn reply_line(
    id: Option<u64>,
    r: Result<(), String>,
    read_cycle: Option<u64>,
    done_cycle: Option<u64>,
) -> String {
    let (ok, error) = match r {
        Ok(()) => (true, None),
        Err(e) => (false, Some(e)),
    };
    let m = ServerMessage::Reply {
        id,
        ok,
        error,
        read_cycle,
        done_cycle,
    };
    serde_json::to_string(&m).expect("serializable")
}

/// A `bye` line.
pub fn bye_line(reason: &str) -> String {
    let m = ServerMessage::Bye {
        reason: reason.to_string(),
    };
    serde_json::to_string(&m).expect("serializable")
}

/// What every connection shares: the hello, the service's command queue, the e-stop
/// line and the limits.
#[derive(Debug, Clone)]
pub struct Shared {
    /// The hello line.
    pub hello: Arc<String>,
    /// Commands to the service.
    pub commands: mpsc::Sender<CommandRequest>,
    /// The loop's e-stop line.
    pub estop: EstopLine,
    /// The limits.
    pub limits: SocketLimits,
}

/// Serves one admitted connection until either side ends it; returns the reason it
/// was closed by the driver, if it was (the caller logs it).
pub async fn client(
    stream: UnixStream,
    telemetry: broadcast::Receiver<Arc<String>>,
    shared: Shared,
) -> Option<String> {
    let (r, mut w) = stream.into_split();
    let (reply_tx, reply_rx) = mpsc::channel(REPLY_QUEUE);
    let replies = Replies::new(reply_tx);
    // The reader's reason to close goes to the writer, which says `bye` between two
    // lines, never inside one it is writing.
    let (end_tx, end_rx) = oneshot::channel();
    let writer = write_side(
        &mut w,
        shared.hello.clone(),
        (reply_rx, replies.clone(), end_rx),
        telemetry,
        shared.limits,
    );
    let reader = async {
        match read_side(r, replies, &shared).await {
            Some(reason) => {
                let _ = end_tx.send(reason);
                std::future::pending().await
            }
            None => None,
        }
    };
    tokio::select! {
        end = writer => end,
        end = reader => end,
    }
}

async fn send(w: &mut OwnedWriteHalf, line: &str) -> std::io::Result<()> {
    w.write_all(line.as_bytes()).await?;
    w.write_all(b"\n").await
}

/// Writes the hello, then replies before telemetry, each line within the write stall,
/// and a `bye` when the connection is closed for a reason (the reader's, or a reply
/// queue overrun); returns that reason (None: the client went away).
async fn write_side(
    w: &mut OwnedWriteHalf,
    hello: Arc<String>,
    (mut replies, queue, mut end): (
        mpsc::Receiver<Arc<String>>,
        Replies,
        oneshot::Receiver<String>,
    ),
    mut telemetry: broadcast::Receiver<Arc<String>>,
    limits: SocketLimits,
) -> Option<String> {
    let mut line = hello;
    loop {
        match tokio::time::timeout(limits.write_stall, send(w, &line)).await {
            Ok(Ok(())) => {}
            Ok(Err(_)) => return None,
            // Inside a line: no bye can follow it.
            Err(_) => {
                return Some(format!(
                    "this client took more than {} s to read one line: it is disconnected (its commands were never held up)",
                    limits.write_stall.as_secs_f64()
                ));
            }
        }
        let next = tokio::select! {
            biased;
            reason = &mut end => Err(reason.ok()?),
            r = replies.recv() => match r {
                Some(l) => Ok(l),
                None => return None,
            },
            m = telemetry.recv() => match m {
                Ok(l) => Ok(l),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    let lagged = ServerMessage::Lagged { messages: n };
                    Ok(Arc::new(serde_json::to_string(&lagged).expect("serializable")))
                }
                Err(broadcast::error::RecvError::Closed) => return None,
            },
        };
        let closing = match (next, queue.overflowed()) {
            (_, Some(reason)) | (Err(reason), None) => reason,
            (Ok(l), None) => {
                line = l;
                continue;
            }
        };
        // Best effort: a client that reads little may not read this either.
        let bye = bye_line(&closing);
        let _ = tokio::time::timeout(Duration::from_millis(200), send(w, &bye)).await;
        return Some(closing);
    }
}

/// Reads the client's lines and acts on each as it comes; returns why the driver
/// closes the connection (None: the client closed it).
async fn read_side(mut r: OwnedReadHalf, replies: Replies, shared: &Shared) -> Option<String> {
    let mut conn = Connection {
        replies,
        shared,
        read_only: false,
        in_flight: Arc::new(AtomicUsize::new(0)),
        status: TokenBucket::new(shared.limits.status_per_s),
    };
    let mut lines = CommandLines::default();
    let mut chunk = [0u8; 1024];
    let first_line_by = tokio::time::Instant::now() + shared.limits.first_line;
    let mut heard = false;
    loop {
        let n = if heard {
            r.read(&mut chunk).await
        } else {
            match tokio::time::timeout_at(first_line_by, r.read(&mut chunk)).await {
                Ok(n) => n,
                Err(_) => {
                    return Some(format!(
                        "no command within {} s of connecting: a client sends its first line at once (e.g. {{\"cmd\":\"status\"}} or {{\"cmd\":\"view\"}})",
                        shared.limits.first_line.as_secs_f64()
                    ));
                }
            }
        };
        match n {
            Ok(0) | Err(_) => return None,
            Ok(n) => lines.push(&chunk[..n]),
        }
        while let Some(text) = lines.pop() {
            heard = true;
            conn.line(&text);
        }
        if let Some(reason) = conn.replies.overflowed() {
            return Some(reason);
        }
    }
}

/// The reader's state of one connection.
struct Connection<'a> {
    replies: Replies,
    shared: &'a Shared,
    read_only: bool,
    in_flight: Arc<AtomicUsize>,
    status: TokenBucket,
}

impl Connection<'_> {
    fn answer(&self, id: Option<u64>, r: Result<(), String>) {
        self.replies.push(Arc::new(reply_line(id, r, None, None)));
    }

    /// Acts on one line at once: nothing here awaits.
    fn line(&mut self, text: &Line) {
        let cmd = match decode(text) {
            Ok(c) => c,
            Err(e) => return self.answer(line_id(text), Err(e)),
        };
        let id = cmd.id();
        match cmd {
            ClientCommand::View { .. } => {
                self.read_only = true;
                self.answer(id, Ok(()));
            }
            _ if self.read_only && cmd.acts() => {
                self.answer(id, Err("this connection is read-only (view mode)".into()));
            }
            ClientCommand::Estop { .. } => self.estop(id),
            ClientCommand::Status { .. } if !self.status.take() => self.answer(
                id,
                Err(format!(
                    "status is answered at most {} times a second per connection; the driver sends one every 100 ms by itself",
                    self.shared.limits.status_per_s
                )),
            ),
            _ => self.forward(cmd),
        }
    }

    /// The e-stop: the loop acts on it at its next cycle, whatever the service and the
    /// other clients are doing; the reply waits for the loop, not the other way round.
    fn estop(&self, id: Option<u64>) {
        let line = self.shared.estop.clone();
        let (ticket, read_cycle) = line.pull();
        let responder = Responder::new(
            id,
            Some(read_cycle),
            self.replies.clone(),
            self.in_flight.clone(),
        );
        tokio::spawn(async move {
            let give_up = Instant::now() + Duration::from_secs(5);
            loop {
                if let Some(cycle) = line.done(ticket) {
                    return responder.answer(Ok(()), cycle);
                }
                if Instant::now() > give_up {
                    return responder.answer(
                        Err("the loop has not acted on the emergency stop within 5 s: it has ended or the host stalls it; the drive's own watchdogs stop the motor when the loop's frames stop".into()),
                        None,
                    );
                }
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        });
    }

    /// Any other command: to the service, refused at once when this connection or the
    /// service already has too many waiting.
    fn forward(&self, cmd: ClientCommand) {
        let id = cmd.id();
        let limit = self.shared.limits.in_flight;
        if self.in_flight.load(Ordering::Acquire) >= limit {
            return self.answer(
                id,
                Err(format!(
                    "{limit} commands of this connection await their answer: wait for the replies"
                )),
            );
        }
        let read_cycle = self.shared.estop.cycle();
        let request = CommandRequest {
            cmd,
            read_at: Instant::now(),
            reply: Responder::new(
                id,
                Some(read_cycle),
                self.replies.clone(),
                self.in_flight.clone(),
            ),
        };
        match self.shared.commands.try_send(request) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(r)) => r.reply.answer(
                Err("the driver is busy with other clients' commands: send it again".into()),
                None,
            ),
            // Dropping the responder answers that the driver is shutting down.
            Err(mpsc::error::TrySendError::Closed(_)) => {}
        }
    }
}

/// Up to `per_s` at once, refilled at `per_s` a second.
struct TokenBucket {
    per_s: f64,
    tokens: f64,
    at: Instant,
}

impl TokenBucket {
    fn new(per_s: u32) -> Self {
        Self {
            per_s: f64::from(per_s),
            tokens: f64::from(per_s),
            at: Instant::now(),
        }
    }

    fn take(&mut self) -> bool {
        let now = Instant::now();
        let dt = now.duration_since(self.at).as_secs_f64();
        self.at = now;
        self.tokens = (self.tokens + dt * self.per_s).min(self.per_s);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// The command a line holds, or the error reply's text (the reader's own error for an
/// oversize or non-UTF-8 line).
pub fn decode(line: &Line) -> Result<ClientCommand, String> {
    let text = line.as_ref().map_err(Clone::clone)?;
    if text.is_empty() {
        return Err("empty command line".into());
    }
    serde_json::from_str(text)
        .map_err(|e| format!("malformed command ({e}); expected e.g. {{\"cmd\":\"stop\"}}"))
}

/// The `id` of a line that is not a valid command, where it is a JSON object with a
/// numeric one, so that the error reply can name it.
fn line_id(line: &Line) -> Option<u64> {
    let v: serde_json::Value = serde_json::from_str(line.as_ref().ok()?).ok()?;
    v.get("id")?.as_u64()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_error_reply_names_the_id_of_a_line_it_could_read() {
        let bad: Line = Ok(r#"{"cmd":"launch","id":42}"#.into());
        assert!(decode(&bad).is_err());
        assert_eq!(line_id(&bad), Some(42));
        assert_eq!(line_id(&Ok("garbage".into())), None);
        assert_eq!(line_id(&Err("too long".into())), None);
    }

    #[test]
    fn the_client_limit_stays_under_the_file_limit() {
        let l = SocketLimits::default();
        assert_eq!(l.within_file_limit(1024).unwrap().max_clients, 16);
        assert_eq!(l.within_file_limit(40).unwrap().max_clients, 8);
        let e = l.within_file_limit(RESERVED_FDS).unwrap_err();
        assert!(e.contains("LimitNOFILE"), "{e}");
    }

    #[test]
    fn the_status_bucket_allows_a_burst_then_its_rate() {
        let mut b = TokenBucket::new(10);
        let burst = (0..100).filter(|_| b.take()).count();
        assert_eq!(burst, 10, "a burst of as many as a second's worth");
        b.at -= Duration::from_millis(500);
        let later = (0..100).filter(|_| b.take()).count();
        assert_eq!(later, 5, "half a second refills half");
    }
}
