//! The Unix socket the dashboard connects to: `hello`, then telemetry and events as
//! they come; commands are checked here (syntax, size, read-only) and by the loop
//! (state), and every one gets a reply.
//!
//! Who may connect ([`admit`]): the driver's own uid, root, and members of the socket
//! file's group (the installed service runs as user and group `sea` and its socket is
//! mode 0660, so an operator in group `sea` reaches it). The peer's uid and primary gid
//! come from the kernel (SO_PEERCRED, at connect time); its supplementary groups from
//! the group database (`getgrouplist` of the uid's user name), so that membership is
//! what the administrator configured, whatever groups the connecting process happens
//! to hold. Anyone else is refused with one line in the log, before any byte is sent.

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{UnixListener, UnixStream};
use tokio::sync::{broadcast, mpsc, oneshot};

mod command_lines;
#[cfg(test)]
mod props;

use command_lines::{CommandLines, Line};

use crate::protocol::{ClientCommand, ServerMessage};

/// A command on its way to the service, with the way back for the reply.
pub type CommandRequest = (ClientCommand, oneshot::Sender<Result<(), String>>);

/// Binds `path` with 0660 permissions (replacing a stale socket file). The default
/// directory without `$XDG_RUNTIME_DIR` is created 0700, or checked to be this user's
/// and closed to others, so that nobody else can put a socket where the dashboard looks.
pub fn bind(path: &Path) -> std::io::Result<UnixListener> {
    if let Some(dir) = path.parent()
        && Some(dir) == fallback_dir().as_deref()
    {
        private_dir(dir)?;
    }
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
/// `/tmp/sea-driver-$UID/sea-driver.sock` (a directory only this user may enter).
pub fn default_path() -> PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR") {
        Some(d) => PathBuf::from(d).join("sea-driver.sock"),
        None => private_fallback().join("sea-driver.sock"),
    }
}

fn private_fallback() -> PathBuf {
    PathBuf::from(format!("/tmp/sea-driver-{}", current_uid()))
}

/// The fallback directory, when it is the one in use.
fn fallback_dir() -> Option<PathBuf> {
    std::env::var_os("XDG_RUNTIME_DIR")
        .is_none()
        .then(private_fallback)
}

/// Creates `dir` 0700, or checks that it is a directory of this user's that nobody else
/// may write to or enter.
fn private_dir(dir: &Path) -> std::io::Result<()> {
    use std::os::unix::fs::DirBuilderExt;
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => return Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(e),
    }
    let m = std::fs::symlink_metadata(dir)?;
    let uid = current_uid();
    if !m.is_dir() || m.uid() != uid || m.mode() & 0o077 != 0 {
        return Err(std::io::Error::new(
            std::io::ErrorKind::PermissionDenied,
            format!(
                "{} is not a private directory of uid {uid} (owner {}, mode {:o}): remove it, or pass --socket",
                dir.display(),
                m.uid(),
                m.mode() & 0o7777
            ),
        ));
    }
    Ok(())
}

fn current_uid() -> u32 {
    nix::unistd::getuid().as_raw()
}

/// The kernel's credentials of a connecting process (SO_PEERCRED).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PeerCred {
    /// Its effective uid.
    pub uid: u32,
    /// Its effective (primary) gid.
    pub gid: u32,
    /// Its pid, when the kernel gives one.
    pub pid: Option<i32>,
}

/// Who the socket admits: the driver's own uid, root, and members of `group`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Access {
    /// The driver's uid.
    pub driver_uid: u32,
    /// The socket file's group (None: the file cannot be read, so only the uid rules).
    pub group: Option<u32>,
}

/// Why a peer was admitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admitted {
    /// The driver's own uid.
    DriverUser,
    /// uid 0.
    Root,
    /// Its primary gid is the socket's group.
    PrimaryGroup,
    /// The group database lists it in the socket's group.
    SupplementaryGroup,
}

impl Access {
    /// The rule for the socket at `path`, as the file is now (an administrator may
    /// `chgrp` it while the driver runs).
    pub fn of(path: &Path) -> Self {
        Self {
            driver_uid: current_uid(),
            group: std::fs::metadata(path).ok().map(|m| m.gid()),
        }
    }
}

