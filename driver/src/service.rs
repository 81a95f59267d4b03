//! The driver as a service: brings the bus up, runs the control thread, and on the
//! tokio side serves the socket, writes the recording, follows `--duration` and the
//! shutdown signal, and reports the run.

mod recorder;
mod socket;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use serde::Serialize;
use tokio::sync::{broadcast, mpsc, oneshot, watch};

pub use recorder::{HEADER as RECORDING_HEADER, Recorder};
pub use socket::default_path as default_socket_path;

use crate::bringup::{BringUpError, BringUpOptions, Operational, bring_up};
use crate::control_loop::{ControlLoop, LoopChannels, LoopCounters, LoopLaw, LoopOptions};
use crate::controller_check::CheckedController;
use crate::metrics::{Histogram, Percentiles, Table2, Table2Accumulator};
use crate::protocol::{
    ClientCommand, ControllerInfo, NodeStatus, ServerMessage, Status, TimingStatus,
};
use crate::realtime;
use crate::telemetry::{
    Event, FLAG_LATE, FLAG_MISSING_DRIVE, FLAG_MISSING_ENCODER, FLAG_MISSING_VELOCITY, FaultCause,
    LoopCommand, LoopState, Sample,
};
use sea_canopen::bus::{Bus, Incoming};
use sea_canopen::cia402;
use sea_canopen::emcy::Emcy;
use sea_canopen::frame::Frame;
use sea_rig::Rig;
use socket::CommandRequest;

/// Samples the ring holds: 65 s at 1 kHz, so even a long stall of the host's
/// non-real-time side loses nothing.
const SAMPLE_RING: usize = 1 << 16;

/// What the control thread asks of the OS.
#[derive(Debug, Clone, Copy, Default)]
pub struct RealtimeOptions {
    /// SCHED_FIFO priority (1..=99); `None`: normal scheduling.
    pub fifo_priority: Option<i32>,
    /// Pin the control thread to this CPU.
    pub cpu: Option<usize>,
    /// `mlockall` the process.
    pub lock_memory: bool,
}

/// How to run.
#[derive(Debug)]
pub struct ServiceConfig {
    /// The rig.
    pub rig: Rig,
    /// The controllers, the first in use at start.
    pub controllers: Vec<CheckedController>,
    /// Record every cycle to this CSV file.
    pub record: Option<PathBuf>,
    /// Serve the dashboard on this Unix socket.
    pub socket: Option<PathBuf>,
    /// Stop after this much loop time of rendering, s (counted in cycles by the loop).
    pub duration_s: Option<f64>,
    /// Enable as soon as the bus is up (scripted runs) instead of waiting for a client.
    pub enable_at_start: bool,
    /// Loop timing and supervision.
    pub loop_opts: LoopOptions,
    /// Priority, pinning, memory locking.
    pub realtime: RealtimeOptions,
    /// Start-up timeouts.
    pub bring_up: BringUpOptions,
    /// Print log lines to stderr.
    pub log: bool,
}

/// Why the service could not run.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// Start-up of the bus failed: the drive was never enabled.
    #[error("start-up failed, the drive was not enabled")]
    BringUp(#[from] BringUpError),
    /// A file or socket could not be created.
    #[error("{what} {path}", path = path.display())]
    Io {
        /// What was being created.
        what: &'static str,
        /// Where.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The control thread died.
    #[error("the control thread panicked: the drive may not have been disabled, check it")]
    LoopPanicked,
}

/// The report of a run: the paper's Table 2 and the loop's timing.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// The bus as brought up.
    pub nodes: Operational,
    /// Table 2 metrics over the cycles that rendered the stiffness.
    pub table2: Table2,
    /// Wake-up lateness, us.
    pub late_us: Percentiles,
    /// Wake to RPDO sent, us.
    pub cycle_us: Percentiles,
    /// Last TPDO in to RPDO sent (the loop's own work), us.
    pub compute_us: Percentiles,
    /// Cycles run.
    pub cycles: u64,
    /// Cycles that woke more than half a period late.
    pub late_cycles: u64,
    /// Cycles with a missing TPDO.
    pub missing_cycles: u64,
    /// Samples lost between the loop and the service.
    pub samples_lost: u64,
    /// Records written / lost by the recording.
    pub records: Option<(u64, u64)>,
    /// Faults, as text.
    pub faults: Vec<String>,
    /// The drive's state at the end.
    pub final_drive_state: Option<cia402::State>,
    /// The loop's state at the end.
    pub final_loop_state: LoopState,
    /// Bus load per cycle at the loop rate, percent (worst case with bit stuffing).
    pub bus_load_percent: f64,
}

