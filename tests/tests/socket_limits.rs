//! The service's socket under adversarial clients and exhausted resources, in-process
//! (the driver and the simulator on the in-memory bus, the clients plain Unix sockets):
//!
//! - a client that reads nothing: its e-stop is executed while it still reads nothing,
//!   within one loop cycle of the service reading it (cycle counts, not wall time);
//! - silent connections and connections beyond the limit are closed with a reason, and
//!   a new client's e-stop is executed after;
//! - at the file-descriptor limit (a child process under `prlimit`), a connection beyond
//!   it is answered with a refusal from the reserve descriptor, and the e-stop stays
//!   reachable once one closes;
//! - a full disk (a tmpfs, as root) stops the recording at a whole record, every client
//!   is told, the loop runs on, `record on` is refused until there is room, and the run
//!   report is still written;
//! - a second service on the same socket path is refused and the first stays reachable.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use sea_acceptance::harness::{paper, patient};
use sea_canopen::bus::MemoryBus;
use sea_driver::control_loop::LoopOptions;
use sea_driver::protocol::ServerMessage;
use sea_driver::service::{
    self, RunReport, ServiceConfig, ServiceError, SocketLimits, SystemdNotify,
};
use sea_driver::telemetry::{Event, LoopState};
use vcan_sim::{SimConfig, SimThread, Simulator};

/// How long a wait may take before the test fails (a loaded host stalls threads).
const PATIENCE: Duration = Duration::from_secs(30);

/// A service on the in-memory bus with the simulator, lockstep and paced at 1 kHz.
struct Service {
    socket: PathBuf,
    sim_handle: vcan_sim::SimHandle,
    stop: tokio::sync::watch::Sender<bool>,
    thread: JoinHandle<Result<RunReport, ServiceError>>,
    sim: SimThread,
}

impl Service {
    fn start(tag: &str, limits: SocketLimits, record: Option<PathBuf>) -> Self {
        let socket = std::env::temp_dir().join(format!("sea-{tag}-{}.sock", std::process::id()));
        Self::start_at(socket, limits, record)
    }

    fn start_at(socket: PathBuf, limits: SocketLimits, record: Option<PathBuf>) -> Self {
        Self::start_notifying(socket, limits, record, SystemdNotify::default())
    }

    fn start_notifying(
        socket: PathBuf,
        limits: SocketLimits,
        record: Option<PathBuf>,
        systemd: SystemdNotify,
    ) -> Self {
        let rig = patient(vcan_sim::rig());
        let k = paper("paper-hinf-0.6.toml", &rig);
        let (driver, sim_bus) = MemoryBus::pair();
        let sim = Simulator::new(Box::new(sim_bus), SimConfig::default()).unwrap();
        let sim_handle = sim.handle();
        let sim = SimThread::spawn(sim, "vcan-sim").unwrap();
        let cfg = ServiceConfig {
            record,
            socket: Some(socket.clone()),
            socket_limits: limits,
            systemd,
            loop_opts: LoopOptions {
                lockstep: true,
                ..LoopOptions::default()
            },
            ..ServiceConfig::new(rig, vec![k])
        };
        let (stop, stop_rx) = tokio::sync::watch::channel(false);
        let thread = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(service::run(driver, cfg, stop_rx))
        });
        Self {
            socket,
            sim_handle,
            stop,
            thread,
            sim,
        }
    }

    fn finish(self) -> RunReport {
        self.stop.send(true).unwrap();
        let report = self.thread.join().unwrap().unwrap();
        self.sim.stop().unwrap();
        report
    }
}

/// A client that reads the driver's lines on a thread of its own only when told to.
struct Client {
    w: UnixStream,
    rx: mpsc::Receiver<ServerMessage>,
}

