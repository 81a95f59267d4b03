//! The simulator: both nodes and the mechanics on one bus endpoint, run by one thread.
//!
//! Clock. SYNC-locked (the default): the mechanics advance exactly one period `1/rate`
//! per SYNC received, so a closed-loop run is deterministic whatever the host timing.
//! At each SYNC, in this order: the mechanics step over the period that just ended with
//! the command held over it; the RPDO1 received since the previous SYNC is latched
//! (controlword, target); the command for the next period is set; the sample is taken
//! and, for each node in NMT operational, its TPDOs are sent (drive TPDO1 0x181,
//! TPDO2 0x281, encoder TPDO1 0x182). Free run (`free_run`): the same step runs on the
//! simulator's own timer (absolute deadlines), RPDOs are latched at its ticks, and a
//! SYNC is answered with the TPDOs of the latest sample.
//!
//! Motion time starts at the first step the drive spends in Operation enabled (the hand
//! sits at `phi_h(0)` before), so a driver run is reproducible from its enable on, and
//! then keeps running. With an arm ([`SimConfig::arm`], [`crate::arm`]) the motion is
//! the arm's reference and the handle angle is the arm's, stepped with the mechanics.
//!
//! Sensors: the handle encoder's resolution and noise and the backlash are the rig
//! file's ([`sea_rig::Sensors`]: `[encoder] resolution_um`, `noise_um`, `[sim]
//! backlash_rad`) unless [`SimConfig`] overrides them (`--quantization`, `--noise`,
//! `--backlash`, a scenario's `[sim]` keys). The motor position 0x6064 is the winch angle
//! rounded to the rig's `[drive] increments_per_rev` (`Rig::position_inc`), the velocity
//! 0x606C the motor's own (before the backlash) in whole motor rpm. The disturbance `d(t)` is on the same clock, held over each
//! period, and acts only in Operation enabled.
//!
//! Heartbeats are sent on the wall clock every 0x1017 ms of each node (0, the default
//! until the driver configures it, is off). The bus is polled at least every 10 ms for
//! the stop flag.
//!
//! The drive watches its master ([`crate::watchdog`]: RPDO timeout 0x2000:00, consumer
//! heartbeat 0x1016:01) and quick-stops into Fault on its own when the master goes
//! silent. Faults are injected through a [`SimHandle`] ([`crate::fault`]).

use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use sea_canopen::bus::{Bus, BusError, Incoming};
use sea_canopen::cia402::State;
use sea_canopen::cob;
use sea_canopen::emcy::Emcy;
use sea_canopen::frame::Frame;
use sea_canopen::nmt::{NmtCommand, NmtState};
use sea_canopen::od;
use sea_canopen::pdo::DriveRpdo1;
use sea_rig::{Rig, Sensors};
use serde::Serialize;

use crate::arm::{Arm, ArmDynamics, HandReport};
use crate::dictionary::Dictionary;
use crate::drive::{DriveApp, QUICK_STOP_S};
use crate::encoder::{Glitch, Measurement};
use crate::fault::{FaultCounts, Faults, Injection, NodeFault, ScheduledFault, Trigger};
use crate::motion::{Disturbance, Motion};
use crate::node::{Node, NodeRole, Reset};
use crate::physics::{DriveModel, Mechanics, PhysicsError, Sample};
use crate::watchdog::{Trip, Watchdog};

/// The longest the loop waits on the bus before looking at the stop flag again.
pub const POLL: Duration = Duration::from_millis(10);

/// CiA 301 EMCY code "PDO not processed due to length error".
pub const EMCY_PDO_LENGTH: u16 = 0x8210;

/// What to simulate.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Node ids, COB-IDs, scalings, rate and the plant.
    pub rig: Rig,
    /// The hand's motion; with an [`SimConfig::arm`], the arm's reference.
    pub motion: Motion,
    /// The hand as an impedance: the handle coupled to this passive arm, whose
    /// reference follows `motion` ([`crate::arm`]). `None`: the hand is a motion source.
    pub arm: Option<Arm>,
    /// Standard deviation of the handle encoder's noise, um (0: off). `None`: the rig
    /// file's `[encoder] noise_um`.
    pub noise_um: Option<f64>,
    /// Resolution of the handle encoder, um (0 or 1: the position value's 1 um). `None`:
    /// the rig file's `[encoder] resolution_um`.
    pub quantization_um: Option<f64>,
    /// Dead band between motor shaft and winch, rad (0: off). `None`: the rig file's
    /// `[sim] backlash_rad`.
    pub backlash_rad: Option<f64>,
    /// Input disturbance added to the velocity command (not a rig file key: an
    /// excitation a test applies).
    pub disturbance: Option<Disturbance>,
    /// Seed of the encoder noise.
    pub seed: u64,
    /// Step on the simulator's own clock instead of on SYNC.
    pub free_run: bool,
}

impl SimConfig {
    /// Checks the options and the plant as [`Simulator::new`] does, without a bus: so
    /// that a program refuses its input before it opens one.
    pub fn check(&self) -> Result<(), SimError> {
        self.mechanics()?;
        self.arm_dynamics().map(drop)
    }

    /// The sensors simulated: the rig file's, each overridden by this configuration's
    /// option where set.
    pub fn sensors(&self) -> Sensors {
        let rig = self.rig.sensors;
        Sensors {
            encoder_resolution_um: self.quantization_um.unwrap_or(rig.encoder_resolution_um),
            encoder_noise_um: self.noise_um.unwrap_or(rig.encoder_noise_um),
            backlash_rad: self.backlash_rad.unwrap_or(rig.backlash_rad),
        }
    }

    /// Overrides every sensor with ideal ones (no noise, 1 um, no backlash): for tests
    /// that compare with exact figures.
    pub fn ideal_sensors(self) -> Self {
        Self {
            noise_um: Some(0.0),
            quantization_um: Some(0.0),
            backlash_rad: Some(0.0),
            ..self
        }
    }

    /// The arm's dynamics at rest at the start of the motion, if there is an arm.
    fn arm_dynamics(&self) -> Result<Option<ArmDynamics>, SimError> {
        let Some(arm) = self.arm else {
            return Ok(None);
        };
        let p = &self.rig.plant;
        ArmDynamics::new(
            arm,
            p.ks_nm_per_rad,
            p.winch_radius_m,
            self.rig.dt_s(),
            0.0,
            self.motion.phi_h(0.0),
        )
        .map(Some)
        .map_err(SimError::Config)
    }

    /// The mechanics of the checked options.
    fn mechanics(&self) -> Result<Mechanics, SimError> {
        let rig = &self.rig;
        sea_rig::check_rate(rig.rate_hz).map_err(SimError::Config)?;
        if rig.drive_id == rig.encoder_id {
            return Err(SimError::Config(format!(
                "the drive and the encoder both have node id {}; give them different ids in the rig file",
                rig.drive_id
            )));
        }
        let sensors = self.sensors();
        check(
            "the encoder noise (--noise)",
            "um",
            sensors.encoder_noise_um,
        )?;
        check(
            "the quantization (--quantization)",
            "um",
            sensors.encoder_resolution_um,
        )?;
        check("the backlash (--backlash)", "rad", sensors.backlash_rad)?;
        let model = DriveModel::new(&rig.plant)?;
        Ok(Mechanics::new(&model, rig.dt_s(), sensors.backlash_rad)?)
    }
}

impl Default for SimConfig {
    /// The paper's rig with the rig file's default sensors (1 um, 0.5 um RMS of noise,
    /// 1 mrad of backlash), the hand a motion source on the chirp 0 to 6 Hz of 1 rad
    /// over 10 s, no disturbance, seed 1, SYNC-locked.
    fn default() -> Self {
        Self {
            rig: Rig::default(),
            motion: Motion::default(),
            arm: None,
            noise_um: None,
            quantization_um: None,
            backlash_rad: None,
            disturbance: None,
            seed: 1,
            free_run: false,
        }
    }
}

/// Why the simulator cannot start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// An option is out of range.
    #[error("{0}")]
    Config(String),
    /// The plant cannot be simulated.
    #[error(transparent)]
    Physics(#[from] PhysicsError),
    /// Receiving from the bus failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The simulator's thread panicked (see its message on stderr).
    #[error("the simulator panicked")]
    Panicked,
}

/// Injects faults into a [`Simulator`] from another thread, before or while it runs.
#[derive(Debug, Clone)]
pub struct SimHandle {
    tx: mpsc::Sender<ScheduledFault>,
}

impl SimHandle {
    /// Queues `i` (an [`Injection`], [`crate::fault::BusFault`] or [`NodeFault`]) for
    /// the simulator (acted on within one poll, 10 ms); `false` when the simulator has
    /// ended.
    pub fn inject(&self, i: impl Into<Injection>) -> bool {
        self.inject_at(i, Trigger::Now)
    }

    /// Queues `i` to act at `at` (a SYNC number or a motion time; see [`Trigger`]);
    /// `false` when the simulator has ended.
    pub fn inject_at(&self, i: impl Into<Injection>, at: Trigger) -> bool {
        self.schedule(ScheduledFault {
            injection: i.into(),
            at,
        })
    }

    /// Queues a parsed `--fault`; `false` when the simulator has ended.
    pub fn schedule(&self, f: ScheduledFault) -> bool {
        self.tx.send(f).is_ok()
    }
}