/// The cyclic frames of one period: SYNC, three TPDOs, one RPDO.
pub fn cycle_frames() -> [Frame; 5] {
    [
        Frame::from_array(0x080, []),
        Frame::from_array(0x181, [0; 6]),
        Frame::from_array(0x281, [0; 4]),
        Frame::from_array(0x182, [0; 4]),
        Frame::from_array(0x201, [0; 6]),
    ]
}

/// Bus load of the cyclic traffic at `rate_hz` on `bitrate`, percent, worst case.
pub fn bus_load_percent(rate_hz: f64, bitrate: u32) -> f64 {
    let bits: u32 = cycle_frames().iter().map(Frame::wire_bits_max).sum();
    100.0 * f64::from(bits) * rate_hz / f64::from(bitrate)
}

/// Text of an event for the log.
pub fn describe(e: &Event, rate_hz: f64) -> String {
    let t = |c: u64| c as f64 / rate_hz;
    match e {
        Event::State {
            cycle,
            from,
            to,
            cause,
        } => format!("t={:.3}s loop {from:?} -> {to:?} ({cause})", t(*cycle)),
        Event::Drive {
            cycle,
            state,
            statusword,
        } => match state {
            Some(s) => format!(
                "t={:.3}s drive: {s} (statusword {statusword:#06x})",
                t(*cycle)
            ),
            None => format!(
                "t={:.3}s drive: undefined statusword {statusword:#06x}",
                t(*cycle)
            ),
        },
        Event::Nmt { cycle, node, state } => {
            format!("t={:.3}s node {node}: NMT {state:?}", t(*cycle))
        }
        Event::Emcy {
            cycle,
            node,
            code,
            register,
            meaning,
        } => format!(
            "t={:.3}s node {node}: EMCY {code:#06x} ({meaning}), error register {register:#04x}",
            t(*cycle)
        ),
        Event::Fault { cycle, cause } => {
            format!(
                "t={:.3}s FAULT: {}; motor stopped",
                t(*cycle),
                fault_text(cause)
            )
        }
        Event::ControllerSwitched { cycle, index } => {
            format!("t={:.3}s controller {index} in use", t(*cycle))
        }
        Event::Command {
            cycle,
            command,
            refused,
        } => match refused {
            None => format!("t={:.3}s command {command:?} accepted", t(*cycle)),
            Some(r) => format!("t={:.3}s command {command:?} refused: {r}", t(*cycle)),
        },
        Event::Warning { cycle, what } => format!("t={:.3}s warning: {what}", t(*cycle)),
        Event::Ended { cycle, drive } => match drive {
            Some(s) => format!("t={:.3}s loop ended, drive {s}", t(*cycle)),
            None => format!("t={:.3}s loop ended, drive state unknown", t(*cycle)),
        },
    }
}

