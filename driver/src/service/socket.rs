//! The Unix socket the dashboard connects to: `hello`, then telemetry and events as
//! they come; commands are checked here (syntax, size, read-only) and by the loop
//! (state), and every one gets a reply.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::{UnixListener, UnixStream};
use tokio::sync::{broadcast, mpsc, oneshot};

use crate::protocol::{ClientCommand, MAX_COMMAND_BYTES, ServerMessage};

/// A command on its way to the service, with the way back for the reply.
pub type CommandRequest = (ClientCommand, oneshot::Sender<Result<(), String>>);

/// Binds `path` with 0660 permissions (replacing a stale socket file).
pub fn bind(path: &Path) -> std::io::Result<UnixListener> {
    if path.exists() {
        // A socket another live driver serves must not be stolen.
        if std::os::unix::net::UnixStream::connect(path).is_ok() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::AddrInUse,
                format!(
                    "{} is served by a running driver: stop it or pass another --socket",
                    path.display()
                ),
            ));
        }
        std::fs::remove_file(path)?;
    }
    let l = UnixListener::bind(path)?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o660))?;
    Ok(l)
}

/// The default socket path: `$XDG_RUNTIME_DIR/sea-driver.sock`, else
/// `/tmp/sea-driver-$UID.sock`.
pub fn default_path() -> PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR") {
        Some(d) => PathBuf::from(d).join("sea-driver.sock"),
        None => PathBuf::from(format!("/tmp/sea-driver-{}.sock", current_uid())),
    }
}

fn current_uid() -> u32 {
    use std::os::unix::fs::MetadataExt;
    // The uid owning /proc/self is the process's real uid; no libc call needed.
    std::fs::metadata("/proc/self")
        .map(|m| m.uid())
        .unwrap_or(0)
}

/// Accepts clients until the broadcast closes.
pub async fn serve(
    listener: UnixListener,
    hello: Arc<String>,
    out: broadcast::Sender<Arc<String>>,
    commands: mpsc::Sender<CommandRequest>,
) {
    let me = current_uid();
    loop {
        let Ok((stream, _)) = listener.accept().await else {
            continue;
        };
        // Only our own user (or root) may talk to the actuator.
        match stream.peer_cred() {
            Ok(c) if c.uid() == me || c.uid() == 0 => {}
            _ => {
                eprintln!("sea-driver: refused a socket client of another user");
                continue;
            }
        }
        let rx = out.subscribe();
        tokio::spawn(client(stream, hello.clone(), rx, commands.clone()));
    }
}

async fn send(w: &mut tokio::net::unix::OwnedWriteHalf, line: &str) -> std::io::Result<()> {
    w.write_all(line.as_bytes()).await?;
    w.write_all(b"\n").await
}

fn reply(id: Option<u64>, r: Result<(), String>) -> String {
    let (ok, error) = match r {
        Ok(()) => (true, None),
        Err(e) => (false, Some(e)),
    };
    serde_json::to_string(&ServerMessage::Reply { id, ok, error }).expect("serializable")
}

async fn client(
    stream: UnixStream,
    hello: Arc<String>,
    mut rx: broadcast::Receiver<Arc<String>>,
    commands: mpsc::Sender<CommandRequest>,
) {
    let (r, mut w) = stream.into_split();
    let mut lines = BufReader::new(r);
    if send(&mut w, &hello).await.is_err() {
        return;
    }
    let mut read_only = false;
    let mut buf = Vec::new();
    loop {
        tokio::select! {
            msg = rx.recv() => match msg {
                Ok(line) => if send(&mut w, &line).await.is_err() { return },
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    let lagged = ServerMessage::Lagged { messages: n };
                    let note = serde_json::to_string(&lagged).expect("serializable");
                    if send(&mut w, &note).await.is_err() { return }
                }
                Err(broadcast::error::RecvError::Closed) => return,
            },
            n = read_line_bounded(&mut lines, &mut buf) => {
                let text = match n {
                    Ok(Some(t)) => t,
                    Ok(None) | Err(_) => return,
                };
                let answer = match handle(&text, &mut read_only, &commands).await {
                    Ok((id, r)) => reply(id, r),
                    Err(e) => reply(None, Err(e)),
                };
                if send(&mut w, &answer).await.is_err() { return }
            }
        }
    }
}

/// Reads one line of at most [`MAX_COMMAND_BYTES`]; an oversize line is consumed and
/// reported as an error line.
async fn read_line_bounded<R: tokio::io::AsyncBufRead + Unpin>(
    r: &mut R,
    buf: &mut Vec<u8>,
) -> std::io::Result<Option<Result<String, String>>> {
    buf.clear();
    let mut oversize = false;
    loop {
        let chunk = r.fill_buf().await?;
        if chunk.is_empty() {
            return Ok(None);
        }
        let (take, done) = match chunk.iter().position(|b| *b == b'\n') {
            Some(i) => (i + 1, true),
            None => (chunk.len(), false),
        };
        if buf.len() + take > MAX_COMMAND_BYTES + 1 {
            oversize = true;
        } else {
            buf.extend_from_slice(&chunk[..take]);
        }
        r.consume(take);
        if done {
            break;
        }
    }
    if oversize {
        return Ok(Some(Err(format!(
            "command longer than {MAX_COMMAND_BYTES} bytes: ignored"
        ))));
    }
    Ok(Some(
        String::from_utf8(std::mem::take(buf))
            .map(|s| s.trim_end().to_string())
            .map_err(|_| "command is not UTF-8".to_string()),
    ))
}

async fn handle(
    text: &Result<String, String>,
    read_only: &mut bool,
    commands: &mpsc::Sender<CommandRequest>,
) -> Result<(Option<u64>, Result<(), String>), String> {
    let text = text.as_ref().map_err(Clone::clone)?;
    if text.is_empty() {
        return Err("empty command line".into());
    }
    let cmd: ClientCommand = serde_json::from_str(text)
        .map_err(|e| format!("malformed command ({e}); expected e.g. {{\"cmd\":\"stop\"}}"))?;
    let id = cmd.id();
    if matches!(cmd, ClientCommand::View { .. }) {
        *read_only = true;
        return Ok((id, Ok(())));
    }
    if *read_only && cmd.acts() {
        return Ok((id, Err("this connection is read-only (view mode)".into())));
    }
    let (tx, rx) = oneshot::channel();
    if commands.send((cmd, tx)).await.is_err() {
        return Ok((id, Err("the driver is shutting down".into())));
    }
    Ok((
        id,
        rx.await
            .unwrap_or_else(|_| Err("the driver is shutting down".into())),
    ))
}