/// What a run did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimSummary {
    /// Frames received.
    pub frames_in: u64,
    /// Frames sent.
    pub frames_out: u64,
    /// Error frames received.
    pub error_frames: u64,
    /// Sends that failed (the frame was lost).
    pub send_errors: u64,
    /// SYNCs received.
    pub syncs: u64,
    /// Mechanics steps (one per SYNC when SYNC-locked).
    pub steps: u64,
    /// RPDO1s received by the operational drive.
    pub rpdos: u64,
    /// SDO requests answered.
    pub sdo_requests: u64,
    /// Of which aborted.
    pub sdo_aborts: u64,
    /// EMCYs sent.
    pub emcys: u64,
    /// The drive's CiA 402 state at the end.
    pub drive_state: State,
    /// The drive's NMT state at the end.
    pub drive_nmt: NmtState,
    /// The encoder's NMT state at the end.
    pub encoder_nmt: NmtState,
    /// Simulated time, steps / rate, s.
    pub sim_time_s: f64,
    /// Motion time (since the first step in Operation enabled), s.
    pub motion_time_s: f64,
    /// Largest spring torque `|tau_h| = Ks |phi_m - phi_h|` seen, Nm.
    pub max_abs_tau_h_nm: f64,
    /// Trips of the drive's RPDO watchdog (0x2000:00; EMCY 0x8250).
    pub rpdo_timeouts: u64,
    /// Trips of the drive's consumer heartbeat (0x1016:01; EMCY 0x8130).
    pub heartbeat_timeouts: u64,
    /// What the injected faults did.
    pub faults: FaultCounts,
    /// The hand's side of a run with an arm: the energy the actuator delivered to it,
    /// its motion per second.
    pub hand: Option<HandReport>,
}

impl fmt::Display for SimSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} SYNCs, {} steps ({:.3} s simulated, motion {:.3} s), frames in {} out {} (send errors {}, error frames {}), {} RPDOs, {} SDO requests ({} aborted), {} EMCYs, drive {} ({:?}), encoder {:?}, max |tau_h| {:.4} Nm",
            self.syncs,
            self.steps,
            self.sim_time_s,
            self.motion_time_s,
            self.frames_in,
            self.frames_out,
            self.send_errors,
            self.error_frames,
            self.rpdos,
            self.sdo_requests,
            self.sdo_aborts,
            self.emcys,
            self.drive_state,
            self.drive_nmt,
            self.encoder_nmt,
            self.max_abs_tau_h_nm
        )?;
        if self.rpdo_timeouts + self.heartbeat_timeouts > 0 {
            write!(
                f,
                ", watchdog: {} RPDO timeouts, {} heartbeat timeouts",
                self.rpdo_timeouts, self.heartbeat_timeouts
            )?;
        }
        if let Some(h) = &self.hand {
            write!(
                f,
                ", arm {}: energy to the hand {:.6} J (max {:.6} J at {:.3} s, min {:.6} J)",
                h.arm, h.energy_j, h.max_energy_j, h.max_energy_at_s, h.min_energy_j
            )?;
        }
        let c = &self.faults;
        if !c.is_empty() {
            write!(
                f,
                ", faults: {} injected, TPDOs dropped {} corrupted {} duplicated {} delayed {}, {} flood frames, {} slowed SYNCs",
                c.injections,
                c.dropped,
                c.corrupted,
                c.duplicated,
                c.delayed,
                c.flood_frames,
                c.slowed_syncs
            )?;
        }
        Ok(())
    }
}

/// The simulated drive, encoder and mechanics on a bus.
pub struct Simulator {
    bus: Box<dyn Bus>,
    config: SimConfig,
    drive: Node,
    app: DriveApp,
    encoder: Node,
    measurement: Measurement,
    mech: Mechanics,
    sample: Sample,
    arm: Option<ArmDynamics>,
    motion_start: Option<u64>,
    tx: mpsc::Sender<ScheduledFault>,
    rx: mpsc::Receiver<ScheduledFault>,
    faults: Faults,
    glitch: Glitch,
    watchdog: Watchdog,
    /// When a fault reaction that no step ramps down ends on the wall clock.
    reaction_deadline: Option<Instant>,
    stats: SimSummary,
    closed: bool,
}

impl fmt::Debug for Simulator {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Simulator")
            .field("bus", &self.bus.name())
            .field("config", &self.config)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

fn check(name: &str, unit: &str, v: f64) -> Result<f64, SimError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(SimError::Config(format!(
            "{name} must be a number >= 0 {unit}, got {v}"
        )))
    }
}

impl Simulator {
    /// A simulator on `bus`; checks the options and builds the drive model.
    pub fn new(bus: Box<dyn Bus>, config: SimConfig) -> Result<Self, SimError> {
        let mech = config.mechanics()?;
        let arm = config.arm_dynamics()?;
        let sensors = config.sensors();
        let rig = &config.rig;
        let (tx, rx) = mpsc::channel();
        let drive = Node::new(rig.drive_id, Dictionary::drive(rig));
        let encoder = Node::new(rig.encoder_id, Dictionary::encoder(rig));
        Ok(Self {
            app: DriveApp::new(rig),
            measurement: Measurement::new(
                sensors.encoder_noise_um,
                sensors.encoder_resolution_um,
                config.seed,
            ),
            sample: mech.sample(),
            arm,
            mech,
            drive,
            encoder,
            motion_start: None,
            tx,
            rx,
            faults: Faults::new(config.seed),
            glitch: Glitch::default(),
            watchdog: Watchdog::new(),
            reaction_deadline: None,
            stats: SimSummary {
                frames_in: 0,
                frames_out: 0,
                error_frames: 0,
                send_errors: 0,
                syncs: 0,
                steps: 0,
                rpdos: 0,
                sdo_requests: 0,
                sdo_aborts: 0,
                emcys: 0,
                drive_state: State::NotReadyToSwitchOn,
                drive_nmt: NmtState::BootUp,
                encoder_nmt: NmtState::BootUp,
                sim_time_s: 0.0,
                motion_time_s: 0.0,
                max_abs_tau_h_nm: 0.0,
                rpdo_timeouts: 0,
                heartbeat_timeouts: 0,
                faults: FaultCounts::default(),
                hand: None,
            },
            closed: false,
            bus,
            config,
        })
    }

    /// A handle to inject faults before and while it runs.
    pub fn handle(&self) -> SimHandle {
        SimHandle {
            tx: self.tx.clone(),
        }
    }

