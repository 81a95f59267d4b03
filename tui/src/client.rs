//! The socket client: connects to the driver, reads its JSON lines into
//! [`ServerMessage`]s for the dashboard, writes the dashboard's commands, and when the
//! driver goes away says so and reconnects. Runs on a tokio runtime; the dashboard's
//! thread gets [`ClientEvent`]s on a std channel. A driver whose hello announces
//! another protocol version is reported as [`ClientEvent::Incompatible`] and its lines
//! are not decoded (they would be read with the wrong meaning); a second hello on one
//! connection is a protocol error, and the connection is made anew.
//!
//! The channel to the dashboard is bounded ([`EVENT_QUEUE`]): a dashboard that does not
//! keep up (a terminal nobody reads) loses driver messages, counted and told with
//! [`ClientEvent::Dropped`], never the connection's own events.

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::UnixStream;
use tokio::runtime::Handle;
use tokio::sync::mpsc as tmpsc;

use sea_driver::protocol::{ClientCommand, PROTOCOL_VERSION, ServerMessage};
use sea_driver::service::{PeerCred, trust_server};

/// What the client tells the dashboard.
#[derive(Debug, Clone, PartialEq)]
pub enum ClientEvent {
    /// Trying to connect (start-up).
    Connecting {
        /// Attempts so far.
        attempt: u32,
    },
    /// Connected (the first line, `view` with id 0 in view mode, else `status`, goes out
    /// once the hello shows the driver speaks this protocol).
    Connected,
    /// A message from the driver.
    Message(ServerMessage),
    /// A line that is not a message this dashboard can read: which kind, and why.
    Malformed(String),
    /// The driver's hello announced this protocol version, not
    /// [`PROTOCOL_VERSION`]: nothing more is decoded on this connection.
    Incompatible {
        /// The driver's version.
        driver: u32,
    },
    /// Connected, but the server is not trusted to be a driver (it runs as another
    /// user: [`sea_driver::service::trust_server`]): nothing was sent, the connection is
    /// closed; retrying.
    Untrusted {
        /// The line that says who serves the socket and why it is refused.
        reason: String,
        /// Attempts since the last connection.
        attempt: u32,
    },
    /// The dashboard fell behind: this many driver messages were dropped for it.
    Dropped {
        /// Messages dropped.
        messages: u64,
    },
    /// Not connected: the connection failed or was lost; retrying.
    Disconnected {
        /// Why.
        reason: String,
        /// Attempts since the last connection.
        attempt: u32,
    },
}

/// The sending side of a running client; dropping it ends the client.
#[derive(Debug, Clone)]
pub struct Client {
    lines: tmpsc::UnboundedSender<String>,
}

impl Client {
    /// Starts a client of the driver at `path` on `rt`, sending what happens to
    /// `events`. With `view`, each connection first makes itself read-only.
    pub fn spawn(
        rt: &Handle,
        path: PathBuf,
        view: bool,
        events: mpsc::SyncSender<ClientEvent>,
    ) -> Self {
        let (tx, rx) = tmpsc::unbounded_channel();
        rt.spawn(run(path, view, Sink::new(events), rx));
        Self { lines: tx }
    }

    /// Sends one command line (a JSON object without its newline). Lines sent while
    /// disconnected are dropped (the dashboard does not send then).
    pub fn send(&self, line: String) {
        let _ = self.lines.send(line);
    }
}

/// Events the dashboard may fall behind by before driver messages are dropped: about
/// 4 s of the driver's ~1000 lines a second.
pub const EVENT_QUEUE: usize = 4096;

/// The dashboard's end of the events, bounded.
struct Sink {
    tx: mpsc::SyncSender<ClientEvent>,
    dropped: u64,
}

/// The dashboard has gone.
struct Gone;

impl Sink {
    fn new(tx: mpsc::SyncSender<ClientEvent>) -> Self {
        Self { tx, dropped: 0 }
    }

