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

use std::sync::atomic::{AtomicUsize, Ordering};

use tokio::net::{UnixListener, UnixStream};
use tokio::sync::broadcast;

#[cfg(test)]
mod adversarial;
mod command_lines;
mod connection;
mod lock;
#[cfg(test)]
mod props;

#[cfg(test)]
pub use connection::Replies;
pub use connection::{CommandRequest, Responder, Shared, SocketLimits};
pub use lock::{InstanceLock, LockError, remove_if_stale_or_ours};

/// Binds `path` with 0660 permissions (replacing a stale socket file: call it holding
/// the path's [`InstanceLock`], under which a file there is one no live service serves).
/// The default directory without `$XDG_RUNTIME_DIR` is created 0700, or checked to be
/// this user's and closed to others, so that nobody else can put a socket where the
/// dashboard looks.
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

impl PeerCred {
    /// The kernel's credentials of the other end of `stream` (SO_PEERCRED, as it was at
    /// connect time).
    pub fn of(stream: &UnixStream) -> std::io::Result<Self> {
        let c = stream.peer_cred()?;
        Ok(Self {
            uid: c.uid(),
            gid: c.gid(),
            pid: c.pid(),
        })
    }
}

/// Why a dashboard may command the server of a socket ([`trust_server`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrustedServer {
    /// It runs as the dashboard's own uid.
    OwnUser,
    /// It runs as root.
    Root,
    /// It runs as the owner of the socket's directory, a directory that root made (its
    /// parent is root's and closed to writes by others): the installed service's
    /// `/run/sea-driver`, which systemd makes for user `sea`.
    ServiceDirectory,
}

/// The owner of the directory `socket` is in, when only root can have given it that
/// directory: the directory's parent belongs to root and nobody else may write in it
/// (`/run`, not `/tmp`).
pub fn service_directory_owner(socket: &Path) -> Option<u32> {
    let dir = socket.parent()?;
    let parent = std::fs::symlink_metadata(dir.parent()?).ok()?;
    let d = std::fs::symlink_metadata(dir).ok()?;
    (parent.is_dir() && parent.uid() == 0 && parent.mode() & 0o022 == 0 && d.is_dir())
        .then(|| d.uid())
}

/// The dashboard's rule, before it sends any command: the server of the socket at
/// `path` (its uid from the kernel, SO_PEERCRED) must run as the dashboard's own uid,
/// as root, or as the owner of a directory root made for it
/// ([`service_directory_owner`]). Anyone else could have put a socket where the
/// dashboard looks and would swallow its commands (an emergency stop among them): `Err`
/// with the line that says so.
pub fn trust_server(server: &PeerCred, path: &Path) -> Result<TrustedServer, String> {
    trust_rule(current_uid(), server, path, service_directory_owner(path))
}

