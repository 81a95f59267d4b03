//! The driver as a service: brings the bus up, runs the control thread, and on the
//! tokio side serves the socket, writes the recording, follows `--duration` and the
//! shutdown signal, and reports the run.

mod notify;
mod recorder;
mod socket;

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use serde::Serialize;
use tokio::sync::{broadcast, mpsc, oneshot, watch};

pub use notify::SystemdNotify;
pub use recorder::{
    ControllerFile, FileDigest, HEADER as RECORDING_HEADER, RecordFileError, Recorder,
    RecordingClosed, RecordingEnd, RunInfo, check_record_path, numbered_path, remove_old_record,
    sidecar_path, timestamped_path,
};
pub use socket::default_path as default_socket_path;
pub use socket::{
    InstanceLock, PeerCred, SocketLimits, TrustedServer, remove_if_stale_or_ours,
    service_directory_owner, trust_server,
};

use crate::bringup::{BringUpError, BringUpOptions, Operational, bring_up};
use crate::control_loop::{
    ControlLoop, EstopLine, LoopChannels, LoopLaw, LoopOptions, RingCapacity, STALL_PERIODS,
    ServiceChannels,
};
use crate::controller_check::CheckedController;
use crate::drive_errors::{DriveErrors, read_drive_errors};
use crate::metrics::{Histogram, Percentiles, Table2, Table2Accumulator};
use crate::protocol::{
    ClientCommand, ControllerInfo, Hello, NodeStatus, PROTOCOL_VERSION, ServerMessage, Status,
    TimingStatus,
};
use crate::realtime;
use crate::telemetry::{
    Event, FLAG_LATE, FLAGS_MISSING, FaultCause, LoopCommand, LoopState, Sample,
};
use sea_canopen::bus::{Bus, Incoming};
use sea_canopen::cia402;
use sea_canopen::cob;
use sea_canopen::emcy::Emcy;
use sea_rig::{NodeRole, PerNode, Rig};
#[cfg(test)]
use socket::Replies;
use socket::{CommandRequest, Responder, Shared};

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
    /// What the socket's clients may do ([`SocketLimits`]).
    pub socket_limits: SocketLimits,
    /// The service manager's notification socket and watchdog ([`SystemdNotify`]).
    pub systemd: SystemdNotify,
    /// The rig file the rig was read from, for the recording's sidecar.
    pub rig_file: Option<PathBuf>,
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

impl ServiceConfig {
    /// A service of `controllers` on `rig` with everything else off or at its
    /// default: no recording, no socket, real time, no start-up enable, no logging.
    /// Callers set what they need (`ServiceConfig { socket: Some(p), ..ServiceConfig::new(rig, ks) }`).
    pub fn new(rig: Rig, controllers: Vec<CheckedController>) -> Self {
        Self {
            rig,
            controllers,
            record: None,
            socket: None,
            socket_limits: SocketLimits::default(),
            systemd: SystemdNotify::default(),
            rig_file: None,
            duration_s: None,
            enable_at_start: false,
            loop_opts: LoopOptions::default(),
            realtime: RealtimeOptions::default(),
            bring_up: BringUpOptions::default(),
            log: false,
        }
    }
}