impl Client {
    /// Connects and sends `first` (a client's first line).
    fn connect(path: &Path, first: &str) -> Self {
        let s = connect(path);
        let (tx, rx) = mpsc::channel();
        let r = s.try_clone().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(r).lines() {
                let Ok(line) = line else { break };
                let m: ServerMessage = serde_json::from_str(&line).expect("a protocol line");
                if tx.send(m).is_err() {
                    break;
                }
            }
        });
        let mut c = Self { w: s, rx };
        c.send(first);
        c
    }

    fn send(&mut self, line: &str) {
        self.w.write_all(line.as_bytes()).unwrap();
        self.w.write_all(b"\n").unwrap();
    }

    fn until<T>(&self, mut want: impl FnMut(&ServerMessage) -> Option<T>) -> T {
        let deadline = Instant::now() + PATIENCE;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let m = self.rx.recv_timeout(left).expect("the driver went quiet");
            if let Some(t) = want(&m) {
                return t;
            }
        }
    }

    fn reply(&self, want: u64) -> (bool, Option<String>, Option<u64>, Option<u64>) {
        self.until(|m| match m {
            ServerMessage::Reply {
                id: Some(i),
                ok,
                error,
                read_cycle,
                done_cycle,
            } if *i == want => Some((*ok, error.clone(), *read_cycle, *done_cycle)),
            _ => None,
        })
    }

    fn state(&self, to: LoopState) {
        self.until(|m| match m {
            ServerMessage::Event {
                event: Event::State { to: t, .. },
                ..
            } if *t == to => Some(()),
            _ => None,
        });
    }
}

fn connect(path: &Path) -> UnixStream {
    let deadline = Instant::now() + PATIENCE;
    loop {
        match UnixStream::connect(path) {
            Ok(s) => return s,
            Err(e) if Instant::now() < deadline => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => panic!("no driver socket at {}: {e}", path.display()),
        }
    }
}

/// Every line a raw connection gets until the driver closes it.
fn lines_until_closed(s: UnixStream) -> Vec<ServerMessage> {
    s.set_read_timeout(Some(PATIENCE)).unwrap();
    BufReader::new(s)
        .lines()
        .map_while(Result::ok)
        .map(|l| serde_json::from_str(&l).expect("a protocol line"))
        .collect()
}

fn bye(lines: &[ServerMessage]) -> Option<&str> {
    lines.iter().find_map(|m| match m {
        ServerMessage::Bye { reason } => Some(reason.as_str()),
        _ => None,
    })
}