/// The access rule: `Ok` with the reason a peer is admitted, or the one log line that
/// says why it is refused. `groups_of(uid, gid)` gives the supplementary groups of the
/// peer's uid (the group database in [`serve`], injected in tests); it is asked only
/// when the uid and primary gid rules do not already decide.
pub fn admit(
    access: &Access,
    peer: &PeerCred,
    groups_of: impl FnOnce(u32, u32) -> Vec<u32>,
) -> Result<Admitted, String> {
    if peer.uid == access.driver_uid {
        return Ok(Admitted::DriverUser);
    }
    if peer.uid == 0 {
        return Ok(Admitted::Root);
    }
    if let Some(g) = access.group {
        if peer.gid == g {
            return Ok(Admitted::PrimaryGroup);
        }
        if groups_of(peer.uid, peer.gid).contains(&g) {
            return Ok(Admitted::SupplementaryGroup);
        }
    }
    let pid = peer.pid.map_or(String::new(), |p| format!(", pid {p}"));
    let group = match access.group {
        Some(g) => format!("nor a member of the socket's group {}", group_name(g)),
        None => "and the socket's group is unknown".to_string(),
    };
    Err(format!(
        "refused a socket client: uid {} (gid {}{pid}) is neither the driver's uid {}, root, {group}",
        peer.uid, peer.gid, access.driver_uid
    ))
}

/// The supplementary groups of `uid` in the group database (with `gid`, its primary
/// group at connect time); none when the uid has no user entry.
pub fn database_groups(uid: u32, gid: u32) -> Vec<u32> {
    use nix::unistd::{Gid, Uid, User};
    let Ok(Some(user)) = User::from_uid(Uid::from_raw(uid)) else {
        return Vec::new();
    };
    let Ok(name) = std::ffi::CString::new(user.name) else {
        return Vec::new();
    };
    nix::unistd::getgrouplist(&name, Gid::from_raw(gid))
        .map(|v| v.into_iter().map(Gid::as_raw).collect())
        .unwrap_or_default()
}

/// `name (gid)` for the log, or the bare gid.
fn group_name(gid: u32) -> String {
    match nix::unistd::Group::from_gid(nix::unistd::Gid::from_raw(gid)) {
        Ok(Some(g)) => format!("{} ({gid})", g.name),
        _ => format!("gid {gid}"),
    }
}

/// Accepts clients until the broadcast closes.
pub async fn serve(
    listener: UnixListener,
    hello: Arc<String>,
    out: broadcast::Sender<Arc<String>>,
    commands: mpsc::Sender<CommandRequest>,
) {
    let path = listener
        .local_addr()
        .ok()
        .and_then(|a| a.as_pathname().map(Path::to_path_buf));
    let mut failing = false;
    loop {
        let stream = match listener.accept().await {
            Ok((stream, _)) => {
                failing = false;
                stream
            }
            Err(e) => {
                // Out of file descriptors (EMFILE) and the like: say so once, and wait
                // instead of spinning a core on an accept that fails at once.
                if !failing {
                    eprintln!(
                        "sea-driver: cannot accept a dashboard connection: {e} (retrying every 100 ms)"
                    );
                    failing = true;
                }
                tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                continue;
            }
        };
        // Only the driver's user, root and the socket group's members may talk to the
        // actuator (the read-only/operator distinction is the connection's own, below).
        let access = match &path {
            Some(p) => Access::of(p),
            None => Access {
                driver_uid: current_uid(),
                group: None,
            },
        };
        let verdict = match stream.peer_cred() {
            Ok(c) => admit(
                &access,
                &PeerCred {
                    uid: c.uid(),
                    gid: c.gid(),
                    pid: c.pid(),
                },
                database_groups,
            ),
            Err(e) => Err(format!(
                "refused a socket client: its credentials cannot be read ({e})"
            )),
        };
        if let Err(line) = verdict {
            eprintln!("sea-driver: {line}");
            continue;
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
    let (mut r, mut w) = stream.into_split();
    if send(&mut w, &hello).await.is_err() {
        return;
    }
    let mut read_only = false;
    let mut lines = CommandLines::default();
    let mut chunk = [0u8; 1024];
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
            // `read` is cancel safe: when the telemetry branch wins, nothing was read.
            n = r.read(&mut chunk) => {
                match n {
                    Ok(0) | Err(_) => return,
                    Ok(n) => lines.push(&chunk[..n]),
                }
                while let Some(text) = lines.pop() {
                    let answer = match handle(&text, &mut read_only, &commands).await {
                        Ok((id, r)) => reply(id, r),
                        Err(e) => reply(None, Err(e)),
                    };
                    if send(&mut w, &answer).await.is_err() { return }
                }
            }
        }
    }
}

/// The command a line holds, or the error reply's text (the reader's own error for an
/// oversize or non-UTF-8 line).
fn decode(line: &Line) -> Result<ClientCommand, String> {
    let text = line.as_ref().map_err(Clone::clone)?;
    if text.is_empty() {
        return Err("empty command line".into());
    }
    serde_json::from_str(text)
        .map_err(|e| format!("malformed command ({e}); expected e.g. {{\"cmd\":\"stop\"}}"))
}