/// Text of a fault cause.
pub fn fault_text(c: &FaultCause) -> String {
    match c {
        FaultCause::MissingTpdo { node } => format!("TPDOs of node {node} missing"),
        FaultCause::HeartbeatTimeout { node } => format!("heartbeat of node {node} timed out"),
        FaultCause::Emcy { node, code } => {
            let m = Emcy {
                code: *code,
                register: 0,
                vendor: [0; 5],
            };
            format!("EMCY {code:#06x} ({}) from node {node}", m.description())
        }
        FaultCause::DriveLeftOperation { statusword } => {
            format!("the drive left operation enabled (statusword {statusword:#06x})")
        }
        FaultCause::NonFinite => "non-finite value in the controller".into(),
        FaultCause::EncoderStep { node } => {
            format!("implausible position step from node {node} (faster than the mechanics allow)")
        }
        FaultCause::TravelLimit => "handle beyond its travel limit".into(),
        FaultCause::TorqueLimit => "spring torque beyond its range (cable tension)".into(),
        FaultCause::LateCycles => "too many late cycles in a row".into(),
        FaultCause::Bus => "CAN send or receive failed".into(),
        FaultCause::ErrorFrame { class } => {
            format!(
                "CAN error frame ({})",
                sea_canopen::bus::error_class_names(*class)
            )
        }
    }
}

/// The service's view of the run, fed by the loop's samples and events.
struct Monitor {
    rate_hz: f64,
    table2: Table2Accumulator,
    late_us: Histogram,
    cycle_us: Histogram,
    compute_us: Histogram,
    late_cycles: u64,
    missing_cycles: u64,
    last: Option<Sample>,
    drive: Option<cia402::State>,
    nmt: [Option<String>; 2],
    faults: Vec<String>,
}

impl Monitor {
    fn sample(&mut self, s: &Sample) {
        self.late_us.push(f64::from(s.late_us));
        self.cycle_us.push(f64::from(s.cycle_us));
        self.compute_us.push(f64::from(s.compute_us));
        self.late_cycles += u64::from(s.flags & FLAG_LATE != 0);
        let missing = FLAG_MISSING_DRIVE | FLAG_MISSING_VELOCITY | FLAG_MISSING_ENCODER;
        self.missing_cycles += u64::from(s.flags & missing != 0);
        if s.state == LoopState::Running {
            self.table2.push(s.e, s.omega_d);
        }
        self.last = Some(*s);
    }

    fn event(&mut self, e: &Event, drive_id: u8) {
        match e {
            Event::Drive { state, .. } => self.drive = *state,
            Event::Nmt { node, state, .. } => {
                let i = usize::from(*node != drive_id);
                self.nmt[i] = Some(format!("{state:?}"));
            }
            Event::Fault { .. } => self.faults.push(describe(e, self.rate_hz)),
            _ => {}
        }
    }
}