#[test]
fn a_client_that_reads_nothing_has_its_e_stop_executed_within_a_cycle_of_its_reading() {
    let svc = Service::start("stalled", SocketLimits::default(), None);
    let operator = Client::connect(&svc.socket, r#"{"cmd":"enable","id":1}"#);
    assert!(operator.reply(1).0, "enable accepted");
    operator.state(LoopState::Running);
    // A client that reads nothing: its socket fills with telemetry within a second,
    // and the driver's writes to it block.
    let mut stalled = connect(&svc.socket);
    stalled.write_all(b"{\"cmd\":\"status\"}\n").unwrap();
    std::thread::sleep(Duration::from_secs(2));
    stalled
        .write_all(b"{\"cmd\":\"estop\",\"id\":7}\n")
        .unwrap();
    // Executed while it still reads nothing: the operator sees the quick stop.
    operator.state(LoopState::QuickStop);
    // Then it reads: its reply says when the service read the e-stop and when the loop
    // acted on it.
    let mut r = BufReader::new(stalled.try_clone().unwrap());
    r.get_mut().set_read_timeout(Some(PATIENCE)).unwrap();
    let (read, done) = loop {
        let mut l = String::new();
        assert!(r.read_line(&mut l).unwrap() > 0, "closed before the reply");
        if let Ok(ServerMessage::Reply {
            id: Some(7),
            ok,
            read_cycle,
            done_cycle,
            ..
        }) = serde_json::from_str(&l)
        {
            assert!(ok);
            break (read_cycle.unwrap(), done_cycle.unwrap());
        }
    };
    assert!(
        done <= read + 1,
        "read at cycle {read}, executed at cycle {done}: more than one period"
    );
    let report = svc.finish();
    assert!(report.faults.is_empty(), "{:?}", report.faults);
}

#[test]
fn silent_surplus_and_unread_connections_are_closed_with_a_reason() {
    let limits = SocketLimits {
        max_clients: 3,
        first_line: Duration::from_millis(500),
        write_stall: Duration::from_secs(1),
        ..SocketLimits::default()
    };
    let svc = Service::start("limits", limits, None);
    let operator = Client::connect(&svc.socket, r#"{"cmd":"status"}"#);
    // Two connections that never say a word, and one that reads nothing.
    let silent: Vec<UnixStream> = (0..2).map(|_| connect(&svc.socket)).collect();
    std::thread::sleep(Duration::from_millis(100));
    // Beyond the limit of 3: refused with a reason.
    let surplus = lines_until_closed(connect(&svc.socket));
    let why = bye(&surplus).unwrap_or_else(|| panic!("no bye: {surplus:?}"));
    assert!(why.contains("serves 3 connections already"), "{why}");
    for s in silent {
        let lines = lines_until_closed(s);
        assert!(matches!(lines.first(), Some(ServerMessage::Hello(_))));
        let why = bye(&lines).unwrap_or_else(|| panic!("no bye: {lines:?}"));
        assert!(why.contains("no command within 0.5 s"), "{why}");
    }
    // One that reads nothing past the write stall is closed: its socket ends (after
    // what was buffered; the bye cannot get through a full socket).
    let mut unread = connect(&svc.socket);
    unread.write_all(b"{\"cmd\":\"status\"}\n").unwrap();
    std::thread::sleep(Duration::from_secs(3));
    unread.set_read_timeout(Some(PATIENCE)).unwrap();
    let mut sink = Vec::new();
    unread.read_to_end(&mut sink).unwrap();
    // The slots are free again: a new client's e-stop is executed.
    let mut late = Client::connect(&svc.socket, r#"{"cmd":"estop","id":9}"#);
    let (ok, error, read, done) = late.reply(9);
    assert!(ok, "{error:?}");
    assert!(done.unwrap() <= read.unwrap() + 1);
    late.send(r#"{"cmd":"reset","id":10}"#);
    assert!(late.reply(10).0);
    drop(operator);
    let report = svc.finish();
    assert!(report.faults.is_empty(), "{:?}", report.faults);
}

#[test]
fn status_is_answered_with_a_status_and_rate_limited() {
    let svc = Service::start("status", SocketLimits::default(), None);
    let mut c = Client::connect(&svc.socket, r#"{"cmd":"status","id":1}"#);
    let st = c.until(|m| match m {
        ServerMessage::Status(s) => Some(s.state),
        _ => None,
    });
    assert_eq!(st, LoopState::Idle);
    assert!(c.reply(1).0);
    for id in 2..40 {
        c.send(&format!(r#"{{"cmd":"status","id":{id}}}"#));
    }
    // Replies come as each is decided (a refusal at once, a status after the service
    // made it), so they are matched by id.
    let mut answers = std::collections::BTreeMap::new();
    while answers.len() < 38 {
        let (id, ok) = c.until(|m| match m {
            ServerMessage::Reply {
                id: Some(i), ok, ..
            } => Some((*i, *ok)),
            _ => None,
        });
        answers.insert(id, ok);
    }
    let refused = answers.values().filter(|ok| !**ok).count();
    assert!(
        refused >= 20,
        "38 requests at once, 10 a second allowed: {refused} refused"
    );
    // A malformed command's error reply carries its id.
    c.send(r#"{"cmd":"launch","id":77}"#);
    let (ok, error, _, _) = c.reply(77);
    assert!(!ok && error.unwrap().contains("malformed"));
    let _ = svc.finish();
}

#[test]
fn a_second_service_on_the_path_is_refused_and_the_first_stays_reachable() {
    let first = Service::start("twice", SocketLimits::default(), None);
    let c = Client::connect(&first.socket, r#"{"cmd":"status","id":1}"#);
    assert!(c.reply(1).0);
    let second = Service::start_at(first.socket.clone(), SocketLimits::default(), None);
    match second.thread.join().unwrap() {
        Err(e @ ServiceError::Locked(_)) => {
            assert!(e.to_string().contains("another sea-driver"), "{e}");
        }
        other => panic!("the second service ran: {other:?}"),
    }
    second.sim.stop().unwrap();
    // The first still serves its socket.
    let again = Client::connect(&first.socket, r#"{"cmd":"status","id":2}"#);
    assert!(again.reply(2).0);
    let report = first.finish();
    assert!(report.faults.is_empty(), "{:?}", report.faults);
}

/// Runs a service as a child process of this test (under `prlimit --nofile=64` for
/// `the_e_stop_stays_reachable_at_the_file_descriptor_limit`, stopped and continued for
/// `a_stopped_process_is_a_stall_event`): serves `SEA_CHILD_SOCKET` until stdin closes.
#[test]
#[ignore = "helper: run as a child process by the tests below"]
fn service_in_a_child() {
    let socket = PathBuf::from(std::env::var("SEA_CHILD_SOCKET").expect("SEA_CHILD_SOCKET"));
    // No connection limit of its own: the file limit is what is reached.
    let limits = SocketLimits {
        max_clients: 10_000,
        ..SocketLimits::default()
    };
    let svc = Service::start_at(socket, limits, None);
    println!("serving");
    let mut line = String::new();
    let _ = std::io::stdin().read_line(&mut line);
    let _ = svc.finish();
}

#[test]
fn the_e_stop_stays_reachable_at_the_file_descriptor_limit() {
    if std::process::Command::new("prlimit")
        .arg("--version")
        .output()
        .is_err()
    {
        eprintln!("skipped: needs prlimit (util-linux)");
        return;
    }
    let socket = std::env::temp_dir().join(format!("sea-fd-{}.sock", std::process::id()));
    let mut child = child_service(&socket, &["prlimit", "--nofile=64:64"]);
    // More connections than the child has descriptors, each saying its first line.
    let mut held = Vec::new();
    let mut refusals = Vec::new();
    for _ in 0..80 {
        let mut s = connect(&socket);
        let _ = s.write_all(b"{\"cmd\":\"status\"}\n");
        s.set_read_timeout(Some(PATIENCE)).unwrap();
        let mut first = String::new();
        let _ = BufReader::new(s.try_clone().unwrap()).read_line(&mut first);
        match serde_json::from_str::<ServerMessage>(&first) {
            Ok(ServerMessage::Hello(_)) => held.push(s),
            Ok(ServerMessage::Bye { reason }) => refusals.push(reason),
            other => panic!("neither hello nor bye: {first:?} {other:?}"),
        }
    }
    assert!(
        !refusals.is_empty(),
        "80 connections to a process with 64 descriptors: none refused ({} held)",
        held.len()
    );
    assert!(
        refusals[0].contains("out of file descriptors"),
        "{}",
        refusals[0]
    );
    // Close a few: the next client's e-stop is executed.
    held.truncate(held.len() - 5);
    std::thread::sleep(Duration::from_millis(300));
    let c = Client::connect(&socket, r#"{"cmd":"estop","id":5}"#);
    let (ok, error, read, done) = c.reply(5);
    assert!(ok, "{error:?}");
    assert!(done.unwrap() <= read.unwrap() + 1);
    drop(held);
    drop(child.stdin.take());
    assert!(child.wait().unwrap().success());
}

/// [`service_in_a_child`] serving `socket`, its command line after `wrapper`.
fn child_service(socket: &Path, wrapper: &[&str]) -> std::process::Child {
    let exe = std::env::current_exe().unwrap();
    let (program, wrapped) = match wrapper.split_first() {
        Some((p, rest)) => (
            PathBuf::from(p),
            rest.iter()
                .map(Into::into)
                .chain([exe.into_os_string()])
                .collect(),
        ),
        None => (exe, Vec::<std::ffi::OsString>::new()),
    };
    std::process::Command::new(program)
        .args(wrapped)
        .args([
            "--exact",
            "service_in_a_child",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("SEA_CHILD_SOCKET", socket)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap()
}

/// A service whose process is stopped for 1.5 s (SIGSTOP, then SIGCONT) tells its
/// clients with a stall event, and counts it.
#[test]
fn a_stopped_process_is_a_stall_event() {
    let socket = std::env::temp_dir().join(format!("sea-stop-{}.sock", std::process::id()));
    let mut child = child_service(&socket, &[]);
    let c = Client::connect(&socket, r#"{"cmd":"status","id":1}"#);
    assert!(c.reply(1).0);
    let pid = child.id().to_string();
    let signal = |s: &str| {
        assert!(
            std::process::Command::new("kill")
                .args([s, &pid])
                .status()
                .unwrap()
                .success()
        );
    };
    signal("-STOP");
    std::thread::sleep(Duration::from_millis(1500));
    signal("-CONT");
    let late_ms = c.until(|m| match m {
        ServerMessage::Event {
            event: Event::Stall { late_ms, .. },
            ..
        } => Some(*late_ms),
        _ => None,
    });
    assert!(
        late_ms >= 1000,
        "stopped 1.5 s, the stall says {late_ms} ms"
    );
    let stalls = c.until(|m| match m {
        ServerMessage::Status(s) => Some(s.long_stalls),
        _ => None,
    });
    assert!(stalls >= 1);
    drop(child.stdin.take());
    assert!(child.wait().unwrap().success());
}

/// A tmpfs of `size` mounted at a new directory, unmounted on drop.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(size: &str) -> Option<Self> {
        let dir = std::env::temp_dir().join(format!("sea-tmpfs-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok()?;
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .status()
            .is_ok_and(|s| s.success());
        ok.then_some(Self(dir))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir(&self.0);
    }
}

/// Writes `path` until the file system is full.
fn fill(path: &Path) {
    let mut f = std::fs::File::create(path).unwrap();
    let block = vec![0u8; 64 << 10];
    while f.write_all(&block).is_ok() {}
    let _ = f.sync_all();
}

#[test]
fn a_full_disk_stops_the_recording_at_a_whole_record_and_every_client_is_told() {
    use std::os::unix::fs::MetadataExt;
    if std::fs::metadata("/proc/self").map(|m| m.uid()).ok() != Some(0) {
        eprintln!("skipped: needs root to mount a tmpfs");
        return;
    }
    let Some(fs) = Tmpfs::mount("10m") else {
        eprintln!("skipped: cannot mount a tmpfs here");
        return;
    };
    let record = fs.0.join("run.csv");
    let svc = Service::start("full", SocketLimits::default(), Some(record.clone()));
    let operator = Client::connect(&svc.socket, r#"{"cmd":"enable","id":1}"#);
    let mut watcher = Client::connect(&svc.socket, r#"{"cmd":"view"}"#);
    operator.state(LoopState::Running);
    std::thread::sleep(Duration::from_millis(500));
    let ballast = fs.0.join("ballast");
    fill(&ballast);
    // Both clients are told, with the file, its records and the cause.
    let told = |c: &Client| {
        c.until(|m| match m {
            ServerMessage::RecordingStopped {
                path,
                records,
                cause,
                ..
            } => Some((path.clone(), *records, cause.clone())),
            _ => None,
        })
    };
    let (path, records, cause) = told(&operator);
    assert_eq!(told(&watcher).1, records);
    assert_eq!(Path::new(&path), record);
    assert!(cause.contains("No space left"), "{cause}");
    // The file holds the header and exactly the records said, each line whole.
    let text = std::fs::read_to_string(&record).unwrap();
    assert!(text.ends_with('\n'), "a torn last line");
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len() as u64, records + 1, "header + the records said");
    let fields = service::RECORDING_HEADER.split(',').count();
    assert!(lines.iter().all(|l| l.split(',').count() == fields));
    // The loop runs on, and the status says why recording stopped.
    operator.until(|m| match m {
        ServerMessage::Samples { samples } => samples
            .iter()
            .any(|s| s.state == LoopState::Running)
            .then_some(()),
        _ => None,
    });
    let (err, lost) = operator.until(|m| match m {
        ServerMessage::Status(s) if s.recording.is_none() => {
            Some((s.recording_error.clone(), s.records_lost))
        }
        _ => None,
    });
    assert!(err.is_some_and(|e| e.contains("No space left")));
    assert!(lost > 0, "the records that did not fit are counted");
    // `record on` is refused while the disk is full, and works once there is room.
    watcher.send(r#"{"cmd":"record","on":true,"id":3}"#);
    let (ok, error, _, _) = watcher.reply(3);
    assert!(!ok, "a read-only connection may not record");
    drop(error);
    let mut second = Client::connect(&svc.socket, r#"{"cmd":"record","on":true,"id":4}"#);
    let (ok, error, _, _) = second.reply(4);
    assert!(!ok, "record on while the disk is full");
    assert!(error.unwrap().contains("free"), "it says why");
    std::fs::remove_file(&ballast).unwrap();
    second.send(r#"{"cmd":"record","on":true,"id":5}"#);
    let (ok, error, _, _) = second.reply(5);
    assert!(ok, "{error:?}");
    let report = svc.finish();
    assert!(report.faults.is_empty(), "{:?}", report.faults);
    assert!(report.table2.samples > 0, "the report is written");
    assert_eq!(
        report.recording_problems.len(),
        1,
        "{:?}",
        report.recording_problems
    );
    assert!(report.recording_problems[0].contains("run.csv"));
}

/// As systemd's `Type=notify` expects: `READY=1` once the bus is up and the socket
/// served (a client connects at once), `WATCHDOG=1` while the loop cycles, and
/// `STOPPING=1` when the shutdown begins; here to a datagram socket of the test's own,
/// as `$NOTIFY_SOCKET` names systemd's.
#[test]
fn the_service_manager_is_told_ready_watchdog_and_stopping() {
    let dir = std::env::temp_dir().join(format!("sea-notify-svc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let notify = dir.join("notify.sock");
    let _ = std::fs::remove_file(&notify);
    let rx = std::os::unix::net::UnixDatagram::bind(&notify).unwrap();
    rx.set_read_timeout(Some(PATIENCE)).unwrap();
    let systemd = SystemdNotify {
        socket: Some(notify.clone()),
        watchdog: Some(Duration::from_millis(400)),
    };
    let socket = dir.join("d.sock");
    let svc = Service::start_notifying(socket.clone(), SocketLimits::default(), None, systemd);
    let next = || {
        let mut buf = [0u8; 512];
        let n = rx.recv(&mut buf).expect("a notification");
        String::from_utf8_lossy(&buf[..n]).into_owned()
    };
    let ready = next();
    assert!(
        ready.starts_with("READY=1\nSTATUS=bus up at 1000 Hz"),
        "{ready}"
    );
    // Ready means served: a client is answered at once.
    let c = Client::connect(&socket, r#"{"cmd":"status","id":1}"#);
    assert!(c.reply(1).0);
    assert_eq!(next(), "WATCHDOG=1");
    svc.stop.send(true).unwrap();
    let stopping = loop {
        let m = next();
        if m != "WATCHDOG=1" {
            break m;
        }
    };
    assert!(stopping.starts_with("STOPPING=1"), "{stopping}");
    let report = svc.thread.join().unwrap().unwrap();
    svc.sim.stop().unwrap();
    assert!(report.faults.is_empty(), "{:?}", report.faults);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A fault of the drive's own (its EMCY) stops the actuator; once the loop has ended,
/// the drive's error code 0x603F and its error history 0x1003 are read over SDO into
/// the run report.
#[test]
fn after_a_drive_fault_its_own_error_record_is_in_the_report() {
    let svc = Service::start("drive-errors", SocketLimits::default(), None);
    let c = Client::connect(&svc.socket, r#"{"cmd":"enable","id":1}"#);
    assert!(c.reply(1).0);
    c.state(LoopState::Running);
    let fault: vcan_sim::ScheduledFault = "emcy:drive:0x2310".parse().unwrap();
    assert!(svc.sim_handle.inject_at(fault.injection, fault.at));
    c.state(LoopState::Fault);
    let report = svc.finish();
    assert!(!report.faults.is_empty());
    let e = report.drive_errors.expect("the drive's record was read");
    assert_eq!(e.error_code, Ok(0x2310), "{e}");
    let history = e.history.as_ref().expect("0x1003 read");
    assert!(!history.is_empty(), "{e}");
}
