//! Commands over the driver's socket as a kernel may deliver them: split across writes
//! with pauses between (the telemetry sender wins the client task's `select!` meanwhile),
//! and an oversize line whose tail is a valid command. The driver and the simulator run
//! in this process on the in-memory bus; the client is a plain Unix socket.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use sea_acceptance::harness::{paper, patient};
use sea_canopen::bus::MemoryBus;
use sea_driver::control_loop::LoopOptions;
use sea_driver::protocol::ServerMessage;
use sea_driver::service::{self, ServiceConfig};
use sea_driver::telemetry::{Event, LoopState};
use vcan_sim::{SimConfig, SimThread, Simulator};

/// How long a wait may take before the test fails (a loaded host stalls threads).
const PATIENCE: Duration = Duration::from_secs(20);

/// The driver's lines as they come, decoded.
struct Client {
    w: UnixStream,
    rx: mpsc::Receiver<ServerMessage>,
}

impl Client {
    fn connect(path: &Path) -> Self {
        let deadline = Instant::now() + PATIENCE;
        let s = loop {
            match UnixStream::connect(path) {
                Ok(s) => break s,
                Err(e) if Instant::now() < deadline => {
                    let _ = e;
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(e) => panic!("no driver socket at {}: {e}", path.display()),
            }
        };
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
        Self { w: s, rx }
    }

    fn write(&mut self, bytes: &[u8]) {
        self.w.write_all(bytes).unwrap();
        self.w.flush().unwrap();
    }

    /// Messages until `want` picks one out; every reply seen on the way is returned too.
    fn until<T>(
        &self,
        mut want: impl FnMut(&ServerMessage) -> Option<T>,
    ) -> (T, Vec<ServerMessage>) {
        let deadline = Instant::now() + PATIENCE;
        let mut replies = Vec::new();
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let m = self.rx.recv_timeout(left).expect("the driver went quiet");
            if let Some(t) = want(&m) {
                return (t, replies);
            }
            if matches!(m, ServerMessage::Reply { .. }) {
                replies.push(m);
            }
        }
    }

    fn reply(&self, id: u64) -> (bool, Vec<ServerMessage>) {
        self.until(|m| match m {
            ServerMessage::Reply {
                id: Some(i), ok, ..
            } if *i == id => Some(*ok),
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

#[test]
fn split_commands_run_once_whole_and_an_oversize_line_never_runs() {
    let rig = patient(vcan_sim::rig());
    let k = paper("paper-hinf-0.6.toml", &rig);
    let (driver, sim_bus) = MemoryBus::pair();
    let sim = Simulator::new(Box::new(sim_bus), SimConfig::default()).unwrap();
    let sim = SimThread::spawn(sim, "vcan-sim").unwrap();
    let socket = std::env::temp_dir().join(format!("sea-split-{}.sock", std::process::id()));
    let cfg = ServiceConfig {
        socket: Some(socket.clone()),
        loop_opts: LoopOptions {
            lockstep: true,
            ..LoopOptions::default()
        },
        ..ServiceConfig::new(rig, vec![k])
    };
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let service = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(service::run(driver, cfg, stop_rx))
    });
    let mut c = Client::connect(&socket);

    c.write(b"{\"cmd\":\"enable\",\"id\":1}\n");
    assert!(c.reply(1).0, "enable accepted");
    c.state(LoopState::Running);

    // An emergency stop in two writes 50 ms apart: the telemetry goes out meanwhile.
    c.write(br#"{"cmd":"es"#);
    std::thread::sleep(Duration::from_millis(50));
    c.write(b"top\",\"id\":2}\n");
    let (ok, on_the_way) = c.reply(2);
    assert!(
        ok && on_the_way.is_empty(),
        "one whole command: {on_the_way:?}"
    );
    c.state(LoopState::QuickStop);

    c.write(b"{\"cmd\":\"reset\",\"id\":3}\n");
    assert!(c.reply(3).0);
    c.state(LoopState::Idle);
    // 100 kB of garbage, a pause, then a valid command on the same line: one refusal,
    // never an enable. The status command after it is answered after whatever the
    // line caused, so its reply closes the window.
    c.write(&vec![b'x'; 100_000]);
    std::thread::sleep(Duration::from_millis(50));
    c.write(b"{\"cmd\":\"enable\",\"id\":9}\n{\"cmd\":\"status\",\"id\":10}\n");
    let (ok, on_the_way) = c.reply(10);
    assert!(ok);
    assert_eq!(
        on_the_way.len(),
        1,
        "one answer to the oversize line: {on_the_way:?}"
    );
    assert!(
        matches!(&on_the_way[0], ServerMessage::Reply { id: None, ok: false, error: Some(e), .. } if e.contains("longer than")),
        "{on_the_way:?}"
    );
    let (state, _) = c.until(|m| match m {
        ServerMessage::Status(st) => Some(st.state),
        _ => None,
    });
    assert_eq!(
        state,
        LoopState::Idle,
        "the oversize line's tail did not enable"
    );

    stop_tx.send(true).unwrap();
    let report = service.join().unwrap().unwrap();
    sim.stop().unwrap();
    assert!(report.faults.is_empty(), "{:?}", report.faults);
}