/// [`trust_server`] with the dashboard's uid and the directory's owner given.
fn trust_rule(
    own_uid: u32,
    server: &PeerCred,
    path: &Path,
    service_owner: Option<u32>,
) -> Result<TrustedServer, String> {
    if server.uid == own_uid {
        return Ok(TrustedServer::OwnUser);
    }
    if server.uid == 0 {
        return Ok(TrustedServer::Root);
    }
    if service_owner == Some(server.uid) {
        return Ok(TrustedServer::ServiceDirectory);
    }
    let pid = server.pid.map_or(String::new(), |p| format!(", pid {p}"));
    Err(format!(
        "refusing to command the server of {}: it runs as uid {}{pid}, neither this dashboard's uid {own_uid}, root, nor the owner of a service directory root made; it may not be a sea-driver: stop it, or pass --socket with the driver's socket",
        path.display(),
        server.uid,
    ))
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

/// Accepts clients until the broadcast closes: at most `limits.max_clients` at once
/// (one more gets a `bye` and is closed), and an accept that fails for want of a file
/// descriptor still answers the connection waiting, with a descriptor held in reserve
/// for just that.
pub async fn serve(listener: UnixListener, out: broadcast::Sender<Arc<String>>, shared: Shared) {
    let path = listener
        .local_addr()
        .ok()
        .and_then(|a| a.as_pathname().map(Path::to_path_buf));
    let clients = Arc::new(AtomicUsize::new(0));
    let mut reserve = FdReserve::take();
    let mut failing = false;
    loop {
        let stream = match listener.accept().await {
            Ok((stream, _)) => {
                failing = false;
                stream
            }
            Err(e) if is_out_of_descriptors(&e) => {
                if !failing {
                    tracing::error!(
                        "cannot accept a dashboard connection: {e}; answering it from the reserve descriptor (raise LimitNOFILE, or close other clients)"
                    );
                    failing = true;
                }
                reserve.release();
                if let Ok((s, _)) = listener.accept().await {
                    refuse(
                        &s,
                        "the driver is out of file descriptors: close other clients of its socket, or raise its file limit (LimitNOFILE); to stop the actuator without the socket, stop the service (SIGTERM ramps down and disables the drive)",
                    );
                }
                reserve = FdReserve::take();
                tokio::time::sleep(std::time::Duration::from_millis(10)).await;
                continue;
            }
            Err(e) => {
                if !failing {
                    tracing::error!(
                        "cannot accept a dashboard connection: {e} (retrying every 100 ms)"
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
        let peer = PeerCred::of(&stream);
        let verdict = match &peer {
            Ok(peer) => admit(&access, peer, database_groups),
            Err(e) => Err(format!(
                "refused a socket client: its credentials cannot be read ({e})"
            )),
        };
        if let Err(line) = verdict {
            tracing::warn!("{line}");
            continue;
        }
        let max = shared.limits.max_clients;
        let Some(slot) = ClientSlot::take(&clients, max) else {
            refuse(
                &stream,
                &format!(
                    "the driver serves {max} connections already: close one (another dashboard, a logger) and connect again; to stop the actuator without the socket, stop the service (SIGTERM ramps down and disables the drive)"
                ),
            );
            continue;
        };
        let who = peer
            .ok()
            .and_then(|p| p.pid)
            .map_or(String::new(), |p| format!(" (pid {p})"));
        let rx = out.subscribe();
        let shared = shared.clone();
        tokio::spawn(async move {
            let _slot = slot;
            if let Some(reason) = connection::client(stream, rx, shared).await {
                tracing::warn!("closed a socket client{who}: {reason}");
            }
        });
    }
}

/// EMFILE or ENFILE: no descriptor for the connection the kernel has queued.
fn is_out_of_descriptors(e: &std::io::Error) -> bool {
    matches!(e.raw_os_error(), Some(libc::EMFILE | libc::ENFILE))
}

/// A `bye` written to a connection that will not be served, without waiting (a new
/// connection's send buffer is empty), then closed.
fn refuse(stream: &UnixStream, reason: &str) {
    let mut line = connection::bye_line(reason);
    line.push('\n');
    let _ = stream.try_write(line.as_bytes());
}

/// One descriptor kept open so that a refusal can be accepted and written when the
/// process is out of them.
struct FdReserve(Option<std::fs::File>);

impl FdReserve {
    fn take() -> Self {
        Self(std::fs::File::open("/dev/null").ok())
    }

    fn release(&mut self) {
        self.0 = None;
    }
}

/// A connection's place among the `max_clients`; freed on drop.
struct ClientSlot(Arc<AtomicUsize>);

impl ClientSlot {
    fn take(clients: &Arc<AtomicUsize>, max: usize) -> Option<Self> {
        clients
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
                (n < max).then_some(n + 1)
            })
            .ok()
            .map(|_| Self(clients.clone()))
    }
}

impl Drop for ClientSlot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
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

    #[test]
    fn a_dashboard_trusts_its_own_uid_root_and_the_service_directory_s_owner() {
        let p = Path::new("/run/sea-driver/sea-driver.sock");
        let server = |uid| PeerCred {
            uid,
            gid: uid,
            pid: Some(77),
        };
        assert_eq!(
            trust_rule(1000, &server(1000), p, None),
            Ok(TrustedServer::OwnUser)
        );
        assert_eq!(
            trust_rule(1000, &server(0), p, None),
            Ok(TrustedServer::Root)
        );
        assert_eq!(
            trust_rule(1000, &server(998), p, Some(998)),
            Ok(TrustedServer::ServiceDirectory)
        );
        let e = trust_rule(1000, &server(1003), p, Some(998)).unwrap_err();
        for part in [
            "/run/sea-driver/sea-driver.sock",
            "uid 1003",
            "pid 77",
            "uid 1000",
        ] {
            assert!(e.contains(part), "{part:?} missing in {e:?}");
        }
        assert!(trust_rule(1000, &server(1003), p, None).is_err());
    }

    #[test]
    fn only_a_directory_root_made_names_a_service_owner() {
        // /tmp is writable by everyone: whoever made a directory there could be anyone.
        let dir = std::env::temp_dir().join(format!("sea-svc-dir-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(service_directory_owner(&dir.join("sea-driver.sock")), None);
        std::fs::remove_dir_all(&dir).unwrap();
        // A directory in / (root's, 0755): its owner, here this process's user.
        let m = std::fs::metadata("/").unwrap();
        if m.uid() == 0 && m.mode() & 0o022 == 0 {
            let etc = std::fs::metadata("/etc").unwrap();
            assert_eq!(
                service_directory_owner(Path::new("/etc/sea-driver.sock")),
                Some(etc.uid())
            );
        }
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
        let (commands, _rx) = tokio::sync::mpsc::channel(4);
        let shared = Shared {
            hello: Arc::new("{\"type\":\"hello\"}".to_string()),
            commands,
            estop: crate::control_loop::EstopLine::new(Default::default()),
            limits: SocketLimits::default(),
        };
        rt.spawn(serve(listener, out.clone(), shared));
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