async fn handle(
    text: &Line,
    read_only: &mut bool,
    commands: &mpsc::Sender<CommandRequest>,
) -> Result<(Option<u64>, Result<(), String>), String> {
    let cmd = decode(text)?;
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

#[cfg(test)]
mod tests {
    use super::*;

    const DRIVER: u32 = 999;
    const SEA: u32 = 998;

    fn peer(uid: u32, gid: u32) -> PeerCred {
        PeerCred {
            uid,
            gid,
            pid: Some(4242),
        }
    }

    fn access() -> Access {
        Access {
            driver_uid: DRIVER,
            group: Some(SEA),
        }
    }

    #[test]
    fn the_fallback_directory_must_be_private() {
        let dir = std::env::temp_dir().join(format!("sea-private-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        private_dir(&dir).unwrap();
        let mode = std::fs::metadata(&dir).unwrap().mode() & 0o777;
        assert_eq!(mode, 0o700, "created closed to others");
        private_dir(&dir).unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = private_dir(&dir).unwrap_err().to_string();
        assert!(
            e.contains("not a private directory") && e.contains("777"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_driver_user_root_and_the_group_are_admitted() {
        let never = |_: u32, _: u32| -> Vec<u32> { panic!("the database is not needed") };
        assert_eq!(
            admit(&access(), &peer(DRIVER, 5), never),
            Ok(Admitted::DriverUser)
        );
        assert_eq!(admit(&access(), &peer(0, 0), never), Ok(Admitted::Root));
        assert_eq!(
            admit(&access(), &peer(1001, SEA), never),
            Ok(Admitted::PrimaryGroup)
        );
        let groups = |uid: u32, gid: u32| {
            assert_eq!((uid, gid), (1002, 1002));
            vec![1002, 27, SEA]
        };
        assert_eq!(
            admit(&access(), &peer(1002, 1002), groups),
            Ok(Admitted::SupplementaryGroup)
        );
    }

    #[test]
    fn another_user_outside_the_group_is_refused_with_one_line() {
        let e = admit(&access(), &peer(1003, 1003), |_, _| vec![1003, 27]).unwrap_err();
        assert!(!e.contains('\n'), "{e}");
        for part in [
            "uid 1003",
            "gid 1003",
            "pid 4242",
            "driver's uid 999",
            "998",
        ] {
            assert!(e.contains(part), "{part:?} missing in {e:?}");
        }
        // Without a readable socket file only the uid rules remain.
        let no_group = Access {
            driver_uid: DRIVER,
            group: None,
        };
        assert!(admit(&no_group, &peer(1001, SEA), |_, _| vec![SEA]).is_err());
    }

    /// Runs as a child process under another uid/gid (spawned by
    /// `a_real_peer_is_admitted_or_refused_by_its_credentials`): connects to the socket in
    /// `SEA_SOCKET_PROBE` and prints what it got.
    #[test]
    #[ignore = "helper: run as another user by a_real_peer_is_admitted_or_refused_by_its_credentials"]
    fn socket_probe() {
        use std::io::BufRead;
        let path = std::env::var("SEA_SOCKET_PROBE").expect("SEA_SOCKET_PROBE");
        match std::os::unix::net::UnixStream::connect(&path) {
            Err(e) => println!("probe: connect failed: {e}"),
            Ok(s) => {
                s.set_read_timeout(Some(std::time::Duration::from_secs(20)))
                    .unwrap();
                let mut line = String::new();
                match std::io::BufReader::new(s).read_line(&mut line) {
                    Ok(0) => println!("probe: closed"),
                    Ok(_) => println!("probe: got {}", line.trim_end()),
                    Err(e) => println!("probe: read failed: {e}"),
                }
            }
        }
    }

    /// A user and a group made with useradd/groupadd, removed on drop.
    struct TempAccount {
        kind: &'static str,
        name: String,
    }

    impl Drop for TempAccount {
        fn drop(&mut self) {
            let cmd = if self.kind == "user" {
                "userdel"
            } else {
                "groupdel"
            };
            let _ = std::process::Command::new(cmd).arg(&self.name).status();
        }
    }

    fn run(cmd: &str, args: &[&str]) -> bool {
        std::process::Command::new(cmd)
            .args(args)
            .status()
            .is_ok_and(|s| s.success())
    }

    fn id_of(db: &str, name: &str) -> u32 {
        let out = std::process::Command::new("getent")
            .args([db, name])
            .output()
            .expect("getent");
        let text = String::from_utf8(out.stdout).unwrap();
        text.split(':').nth(2).unwrap().trim().parse().unwrap()
    }

    /// The probe, as `uid`/`gid` (None: as this process), against `path`.
    fn probe(path: &Path, ids: Option<(u32, u32)>) -> String {
        use std::os::unix::process::CommandExt;
        let mut c = std::process::Command::new(std::env::current_exe().unwrap());
        c.args([
            "--exact",
            "service::socket::tests::socket_probe",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("SEA_SOCKET_PROBE", path);
        if let Some((uid, gid)) = ids {
            // As root, std drops the supplementary groups with the uid: the probe holds
            // only its primary gid, whatever the group database says.
            c.uid(uid).gid(gid);
        }
        let out = c.output().expect("the probe runs");
        let text = String::from_utf8_lossy(&out.stdout);
        // libtest prints the test's name on the same line, before the probe's output.
        text.lines()
            .find_map(|l| l.find("probe: ").map(|i| l[i..].to_string()))
            .unwrap_or_else(|| panic!("no probe line in {text:?} {:?}", out.stderr))
    }

    /// Real connections through SO_PEERCRED and the group database: root, another uid in
    /// the socket's group (primary, and supplementary through /etc/group), and other
    /// uids outside it. Needs root with useradd/groupadd; without them it says so and
    /// checks nothing (the rule itself is tested above with injected credentials).
    #[test]
    fn a_real_peer_is_admitted_or_refused_by_its_credentials() {
        let have = |cmd: &str| {
            std::process::Command::new(cmd)
                .arg("--help")
                .output()
                .is_ok_and(|o| o.status.success())
        };
        if current_uid() != 0 || !have("groupadd") || !have("useradd") {
            eprintln!(
                "skipped: needs root and groupadd/useradd (the rule is tested with injected credentials)"
            );
            return;
        }
        let tag = std::process::id();
        let group = TempAccount {
            kind: "group",
            name: format!("seatst{tag}"),
        };
        assert!(run("groupadd", &[&group.name]), "groupadd");
        let member = TempAccount {
            kind: "user",
            name: format!("seatstm{tag}"),
        };
        let outsider = TempAccount {
            kind: "user",
            name: format!("seatsto{tag}"),
        };
        // -N -g users: a primary group other than the socket's, so that only the
        // supplementary membership (-G) can admit the member.
        for (u, extra) in [(&member, Some(group.name.as_str())), (&outsider, None)] {
            let mut args = vec!["-M", "-N", "-g", "users", "-s", "/usr/sbin/nologin"];
            if let Some(g) = extra {
                args.extend(["-G", g]);
            }
            args.push(&u.name);
            assert!(run("useradd", &args), "useradd {}", u.name);
        }
        let (gid, users) = (id_of("group", &group.name), id_of("group", "users"));
        let (member_uid, outsider_uid) = (
            id_of("passwd", &member.name),
            id_of("passwd", &outsider.name),
        );

        let dir = std::env::temp_dir().join(format!("sea-socket-access-{tag}"));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).unwrap();
        let path = dir.join("sea-driver.sock");
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let listener = rt.block_on(async { bind(&path) }).unwrap();
        std::os::unix::fs::chown(&path, None, Some(gid)).unwrap();
        // Past the file mode too: the probes without the group in their process
        // credentials must meet the driver's own rule, not only the permission bits.
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o666)).unwrap();
        let (out, _) = broadcast::channel(4);
        let (commands, _rx) = mpsc::channel(4);
        let hello = Arc::new("{\"type\":\"hello\"}".to_string());
        rt.spawn(serve(listener, hello, out.clone(), commands));
        let worker = std::thread::spawn(move || rt.block_on(std::future::pending::<()>()));
        let _ = worker;

        let admitted = "probe: got {\"type\":\"hello\"}";
        assert_eq!(probe(&path, None), admitted, "root");
        assert_eq!(
            probe(&path, Some((61_002, gid))),
            admitted,
            "primary gid = the socket's group"
        );
        assert_eq!(
            probe(&path, Some((member_uid, users))),
            admitted,
            "member through /etc/group"
        );
        assert_eq!(
            probe(&path, Some((outsider_uid, users))),
            "probe: closed",
            "a user outside the group"
        );
        assert_eq!(
            probe(&path, Some((61_003, 61_003))),
            "probe: closed",
            "a uid without a user entry"
        );
        // At the service's mode 0660 the kernel already keeps an outsider out.
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o660)).unwrap();
        assert!(
            probe(&path, Some((outsider_uid, users))).starts_with("probe: connect failed"),
            "0660 keeps others out at connect"
        );
        assert_eq!(
            probe(&path, Some((61_002, gid))),
            admitted,
            "0660: the group's member"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