/// Runs the driver on `bus` until `shutdown` turns true or `--duration` is reached:
/// then ramps to zero, quick-stops, disables, and reports.
pub async fn run<B: Bus + 'static>(
    bus: B,
    cfg: ServiceConfig,
    mut shutdown: watch::Receiver<bool>,
) -> Result<RunReport, ServiceError> {
    let rig = cfg.rig.clone();
    let log = cfg.log;
    let (mut sample_tx, mut sample_rx) = rtrb::RingBuffer::<Sample>::new(SAMPLE_RING);
    prefault(&mut sample_tx, &mut sample_rx);
    let (event_tx, mut event_rx) = rtrb::RingBuffer::<Event>::new(4096);
    let (mut command_tx, command_rx) = rtrb::RingBuffer::<LoopCommand>::new(256);
    let counters = Arc::new(LoopCounters::default());
    let channels = LoopChannels {
        samples: sample_tx,
        events: event_tx,
        commands: command_rx,
        counters: counters.clone(),
    };
    let laws: Vec<LoopLaw> = cfg
        .controllers
        .iter()
        .map(|c| LoopLaw {
            law: c.law.clone(),
            zd_ratio: c.controller.zd_ratio,
        })
        .collect();
    let infos: Vec<ControllerInfo> = cfg
        .controllers
        .iter()
        .map(|c| ControllerInfo {
            name: c.controller.name.clone(),
            path: c.path.display().to_string(),
            zd_ratio: c.controller.zd_ratio,
            design_peaks: c.controller.design.as_ref().map(|d| d.peaks.clone()),
            design_bounds: Some(c.controller.design.as_ref().map_or_else(
                || sea_synth::requirements::Requirements::paper(c.controller.zd_ratio),
                |d| d.requirements.clone(),
            )),
            b_def_n_s_per_m: c.sampled.b_def_n_s_per_m,
            passive_at_rate: c.sampled.ok,
        })
        .collect();

    // The control thread: bring-up (blocking, may allocate), then the loop.
    let (up_tx, up_rx) = oneshot::channel::<Result<Operational, BringUpError>>();
    let mut opts = cfg.loop_opts;
    opts.enable_at_start |= cfg.enable_at_start;
    if let Some(d) = cfg.duration_s {
        opts.render_cycles = Some((d * rig.rate_hz).round() as u64);
    }
    let (rig_t, rt) = (rig.clone(), cfg.realtime);
    let bu = BringUpOptions {
        lockstep: opts.lockstep,
        ..cfg.bring_up
    };
    let thread = std::thread::Builder::new()
        .name("sea-control".into())
        .spawn(move || {
            let mut bus = bus;
            apply_realtime(&rt, log);
            let mut say = |l: String| {
                if log {
                    eprintln!("sea-driver: {l}");
                }
            };
            let mut other = |i: Incoming| {
                if let Incoming::Frame(f) = i
                    && let Some(e) = (f.id() & 0x780 == 0x080 && f.id() != 0x080)
                        .then(|| Emcy::decode(f.data()))
                        .flatten()
                    && log
                {
                    eprintln!(
                        "sea-driver: EMCY {:#06x} ({}) from node {} during start-up",
                        e.code,
                        e.description(),
                        f.id() - 0x080
                    );
                }
            };
            match bring_up(&mut bus, &rig_t, &bu, &mut say, &mut other) {
                Ok(op) => {
                    let _ = up_tx.send(Ok(op));
                    let mut lp = ControlLoop::new(bus, rig_t.clone(), opts, laws, channels);
                    lp.run();
                    // The drive stays disabled; stop it watching a master that leaves.
                    let mut bus = lp.into_bus();
                    if rig_t.drive_heartbeat_consumer_ms > 0 {
                        let off = sea_canopen::sdo::Value::u32(0);
                        let addr = sea_canopen::od::CONSUMER_HEARTBEAT_1;
                        if let Err(e) =
                            bu.sdo
                                .write(&mut bus, rig_t.drive_id, addr, off, &mut |_| {})
                            && log
                        {
                            eprintln!(
                                "sea-driver: could not clear the drive's consumer heartbeat: {e}"
                            );
                        }
                    }
                }
                Err(e) => {
                    let _ = up_tx.send(Err(e));
                }
            }
        })
        .map_err(|source| ServiceError::Io {
            what: "cannot start the control thread",
            path: PathBuf::new(),
            source,
        })?;
    let nodes = match up_rx.await {
        Ok(Ok(op)) => op,
        Ok(Err(e)) => {
            let _ = thread.join();
            return Err(e.into());
        }
        Err(_) => return Err(ServiceError::LoopPanicked),
    };
    let mut recorder = match &cfg.record {
        Some(p) => Some(Recorder::create(p).map_err(|source| ServiceError::Io {
            what: "cannot create the recording",
            path: p.clone(),
            source,
        })?),
        None => None,
    };
    let (out_tx, _) = broadcast::channel::<Arc<String>>(1024);
    let (cmd_tx, mut cmd_rx) = mpsc::channel::<CommandRequest>(64);
    if let Some(path) = &cfg.socket {
        let listener = socket::bind(path).map_err(|source| ServiceError::Io {
            what: "cannot serve the socket",
            path: path.clone(),
            source,
        })?;
        let hello = ServerMessage::Hello {
            version: 1,
            rate_hz: rig.rate_hz,
            ks_nm_per_rad: rig.plant.ks_nm_per_rad,
            omega_max_rad_s: rig.plant.omega_max_rad_s,
            controllers: infos.clone(),
            lockstep: cfg.loop_opts.lockstep,
        };
        let hello = Arc::new(serde_json::to_string(&hello).expect("serializable"));
        tokio::spawn(socket::serve(
            listener,
            hello,
            out_tx.clone(),
            cmd_tx.clone(),
        ));
        if log {
            eprintln!("sea-driver: dashboard socket {}", path.display());
        }
    }
    drop(cmd_tx);

    let mut mon = Monitor {
        rate_hz: rig.rate_hz,
        table2: Table2Accumulator::new(rig.rate_hz),
        late_us: Histogram::default(),
        cycle_us: Histogram::default(),
        compute_us: Histogram::default(),
        late_cycles: 0,
        missing_cycles: 0,
        last: None,
        drive: None,
        nmt: [None, None],
        faults: Vec::new(),
    };
    let mut pending: std::collections::VecDeque<oneshot::Sender<Result<(), String>>> =
        Default::default();
    let mut tick = tokio::time::interval(Duration::from_millis(5));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut shutdown_sent = false;
    let mut ticks: u64 = 0;
    let bus_load = bus_load_percent(rig.rate_hz, rig.bitrate);
    let mut batch: Vec<Sample> = Vec::with_capacity(256);
    let mut loop_done = false;
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = shutdown.changed() => {}
            Some((cmd, reply)) = cmd_rx.recv(), if !loop_done => {
                match cmd {
                    ClientCommand::Record { on, .. } => {
                        let r = record_toggle(on, &mut recorder, &cfg.record);
                        let _ = reply.send(r);
                    }
                    ClientCommand::Status { .. } | ClientCommand::View { .. } => {
                        let _ = reply.send(Ok(()));
                    }
                    c => {
                        let lc = match c {
                            ClientCommand::Enable { .. } => LoopCommand::Enable,
                            ClientCommand::Stop { .. } => LoopCommand::Stop,
                            ClientCommand::Estop { .. } => LoopCommand::EmergencyStop,
                            ClientCommand::Reset { .. } => LoopCommand::Reset,
                            ClientCommand::Controller { index, .. } => LoopCommand::SetController(index),
                            _ => unreachable!("handled above"),
                        };
                        if command_tx.push(lc).is_ok() {
                            pending.push_back(reply);
                        } else {
                            let _ = reply.send(Err("the loop's command queue is full".into()));
                        }
                    }
                }
            }
        }
        // Drain the loop's rings.
        batch.clear();
        while let Ok(s) = sample_rx.pop() {
            mon.sample(&s);
            batch.push(s);
        }
        while let Ok(e) = event_rx.pop() {
            mon.event(&e, rig.drive_id);
            let text = describe(&e, rig.rate_hz);
            if log {
                eprintln!("sea-driver: {text}");
            }
            if let Event::Command { refused, .. } = e
                && let Some(r) = pending.pop_front()
            {
                let _ = r.send(refused.map_or(Ok(()), |s| Err(s.to_string())));
            }
            if out_tx.receiver_count() > 0 {
                let m = ServerMessage::Event { event: e, text };
                let _ = out_tx.send(Arc::new(serde_json::to_string(&m).expect("serializable")));
            }
        }
        if !batch.is_empty() {
            if out_tx.receiver_count() > 0 {
                let m = ServerMessage::Samples {
                    samples: batch.clone(),
                };
                let _ = out_tx.send(Arc::new(serde_json::to_string(&m).expect("serializable")));
            }
            if let Some(r) = &recorder {
                r.push(batch.clone());
            }
        }
        ticks += 1;
        if ticks % 20 == 0 && out_tx.receiver_count() > 0 {
            let st = status(&mon, &counters, &rig, bus_load, &recorder);
            let m = ServerMessage::Status(Box::new(st));
            let _ = out_tx.send(Arc::new(serde_json::to_string(&m).expect("serializable")));
        }
        if !shutdown_sent && *shutdown.borrow() {
            let _ = command_tx.push(LoopCommand::Shutdown);
            shutdown_sent = true;
        }
        if loop_done {
            break;
        }
        // One more drain after the thread ends, so its last samples are kept.
        loop_done = thread.is_finished();
    }
    for r in pending {
        let _ = r.send(Err("the driver shut down".into()));
    }
    thread.join().map_err(|_| ServiceError::LoopPanicked)?;
    let records = match recorder {
        Some(r) => {
            let path = r.path.clone();
            Some(r.close().map_err(|source| ServiceError::Io {
                what: "cannot finish the recording",
                path,
                source,
            })?)
        }
        None => None,
    };
    if let Some(p) = &cfg.socket {
        let _ = std::fs::remove_file(p);
    }
    Ok(RunReport {
        nodes,
        table2: mon.table2.finish(),
        late_us: mon.late_us.percentiles(),
        cycle_us: mon.cycle_us.percentiles(),
        compute_us: mon.compute_us.percentiles(),
        cycles: counters.cycles.load(Ordering::Relaxed),
        late_cycles: mon.late_cycles,
        missing_cycles: mon.missing_cycles,
        samples_lost: counters.samples_lost.load(Ordering::Relaxed),
        records,
        faults: mon.faults,
        final_drive_state: mon.drive,
        final_loop_state: mon.last.map_or(LoopState::Idle, |s| s.state),
        bus_load_percent: bus_load,
    })
}