    /// The injections queued by handles and not yet taken by a run (tests).
    #[cfg(test)]
    pub(crate) fn pending_injections(&self) -> Vec<ScheduledFault> {
        self.rx.try_iter().collect()
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Runs until `stop` is set or the bus closes; returns a summary (frames in/out,
    /// SYNCs, final drive state, ...). Both nodes boot (boot-up 0x700 + id) first.
    pub fn run(mut self, stop: Arc<AtomicBool>) -> Result<SimSummary, SimError> {
        let now = Instant::now();
        let boot = self.drive.boot(now);
        self.send(boot);
        self.app.booted(&mut self.drive.od);
        let boot = self.encoder.boot(now);
        self.send(boot);
        self.publish_sample();
        let dt = Duration::from_secs_f64(self.config.rig.dt_s());
        let mut next_tick = now + dt;
        while !stop.load(Ordering::Relaxed) && !self.closed {
            while let Ok(f) = self.rx.try_recv() {
                self.faults.schedule(f);
            }
            self.fire_due();
            let now = Instant::now();
            for hb in [self.drive.heartbeat(now), self.encoder.heartbeat(now)]
                .into_iter()
                .flatten()
            {
                self.send(hb);
            }
            if self.config.free_run {
                while now >= next_tick {
                    self.step();
                    next_tick += dt;
                }
                if now > next_tick + 100 * dt {
                    // The host stalled: resume from now rather than catching up.
                    next_tick = now + dt;
                }
            }
            let mut until = now + POLL;
            for due in [self.drive.heartbeat_due(), self.encoder.heartbeat_due()]
                .into_iter()
                .flatten()
            {
                until = until.min(due);
            }
            if self.config.free_run {
                until = until.min(next_tick);
            }
            for due in [
                self.watchdog.deadline(&self.drive.od),
                self.reaction_deadline,
            ]
            .into_iter()
            .flatten()
            {
                until = until.min(due);
            }
            match self.bus.recv(until.saturating_duration_since(now)) {
                Ok(Some(Incoming::Frame(f))) => {
                    self.stats.frames_in += 1;
                    self.handle_frame(&f);
                    // Frames keep coming: still check a master silent for twice its
                    // timeout (normally the checks wait for an empty queue).
                    let now = Instant::now();
                    if self
                        .watchdog
                        .late_deadline(&self.drive.od)
                        .is_some_and(|d| now >= d)
                    {
                        self.check_watchdog(now);
                    }
                }
                Ok(Some(Incoming::Error(_))) => self.stats.error_frames += 1,
                Ok(None) => self.check_watchdog(Instant::now()),
                Err(BusError::Closed) => break,
                Err(e) => return Err(e.into()),
            }
        }
        Ok(self.summary())
    }

    /// The summary so far.
    fn summary(&self) -> SimSummary {
        let dt = self.config.rig.dt_s();
        SimSummary {
            faults: FaultCounts {
                injections: self.stats.faults.injections,
                slowed_syncs: self.stats.faults.slowed_syncs,
                ..self.faults.counts.clone()
            },
            drive_state: self.app.state,
            drive_nmt: self.drive.nmt,
            encoder_nmt: self.encoder.nmt,
            sim_time_s: self.stats.steps as f64 * dt,
            motion_time_s: self.motion_time(),
            hand: self.arm.as_ref().map(ArmDynamics::report),
            ..self.stats.clone()
        }
    }

    fn send(&mut self, f: Frame) {
        match self.bus.send(&f) {
            Ok(()) => self.stats.frames_out += 1,
            Err(BusError::Closed) => self.closed = true,
            Err(e) => {
                if self.stats.send_errors == 0 {
                    eprintln!(
                        "vcan-sim: sending {f} failed: {e} (the frame is lost; further send errors are only counted in the summary)"
                    );
                }
                self.stats.send_errors += 1;
            }
        }
    }

    /// Sends an EMCY of `role`, and records it as the node does: in its pre-defined
    /// error field 0x1003 and, on the drive, its error code 0x603F (CiA 301, CiA 402).
    fn send_emcy(&mut self, role: NodeRole, e: Emcy) {
        self.node_mut(role).od.record_error(e.code);
        let cob = self.node_mut(role).emcy_cob();
        self.stats.emcys += 1;
        self.send(e.frame(cob));
    }

    /// Acts on the injections whose trigger has come.
    fn fire_due(&mut self) {
        let motion = self.motion_start.map(|_| self.motion_time());
        for i in self.faults.due(self.stats.syncs, motion) {
            self.apply(i);
        }
    }

    fn apply(&mut self, i: Injection) {
        self.stats.faults.injections += 1;
        match i {
            Injection::Bus(f) => self.faults.set(f),
            Injection::Node(f) => self.apply_node_fault(f),
            Injection::Clear => {
                self.faults.clear();
                self.glitch = Glitch::default();
                self.drive.heartbeat_muted = false;
                self.encoder.heartbeat_muted = false;
            }
        }
    }

    fn apply_node_fault(&mut self, f: NodeFault) {
        match f {
            NodeFault::Emcy { node, emcy } => self.send_emcy(node, emcy),
            NodeFault::DriveFault { code } => {
                let e = self.app.fault(&mut self.drive.od, code);
                self.send_emcy(NodeRole::Drive, e);
            }
            NodeFault::Heartbeat { node, on } => self.node_mut(node).heartbeat_muted = !on,
            NodeFault::LeaveOperation { to } => {
                self.app.leave_operation(&mut self.drive.od, to.state());
            }
            NodeFault::Glitch { um, cycles } => self.glitch = Glitch::new(um, cycles),
        }
    }

    fn node_mut(&mut self, role: NodeRole) -> &mut Node {
        match role {
            NodeRole::Drive => &mut self.drive,
            NodeRole::Encoder => &mut self.encoder,
        }
    }

    /// The watchdogs' wall-clock checks, and the end of a fault reaction that no step
    /// ramps down.
    fn check_watchdog(&mut self, now: Instant) {
        while let Some(trip) = self.watchdog.check(now, self.app.state, &self.drive.od) {
            self.trip(trip, now);
        }
        if let Some(d) = self.reaction_deadline
            && now >= d
        {
            self.reaction_deadline = None;
            self.app.end_fault_reaction(&mut self.drive.od);
        }
    }

    fn trip(&mut self, trip: Trip, now: Instant) {
        match trip {
            Trip::Rpdo => self.stats.rpdo_timeouts += 1,
            Trip::Heartbeat => self.stats.heartbeat_timeouts += 1,
        }
        let e = self
            .app
            .connection_abort(&mut self.drive.od, trip.emcy_code());
        if matches!(
            self.app.state,
            State::FaultReactionActive | State::QuickStopActive
        ) {
            self.reaction_deadline = Some(now + Duration::from_secs_f64(QUICK_STOP_S));
        }
        self.send_emcy(NodeRole::Drive, e);
    }

    fn handle_frame(&mut self, f: &Frame) {
        let rig = &self.config.rig;
        let id = f.id();
        if id == cob::NMT {
            if let Some((cmd, target)) = NmtCommand::decode(f) {
                self.nmt(cmd, target);
            }
        } else if id == rig.sync_cob_id {
            self.stats.syncs += 1;
            let slow = self.faults.slow();
            if !slow.is_zero() {
                let t = Instant::now();
                std::thread::sleep(slow);
                self.watchdog.postpone(t.elapsed());
                self.stats.faults.slowed_syncs += 1;
            }
            self.fire_due();
            if !self.config.free_run {
                let rate = self.config.rig.rate_hz;
                if let Some(trip) = self.watchdog.on_sync(self.app.state, &self.drive.od, rate) {
                    self.trip(trip, Instant::now());
                }
                self.step();
            }
            self.send_tpdos();
        } else if let Some(node) = id.checked_sub(cob::heartbeat(0))
            && node <= 0x7F
        {
            self.watchdog
                .on_heartbeat(node as u8, Instant::now(), &self.drive.od);
        } else if self.drive.od.pdo_cob_id(od::rpdo_communication(1)) == Some(id) {
            if self.drive.operational() {
                match self.rpdo1(f.data()) {
                    Some(r) => {
                        self.stats.rpdos += 1;
                        self.watchdog.on_rpdo(Instant::now(), self.app.state);
                        self.app.receive_rpdo(r);
                    }
                    None => {
                        let register = self.drive.od.get(od::ERROR_REGISTER).unwrap_or(0) as u8;
                        let e = Emcy {
                            code: EMCY_PDO_LENGTH,
                            register: register | 0x10,
                            vendor: [0; 5],
                        };
                        self.send_emcy(NodeRole::Drive, e);
                    }
                }
            }
        } else if id == cob::sdo_rx(rig.drive_id) {
            let mut emcy = None;
            let app = &mut self.app;
            let resp = self
                .drive
                .sdo(f.data(), |od, a, v| app.on_write(od, a, v, &mut emcy));
            self.after_sdo(NodeRole::Drive, resp);
            if let Some(e) = emcy {
                self.send_emcy(NodeRole::Drive, e);
            }
        } else if id == cob::sdo_rx(rig.encoder_id) {
            let resp = self.encoder.sdo(f.data(), |_, _, _| Ok(()));
            self.after_sdo(NodeRole::Encoder, resp);
        }
    }

    /// RPDO1's payload taken apart by its mapping 0x1600: the controlword and target
    /// velocity it carries (an object it does not map keeps the drive's current value);
    /// `None` for a payload of another length than the mapping's.
    fn rpdo1(&self, data: &[u8]) -> Option<DriveRpdo1> {
        let od = &self.drive.od;
        let values = od.rpdo_values(od::rpdo_mapping(1), data)?;
        let get = |a| {
            values
                .iter()
                .find(|(m, _)| *m == a)
                .map_or(od.get(a).unwrap_or(0), |(_, v)| *v)
        };
        Some(DriveRpdo1 {
            controlword: get(od::CONTROLWORD) as u16,
            target_rpm: get(od::TARGET_VELOCITY) as i32,
        })
    }

    fn after_sdo(&mut self, role: NodeRole, resp: Option<(Frame, crate::sdo_server::Served)>) {
        let Some((frame, served)) = resp else {
            return;
        };
        self.stats.sdo_requests += 1;
        if served.abort().is_some() {
            self.stats.sdo_aborts += 1;
        } else if let Some(a) = served.written {
            if a == od::PRODUCER_HEARTBEAT_MS {
                self.node_mut(role).schedule_heartbeat(Instant::now());
            } else if a == od::CONSUMER_HEARTBEAT_1 && role == NodeRole::Drive {
                self.watchdog.reset_consumer();
            }
        }
        self.send(frame);
    }

    fn nmt(&mut self, cmd: NmtCommand, target: u8) {
        let now = Instant::now();
        let was_operational = self.drive.operational();
        let (reset, boot) = self.drive.nmt(cmd, target, now);
        if let Some(b) = boot {
            self.send(b);
        }
        match reset {
            Reset::Node => self.app.reset(&self.config.rig, &mut self.drive.od),
            Reset::Communication | Reset::None => {}
        }
        if reset != Reset::None {
            // 0x1016 is back at its default (off).
            self.watchdog.reset_consumer();
        }
        if was_operational && !self.drive.operational() {
            self.app.connection_lost(&mut self.drive.od);
        }
        let (_, boot) = self.encoder.nmt(cmd, target, now);
        if let Some(b) = boot {
            self.send(b);
        }
        self.publish_sample();
    }

    fn motion_time(&self) -> f64 {
        match self.motion_start {
            Some(k0) => (self.stats.steps - k0) as f64 * self.config.rig.dt_s(),
            None => 0.0,
        }
    }

    /// One period: mechanics, RPDO latch, next command, sample (see the module docs).
    fn step(&mut self) {
        // The power stage drives the motor, or it coasts (CiA 402 power off).
        if self.app.powered() {
            self.mech.step(self.app.command());
        } else {
            self.mech.coast();
        }
        self.stats.steps += 1;
        if self.reaction_deadline.is_some() {
            // The steps ramp it down; the wall clock ends it only when they stop.
            self.reaction_deadline = matches!(
                self.app.state,
                State::FaultReactionActive | State::QuickStopActive
            )
            .then(|| Instant::now() + Duration::from_secs_f64(QUICK_STOP_S));
        }
        if let Some(e) = self.app.latch(&mut self.drive.od) {
            self.send_emcy(NodeRole::Drive, e);
        }
        if self.motion_start.is_none() && self.app.state == State::OperationEnabled {
            self.motion_start = Some(self.stats.steps);
        }
        let t = self.motion_time();
        // The drive adds the disturbance wherever its velocity loop runs.
        let d = self.config.disturbance.as_ref().map_or(0.0, |d| d.value(t));
        self.app.next_command(&self.drive.od, &self.config.rig, d);
        self.sample = self.mech.sample();
        self.app.observe(
            &mut self.drive.od,
            &self.config.rig,
            self.sample.motor_rate_rad_s,
        );
        let phi_ref = self.config.motion.phi_h(t);
        let in_motion = (self.motion_start.is_some() && t > 0.0).then_some(t);
        let phi_h = match &mut self.arm {
            Some(arm) => arm.step(self.sample.phi_m_rad, phi_ref, in_motion),
            None => phi_ref,
        };
        let ks = self.config.rig.plant.ks_nm_per_rad;
        let tau = ks * (self.sample.phi_m_rad - phi_h);
        self.stats.max_abs_tau_h_nm = self.stats.max_abs_tau_h_nm.max(tau.abs());
        let um = self.measurement.measure(&self.config.rig, phi_h);
        self.encoder.od.set(od::ENCODER_POSITION, um.into());
        self.publish_sample();
        self.fire_due();
    }

    /// Writes the live values of the drive into its dictionary.
    fn publish_sample(&mut self) {
        let rig = &self.config.rig;
        let od = &mut self.drive.od;
        od.set(od::STATUSWORD, self.app.statusword().into());
        od.set(
            od::POSITION_ACTUAL,
            rig.position_inc(self.sample.phi_m_rad).into(),
        );
        od.set(
            od::VELOCITY_ACTUAL,
            rig.motor_rpm(self.sample.motor_rate_rad_s).into(),
        );
    }

    /// The TPDOs of a SYNC, through the injected faults ([`Faults::tpdos`]): each valid
    /// TPDO (drive TPDO1, TPDO2, encoder TPDO1) on the COB-ID of its 0x18xx:01 with the
    /// objects its 0x1Axx mapping names.
    fn send_tpdos(&mut self) {
        let mut frames = Vec::with_capacity(3);
        let glitch = self.glitch.offset_um();
        let nodes = [
            (NodeRole::Drive, &self.drive, &[1u16, 2][..]),
            (NodeRole::Encoder, &self.encoder, &[1u16][..]),
        ];
        for (role, node, tpdos) in nodes {
            if !node.operational() {
                continue;
            }
            for &n in tpdos {
                let Some(cob) = node.od.pdo_cob_id(od::tpdo_communication(n)) else {
                    continue;
                };
                let (data, len) = node.od.tpdo_payload(od::tpdo_mapping(n), |a, v| {
                    if role == NodeRole::Encoder && a == od::ENCODER_POSITION {
                        i64::from((v as i32).wrapping_add(glitch))
                    } else {
                        v
                    }
                });
                frames.push((role, Frame::new(cob, &data[..len]).expect("checked COB-ID")));
            }
        }
        let mut out = Vec::with_capacity(frames.len());
        self.faults.tpdos(self.stats.syncs, &frames, &mut out);
        self.glitch.tick();
        for f in out {
            self.send(f);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fault::{BusFault, Corruption, FLOOD_IDS, LeaveTo};
    use sea_canopen::bus::{MemoryBus, MemoryEndpoint};
    use sea_canopen::cia402::Controlword;
    use sea_canopen::od::Address;
    use sea_canopen::od::RPDO_TIMEOUT_MS;
    use sea_canopen::pdo::{DriveTpdo1, DriveTpdo2, EncoderTpdo1};
    use sea_canopen::sdo::{AbortCode, Request, SdoClient, SdoError, Value};
    use std::thread::JoinHandle;

    const WAIT: Duration = Duration::from_secs(2);

    /// The RPDO timeout of the tests that are not about it, ms.
    const LENIENT_MS: u16 = 5000;

    /// A tiny NMT master and SYNC producer on the other end of an in-memory bus.
    struct Master {
        bus: MemoryEndpoint,
        rig: Rig,
        stop: Arc<AtomicBool>,
        sim: Option<JoinHandle<Result<SimSummary, SimError>>>,
        handle: SimHandle,
        /// Frames that were not what a helper waited for.
        seen: Vec<Frame>,
        /// Wall time to wait between an RPDO and the next SYNC in `bring_up`.
        settle: Duration,
        /// SYNCs sent.
        syncs: u64,
    }

    /// One SYNC's samples.
    #[derive(Debug, Clone, Copy, PartialEq)]
    struct Samples {
        drive1: DriveTpdo1,
        drive2: DriveTpdo2,
        encoder: EncoderTpdo1,
    }

    impl Master {
        fn start(config: SimConfig) -> Self {
            let (bus, sim_end) = MemoryBus::pair();
            let stop = Arc::new(AtomicBool::new(false));
            let rig = config.rig.clone();
            let settle = if config.free_run {
                Duration::from_millis(20)
            } else {
                Duration::ZERO
            };
            let sim = Simulator::new(Box::new(sim_end), config).unwrap();
            let handle = sim.handle();
            let s = stop.clone();
            let sim = std::thread::spawn(move || sim.run(s));
            Self {
                bus,
                rig,
                stop,
                sim: Some(sim),
                handle,
                seen: Vec::new(),
                settle,
                syncs: 0,
            }
        }

        fn send(&mut self, f: Frame) {
            if f.id() == self.rig.sync_cob_id {
                self.syncs += 1;
            }
            self.bus.send(&f).unwrap();
        }

        /// The next frame with COB-ID `id` (others are kept in `seen`).
        fn expect(&mut self, id: u16) -> Frame {
            let deadline = Instant::now() + WAIT;
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                match self.bus.recv(left).unwrap() {
                    Some(Incoming::Frame(f)) if f.id() == id => return f,
                    Some(Incoming::Frame(f)) => self.seen.push(f),
                    Some(Incoming::Error(_)) => {}
                    None => panic!("no frame {id:#05x} within {WAIT:?}; seen {:?}", self.seen),
                }
            }
        }

        fn write(&mut self, node: u8, a: Address, v: Value) -> Result<(), AbortCode> {
            let seen = &mut self.seen;
            let r = SdoClient::default().write(&mut self.bus, node, a, v, &mut |i| {
                if let Incoming::Frame(f) = i {
                    seen.push(f)
                }
            });
            r.map_err(|e| match e {
                SdoError::Abort { code, .. } => code,
                e => panic!("{e}"),
            })
        }

        fn read(&mut self, node: u8, a: Address) -> Result<Value, AbortCode> {
            let seen = &mut self.seen;
            let r = SdoClient::default().read(&mut self.bus, node, a, &mut |i| {
                if let Incoming::Frame(f) = i {
                    seen.push(f)
                }
            });
            r.map_err(|e| match e {
                SdoError::Abort { code, .. } => code,
                e => panic!("{e}"),
            })
        }

        fn sync(&mut self) -> Samples {
            self.send(Frame::new(self.rig.sync_cob_id, &[]).unwrap());
            let d1 = self.expect(cob::tpdo1(self.rig.drive_id));
            let d2 = self.expect(cob::tpdo2(self.rig.drive_id));
            let e = self.expect(cob::tpdo1(self.rig.encoder_id));
            assert_eq!(
                (d1.data().len(), d2.data().len(), e.data().len()),
                (6, 4, 4)
            );
            Samples {
                drive1: DriveTpdo1::decode(d1.data()).unwrap(),
                drive2: DriveTpdo2::decode(d2.data()).unwrap(),
                encoder: EncoderTpdo1::decode(e.data()).unwrap(),
            }
        }

        fn rpdo(&mut self, controlword: u16, target_rpm: i32) {
            let f = DriveRpdo1 {
                controlword,
                target_rpm,
            }
            .frame(cob::rpdo1(self.rig.drive_id));
            self.send(f);
        }

        /// Reset communication, mode 9, start, enable over RPDO1 and SYNCs; returns the
        /// samples of the first SYNC in Operation enabled. The RPDO timeout is then
        /// [`LENIENT_MS`]: the tests that are not about it give this master room on a
        /// loaded host (test threads in parallel stall for tens of ms).
        fn bring_up(&mut self) -> Samples {
            let (drive, encoder) = (self.rig.drive_id, self.rig.encoder_id);
            self.send(NmtCommand::ResetCommunication.frame(0));
            self.expect(cob::heartbeat(drive));
            self.expect(cob::heartbeat(encoder));
            self.write(drive, od::MODES_OF_OPERATION, Value::i8(9))
                .unwrap();
            self.send(NmtCommand::Start.frame(0));
            let mut s = self.sync();
            let mut steps = 0;
            while State::from_statusword(s.drive1.statusword) != Some(State::OperationEnabled) {
                let state = State::from_statusword(s.drive1.statusword).unwrap();
                self.rpdo(state.next_towards_enabled().unwrap(), 0);
                // Free run latches at its own ticks: give it a few.
                std::thread::sleep(self.settle);
                s = self.sync();
                steps += 1;
                assert!(steps <= 3, "stuck in {state}");
            }
            self.rpdo_timeout(LENIENT_MS);
            s
        }

        /// The frames the simulator sends from now until it answers an SDO upload of
        /// 0x1000 (so, before it handles anything sent after); the answer is not
        /// included.
        fn fence(&mut self) -> Vec<Frame> {
            self.seen.clear();
            self.send(Request::Upload(od::DEVICE_TYPE).frame(self.rig.drive_id));
            let answer = cob::sdo_tx(self.rig.drive_id);
            let mut got = Vec::new();
            loop {
                let f = self.expect_any();
                if f.id() == answer {
                    return got;
                }
                got.push(f);
            }
        }

        fn expect_any(&mut self) -> Frame {
            match self.bus.recv(WAIT).unwrap() {
                Some(Incoming::Frame(f)) => f,
                other => panic!("no frame within {WAIT:?}: {other:?}"),
            }
        }

        /// A SYNC and every frame it brought.
        fn sync_frames(&mut self) -> Vec<Frame> {
            self.send(Frame::new(self.rig.sync_cob_id, &[]).unwrap());
            self.fence()
        }

        /// Injects `i` so that it acts before the next frame sent; returns the frames
        /// sent meanwhile (an injected EMCY among them).
        fn inject(&mut self, i: impl Into<Injection>) -> Vec<Frame> {
            assert!(self.handle.inject(i));
            // The injection is taken at the top of the simulator's loop: at the latest
            // after it handled the first fence's request, so before the second's.
            let mut got = self.fence();
            got.extend(self.fence());
            got
        }

        /// One period of a live master: RPDO1 with `target_rpm`, then the SYNC.
        fn cycle(&mut self, target_rpm: i32) -> Samples {
            self.rpdo(Controlword::ENABLE_OPERATION, target_rpm);
            self.sync()
        }

        /// Sets the RPDO timeout 0x2000, ms.
        fn rpdo_timeout(&mut self, ms: u16) {
            self.write(self.rig.drive_id, RPDO_TIMEOUT_MS, Value::u16(ms))
                .unwrap();
        }

        fn finish(mut self) -> SimSummary {
            self.stop.store(true, Ordering::Relaxed);
            self.sim.take().unwrap().join().unwrap().unwrap()
        }
    }

    #[test]
    fn handshake_sdo_and_enable_over_pdos() {
        let mut m = Master::start(SimConfig::default());
        m.expect(0x701);
        m.expect(0x702);
        m.send(NmtCommand::ResetCommunication.frame(0));
        assert_eq!(m.expect(0x701).data(), &[0x00]);
        assert_eq!(m.expect(0x702).data(), &[0x00]);

        assert_eq!(m.read(1, od::MODES_OF_OPERATION_DISPLAY), Ok(Value::i8(0)));
        m.write(1, od::MODES_OF_OPERATION, Value::i8(9)).unwrap();
        assert_eq!(m.read(1, od::MODES_OF_OPERATION_DISPLAY), Ok(Value::i8(9)));
        m.write(1, od::PRODUCER_HEARTBEAT_MS, Value::u16(100))
            .unwrap();
        m.write(2, od::PRODUCER_HEARTBEAT_MS, Value::u16(100))
            .unwrap();
        assert_eq!(
            m.read(1, od::VENDOR_ID),
            Ok(Value::u32(crate::dictionary::VENDOR_ID))
        );
        assert_eq!(
            m.read(2, od::PRODUCT_CODE),
            Ok(Value::u32(crate::dictionary::ENCODER_PRODUCT))
        );
        let sw = m.read(1, od::STATUSWORD).unwrap().as_u32() as u16;
        assert_eq!(State::from_statusword(sw), Some(State::SwitchOnDisabled));
        m.write(1, od::CONSUMER_HEARTBEAT_1, Value::u32(0x7F_0064))
            .unwrap();
        assert_eq!(
            m.read(1, od::CONSUMER_HEARTBEAT_1),
            Ok(Value::u32(0x7F_0064))
        );

        let unknown = Address {
            index: 0x2100,
            sub: 0,
        };
        assert_eq!(m.read(1, unknown), Err(AbortCode::NO_OBJECT));
        let bad_sub = Address {
            index: 0x1018,
            sub: 7,
        };
        assert_eq!(m.read(1, bad_sub), Err(AbortCode::NO_SUBINDEX));
        assert_eq!(
            m.write(1, od::STATUSWORD, Value::u16(0)),
            Err(AbortCode::READ_ONLY)
        );
        assert_eq!(
            m.write(1, od::MODES_OF_OPERATION, Value::i8(3)),
            Err(AbortCode::INVALID_VALUE)
        );
        assert_eq!(
            m.write(1, od::TARGET_VELOCITY, Value::u16(1)),
            Err(AbortCode::LENGTH_MISMATCH)
        );
        assert_eq!(m.read(2, od::CONTROLWORD), Err(AbortCode::NO_OBJECT));
        // A block download (not implemented) is refused, not answered as expedited.
        m.send(Request::Unsupported(od::TARGET_VELOCITY).frame(1));
        let f = m.expect(0x581);
        assert_eq!(
            sea_canopen::sdo::Response::decode(f.data()),
            Some(sea_canopen::sdo::Response::Abort(
                od::TARGET_VELOCITY,
                AbortCode::COMMAND_SPECIFIER
            ))
        );

        // Heartbeats every 100 ms, in pre-operational.
        let hb = m.expect(0x701);
        assert_eq!(hb.data(), &[0x7F]);

        // No PDOs before NMT start: a SYNC then a start; the first TPDO is after it.
        m.send(Frame::new(0x080, &[]).unwrap());
        m.send(NmtCommand::Start.frame(0));
        let s = m.sync();
        assert_eq!(
            State::from_statusword(s.drive1.statusword),
            Some(State::SwitchOnDisabled)
        );
        assert_ne!(s.drive1.statusword & 0x0200, 0, "remote bit");
        for (cw, want) in [
            (Controlword::SHUTDOWN, State::ReadyToSwitchOn),
            (Controlword::SWITCH_ON, State::SwitchedOn),
            (Controlword::ENABLE_OPERATION, State::OperationEnabled),
        ] {
            m.rpdo(cw, 0);
            let s = m.sync();
            assert_eq!(State::from_statusword(s.drive1.statusword), Some(want));
        }
        let summary = m.finish();
        assert_eq!(summary.drive_state, State::OperationEnabled);
        assert_eq!(summary.drive_nmt, NmtState::Operational);
        assert_eq!((summary.syncs, summary.steps, summary.rpdos), (5, 5, 3));
        assert_eq!(summary.sdo_aborts, 7);
    }

    /// A target sent after the samples of SYNC k is latched at SYNC k+1 and first seen
    /// in the samples of SYNC k+2, and the samples are exactly the mechanics fed the
    /// command from k+1 on.
    #[test]
    fn a_target_acts_one_sample_late() {
        // Without backlash: the winch follows the motor at once.
        let mut m = Master::start(SimConfig::default().ideal_sensors());
        m.bring_up();
        let rig = m.rig.clone();
        let target = rig.target_rpm(20.0);
        let quiet = m.sync(); // SYNC k
        assert_eq!(quiet.drive2.velocity_rpm, 0);
        m.rpdo(Controlword::ENABLE_OPERATION, target);
        let k1 = m.sync();
        assert_eq!(
            (k1.drive1.position_inc, k1.drive2.velocity_rpm),
            (0, 0),
            "latched at k+1, not yet moved"
        );
        let mut got = vec![k1];
        for _ in 0..20 {
            // The same target every period, as a master does (the RPDO watchdog).
            got.push(m.cycle(target));
        }
        assert_ne!(got[1].drive2.velocity_rpm, 0, "moving at k+2");

        let model = DriveModel::new(&rig.plant).unwrap();
        let mut mech = Mechanics::new(&model, rig.dt_s(), 0.0).unwrap();
        let u = rig.omega_d_rad_s(target.into());
        for (n, s) in got.iter().enumerate() {
            // Sample k+1+n follows n periods of the command set at k+1.
            if n > 0 {
                mech.step(u);
            }
            let want = mech.sample();
            assert_eq!(
                s.drive1.position_inc,
                rig.position_inc(want.phi_m_rad),
                "n={n}"
            );
            assert_eq!(
                s.drive2.velocity_rpm,
                rig.motor_rpm(want.motor_rate_rad_s),
                "n={n}"
            );
        }
        assert!(got.last().unwrap().drive1.position_inc != 0);
        m.finish();
    }

    /// The hand starts at the first SYNC in Operation enabled.
    #[test]
    fn motion_time_starts_at_enable() {
        let motion = Motion::Sine {
            hz: 2.0,
            amplitude_rad: 0.5,
        };
        let mut m = Master::start(SimConfig {
            motion: motion.clone(),
            ..SimConfig::default().ideal_sensors()
        });
        let first = m.bring_up();
        assert_eq!(
            first.encoder.position_um,
            m.rig.position_um(motion.phi_h(0.0))
        );
        for n in 1..=50 {
            let s = m.sync();
            let t = n as f64 * m.rig.dt_s();
            assert_eq!(s.encoder.position_um, m.rig.position_um(motion.phi_h(t)));
        }
        let summary = m.finish();
        assert!((summary.motion_time_s - 0.05).abs() < 1e-12, "{summary}");
    }

    fn scripted_run(config: SimConfig) -> Vec<Samples> {
        let mut m = Master::start(config);
        let mut out = vec![m.bring_up()];
        for k in 0..300 {
            // A crude stiffness-like law on the samples, so the loop is closed.
            let s = *out.last().unwrap();
            let phi_m = m.rig.phi_m_rad(s.drive1.position_inc);
            let phi_h = m.rig.phi_h_rad(s.encoder.position_um);
            let omega = -2.0 * (phi_m - 0.4 * phi_h) + if k > 150 { 1.0 } else { 0.0 };
            m.rpdo(Controlword::ENABLE_OPERATION, m.rig.target_rpm(omega));
            out.push(m.sync());
        }
        m.finish();
        out
    }

    #[test]
    fn the_sensors_are_the_rig_files_unless_overridden() {
        let c = SimConfig::default();
        assert_eq!(c.sensors(), Sensors::default());
        let mut rig = Rig::default();
        rig.sensors.encoder_noise_um = 2.0;
        let c = SimConfig {
            rig,
            backlash_rad: Some(0.0),
            ..SimConfig::default()
        };
        let s = c.sensors();
        assert_eq!(
            (s.encoder_noise_um, s.encoder_resolution_um, s.backlash_rad),
            (2.0, 1.0, 0.0)
        );
        assert_eq!(
            SimConfig::default().ideal_sensors().sensors(),
            Sensors {
                encoder_resolution_um: 0.0,
                ..Sensors::IDEAL
            }
        );
        // The rig's noise reaches the encoder's readings of a still hand.
        let mut m = Master::start(SimConfig {
            motion: Motion::Sine {
                hz: 0.0,
                amplitude_rad: 0.0,
            },
            ..c
        });
        m.bring_up();
        let readings: Vec<i32> = (0..200).map(|_| m.sync().encoder.position_um).collect();
        let spread = readings.iter().max().unwrap() - readings.iter().min().unwrap();
        assert!((4..=20).contains(&spread), "{readings:?}");
        m.finish();
    }

    /// A still winch against an arm driven by its reference: the handle follows the
    /// reference through the arm's stiffness against the cable spring's `Ks/r^2`, the
    /// encoder reports the arm's handle, and the energy the winch delivers stays within
    /// what the cable spring can store.
    #[test]
    fn an_arm_moves_the_handle_and_the_summary_reports_its_energy() {
        let amp = 0.2;
        let arm = Arm {
            mass_kg: 1.0,
            damping_n_s_per_m: 5.0,
            stiffness_n_per_m: 200.0,
        };
        let mut m = Master::start(SimConfig {
            motion: Motion::Sine {
                hz: 0.5,
                amplitude_rad: amp,
            },
            arm: Some(arm),
            ..SimConfig::default().ideal_sensors()
        });
        m.bring_up();
        let (mut peak, mut peak_all) = (0i32, 0i32);
        for k in 0..3000 {
            let s = m.cycle(0);
            peak_all = peak_all.max(s.encoder.position_um.abs());
            if k >= 1500 {
                // After the start's transient (zeta wn = 2.5 /s).
                peak = peak.max(s.encoder.position_um.abs());
            }
        }
        let rig = m.rig.clone();
        let summary = m.finish();
        // x = k x_ref / (k + Ks/r^2 - m w^2): 200/1120 of the reference, 0.9 % more at
        // 0.5 Hz (the damping changes it by 1e-5).
        let plant = &rig.plant;
        let ks_x = plant.damping_at_handle(plant.ks_nm_per_rad);
        let w = std::f64::consts::PI;
        let want = 200.0 / (200.0 + ks_x - w * w) * f64::from(rig.position_um(amp));
        assert!(
            (f64::from(peak) - want).abs() < 0.01 * want,
            "{peak} um vs {want}"
        );
        let h = summary.hand.clone().expect("a hand report");
        assert_eq!(h.arm, arm);
        assert_eq!(h.seconds.len(), 3, "{h:?}");
        // The winch held still: F = -Ks_x x, so the energy delivered is minus what the
        // hand stored in the cable spring, E = -(Ks_x / 2) x^2 <= 0, down to the peak's
        // (in the start's transient).
        let stored = 0.5 * ks_x * (f64::from(peak_all) * 1e-6).powi(2);
        assert!(h.max_energy_j.abs() < 1e-12, "{h:?}");
        assert!(
            (h.min_energy_j + stored).abs() < 0.03 * stored,
            "{h:?} vs {stored}"
        );
        assert!(
            summary.to_string().contains("energy to the hand"),
            "{summary}"
        );
    }

    #[test]
    fn runs_are_deterministic() {
        let config = SimConfig {
            noise_um: Some(3.0),
            backlash_rad: Some(0.002),
            disturbance: Some(Disturbance::Sine {
                hz: 3.0,
                amplitude_rad_s: 0.5,
            }),
            seed: 7,
            ..SimConfig::default()
        };
        let a = scripted_run(config.clone());
        let b = scripted_run(config.clone());
        assert_eq!(a, b);
        assert!(a.iter().any(|s| s.drive1.position_inc != 0));
        let c = scripted_run(SimConfig { seed: 8, ..config });
        assert_ne!(a, c, "the seed drives the noise");
    }

    #[test]
    fn faults_quick_stops_and_pdo_errors_send_emcys() {
        let mut m = Master::start(SimConfig::default());
        m.bring_up();
        m.rpdo(Controlword::ENABLE_OPERATION, m.rig.target_rpm(10.0));
        m.sync();
        // A 2-byte RPDO1 is not processed: EMCY 0x8210.
        m.send(Frame::new(0x201, &[0x0F, 0x00]).unwrap());
        let e = Emcy::decode(m.expect(0x081).data()).unwrap();
        assert_eq!(e.code, EMCY_PDO_LENGTH);
        m.rpdo(Controlword::QUICK_STOP, 0);
        let s = m.sync();
        assert_eq!(
            State::from_statusword(s.drive1.statusword),
            Some(State::QuickStopActive)
        );
        // The command is zero within 10 ms; the velocity loop (V's poles, about 76 rad/s
        // at 0.53 damping) settles within 0.3 s, and the winch then stays put.
        let mut s = s;
        for _ in 0..(0.3 * m.rig.rate_hz) as usize {
            s = m.sync();
        }
        assert_ne!(s.drive1.position_inc, 0, "it had moved");
        assert_eq!(s.drive1.position_inc, m.sync().drive1.position_inc);
        assert_eq!(m.sync().drive2.velocity_rpm, 0);
        assert!(m.handle.inject(NodeFault::DriveFault {
            code: Emcy::OVERCURRENT
        }));
        let e = Emcy::decode(m.expect(0x081).data()).unwrap();
        assert_eq!((e.code, e.register), (Emcy::OVERCURRENT, 0x03));
        assert_eq!(
            State::from_statusword(m.sync().drive1.statusword),
            Some(State::Fault)
        );
        assert_eq!(m.read(1, od::ERROR_REGISTER), Ok(Value::u8(0x03)));
        m.rpdo(Controlword::FAULT_RESET, 0);
        m.seen.clear();
        m.sync();
        // The error reset EMCY goes out at the SYNC that latches the reset, before the
        // TPDOs.
        let reset = m.seen.iter().find(|f| f.id() == 0x081).expect("EMCY");
        assert_eq!(Emcy::decode(reset.data()).unwrap().code, 0);
        let summary = m.finish();
        assert_eq!(summary.drive_state, State::SwitchOnDisabled);
        assert_eq!(summary.emcys, 3);
    }

    /// Free run steps on the simulator's own clock; a SYNC only samples.
    #[test]
    fn free_run_steps_on_its_own_clock() {
        let mut m = Master::start(SimConfig {
            free_run: true,
            ..SimConfig::default()
        });
        m.bring_up();
        m.rpdo(Controlword::ENABLE_OPERATION, m.rig.target_rpm(5.0));
        std::thread::sleep(Duration::from_millis(100));
        let a = m.sync();
        assert_ne!(a.drive1.position_inc, 0, "moved without SYNCs");
        let summary = m.finish();
        assert!(summary.steps > summary.syncs, "{summary}");
    }

    #[test]
    fn refuses_bad_options_and_ends_when_the_bus_closes() {
        let (_, sim_end) = MemoryBus::pair();
        let e = Simulator::new(
            Box::new(sim_end),
            SimConfig {
                noise_um: Some(-1.0),
                ..SimConfig::default()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("--noise"), "{e}");
        // The same checks without a bus.
        let e = SimConfig {
            backlash_rad: Some(f64::NAN),
            ..SimConfig::default()
        }
        .check()
        .unwrap_err();
        assert!(e.to_string().contains("--backlash"), "{e}");
        SimConfig::default().check().unwrap();
        let (master, sim_end) = MemoryBus::pair();
        drop(master);
        let summary = Simulator::new(Box::new(sim_end), SimConfig::default())
            .unwrap()
            .run(Arc::new(AtomicBool::new(false)))
            .unwrap();
        assert_eq!(summary.syncs, 0);
    }

    fn emcy_codes(frames: &[Frame], cob: u16) -> Vec<u16> {
        frames
            .iter()
            .filter(|f| f.id() == cob)
            .map(|f| Emcy::decode(f.data()).unwrap().code)
            .collect()
    }

    fn state_of(s: &Samples) -> State {
        State::from_statusword(s.drive1.statusword).unwrap()
    }

    /// The master dies (no RPDO, no SYNC): the drive quick-stops on the wall clock
    /// 0x2000 ms after the last RPDO, enters Fault and sends EMCY 0x8250; not before the
    /// first RPDO in Operation enabled armed it.
    #[test]
    fn the_drive_stops_on_its_own_when_the_master_dies() {
        let mut m = Master::start(SimConfig::default());
        assert_eq!(
            m.read(1, RPDO_TIMEOUT_MS),
            Ok(Value::u16(crate::dictionary::DEFAULT_RPDO_TIMEOUT_MS))
        );
        m.bring_up();
        // 100 ms rather than the default 20: this master is a test thread that a
        // loaded host may stall for tens of ms.
        m.rpdo_timeout(100);
        // Enabled, but no RPDO in Operation enabled yet: not armed.
        std::thread::sleep(Duration::from_millis(150));
        assert_eq!(emcy_codes(&m.fence(), 0x081), Vec::<u16>::new());
        let target = m.rig.target_rpm(20.0);
        for _ in 0..50 {
            assert_eq!(state_of(&m.cycle(target)), State::OperationEnabled);
        }
        let last_rpdo = Instant::now();
        m.rpdo(Controlword::ENABLE_OPERATION, target);
        // The master is dead from here.
        let e = Emcy::decode(m.expect(0x081).data()).unwrap();
        let after = last_rpdo.elapsed();
        assert_eq!((e.code, e.register), (Emcy::RPDO_TIMEOUT, 0x11));
        // Not early; late only by the host's scheduling.
        assert!(
            after >= Duration::from_millis(100) && after < Duration::from_secs(1),
            "EMCY {after:?} after the last RPDO"
        );
        // Without SYNCs no period ramps it down: Fault after the quick-stop time.
        std::thread::sleep(Duration::from_millis(30));
        let sw = m.read(1, od::STATUSWORD).unwrap().as_u32() as u16;
        assert_eq!(State::from_statusword(sw), Some(State::Fault));
        assert_eq!(m.read(1, od::ERROR_REGISTER), Ok(Value::u8(0x11)));
        // A master that comes back finds it stopped and in Fault until a reset.
        let s = m.cycle(target);
        assert_eq!(state_of(&s), State::Fault);
        m.rpdo(Controlword::FAULT_RESET, 0);
        assert_eq!(state_of(&m.sync()), State::SwitchOnDisabled);
        let summary = m.finish();
        assert_eq!((summary.rpdo_timeouts, summary.heartbeat_timeouts), (1, 0));
    }

    /// SYNCs go on but the RPDOs stop (the master's loop stalled): SYNC-locked, the
    /// drive counts SYNC periods and trips at the same SYNC every run; 0x2000 is
    /// written by SDO.
    #[test]
    fn missing_rpdos_between_syncs_trip_after_the_timeout_in_periods() {
        let mut m = Master::start(SimConfig::default());
        m.bring_up();
        // 500 ms: 500 periods at 1 kHz (and room on the wall clock for a slow host).
        m.rpdo_timeout(500);
        let target = m.rig.target_rpm(10.0);
        for _ in 0..20 {
            m.cycle(target);
        }
        m.seen.clear();
        for k in 1..500 {
            let s = m.sync();
            assert_eq!(state_of(&s), State::OperationEnabled, "period {k}");
        }
        assert_eq!(emcy_codes(&m.seen, 0x081), Vec::<u16>::new());
        let s = m.sync();
        assert_eq!(state_of(&s), State::FaultReactionActive);
        assert_eq!(emcy_codes(&m.seen, 0x081), vec![Emcy::RPDO_TIMEOUT]);
        // The quick-stop ramp, then Fault at zero command; the motor comes to rest.
        let mut n = 0;
        let mut s = s;
        while state_of(&s) == State::FaultReactionActive {
            s = m.sync();
            n += 1;
            assert!(n <= 11, "still reacting after {n} periods");
        }
        assert_eq!(state_of(&s), State::Fault);
        for _ in 0..300 {
            s = m.sync();
        }
        assert_eq!(s.drive2.velocity_rpm, 0);
        let summary = m.finish();
        assert_eq!(summary.rpdo_timeouts, 1);
        assert_eq!(summary.drive_state, State::Fault);
    }

    /// The consumer heartbeat 0x1016:01 = 0x7F << 16 | 400 ms: once the master's
    /// heartbeat 0x77F was seen, its absence for 400 ms faults the drive (EMCY 0x8130),
    /// even while RPDOs and SYNCs go on. (Long times: the master is a test thread.)
    #[test]
    fn a_missing_master_heartbeat_faults_the_drive() {
        let mut m = Master::start(SimConfig::default());
        m.bring_up();
        m.write(1, od::CONSUMER_HEARTBEAT_1, Value::u32(0x007F_0190))
            .unwrap();
        let target = m.rig.target_rpm(5.0);
        // Not armed before the first heartbeat.
        std::thread::sleep(Duration::from_millis(450));
        let heartbeat = NmtState::Operational.heartbeat(0x7F);
        let start = Instant::now();
        let mut last_hb = start - Duration::from_secs(1);
        while start.elapsed() < Duration::from_millis(500) {
            if last_hb.elapsed() >= Duration::from_millis(20) {
                // The time before the send: the simulator cannot see it earlier.
                last_hb = Instant::now();
                m.send(heartbeat);
            }
            assert_eq!(state_of(&m.cycle(target)), State::OperationEnabled);
            std::thread::sleep(Duration::from_millis(1));
        }
        assert_eq!(emcy_codes(&m.seen, 0x081), Vec::<u16>::new());
        // The heartbeat stops; the loop goes on.
        let stopped = Instant::now();
        let mut s = m.cycle(target);
        while state_of(&s) == State::OperationEnabled {
            assert!(stopped.elapsed() < Duration::from_secs(3), "no reaction");
            std::thread::sleep(Duration::from_millis(1));
            s = m.cycle(target);
        }
        let after = last_hb.elapsed();
        assert_eq!(emcy_codes(&m.seen, 0x081), vec![Emcy::HEARTBEAT]);
        assert!(after >= Duration::from_millis(400), "{after:?}");
        for _ in 0..20 {
            s = m.cycle(target);
        }
        assert_eq!(state_of(&s), State::Fault);
        let summary = m.finish();
        assert_eq!((summary.heartbeat_timeouts, summary.rpdo_timeouts), (1, 0));
    }

    fn ids(frames: &[Frame]) -> Vec<u16> {
        frames.iter().map(|f| f.id()).collect()
    }

    /// Drop (burst and rate), duplicate, corrupt and flood, as a master sees them.
    #[test]
    fn injected_tpdo_faults_reach_the_bus() {
        let mut m = Master::start(SimConfig::default());
        m.bring_up();
        let all = vec![0x181, 0x281, 0x182];
        assert_eq!(ids(&m.sync_frames()), all);
        m.inject(BusFault::DropBurst { cycles: 2 });
        assert_eq!(ids(&m.sync_frames()), Vec::<u16>::new());
        assert_eq!(ids(&m.sync_frames()), Vec::<u16>::new());
        assert_eq!(ids(&m.sync_frames()), all);
        m.inject(BusFault::DropRate { rate: 1.0 });
        assert_eq!(ids(&m.sync_frames()), Vec::<u16>::new());
        m.inject(BusFault::DropRate { rate: 0.0 });
        assert_eq!(ids(&m.sync_frames()), all);
        m.inject(BusFault::Duplicate { cycles: 1 });
        assert_eq!(
            ids(&m.sync_frames()),
            vec![0x181, 0x181, 0x281, 0x281, 0x182, 0x182]
        );
        m.inject(BusFault::Corrupt {
            kind: Corruption::Dlc,
            cycles: 1,
        });
        let f = m.sync_frames();
        assert_eq!(ids(&f), all);
        let lens: Vec<usize> = f.iter().map(|f| f.data().len()).collect();
        assert_eq!(lens, vec![5, 3, 3], "one byte short");
        m.inject(BusFault::Corrupt {
            kind: Corruption::Payload,
            cycles: 1,
        });
        let f = m.sync_frames();
        let lens: Vec<usize> = f.iter().map(|f| f.data().len()).collect();
        assert_eq!(lens, vec![6, 4, 4], "the right length");
        let clean = m.sync();
        let corrupted = EncoderTpdo1::decode(f[2].data()).unwrap();
        assert_ne!(corrupted, clean.encoder, "random bytes");
        m.inject(BusFault::Flood {
            frames: 40,
            cycles: 2,
        });
        for _ in 0..2 {
            let f = m.sync_frames();
            assert_eq!(ids(&f[..3]), all);
            assert_eq!(f.len(), 43);
            assert!(f[3..].iter().all(|f| FLOOD_IDS.contains(&f.id())));
        }
        assert_eq!(ids(&m.sync_frames()), all);
        let summary = m.finish();
        assert_eq!(
            (
                summary.faults.dropped,
                summary.faults.duplicated,
                summary.faults.corrupted,
                summary.faults.flood_frames
            ),
            (9, 3, 6, 80)
        );
        assert_eq!(summary.faults.injections, 7);
        assert!(summary.to_string().contains("dropped 9"), "{summary}");
    }

    /// Delay sends stale encoder values late; a glitch jumps the reported position for
    /// its cycles; both as a master sees them, against the motion.
    #[test]
    fn delays_and_glitches_show_in_the_encoder_values() {
        let motion = Motion::Sine {
            hz: 2.0,
            amplitude_rad: 0.5,
        };
        let mut m = Master::start(SimConfig {
            motion: motion.clone(),
            ..SimConfig::default().ideal_sensors()
        });
        m.bring_up();
        let rig = m.rig.clone();
        let want = |n: u32| rig.position_um(motion.phi_h(f64::from(n) * rig.dt_s()));
        let encoder = |f: &[Frame]| -> Vec<i32> {
            f.iter()
                .filter(|f| f.id() == 0x182)
                .map(|f| EncoderTpdo1::decode(f.data()).unwrap().position_um)
                .collect()
        };
        m.inject(BusFault::Delay {
            node: NodeRole::Encoder,
            cycles: 2,
        });
        // Motion step n = 1, 2, ...: the encoder's value of step n comes at n + 2.
        let f1 = m.sync_frames();
        assert_eq!((ids(&f1), encoder(&f1)), (vec![0x181, 0x281], vec![]));
        assert_eq!(encoder(&m.sync_frames()), Vec::<i32>::new());
        assert_eq!(encoder(&m.sync_frames()), vec![want(1)]);
        assert_eq!(encoder(&m.sync_frames()), vec![want(2)]);
        m.inject(BusFault::Delay {
            node: NodeRole::Encoder,
            cycles: 0,
        });
        // What was held goes out at once, then the fresh value.
        assert_eq!(encoder(&m.sync_frames()), vec![want(3), want(4), want(5)]);
        m.inject(NodeFault::Glitch {
            um: 5000,
            cycles: 2,
        });
        assert_eq!(encoder(&m.sync_frames()), vec![want(6) + 5000]);
        assert_eq!(encoder(&m.sync_frames()), vec![want(7) + 5000]);
        assert_eq!(encoder(&m.sync_frames()), vec![want(8)]);
        // Scheduled: a glitch at motion time 15 ms, a burst at the SYNC after next.
        let syncs = m.syncs;
        assert!(m.handle.schedule("glitch:-300@t:0.015".parse().unwrap()));
        let burst = format!("burst:1@sync:{}", syncs + 2).parse().unwrap();
        assert!(m.handle.schedule(burst));
        m.fence();
        assert_eq!(encoder(&m.sync_frames()), vec![want(9)]);
        assert_eq!(ids(&m.sync_frames()), Vec::<u16>::new(), "the burst");
        for n in 11..15 {
            assert_eq!(encoder(&m.sync_frames()), vec![want(n)]);
        }
        assert_eq!(encoder(&m.sync_frames()), vec![want(15) - 300]);
        assert_eq!(encoder(&m.sync_frames()), vec![want(16)]);
        m.finish();
    }

    /// Heartbeats stop and resume per node; EMCYs from either node; the drive falls
    /// out of Operation enabled.
    #[test]
    fn heartbeats_emcys_and_leaving_operation() {
        let mut m = Master::start(SimConfig::default());
        m.bring_up();
        for node in [1, 2] {
            m.write(node, od::PRODUCER_HEARTBEAT_MS, Value::u16(10))
                .unwrap();
        }
        let heartbeats = |m: &mut Master| {
            m.seen.clear();
            // About 15 each at 10 ms; at least one on a loaded host, where the
            // simulator may only wake for the fence and send the due ones after its
            // answer (hence two fences).
            std::thread::sleep(Duration::from_millis(150));
            let mut f = m.fence();
            f.extend(m.fence());
            (
                f.iter().filter(|f| f.id() == 0x701).count(),
                f.iter().filter(|f| f.id() == 0x702).count(),
            )
        };
        let (d, e) = heartbeats(&mut m);
        assert!(d >= 1 && e >= 1, "{d} {e}");
        m.inject(NodeFault::Heartbeat {
            node: NodeRole::Drive,
            on: false,
        });
        let (d, e) = heartbeats(&mut m);
        assert!(d == 0 && e >= 1, "{d} {e}");
        m.inject("heartbeat encoder off".parse::<Injection>().unwrap());
        assert_eq!(heartbeats(&mut m), (0, 0));
        m.inject(Injection::Clear);
        let (d, e) = heartbeats(&mut m);
        assert!(d >= 1 && e >= 1, "{d} {e}");

        let f = m.inject("emcy encoder 0x5000".parse::<Injection>().unwrap());
        assert_eq!(emcy_codes(&f, 0x082), vec![0x5000]);
        let e = f.iter().find(|f| f.id() == 0x082).unwrap();
        assert_eq!(Emcy::decode(e.data()).unwrap().register, 0x81);

        let target = m.rig.target_rpm(10.0);
        m.cycle(target);
        m.cycle(target);
        m.inject(NodeFault::LeaveOperation {
            to: LeaveTo::QuickStop,
        });
        let s = m.cycle(target);
        assert_eq!(state_of(&s), State::QuickStopActive);
        m.rpdo(Controlword::DISABLE_VOLTAGE, 0);
        m.sync();
        m.bring_up();
        m.inject("leave-operation".parse::<Injection>().unwrap());
        for _ in 0..3 {
            let s = m.cycle(target);
            assert_eq!(state_of(&s), State::SwitchOnDisabled, "stays out");
        }
        let summary = m.finish();
        assert_eq!(summary.drive_state, State::SwitchOnDisabled);
        assert_eq!(summary.emcys, 1);
    }

    /// `slow`: every SYNC is answered late; the drive's RPDO watchdog does not count
    /// the simulator's own delay, so a live master is not faulted.
    #[test]
    fn a_slow_simulator_answers_late_without_tripping_its_watchdog() {
        let mut m = Master::start(SimConfig::default());
        m.bring_up();
        // RPDOs come 400 ms apart, the timeout is 300 ms: only the simulator's own
        // sleep makes the gap.
        m.rpdo_timeout(300);
        let target = m.rig.target_rpm(5.0);
        m.cycle(target);
        m.inject(BusFault::Slow { ms: 400 });
        for _ in 0..3 {
            let t = Instant::now();
            let s = m.cycle(target);
            assert!(
                t.elapsed() >= Duration::from_millis(400),
                "{:?}",
                t.elapsed()
            );
            assert_eq!(state_of(&s), State::OperationEnabled);
        }
        m.inject("slow 0".parse::<Injection>().unwrap());
        m.cycle(target);
        let summary = m.finish();
        assert_eq!(summary.rpdo_timeouts, 0);
        // The cycle after `slow 0` was not slowed: the simulator's own count, not the
        // clock (a stalled host makes any cycle slow).
        assert_eq!(summary.faults.slowed_syncs, 3);
    }

    /// Free run: the mechanics go on on the simulator's clock, so a dead master's
    /// drive visibly ramps down and comes to rest after the RPDO timeout.
    #[test]
    fn a_free_running_drive_comes_to_rest_when_the_master_dies() {
        let mut m = Master::start(SimConfig {
            free_run: true,
            ..SimConfig::default()
        });
        m.bring_up();
        m.rpdo_timeout(100);
        let target = m.rig.target_rpm(20.0);
        for _ in 0..20 {
            m.cycle(target);
            std::thread::sleep(Duration::from_millis(2));
        }
        let moving = m.read(1, od::VELOCITY_ACTUAL).unwrap().as_u32() as i32;
        assert!(moving != 0, "moving before");
        // The master dies.
        let e = Emcy::decode(m.expect(0x081).data()).unwrap();
        assert_eq!(e.code, Emcy::RPDO_TIMEOUT);
        // The velocity loop settles within about 0.3 s of zero command.
        std::thread::sleep(Duration::from_millis(600));
        let sw = m.read(1, od::STATUSWORD).unwrap().as_u32() as u16;
        assert_eq!(State::from_statusword(sw), Some(State::Fault));
        assert_eq!(m.read(1, od::VELOCITY_ACTUAL), Ok(Value::i32(0)));
        let summary = m.finish();
        assert_eq!(summary.rpdo_timeouts, 1);
        assert!(summary.steps > summary.syncs + 500, "{summary}");
    }

    fn at(index: u16, sub: u8) -> Address {
        Address { index, sub }
    }

    #[test]
    fn the_pdos_follow_their_configured_cob_ids_and_mappings() {
        let mut m = Master::start(SimConfig::default());
        m.bring_up();
        // Drive TPDO2 disabled; TPDO1 remapped to the statusword alone on 0x191.
        m.write(1, at(0x1801, 1), Value::u32(0x8000_0281)).unwrap();
        m.write(1, at(0x1800, 1), Value::u32(0x8000_0181)).unwrap();
        m.write(1, at(0x1A00, 0), Value::u8(0)).unwrap();
        m.write(1, at(0x1A00, 1), Value::u32(0x6041_0010)).unwrap();
        m.write(1, at(0x1A00, 0), Value::u8(1)).unwrap();
        m.write(1, at(0x1800, 1), Value::u32(0x191)).unwrap();
        // RPDO1 on 0x301, target velocity first.
        m.write(1, at(0x1400, 1), Value::u32(0x8000_0201)).unwrap();
        m.write(1, at(0x1600, 0), Value::u8(0)).unwrap();
        m.write(1, at(0x1600, 1), Value::u32(0x60FF_0020)).unwrap();
        m.write(1, at(0x1600, 2), Value::u32(0x6040_0010)).unwrap();
        m.write(1, at(0x1600, 0), Value::u8(2)).unwrap();
        m.write(1, at(0x1400, 1), Value::u32(0x301)).unwrap();
        let frames = m.sync_frames();
        let got: Vec<String> = frames.iter().map(|f| f.to_string()).collect();
        assert!(got.contains(&"191#3702".to_string()), "{got:?}");
        assert!(
            !ids(&frames).contains(&0x281) && !ids(&frames).contains(&0x181),
            "{got:?}"
        );
        assert!(
            ids(&frames).contains(&0x182),
            "the encoder is unchanged: {got:?}"
        );
        // The new RPDO1 is the drive's, in its order; the old COB-ID is not (sent last,
        // it would win the latch).
        m.send(Frame::from_array(0x301, [0x10, 0, 0, 0, 0x0F, 0]));
        m.send(Frame::from_array(0x201, [0x0F, 0, 0x99, 0, 0, 0]));
        let _ = m.sync_frames();
        assert_eq!(m.read(1, od::TARGET_VELOCITY), Ok(Value::i32(16)));
        assert_eq!(m.read(1, od::CONTROLWORD), Ok(Value::u16(0x0F)));
        m.finish();
    }

    #[test]
    fn a_lost_master_is_handled_by_0x6007_and_0x605a() {
        // 0x6007 = 3 (quick stop), 0x605A = 2 (then Switch on disabled): the RPDO
        // deadline 0x1400:05 trips, EMCY, the ramp, then Switch on disabled, not Fault.
        let mut m = Master::start(SimConfig::default());
        m.bring_up();
        m.write(1, od::ABORT_CONNECTION_OPTION, Value::u16(3))
            .unwrap();
        m.write(1, od::QUICK_STOP_OPTION, Value::u16(2)).unwrap();
        m.write(1, od::RPDO1_EVENT_TIMER_MS, Value::u16(100))
            .unwrap();
        let target = m.rig.target_rpm(20.0);
        for _ in 0..20 {
            assert_eq!(state_of(&m.cycle(target)), State::OperationEnabled);
        }
        // No RPDO from here; SYNCs go on (a master whose loop stalled): the deadline in
        // periods trips at 100 periods.
        // (400: the ramp, then the motor settling into the drive's standstill window.)
        let mut states = Vec::new();
        for _ in 0..400 {
            states.push(state_of(&m.sync()));
        }
        let qs = states
            .iter()
            .position(|s| *s == State::QuickStopActive)
            .expect("a quick stop");
        assert!(
            (99..=101).contains(&qs),
            "quick stop at period {qs}: {states:?}"
        );
        assert_eq!(states.last(), Some(&State::SwitchOnDisabled), "{states:?}");
        assert!(!states.contains(&State::Fault), "{states:?}");
        assert_eq!(emcy_codes(&m.seen, 0x081), vec![Emcy::RPDO_TIMEOUT]);
        // A dead master sends no SYNC either: the quick stop ends on the wall clock.
        m.seen.clear();
        let mut s = m.sync();
        while state_of(&s) != State::OperationEnabled {
            m.rpdo(state_of(&s).next_towards_enabled().unwrap(), 0);
            s = m.sync();
        }
        m.cycle(target);
        let e = Emcy::decode(m.expect(0x081).data()).unwrap();
        assert_eq!(e.code, Emcy::RPDO_TIMEOUT);
        std::thread::sleep(Duration::from_millis(30));
        let sw = m.read(1, od::STATUSWORD).unwrap().as_u32() as u16;
        assert_eq!(State::from_statusword(sw), Some(State::SwitchOnDisabled));
        let summary = m.finish();
        assert_eq!(summary.rpdo_timeouts, 2);
        assert_eq!(summary.drive_state, State::SwitchOnDisabled);
    }
}