/// Why the service could not run.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// Start-up of the bus failed: the drive was never enabled.
    #[error("start-up failed, the drive was not enabled")]
    BringUp(#[from] BringUpError),
    /// Another service holds the socket path's lock.
    #[error(transparent)]
    Locked(#[from] socket::LockError),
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
    /// Cycles with a missing TPDO: one that did not answer this cycle's SYNC by the
    /// cycle's deadline.
    pub missing_cycles: u64,
    /// Cycles computed from their own SYNC's TPDOs (all three received after that
    /// SYNC went out, by the deadline): `cycles - missing_cycles` of the published ones.
    pub fresh_cycles: u64,
    /// TPDOs that came after their own cycle's deadline, before the next SYNC, and
    /// were not used as that next cycle's.
    pub stale_tpdos: u64,
    /// Periods in which no cycle ran: the loop woke more than a whole period late and
    /// its schedule skipped them (no SYNC was sent).
    pub skipped_periods: u64,
    /// Stalls: runs of consecutive cycles that were not fresh or followed skipped
    /// periods.
    pub stalls: u64,
    /// The cycles all stalls cost: not-fresh cycles plus skipped periods.
    pub stall_cycles: u64,
    /// The most cycles one stall cost.
    pub longest_stall_cycles: u64,
    /// Samples lost between the loop and the service.
    pub samples_lost: u64,
    /// Records written / lost by the last recording.
    pub records: Option<(u64, u64)>,
    /// What went wrong with recordings during the run (each stopped by a write
    /// error, or a sidecar that could not be written), one line each.
    pub recording_problems: Vec<String>,
    /// Cycles that woke more than [`STALL_PERIODS`] periods late ([`Event::Stall`]).
    pub long_stalls: u64,
    /// The drive's own error record (0x603F, 0x1003), read after a run in which the
    /// drive faulted.
    pub drive_errors: Option<DriveErrors>,
    /// Faults, as text.
    pub faults: Vec<String>,
    /// The drive's state at the end.
    pub final_drive_state: Option<cia402::State>,
    /// The loop's state at the end.
    pub final_loop_state: LoopState,
    /// Bus load per cycle at the loop rate, percent (worst case with bit stuffing).
    pub bus_load_percent: f64,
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
        Event::Stall { cycle, late_ms } => format!(
            "t={:.3}s STALL: the loop woke {late_ms} ms late (more than {STALL_PERIODS} periods): the host did not run it; the drive held its last command meanwhile",
            t(*cycle)
        ),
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

/// Runs the driver on `bus` until `shutdown` turns true or `--duration` is reached:
/// then ramps to zero, quick-stops, disables, and reports.
pub async fn run<B: Bus + 'static>(
    bus: B,
    cfg: ServiceConfig,
    shutdown: watch::Receiver<bool>,
) -> Result<RunReport, ServiceError> {
    // One service per socket, before the socket is touched or a frame is sent.
    let lock = cfg.socket.as_deref().map(InstanceLock::take).transpose()?;
    let (channels, ends) = LoopChannels::new(RingCapacity::default());
    let estop = EstopLine::new(ends.counters.clone());
    let mut control = ControlThread::spawn(bus, &cfg, channels)?;
    let nodes = control.operational().await?;
    let run_info = Arc::new(run_info(&cfg));
    let recorder = match &cfg.record {
        Some(p) => {
            Some(
                Recorder::create(p, run_info.clone()).map_err(|source| ServiceError::Io {
                    what: "cannot create the recording",
                    path: p.clone(),
                    source,
                })?,
            )
        }
        None => None,
    };
    let (out, commands) = serve_clients(&cfg, estop)?;
    let ready = format!(
        "READY=1\nSTATUS=bus up at {} Hz, {} controller(s){}",
        cfg.rig.rate_hz,
        cfg.controllers.len(),
        cfg.socket
            .as_ref()
            .map_or(String::new(), |p| format!(", socket {}", p.display()))
    );
    if let Err(e) = cfg.systemd.send(&ready)
        && cfg.log
    {
        tracing::warn!("cannot notify the service manager: {e}");
    }
    let mut monitor = Monitor::new(&cfg, ends, out, recorder);
    monitor.run_info = run_info;
    monitor.follow(&control.thread, commands, shutdown).await;
    control
        .thread
        .join()
        .map_err(|_| ServiceError::LoopPanicked)?;
    // Ours to remove: the lock says no other service serves this path.
    if let (Some(p), Some(_)) = (&cfg.socket, &lock) {
        let _ = std::fs::remove_file(p);
    }
    let mut report = monitor.report(nodes);
    report.drive_errors = control.drive_errors.try_recv().ok();
    Ok(report)
}

/// What a recording's sidecar says of the run ([`RunInfo`]).
fn run_info(cfg: &ServiceConfig) -> RunInfo {
    RunInfo {
        driver_version: env!("CARGO_PKG_VERSION").into(),
        rate_hz: cfg.rig.rate_hz,
        lockstep: cfg.loop_opts.lockstep,
        controllers: cfg
            .controllers
            .iter()
            .map(|c| ControllerFile {
                name: c.controller.name.clone(),
                zd_ratio: c.controller.zd_ratio,
                file: FileDigest::of(&c.path),
                study: c.nonpassive_allowed || c.nonrobust_allowed,
            })
            .collect(),
        rig_file: cfg.rig_file.as_deref().map(FileDigest::of),
    }
}

/// The control thread: bring-up (blocking, may allocate), then the loop, then the
/// drive told to stop watching the master that leaves.
struct ControlThread {
    thread: std::thread::JoinHandle<()>,
    up: oneshot::Receiver<Result<Operational, BringUpError>>,
    /// The drive's own error record, read after a run in which the drive faulted.
    drive_errors: oneshot::Receiver<DriveErrors>,
}

impl ControlThread {
    fn spawn<B: Bus + 'static>(
        bus: B,
        cfg: &ServiceConfig,
        channels: LoopChannels,
    ) -> Result<Self, ServiceError> {
        let (up_tx, up) = oneshot::channel();
        let (errors_tx, drive_errors) = oneshot::channel();
        let mut opts = cfg.loop_opts;
        opts.enable_at_start |= cfg.enable_at_start;
        if let Some(d) = cfg.duration_s {
            opts.render_cycles = Some((d * cfg.rig.rate_hz).round() as u64);
        }
        let bring_up_opts = BringUpOptions {
            lockstep: opts.lockstep,
            ..cfg.bring_up
        };
        let laws: Vec<LoopLaw> = cfg
            .controllers
            .iter()
            .map(|c| LoopLaw {
                law: c.law.clone(),
                zd_ratio: c.controller.zd_ratio,
            })
            .collect();
        let (rig, realtime, log) = (cfg.rig.clone(), cfg.realtime, cfg.log);
        let thread = std::thread::Builder::new()
            .name("sea-control".into())
            .spawn(move || {
                let mut bus = bus;
                apply_realtime(&realtime, log);
                let mut say = |l: String| {
                    if log {
                        tracing::info!("{l}");
                    }
                };
                let mut other = |i: Incoming| {
                    if log {
                        log_startup_emcy(&rig, i);
                    }
                };
                match bring_up(&mut bus, &rig, &bring_up_opts, &mut say, &mut other) {
                    Ok(op) => {
                        let _ = up_tx.send(Ok(op));
                        let mut lp = ControlLoop::new(bus, rig.clone(), opts, laws, channels);
                        lp.run();
                        let faulted = lp.drive_faulted();
                        let mut bus = lp.into_bus();
                        if faulted {
                            // The loop sent no NMT stop: SDO still reaches the drive.
                            match read_drive_errors(
                                &mut bus,
                                &bring_up_opts.sdo,
                                rig.drive_id,
                                &mut |_| {},
                            ) {
                                Ok(e) => {
                                    tracing::error!("{e}");
                                    let _ = errors_tx.send(e);
                                }
                                Err(e) => {
                                    tracing::warn!("cannot read the drive's error record: {e}")
                                }
                            }
                        }
                        release_drive(bus, &rig, &bring_up_opts, log);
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
        Ok(Self {
            thread,
            up,
            drive_errors,
        })
    }

    /// Waits for the bus to be up; a failed start-up ends the thread.
    async fn operational(&mut self) -> Result<Operational, ServiceError> {
        match (&mut self.up).await {
            Ok(Ok(op)) => Ok(op),
            Ok(Err(e)) => {
                while !self.thread.is_finished() {
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
                Err(e.into())
            }
            Err(_) => Err(ServiceError::LoopPanicked),
        }
    }
}

/// An EMCY that arrives during start-up is logged (the loop judges those after).
fn log_startup_emcy(rig: &Rig, incoming: Incoming) {
    if let Incoming::Frame(f) = incoming
        && f.id() != rig.sync_cob_id
        && let Some(node) = cob::emcy_node(f.id())
        && let Some(e) = Emcy::decode(f.data())
    {
        tracing::warn!(
            "EMCY {:#06x} ({}) from node {node} during start-up",
            e.code,
            e.description(),
        );
    }
}

/// The drive stays disabled after the loop; it stops watching the master's heartbeat,
/// which is about to end.
fn release_drive<B: Bus>(mut bus: B, rig: &Rig, opts: &BringUpOptions, log: bool) {
    if rig.drive_heartbeat_consumer_ms == 0 {
        return;
    }
    let off = sea_canopen::sdo::Value::u32(0);
    let addr = sea_canopen::od::CONSUMER_HEARTBEAT_1;
    if let Err(e) = opts
        .sdo
        .write(&mut bus, rig.drive_id, addr, off, &mut |_| {})
        && log
    {
        tracing::warn!("could not clear the drive's consumer heartbeat: {e}");
    }
}

/// Serves the dashboard socket when one is configured: the broadcast of outgoing
/// lines, and the clients' commands (a closed channel without a socket).
fn serve_clients(
    cfg: &ServiceConfig,
    estop: EstopLine,
) -> Result<
    (
        broadcast::Sender<Arc<String>>,
        mpsc::Receiver<CommandRequest>,
    ),
    ServiceError,
> {
    let (out_tx, _) = broadcast::channel::<Arc<String>>(1024);
    let limits = cfg.socket_limits;
    let (cmd_tx, cmd_rx) = mpsc::channel::<CommandRequest>(limits.max_clients * limits.in_flight);
    if let Some(path) = &cfg.socket {
        let listener = socket::bind(path).map_err(|source| ServiceError::Io {
            what: "cannot serve the socket",
            path: path.clone(),
            source,
        })?;
        let rig = &cfg.rig;
        let hello = ServerMessage::Hello(Hello {
            version: PROTOCOL_VERSION,
            rate_hz: rig.rate_hz,
            ks_nm_per_rad: rig.plant.ks_nm_per_rad,
            omega_max_rad_s: rig.plant.omega_max_rad_s,
            controllers: cfg.controllers.iter().map(controller_info).collect(),
            lockstep: cfg.loop_opts.lockstep,
        });
        let shared = Shared {
            hello: Arc::new(serde_json::to_string(&hello).expect("serializable")),
            commands: cmd_tx,
            estop,
            limits,
        };
        tokio::spawn(socket::serve(listener, out_tx.clone(), shared));
        if cfg.log {
            tracing::info!("dashboard socket {}", path.display());
        }
    }
    Ok((out_tx, cmd_rx))
}

/// What the dashboard is told of a loaded controller.
fn controller_info(c: &CheckedController) -> ControllerInfo {
    let design = c.controller.design.as_ref();
    ControllerInfo {
        name: c.controller.name.clone(),
        path: c.path.display().to_string(),
        zd_ratio: c.controller.zd_ratio,
        design_peaks: design.map(|d| d.peaks.clone()),
        design_bounds: Some(design.map_or_else(
            || sea_synth::requirements::Requirements::paper(c.controller.zd_ratio),
            |d| d.requirements.clone(),
        )),
        b_def_n_s_per_m: c.sampled.b_def_n_s_per_m,
        passive_at_rate: c.sampled.ok,
        family_plants: c.family.plants as u32,
        family_failing: c.family.failing as u32,
    }
}

/// Where a client's command goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Route {
    /// To the control loop.
    Loop(LoopCommand),
    /// To the recording, on or off.
    Record(bool),
    /// Answered with a `status` message.
    Status,
    /// Answered by the connection itself (view, estop): acknowledged if it comes here.
    Acknowledge,
}

impl ClientCommand {
    fn route(&self) -> Route {
        match *self {
            ClientCommand::Enable { .. } => Route::Loop(LoopCommand::Enable),
            ClientCommand::Stop { .. } => Route::Loop(LoopCommand::Stop),
            ClientCommand::Estop { .. } => Route::Loop(LoopCommand::EmergencyStop),
            ClientCommand::Reset { .. } => Route::Loop(LoopCommand::Reset),
            ClientCommand::Controller { index, .. } => {
                Route::Loop(LoopCommand::SetController(index))
            }
            ClientCommand::Record { on, .. } => Route::Record(on),
            ClientCommand::Status { .. } => Route::Status,
            ClientCommand::View { .. } => Route::Acknowledge,
        }
    }
}

/// The service's view of the run, fed by the loop's samples and events: statistics,
/// the recording, what goes to the clients, and the replies owed to them.
struct Monitor {
    rig: Rig,
    log: bool,
    loop_ends: ServiceChannels,
    out: broadcast::Sender<Arc<String>>,
    recorder: Option<Recorder>,
    record_path: Option<PathBuf>,
    /// The counter of the latest recording's name (`--record` FILE, FILE-2, ...; or the
    /// timestamped name's), 0 before the first.
    recordings: u32,
    /// Replies owed for commands sent to the loop, in the order the loop answers.
    pending: VecDeque<(LoopCommand, Responder)>,
    /// A command routed longer than this after it was read is refused as stale.
    stale: Duration,
    /// Why the last recording stopped by itself (`record on` tries again, and is
    /// refused while the cause holds), with its counts.
    recording_error: Option<String>,
    /// Records lost by the current recording, or by the last failed one.
    records_lost: u64,
    /// See [`RunReport::recording_problems`].
    recording_problems: Vec<String>,
    long_stalls: u64,
    batch: Vec<Sample>,
    bus_load_percent: f64,
    table2: Table2Accumulator,
    late_us: Histogram,
    cycle_us: Histogram,
    compute_us: Histogram,
    late_cycles: u64,
    missing_cycles: u64,
    fresh_cycles: u64,
    skipped_periods: u64,
    stalls: u64,
    stall_cycles: u64,
    longest_stall_cycles: u64,
    /// What the stall in progress has cost so far (0: none in progress).
    stall_run: u64,
    last: Option<Sample>,
    drive: Option<cia402::State>,
    nmt: PerNode<Option<String>>,
    faults: Vec<String>,
    /// Records written / lost by the last recording closed.
    last_records: Option<(u64, u64)>,
    systemd: SystemdNotify,
    /// The cycle count at the last `WATCHDOG=1`, and when it was sent.
    watchdog: (u64, std::time::Instant),
    /// What every recording's sidecar says of the run.
    run_info: Arc<RunInfo>,
}

impl Monitor {
    fn new(
        cfg: &ServiceConfig,
        loop_ends: ServiceChannels,
        out: broadcast::Sender<Arc<String>>,
        recorder: Option<Recorder>,
    ) -> Self {
        let rig = cfg.rig.clone();
        Self {
            bus_load_percent: rig.bus_load_percent(rig.rate_hz),
            table2: Table2Accumulator::new(rig.rate_hz),
            rig,
            log: cfg.log,
            loop_ends,
            out,
            recordings: u32::from(recorder.is_some()),
            recorder,
            record_path: cfg.record.clone(),
            pending: VecDeque::new(),
            stale: cfg.socket_limits.stale,
            recording_error: None,
            records_lost: 0,
            recording_problems: Vec::new(),
            long_stalls: 0,
            batch: Vec::with_capacity(256),
            late_us: Histogram::default(),
            cycle_us: Histogram::default(),
            compute_us: Histogram::default(),
            late_cycles: 0,
            missing_cycles: 0,
            fresh_cycles: 0,
            skipped_periods: 0,
            stalls: 0,
            stall_cycles: 0,
            longest_stall_cycles: 0,
            stall_run: 0,
            last: None,
            drive: None,
            nmt: PerNode::default(),
            faults: Vec::new(),
            last_records: None,
            systemd: cfg.systemd.clone(),
            watchdog: (0, std::time::Instant::now()),
            run_info: Arc::new(run_info(cfg)),
        }
    }

    /// Follows the loop every 5 ms until its thread has ended: drains its rings,
    /// answers the clients, and asks for the shutdown when it is signalled.
    async fn follow(
        &mut self,
        thread: &std::thread::JoinHandle<()>,
        mut commands: mpsc::Receiver<CommandRequest>,
        mut shutdown: watch::Receiver<bool>,
    ) {
        let mut tick = tokio::time::interval(Duration::from_millis(5));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let (mut shutdown_sent, mut ticks, mut loop_done) = (false, 0u64, false);
        loop {
            tokio::select! {
                _ = tick.tick() => {}
                _ = shutdown.changed() => {}
                Some(request) = commands.recv(), if !loop_done => self.command(request),
            }
            self.drain();
            self.check_recording();
            ticks += 1;
            if ticks % 20 == 0 && self.out.receiver_count() > 0 {
                self.broadcast(&ServerMessage::Status(Box::new(self.status())));
            }
            if !shutdown_sent && *shutdown.borrow() {
                let _ = self.loop_ends.commands.push(LoopCommand::Shutdown);
                let _ = self
                    .systemd
                    .send("STOPPING=1\nSTATUS=stopping: ramp, quick stop, disable");
                shutdown_sent = true;
            }
            self.watchdog();
            if loop_done {
                break;
            }
            // One more drain after the thread ends, so its last samples are kept.
            loop_done = thread.is_finished();
        }
        for (_, r) in self.pending.drain(..) {
            r.answer(Err("the driver shut down".into()), None);
        }
    }

    fn command(&mut self, request: CommandRequest) {
        let CommandRequest {
            cmd,
            read_at,
            reply,
        } = request;
        let age = read_at.elapsed();
        if age > self.stale && cmd.acts() {
            return reply.answer(
                Err(format!(
                    "stale: read {} ms ago, before the driver could act on it (the host stalled the service); send it again if it still holds",
                    age.as_millis()
                )),
                None,
            );
        }
        match cmd.route() {
            Route::Record(on) => reply.answer(self.record(on), None),
            Route::Status => {
                let m = ServerMessage::Status(Box::new(self.status()));
                let line = Arc::new(serde_json::to_string(&m).expect("serializable"));
                reply.answer_after(Some(line), Ok(()), None);
            }
            Route::Acknowledge => reply.answer(Ok(()), None),
            Route::Loop(c) => {
                if self.loop_ends.commands.push(c).is_ok() {
                    self.pending.push_back((c, reply));
                } else {
                    reply.answer(Err("the loop's command queue is full".into()), None);
                }
            }
        }
    }

    /// `WATCHDOG=1` every half watchdog period, only while the loop's cycle count
    /// advances: a loop that has stopped cycling lets the service manager act.
    fn watchdog(&mut self) {
        let Some(every) = self.systemd.watchdog_interval() else {
            return;
        };
        let (last_cycle, at) = self.watchdog;
        if at.elapsed() < every {
            return;
        }
        let cycle = self.loop_ends.counters.cycles.load(Ordering::Relaxed);
        if cycle != last_cycle {
            let _ = self.systemd.send("WATCHDOG=1");
            self.watchdog = (cycle, std::time::Instant::now());
        }
    }

    /// A recording whose writer stopped by itself is closed (its file holds whole
    /// records), and every client is told.
    fn check_recording(&mut self) {
        let Some(cause) = self
            .recorder
            .as_ref()
            .and_then(|r| r.failure().map(str::to_owned))
        else {
            return;
        };
        let Some(r) = self.recorder.take() else {
            return;
        };
        let closed = r.close();
        let problem = closed.problem().unwrap_or_else(|| cause.clone());
        if self.log {
            tracing::error!("{problem}; the loop runs on, `record on` tries again");
        }
        self.recording_error = Some(cause.clone());
        self.records_lost = closed.end.lost;
        self.recording_problems.push(problem);
        self.last_records = Some((closed.end.records, closed.end.lost));
        self.broadcast(&ServerMessage::RecordingStopped {
            path: closed.path.display().to_string(),
            records: closed.end.records,
            lost: closed.end.lost,
            cause,
        });
    }

    /// Takes everything the loop has published since the last call.
    fn drain(&mut self) {
        self.batch.clear();
        while let Ok(s) = self.loop_ends.samples.pop() {
            self.sample(&s);
            self.batch.push(s);
        }
        while let Ok(e) = self.loop_ends.events.pop() {
            self.event(e);
        }
        if !self.batch.is_empty() {
            if self.out.receiver_count() > 0 {
                let m = ServerMessage::Samples {
                    samples: self.batch.clone(),
                };
                self.broadcast(&m);
            }
            if let Some(r) = &self.recorder {
                r.push(self.batch.clone());
            }
        }
    }

    fn sample(&mut self, s: &Sample) {
        self.late_us.push(f64::from(s.late_us));
        self.cycle_us.push(f64::from(s.cycle_us));
        self.compute_us.push(f64::from(s.compute_us));
        self.late_cycles += u64::from(s.flags & FLAG_LATE != 0);
        let fresh = s.flags & FLAGS_MISSING == 0;
        self.missing_cycles += u64::from(!fresh);
        self.fresh_cycles += u64::from(fresh);
        // The schedule skips the whole periods a wake-up was late by (no SYNC in them).
        let period_us = 1e6 / self.rig.rate_hz;
        let skipped = (f64::from(s.late_us) / period_us).floor() as u64;
        self.skipped_periods += skipped;
        let cost = skipped + u64::from(!fresh);
        if cost > 0 {
            self.stalls += u64::from(self.stall_run == 0);
            self.stall_run += cost;
            self.stall_cycles += cost;
            self.longest_stall_cycles = self.longest_stall_cycles.max(self.stall_run);
        }
        if fresh {
            self.stall_run = 0;
        }
        if s.state == LoopState::Running {
            self.table2.push(s.e, s.omega_d);
        }
        self.last = Some(*s);
    }

    fn event(&mut self, e: Event) {
        let text = describe(&e, self.rig.rate_hz);
        match e {
            Event::Drive { state, .. } => self.drive = state,
            Event::Nmt { node, state, .. } => {
                if let Some(role) = self.rig.role_of(node) {
                    self.nmt[role] = Some(format!("{state:?}"));
                }
            }
            Event::Fault { .. } => self.faults.push(text.clone()),
            Event::Stall { .. } => self.long_stalls += 1,
            // The loop answers the ring's commands in order; its own (an e-stop from
            // the e-stop line, the end of a `--duration`) owe no reply here.
            Event::Command {
                cycle,
                command,
                refused,
            } => {
                if self.pending.front().is_some_and(|(c, _)| *c == command)
                    && let Some((_, r)) = self.pending.pop_front()
                {
                    r.answer(refused.map_or(Ok(()), |s| Err(s.to_string())), Some(cycle));
                }
            }
            _ => {}
        }
        if self.log {
            match e {
                Event::Fault { .. } | Event::Emcy { .. } => tracing::error!("{text}"),
                Event::Warning { .. } | Event::Stall { .. } => tracing::warn!("{text}"),
                _ => tracing::info!("{text}"),
            }
        }
        if self.out.receiver_count() > 0 {
            self.broadcast(&ServerMessage::Event { event: e, text });
        }
    }

    fn broadcast(&self, m: &ServerMessage) {
        if self.out.receiver_count() > 0 {
            let _ = self
                .out
                .send(Arc::new(serde_json::to_string(m).expect("serializable")));
        }
    }

    /// Recording on or off, from a client. Each recording is a new file and none
    /// overwrites another: with `--record FILE` the later ones of the run go to
    /// `FILE-2.csv`, `FILE-3.csv`, ... (the first free name); without it, to
    /// `sea-recording-<UTC time to the ms>Z-<counter>.csv` in the working directory.
    fn record(&mut self, on: bool) -> Result<(), String> {
        match (on, self.recorder.take()) {
            (true, Some(r)) => {
                self.recorder = Some(r);
                Ok(())
            }
            (false, None) => Ok(()),
            (false, Some(r)) => {
                let closed = r.close();
                self.last_records = Some((closed.end.records, closed.end.lost));
                match closed.problem() {
                    Some(p) => {
                        self.recording_problems.push(p.clone());
                        Err(p)
                    }
                    None => Ok(()),
                }
            }
            (true, None) => {
                let mut n = self.recordings + 1;
                let r = match &self.record_path {
                    Some(base) => {
                        Recorder::create_next(&mut n, |n| numbered_path(base, n), &self.run_info)
                    }
                    None => {
                        let t = std::time::SystemTime::now();
                        Recorder::create_next(&mut n, |n| timestamped_path(t, n), &self.run_info)
                    }
                }
                .map_err(|e| match &self.recording_error {
                    Some(before) => {
                        format!("cannot start a recording: {e} (the last one stopped: {before})")
                    }
                    None => format!("cannot start a recording: {e}"),
                })?;
                self.recordings = n;
                self.recorder = Some(r);
                self.recording_error = None;
                self.records_lost = 0;
                Ok(())
            }
        }
    }

    fn status(&self) -> Status {
        let counters = &self.loop_ends.counters;
        let now = realtime::monotonic_ns();
        let node = |role: NodeRole| {
            let t = counters.heartbeat_ns[role].load(Ordering::Relaxed);
            NodeStatus {
                id: self.rig.node_ids()[role],
                role: role.name().into(),
                nmt: self.nmt[role].clone(),
                heartbeat_age_ms: (t != 0).then(|| now.saturating_sub(t) as f64 / 1e6),
            }
        };
        let recorder = self.recorder.as_ref();
        Status {
            state: self.last.map_or(LoopState::Idle, |s| s.state),
            drive_state: self.drive.map(|s| s.to_string()),
            controller: self.last.map_or(0, |s| s.controller),
            nodes: NodeRole::ALL.into_iter().map(node).collect(),
            timing: TimingStatus {
                late_us: self.late_us.percentiles().into(),
                cycle_us: self.cycle_us.percentiles().into(),
                late_cycles: self.late_cycles,
                missing_cycles: self.missing_cycles,
            },
            bus_load_percent: self.bus_load_percent,
            metrics: self.table2.running(),
            recording: recorder.map(|r| r.path.display().to_string()),
            records: recorder.map_or(0, |r| r.counters.written.load(Ordering::Relaxed)),
            records_lost: recorder.map_or(self.records_lost, |r| {
                r.counters.lost.load(Ordering::Relaxed)
            }),
            recording_error: self.recording_error.clone(),
            samples_lost: counters.samples_lost.load(Ordering::Relaxed),
            long_stalls: self.long_stalls,
            faults: self.faults.clone(),
        }
    }

    /// The run's report, once the loop has ended; the recording is closed. Written
    /// whatever happened to the recording: its problems are in the report.
    fn report(mut self, nodes: Operational) -> RunReport {
        if let Some(r) = self.recorder.take() {
            let closed = r.close();
            self.last_records = Some((closed.end.records, closed.end.lost));
            if let Some(p) = closed.problem() {
                if self.log {
                    tracing::error!("{p}");
                }
                self.recording_problems.push(p);
            }
        }
        let counters = &self.loop_ends.counters;
        RunReport {
            nodes,
            table2: self.table2.finish(),
            late_us: self.late_us.percentiles(),
            cycle_us: self.cycle_us.percentiles(),
            compute_us: self.compute_us.percentiles(),
            cycles: counters.cycles.load(Ordering::Relaxed),
            late_cycles: self.late_cycles,
            missing_cycles: self.missing_cycles,
            fresh_cycles: self.fresh_cycles,
            stale_tpdos: counters.stale_tpdos.load(Ordering::Relaxed),
            skipped_periods: self.skipped_periods,
            stalls: self.stalls,
            stall_cycles: self.stall_cycles,
            longest_stall_cycles: self.longest_stall_cycles,
            samples_lost: counters.samples_lost.load(Ordering::Relaxed),
            records: self.last_records,
            recording_problems: self.recording_problems,
            long_stalls: self.long_stalls,
            drive_errors: None,
            faults: self.faults,
            final_drive_state: self.drive,
            final_loop_state: self.last.map_or(LoopState::Idle, |s| s.state),
            bus_load_percent: self.bus_load_percent,
        }
    }
}

fn apply_realtime(rt: &RealtimeOptions, log: bool) {
    let warn = |what: &str, e: std::io::Error| {
        if log {
            tracing::warn!("{what}: {e} (timing will be best-effort)");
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
        let published = self.fresh_cycles + self.missing_cycles;
        writeln!(
            f,
            "  fresh cycles (computed from their own SYNC's TPDOs) {} of {} ({:.2} %), stale TPDOs {}",
            self.fresh_cycles,
            published,
            100.0 * self.fresh_cycles as f64 / published.max(1) as f64,
            self.stale_tpdos
        )?;
        writeln!(
            f,
            "  stalls {} costing {} cycles (longest {}), periods skipped {}",
            self.stalls, self.stall_cycles, self.longest_stall_cycles, self.skipped_periods
        )?;
        writeln!(f, "  bus load {:.1} % (worst case)", self.bus_load_percent)?;
        writeln!(
            f,
            "  long stalls (woke more than {STALL_PERIODS} periods late) {}",
            self.long_stalls
        )?;
        if let Some((w, l)) = self.records {
            writeln!(f, "Recording: {w} records, {l} lost")?;
        }
        for p in &self.recording_problems {
            writeln!(f, "Recording problem: {p}")?;
        }
        for x in &self.faults {
            writeln!(f, "Fault: {x}")?;
        }
        if let Some(e) = &self.drive_errors {
            writeln!(f, "Drive's own record: {e}")?;
        }
        match self.final_drive_state {
            Some(s) => write!(f, "Drive at the end: {s}"),
            None => write!(f, "Drive at the end: unknown"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn sample(cycle: u64) -> Sample {
        Sample {
            cycle,
            t_s: cycle as f64 * 1e-3,
            statusword: 0x0237,
            state: LoopState::Running,
            ..Sample::default()
        }
    }

    fn monitor(record: &Path) -> Monitor {
        let cfg = ServiceConfig {
            record: Some(record.to_path_buf()),
            ..ServiceConfig::new(Rig::default(), Vec::new())
        };
        let (_channels, ends) = LoopChannels::new(RingCapacity::default());
        let (out, _) = broadcast::channel(4);
        let recorder = Recorder::create(record, Arc::new(run_info(&cfg))).unwrap();
        Monitor::new(&cfg, ends, out, Some(recorder))
    }

    fn records(p: &Path) -> (usize, RecordingEnd) {
        let lines = std::fs::read_to_string(p).unwrap().lines().count();
        let end = serde_json::from_str(&std::fs::read_to_string(sidecar_path(p)).unwrap()).unwrap();
        (lines - 1, end)
    }

    /// A command the service routes more than `stale` after it was read is refused,
    /// and says so; a fresh one goes to the loop.
    #[test]
    fn a_command_read_too_long_ago_is_refused_as_stale() {
        let dir = std::env::temp_dir().join(format!("sea-monitor-stale-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut m = monitor(&dir.join("run.csv"));
        let (tx, mut rx) = mpsc::channel(4);
        let in_flight = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let request = |age_ms: u64, id: u64| CommandRequest {
            cmd: ClientCommand::Enable { id: Some(id) },
            read_at: std::time::Instant::now() - Duration::from_millis(age_ms),
            reply: Responder::new(
                Some(id),
                Some(0),
                Replies::new(tx.clone()),
                in_flight.clone(),
            ),
        };
        m.command(request(2000, 1));
        let line = rx.try_recv().expect("answered at once");
        let ServerMessage::Reply { id, ok, error, .. } = serde_json::from_str(&line).unwrap()
        else {
            panic!("{line}")
        };
        assert_eq!((id, ok), (Some(1), false));
        assert!(error.unwrap().starts_with("stale: read 2000 ms ago"));
        m.command(request(0, 2));
        assert!(
            rx.try_recv().is_err(),
            "a fresh one waits for the loop's answer"
        );
        assert_eq!(m.pending.len(), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Recording off then on, twice, with `--record run.csv`: three files, each whole,
    /// each with its own sidecar (the second used to truncate the first).
    #[test]
    fn recording_off_and_on_keeps_every_file_whole() {
        let dir = std::env::temp_dir().join(format!("sea-monitor-rec-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let base = dir.join("run.csv");
        let mut m = monitor(&base);
        let mut cycle = 0;
        for (i, n) in [5u64, 3, 2].into_iter().enumerate() {
            if i > 0 {
                m.record(true).unwrap();
            }
            let r = m.recorder.as_ref().unwrap();
            assert_eq!(r.path, numbered_path(&base, i as u32 + 1));
            r.push((cycle..cycle + n).map(sample).collect());
            cycle += n;
            m.record(false).unwrap();
        }
        for (i, n) in [5u64, 3, 2].into_iter().enumerate() {
            let p = numbered_path(&base, i as u32 + 1);
            let (lines, end) = records(&p);
            assert_eq!(
                (lines, end.records, end.lost, end.stopped_by),
                (n as usize, n, 0, None),
                "{}",
                p.display()
            );
            assert_eq!(end.run.driver_version, env!("CARGO_PKG_VERSION"));
        }
        assert_eq!(dir.join("run-2.csv"), numbered_path(&base, 2));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