/// Writes once through the whole sample ring, so its pages are resident before the loop
/// runs: the loop would otherwise take a page fault every few cycles during its first
/// minute (and the process would look as if it grew).
fn prefault(tx: &mut rtrb::Producer<Sample>, rx: &mut rtrb::Consumer<Sample>) {
    let blank = Sample {
        cycle: 0,
        t_s: 0.0,
        phi_h: 0.0,
        phi_m: 0.0,
        tau_h: 0.0,
        tau_d: 0.0,
        e: 0.0,
        omega_d: 0.0,
        phi_m_rate: 0.0,
        statusword: 0,
        state: LoopState::Idle,
        controller: 0,
        flags: 0,
        late_us: 0.0,
        cycle_us: 0.0,
        compute_us: 0.0,
    };
    for _ in 0..tx.buffer().capacity() {
        if tx.push(blank).is_err() || rx.pop().is_err() {
            break;
        }
    }
}

fn record_toggle(
    on: bool,
    recorder: &mut Option<Recorder>,
    default: &Option<PathBuf>,
) -> Result<(), String> {
    match (on, recorder.is_some()) {
        (true, true) | (false, false) => Ok(()),
        (false, true) => {
            let r = recorder.take().expect("checked");
            r.close()
                .map(|_| ())
                .map_err(|e| format!("closing the recording: {e}"))
        }
        (true, false) => {
            let path = default.clone().unwrap_or_else(|| {
                let t = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_secs())
                    .unwrap_or(0);
                PathBuf::from(format!("sea-recording-{t}.csv"))
            });
            *recorder =
                Some(Recorder::create(&path).map_err(|e| format!("{}: {e}", path.display()))?);
            Ok(())
        }
    }
}