    /// Sends `ev`: a driver message is dropped (and counted) when the queue is full,
    /// any other event waits for room.
    async fn send(&mut self, ev: ClientEvent) -> Result<(), Gone> {
        if self.dropped > 0 {
            match self.tx.try_send(ClientEvent::Dropped {
                messages: self.dropped,
            }) {
                Ok(()) => self.dropped = 0,
                Err(mpsc::TrySendError::Full(_)) => {}
                Err(mpsc::TrySendError::Disconnected(_)) => return Err(Gone),
            }
        }
        let mut ev = ev;
        loop {
            match self.tx.try_send(ev) {
                Ok(()) => return Ok(()),
                Err(mpsc::TrySendError::Disconnected(_)) => return Err(Gone),
                Err(mpsc::TrySendError::Full(back)) => {
                    if matches!(back, ClientEvent::Message(_) | ClientEvent::Malformed(_)) {
                        self.dropped += 1;
                        return Ok(());
                    }
                    ev = back;
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
            }
        }
    }
}

/// The installed service's socket (`--socket` in `driver/sea-driver.service`).
pub const SYSTEM_SOCKET: &str = "/run/sea-driver/sea-driver.sock";

/// The socket to connect to without `--socket`: the per-user one (the driver's own
/// default, where a driver started by hand serves) if it exists, else the installed
/// service's [`SYSTEM_SOCKET`] if that exists, else the per-user one (nothing serves
/// yet; the dashboard keeps trying it).
pub fn default_socket() -> PathBuf {
    choose_socket(
        &sea_driver::service::default_socket_path(),
        Path::new(SYSTEM_SOCKET),
    )
}

/// [`default_socket`]'s rule between a per-user and a system socket path.
pub fn choose_socket(per_user: &Path, system: &Path) -> PathBuf {
    if !per_user.exists() && system.exists() {
        system.to_path_buf()
    } else {
        per_user.to_path_buf()
    }
}

/// Delay before the next attempt: fast at first (a demo driver starting up), then 1 s.
fn backoff(attempt: u32) -> Duration {
    Duration::from_millis(match attempt {
        0..=5 => 100,
        6..=10 => 300,
        _ => 1000,
    })
}

async fn run(
    path: PathBuf,
    view: bool,
    mut events: Sink,
    mut lines: tmpsc::UnboundedReceiver<String>,
) {
    let mut attempt: u32 = 0;
    let mut ever = false;
    loop {
        attempt += 1;
        let reason = match UnixStream::connect(&path).await {
            Err(e) => format!("cannot connect to {}: {e}", path.display()),
            Ok(stream) => {
                // Who serves the socket, before a byte is sent (`view` included).
                if let Err(reason) = trusted(&stream, &path) {
                    drop(stream);
                    if events
                        .send(ClientEvent::Untrusted { reason, attempt })
                        .await
                        .is_err()
                        || wait_or_gone(attempt.max(11), &mut lines).await
                    {
                        return;
                    }
                    continue;
                }
                attempt = 0;
                ever = true;
                match session(stream, view, &mut events, &mut lines).await {
                    Ok(End::AppGone) => return,
                    Ok(End::Closed) => "the driver closed the connection".to_string(),
                    Err(e) => format!("connection lost: {e}"),
                }
            }
        };
        let ev = if ever || attempt > 20 {
            ClientEvent::Disconnected { reason, attempt }
        } else {
            ClientEvent::Connecting { attempt }
        };
        if events.send(ev).await.is_err() {
            return;
        }
        if wait_or_gone(attempt, &mut lines).await {
            return;
        }
    }
}

/// The server's credentials pass [`sea_driver::service::trust_server`].
fn trusted(stream: &UnixStream, path: &Path) -> Result<(), String> {
    let server = PeerCred::of(stream).map_err(|e| {
        format!(
            "refusing to command the server of {}: its credentials cannot be read ({e})",
            path.display()
        )
    })?;
    trust_server(&server, path).map(|_| ())
}

/// Waits out the backoff of `attempt`, dropping what was queued while not connected;
/// true when the dashboard has gone.
async fn wait_or_gone(attempt: u32, lines: &mut tmpsc::UnboundedReceiver<String>) -> bool {
    let sleep = tokio::time::sleep(backoff(attempt));
    tokio::pin!(sleep);
    loop {
        tokio::select! {
            _ = &mut sleep => return false,
            l = lines.recv() => if l.is_none() { return true },
        }
    }
}

enum End {
    AppGone,
    Closed,
}

async fn session(
    stream: UnixStream,
    view: bool,
    events: &mut Sink,
    lines: &mut tmpsc::UnboundedReceiver<String>,
) -> std::io::Result<End> {
    let (r, mut w) = stream.into_split();
    if events.send(ClientEvent::Connected).await.is_err() {
        return Ok(End::AppGone);
    }
    let mut input = BufReader::with_capacity(1 << 16, r).lines();
    let mut first = true;
    let mut incompatible = false;
    loop {
        tokio::select! {
            // `next_line` is cancel-safe: a command does not lose a partial line.
            l = input.next_line() => {
                let Some(l) = l? else { return Ok(End::Closed) };
                // The driver says hello first, and once.
                let hello = ServerMessage::hello_version(&l);
                let ev = match (std::mem::take(&mut first), hello) {
                    (true, Some(v)) if v != PROTOCOL_VERSION => {
                        incompatible = true;
                        ClientEvent::Incompatible { driver: v }
                    }
                    (true, Some(_)) => {
                        // A driver of this version: the first line at once (it closes
                        // a connection that says nothing), the view command, or a
                        // status request whose answer fills the panels.
                        let first_line = if view {
                            ClientCommand::View { id: Some(0) }
                        } else {
                            ClientCommand::Status { id: None }
                        };
                        let mut c = serde_json::to_string(&first_line).expect("a command serializes");
                        c.push('\n');
                        w.write_all(c.as_bytes()).await?;
                        decode(&l)
                    }
                    (false, Some(v)) => {
                        return Err(std::io::Error::other(format!(
                            "protocol error: the driver said hello again (protocol {v}) on one connection; connecting anew"
                        )));
                    }
                    // Still read, so that the driver does not see this client lagging.
                    _ if incompatible => continue,
                    _ => decode(&l),
                };
                if events.send(ev).await.is_err() {
                    return Ok(End::AppGone);
                }
            }
            c = lines.recv() => {
                let Some(mut c) = c else { return Ok(End::AppGone) };
                c.push('\n');
                w.write_all(c.as_bytes()).await?;
            }
        }
    }
}

/// One line from the driver, or what is wrong with it.
fn decode(line: &str) -> ClientEvent {
    let e = match serde_json::from_str(line) {
        Ok(m) => return ClientEvent::Message(m),
        Err(e) => e.to_string(),
    };
    // Without the column the same defect reads the same on every line, and is shown once.
    let why = e
        .rsplit_once(" at line ")
        .map_or(e.as_str(), |(why, _)| why);
    let kind = serde_json::from_str::<serde_json::Value>(line)
        .ok()
        .and_then(|v| Some(v.get("type")?.as_str()?.to_owned()));
    ClientEvent::Malformed(match kind {
        Some(k) => format!("cannot read the driver's `{k}` message: {why}"),
        None => format!("cannot read a line from the driver: {why}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sea_driver::protocol::Hello;
    use tokio::net::UnixListener;

    /// A driver's hello (the paper's plant at 1 kHz, no controllers) as one JSON line.
    fn hello_line() -> String {
        serde_json::to_string(&ServerMessage::Hello(Hello {
            version: PROTOCOL_VERSION,
            rate_hz: 1000.0,
            ks_nm_per_rad: 0.0484,
            omega_max_rad_s: 44.0,
            controllers: Vec::new(),
            lockstep: false,
        }))
        .unwrap()
    }

    #[test]
    fn the_per_user_socket_first_then_the_system_one() {
        let dir = std::env::temp_dir().join(format!("sea-tui-choose-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (user, system) = (dir.join("user.sock"), dir.join("system.sock"));
        let _ = std::fs::remove_file(&user);
        let _ = std::fs::remove_file(&system);
        // Neither: the per-user one, which a driver started by hand will serve.
        assert_eq!(choose_socket(&user, &system), user);
        // Only the service's: that one.
        let _system = std::os::unix::net::UnixListener::bind(&system).unwrap();
        assert_eq!(choose_socket(&user, &system), system);
        // Both: the per-user one wins (a driver of this user's own).
        let _user = std::os::unix::net::UnixListener::bind(&user).unwrap();
        assert_eq!(choose_socket(&user, &system), user);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A fake driver, run as another uid by
    /// `a_server_of_another_uid_is_refused_before_any_command`: serves the socket in
    /// `SEA_FAKE_SERVER` to one client, says hello, and prints how many bytes the client
    /// sent before it hung up.
    #[test]
    #[ignore = "helper: run as another user by a_server_of_another_uid_is_refused_before_any_command"]
    fn fake_server() {
        use std::io::{Read, Write};
        let path = std::env::var("SEA_FAKE_SERVER").expect("SEA_FAKE_SERVER");
        let l = std::os::unix::net::UnixListener::bind(&path).unwrap();
        let (mut s, _) = l.accept().unwrap();
        let hello = hello_line();
        let _ = s.write_all(format!("{hello}\n").as_bytes());
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        let mut got = Vec::new();
        match s.read_to_end(&mut got) {
            Ok(_) => println!("server: got {} bytes", got.len()),
            Err(e) => println!("server: got {} bytes, then {e}", got.len()),
        }
    }

    /// The dashboard's client against a real server of another uid (the fake one, as
    /// uid 61004 through std's `Command::uid`, and as root for the control): refused
    /// on its credentials, with the uid and the path, before it sends anything (not even
    /// `view`). Needs root; without it, says so and checks nothing (the rule itself is
    /// tested in sea-driver with injected credentials).
    #[test]
    fn a_server_of_another_uid_is_refused_before_any_command() {
        use std::os::unix::fs::PermissionsExt;
        use std::os::unix::process::CommandExt;
        if nix_uid() != 0 {
            eprintln!("skipped: needs root to run a server as another uid");
            return;
        }
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        let dir = std::env::temp_dir().join(format!("sea-tui-untrusted-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
        let run = |name: &str, uid: Option<u32>| {
            let path = dir.join(name);
            let mut c = std::process::Command::new(std::env::current_exe().unwrap());
            c.args([
                "--exact",
                "client::tests::fake_server",
                "--ignored",
                "--nocapture",
                "--test-threads=1",
            ])
            .env("SEA_FAKE_SERVER", &path)
            .stdout(std::process::Stdio::piped());
            if let Some(uid) = uid {
                c.uid(uid).gid(uid);
            }
            let child = c.spawn().unwrap();
            let t = std::time::Instant::now();
            while !path.exists() {
                assert!(
                    t.elapsed() < Duration::from_secs(30),
                    "the fake server did not start"
                );
                std::thread::sleep(Duration::from_millis(10));
            }
            let (tx, rx) = mpsc::sync_channel(EVENT_QUEUE);
            let client = Client::spawn(rt.handle(), path.clone(), true, tx);
            let first = loop {
                match rx.recv_timeout(Duration::from_secs(30)).unwrap() {
                    ClientEvent::Connecting { .. } => continue,
                    ev => break ev,
                }
            };
            if first == ClientEvent::Connected {
                // The first line goes out once the hello is read.
                let ev = rx.recv_timeout(Duration::from_secs(30)).unwrap();
                assert!(
                    matches!(ev, ClientEvent::Message(ServerMessage::Hello(_))),
                    "{ev:?}"
                );
                std::thread::sleep(Duration::from_millis(100));
            }
            drop(client);
            let out = child.wait_with_output().unwrap();
            let text = String::from_utf8_lossy(&out.stdout).to_string();
            let line = text
                .lines()
                .find_map(|l| l.find("server: ").map(|i| l[i..].to_string()))
                .unwrap_or_else(|| panic!("no server line in {text:?}"));
            (first, line, path)
        };
        // Control: a server of root (this process's uid) is talked to: `view` goes first,
        // once its hello is read.
        let (first, line, _) = run("root.sock", None);
        assert_eq!(first, ClientEvent::Connected);
        // The view command and its newline; the client may hang up with the hello unread,
        // and then the kernel resets the connection after the bytes arrived.
        assert!(line.starts_with("server: got 22 bytes"), "{line}");
        // Another uid: refused, naming it and the path; nothing sent.
        let (first, line, path) = run("other.sock", Some(61_004));
        let ClientEvent::Untrusted { reason, .. } = first else {
            panic!("not refused: {first:?}")
        };
        assert!(
            reason.contains("uid 61004") && reason.contains(&path.display().to_string()),
            "{reason}"
        );
        // (Closed unread, so the kernel may reset the connection: still 0 bytes.)
        assert!(line.starts_with("server: got 0 bytes"), "{line}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn nix_uid() -> u32 {
        std::fs::metadata("/proc/self").map_or(u32::MAX, |m| {
            use std::os::unix::fs::MetadataExt;
            m.uid()
        })
    }

    #[test]
    fn talks_to_a_driver_and_reconnects_when_it_comes_back() {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        let dir = std::env::temp_dir().join(format!("sea-tui-client-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("d.sock");
        let _ = std::fs::remove_file(&path);
        let (tx, rx) = mpsc::sync_channel(EVENT_QUEUE);
        let client = Client::spawn(rt.handle(), path.clone(), true, tx);
        let next = || rx.recv_timeout(Duration::from_secs(5)).unwrap();
        // No driver yet: connecting.
        assert!(matches!(next(), ClientEvent::Connecting { attempt: 1 }));

        // A fake driver: says hello, sends a status with a renamed field and a line that
        // is not JSON, reads two lines, then hangs up.
        let hello = hello_line();
        let serve = move |listener: UnixListener| {
            let hello = hello.clone();
            async move {
                let (s, _) = listener.accept().await.unwrap();
                let (r, mut w) = s.into_split();
                let lines = format!(
                    "{hello}\n{{\"type\":\"reply\",\"id\":3,\"ok\":true,\"why\":null}}\nnot json\n"
                );
                w.write_all(lines.as_bytes()).await.unwrap();
                let mut r = BufReader::new(r).lines();
                let first = r.next_line().await.unwrap().unwrap();
                let second = r.next_line().await.unwrap().unwrap();
                (first, second)
            }
        };
        let listener = rt.block_on(async { UnixListener::bind(&path) }).unwrap();
        let server = rt.spawn(serve(listener));
        loop {
            match next() {
                ClientEvent::Connecting { .. } => continue,
                ev => {
                    assert_eq!(ev, ClientEvent::Connected);
                    break;
                }
            }
        }
        let ClientEvent::Message(ServerMessage::Hello(Hello { rate_hz, .. })) = next() else {
            panic!("no hello")
        };
        assert_eq!(rate_hz, 1000.0);
        assert_eq!(
            next(),
            ClientEvent::Malformed(
                "cannot read the driver's `reply` message: missing field `error`".into()
            )
        );
        assert_eq!(
            next(),
            ClientEvent::Malformed("cannot read a line from the driver: expected ident".into())
        );
        client.send(serde_json::to_string(&ClientCommand::Stop { id: Some(5) }).unwrap());
        let (first, second) = rt.block_on(server).unwrap();
        assert_eq!(first, r#"{"cmd":"view","id":0}"#, "view goes first");
        assert_eq!(second, r#"{"cmd":"stop","id":5}"#);
        let ClientEvent::Disconnected { reason, .. } = next() else {
            panic!("not disconnected")
        };
        assert!(reason.contains("closed"), "{reason}");

        // The driver comes back: the client reconnects by itself.
        std::fs::remove_file(&path).unwrap();
        let listener = rt.block_on(async { UnixListener::bind(&path) }).unwrap();
        let _server = rt.spawn(serve(listener));
        loop {
            match next() {
                ClientEvent::Disconnected { .. } => continue,
                ev => {
                    assert_eq!(ev, ClientEvent::Connected);
                    break;
                }
            }
        }
        drop(client);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A second hello on one connection is a protocol error: the connection is made
    /// anew, and the reason says why.
    #[test]
    fn a_second_hello_is_a_protocol_error() {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        let dir = std::env::temp_dir().join(format!("sea-tui-hello2-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("d.sock");
        let _ = std::fs::remove_file(&path);
        let listener = rt.block_on(async { UnixListener::bind(&path) }).unwrap();
        let hello = hello_line();
        let _server = rt.spawn(async move {
            let (s, _) = listener.accept().await.unwrap();
            let (_r, mut w) = s.into_split();
            w.write_all(format!("{hello}\n{hello}\n").as_bytes())
                .await
                .unwrap();
            tokio::time::sleep(Duration::from_secs(30)).await;
        });
        let (tx, rx) = mpsc::sync_channel(EVENT_QUEUE);
        let client = Client::spawn(rt.handle(), path.clone(), false, tx);
        let reason = loop {
            match rx.recv_timeout(Duration::from_secs(10)).unwrap() {
                ClientEvent::Disconnected { reason, .. } => break reason,
                ClientEvent::Connecting { .. } | ClientEvent::Connected => {}
                ClientEvent::Message(ServerMessage::Hello(_)) => {}
                ev => panic!("unexpected {ev:?}"),
            }
        };
        assert!(reason.contains("said hello again"), "{reason}");
        drop(client);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A dashboard that reads nothing: driver messages beyond the queue are dropped and
    /// counted, and the count comes out once there is room; other events are kept.
    #[test]
    fn a_full_queue_drops_messages_and_says_how_many() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let (tx, rx) = mpsc::sync_channel(2);
        let mut sink = Sink::new(tx);
        let lagged = || ClientEvent::Message(ServerMessage::Lagged { messages: 1 });
        rt.block_on(async {
            for _ in 0..5 {
                assert!(sink.send(lagged()).await.is_ok());
            }
        });
        assert_eq!(sink.dropped, 3);
        assert_eq!(rx.try_recv().unwrap(), lagged());
        assert_eq!(rx.try_recv().unwrap(), lagged());
        rt.block_on(async { sink.send(ClientEvent::Connected).await.ok() });
        assert_eq!(rx.try_recv().unwrap(), ClientEvent::Dropped { messages: 3 });
        assert_eq!(rx.try_recv().unwrap(), ClientEvent::Connected);
    }
}