fn status(
    mon: &Monitor,
    counters: &LoopCounters,
    rig: &Rig,
    bus_load: f64,
    recorder: &Option<Recorder>,
) -> Status {
    let now = realtime::monotonic_ns();
    let age = |i: usize| {
        let t = counters.heartbeat_ns[i].load(Ordering::Relaxed);
        (t != 0).then(|| now.saturating_sub(t) as f64 / 1e6)
    };
    Status {
        state: mon.last.map_or(LoopState::Idle, |s| s.state),
        drive_state: mon.drive.map(|s| s.to_string()),
        controller: mon.last.map_or(0, |s| s.controller),
        nodes: vec![
            NodeStatus {
                id: rig.drive_id,
                role: "drive".into(),
                nmt: mon.nmt[0].clone(),
                heartbeat_age_ms: age(0),
            },
            NodeStatus {
                id: rig.encoder_id,
                role: "encoder".into(),
                nmt: mon.nmt[1].clone(),
                heartbeat_age_ms: age(1),
            },
        ],
        timing: TimingStatus {
            late_us: mon.late_us.percentiles().into(),
            cycle_us: mon.cycle_us.percentiles().into(),
            late_cycles: mon.late_cycles,
            missing_cycles: mon.missing_cycles,
        },
        bus_load_percent: bus_load,
        metrics: mon.table2.running(),
        recording: recorder.as_ref().map(|r| r.path.display().to_string()),
        records: recorder
            .as_ref()
            .map_or(0, |r| r.counters.written.load(Ordering::Relaxed)),
        samples_lost: counters.samples_lost.load(Ordering::Relaxed),
        faults: mon.faults.clone(),
    }
}

fn apply_realtime(rt: &RealtimeOptions, log: bool) {
    let warn = |what: &str, e: std::io::Error| {
        if log {
            eprintln!("sea-driver: warning: {what}: {e} (timing will be best-effort)");
        }
    };
    if rt.lock_memory
        && let Err(e) = realtime::lock_memory()
    {
        warn("mlockall failed (needs CAP_IPC_LOCK or LimitMEMLOCK)", e);
    }
    if let Some(p) = rt.fifo_priority
        && let Err(e) = realtime::set_fifo_priority(p)
    {
        warn(
            "SCHED_FIFO refused (needs CAP_SYS_NICE or an rtprio limit, LimitRTPRIO)",
            e,
        );
    }
    if let Some(c) = rt.cpu
        && let Err(e) = realtime::pin_to_cpu(c)
    {
        warn("pinning the control thread failed", e);
    }
}

impl std::fmt::Display for RunReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let t = &self.table2;
        writeln!(f, "Table 2 metrics over {} rendering cycles:", t.samples)?;
        writeln!(f, "  max |e|          {:10.5} Nm", t.max_abs_e_nm)?;
        writeln!(f, "  SSE of e         {:10.5} (Nm)^2", t.sse_nm2)?;
        writeln!(
            f,
            "  max |omega_d|    {:10.3} rad/s",
            t.max_abs_omega_d_rad_s
        )?;
        writeln!(f, "  SNR of omega_d   {:10.2} dB", t.snr_omega_d_db)?;
        writeln!(f, "Loop timing over {} cycles:", self.cycles)?;
        let p = |x: &Percentiles| {
            format!(
                "p50 {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1} us",
                x.p50, x.p99, x.p999, x.max
            )
        };
        writeln!(f, "  wake-up lateness {}", p(&self.late_us))?;
        writeln!(f, "  wake to RPDO     {}", p(&self.cycle_us))?;
        writeln!(f, "  TPDOs in to RPDO {}", p(&self.compute_us))?;
        writeln!(
            f,
            "  late cycles {}, cycles with a missing TPDO {}, samples lost {}",
            self.late_cycles, self.missing_cycles, self.samples_lost
        )?;
        writeln!(f, "  bus load {:.1} % (worst case)", self.bus_load_percent)?;
        if let Some((w, l)) = self.records {
            writeln!(f, "Recording: {w} records, {l} lost")?;
        }
        for x in &self.faults {
            writeln!(f, "Fault: {x}")?;
        }
        match self.final_drive_state {
            Some(s) => write!(f, "Drive at the end: {s}"),
            None => write!(f, "Drive at the end: unknown"),
        }
    }
}
