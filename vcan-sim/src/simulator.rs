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
//! then keeps running. The disturbance `d(t)` is on the same clock, held over each
//! period, and acts only in Operation enabled.
//!
//! Heartbeats are sent on the wall clock every 0x1017 ms of each node (0, the default
//! until the driver configures it, is off). The bus is polled at least every 10 ms for
//! the stop flag.

use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use sea_driver::bus::{Bus, BusError, Incoming};
use sea_driver::canopen::cia402::State;
use sea_driver::canopen::cob;
use sea_driver::canopen::emcy::Emcy;
use sea_driver::canopen::nmt::{NmtCommand, NmtState};
use sea_driver::canopen::od;
use sea_driver::canopen::pdo::{DriveRpdo1, DriveTpdo1, DriveTpdo2, EncoderTpdo1};
use sea_driver::canopen::sdo::Request;
use sea_driver::frame::Frame;
use sea_driver::rig::{self, Rig};
use serde::Serialize;

use crate::dictionary::Dictionary;
use crate::drive::DriveApp;
use crate::encoder::Measurement;
use crate::motion::{Disturbance, Motion};
use crate::node::{Node, Reset};
use crate::physics::{DriveModel, Mechanics, PhysicsError, Sample};

/// The longest the loop waits on the bus before looking at the stop flag again.
pub const POLL: Duration = Duration::from_millis(10);

/// CiA 301 EMCY code "PDO not processed due to length error".
pub const EMCY_PDO_LENGTH: u16 = 0x8210;

/// What to simulate.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Node ids, COB-IDs, scalings, rate and the plant.
    pub rig: Rig,
    /// The hand's motion.
    pub motion: Motion,
    /// Standard deviation of the handle encoder's noise, um (0: off).
    pub noise_um: f64,
    /// Resolution of the handle encoder, um (0: the position value's 1 um).
    pub quantization_um: f64,
    /// Dead band between motor shaft and winch, rad (0: off).
    pub backlash_rad: f64,
    /// Input disturbance added to the velocity command.
    pub disturbance: Option<Disturbance>,
    /// Seed of the encoder noise.
    pub seed: u64,
    /// Step on the simulator's own clock instead of on SYNC.
    pub free_run: bool,
}

impl Default for SimConfig {
    /// The paper's rig, chirp 0 to 6 Hz of 1 rad over 10 s, no noise, no backlash, no
    /// disturbance, seed 1, SYNC-locked.
    fn default() -> Self {
        Self {
            rig: Rig::default(),
            motion: Motion::default(),
            noise_um: 0.0,
            quantization_um: 0.0,
            backlash_rad: 0.0,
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
}

/// Which simulated node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeRole {
    /// The drive (CiA 402).
    Drive,
    /// The handle encoder (CiA 406).
    Encoder,
}

/// Something injected into a running simulator through a [`SimHandle`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Injection {
    /// Send an EMCY from a node, changing nothing else.
    Emcy {
        /// The sender.
        node: NodeRole,
        /// The message.
        emcy: Emcy,
    },
    /// The drive faults with this EMCY error code: it stops, enters Fault, sets its
    /// error register 0x1001 and sends the EMCY.
    DriveFault {
        /// The EMCY error code (e.g. [`Emcy::OVERCURRENT`]).
        code: u16,
    },
}

/// Injects events into a running [`Simulator`] from another thread.
#[derive(Debug, Clone)]
pub struct SimHandle {
    tx: mpsc::Sender<Injection>,
}

impl SimHandle {
    /// Queues `i` for the simulator (acted on within one poll, 10 ms); `false` when the
    /// simulator has ended.
    pub fn inject(&self, i: Injection) -> bool {
        self.tx.send(i).is_ok()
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
        )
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
    motion_start: Option<u64>,
    tx: mpsc::Sender<Injection>,
    rx: mpsc::Receiver<Injection>,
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
        let rig = &config.rig;
        rig::check_rate(rig.rate_hz).map_err(SimError::Config)?;
        if rig.drive_id == rig.encoder_id {
            return Err(SimError::Config(format!(
                "the drive and the encoder both have node id {}; give them different ids in the rig file",
                rig.drive_id
            )));
        }
        check("the encoder noise (--noise)", "um", config.noise_um)?;
        check(
            "the quantization (--quantization)",
            "um",
            config.quantization_um,
        )?;
        check("the backlash (--backlash)", "rad", config.backlash_rad)?;
        let model = DriveModel::new(&rig.plant)?;
        let mech = Mechanics::new(&model, rig.dt_s(), config.backlash_rad)?;
        let (tx, rx) = mpsc::channel();
        let drive = Node::new(rig.drive_id, Dictionary::drive(rig));
        let encoder = Node::new(rig.encoder_id, Dictionary::encoder(rig));
        Ok(Self {
            app: DriveApp::new(rig),
            measurement: Measurement::new(config.noise_um, config.quantization_um, config.seed),
            sample: mech.sample(),
            mech,
            drive,
            encoder,
            motion_start: None,
            tx,
            rx,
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
            },
            closed: false,
            bus,
            config,
        })
    }

    /// A handle to inject EMCYs and faults while it runs.
    pub fn handle(&self) -> SimHandle {
        SimHandle {
            tx: self.tx.clone(),
        }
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
            while let Ok(i) = self.rx.try_recv() {
                self.inject(i);
            }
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
            match self.bus.recv(until.saturating_duration_since(now)) {
                Ok(Some(Incoming::Frame(f))) => {
                    self.stats.frames_in += 1;
                    self.handle_frame(&f);
                }
                Ok(Some(Incoming::Error(_))) => self.stats.error_frames += 1,
                Ok(None) => {}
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
            drive_state: self.app.state,
            drive_nmt: self.drive.nmt,
            encoder_nmt: self.encoder.nmt,
            sim_time_s: self.stats.steps as f64 * dt,
            motion_time_s: self.motion_time(),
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

    fn send_emcy(&mut self, role: NodeRole, e: Emcy) {
        let cob = match role {
            NodeRole::Drive => self.drive.emcy_cob(),
            NodeRole::Encoder => self.encoder.emcy_cob(),
        };
        self.stats.emcys += 1;
        self.send(e.frame(cob));
    }

    fn inject(&mut self, i: Injection) {
        match i {
            Injection::Emcy { node, emcy } => self.send_emcy(node, emcy),
            Injection::DriveFault { code } => {
                let e = self.app.fault(&mut self.drive.od, code);
                self.send_emcy(NodeRole::Drive, e);
            }
        }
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
            if !self.config.free_run {
                self.step();
            }
            self.send_tpdos();
        } else if id == cob::rpdo1(rig.drive_id) {
            if self.drive.operational() {
                match DriveRpdo1::decode(f.data()) {
                    Some(r) => {
                        self.stats.rpdos += 1;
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
            self.after_sdo(NodeRole::Drive, f.data(), resp);
            if let Some(e) = emcy {
                self.send_emcy(NodeRole::Drive, e);
            }
        } else if id == cob::sdo_rx(rig.encoder_id) {
            let resp = self.encoder.sdo(f.data(), |_, _, _| Ok(()));
            self.after_sdo(NodeRole::Encoder, f.data(), resp);
        }
    }

    fn after_sdo(
        &mut self,
        role: NodeRole,
        request: &[u8],
        resp: Option<(Frame, Option<sea_driver::canopen::sdo::AbortCode>)>,
    ) {
        let Some((frame, abort)) = resp else {
            return;
        };
        self.stats.sdo_requests += 1;
        if abort.is_some() {
            self.stats.sdo_aborts += 1;
        } else if let Some(Request::Download(a, _)) = Request::decode(request)
            && a == od::PRODUCER_HEARTBEAT_MS
        {
            let node = match role {
                NodeRole::Drive => &mut self.drive,
                NodeRole::Encoder => &mut self.encoder,
            };
            node.schedule_heartbeat(Instant::now());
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
        self.mech.step(self.app.command());
        self.stats.steps += 1;
        if let Some(e) = self.app.latch(&mut self.drive.od) {
            self.send_emcy(NodeRole::Drive, e);
        }
        if self.motion_start.is_none() && self.app.state == State::OperationEnabled {
            self.motion_start = Some(self.stats.steps);
        }
        let t = self.motion_time();
        let d = match (&self.config.disturbance, self.app.state) {
            (Some(d), State::OperationEnabled) => d.value(t),
            _ => 0.0,
        };
        self.app.next_command(&self.drive.od, &self.config.rig, d);
        self.sample = self.mech.sample();
        let phi_h = self.config.motion.phi_h(t);
        let ks = self.config.rig.plant.ks_nm_per_rad;
        let tau = ks * (self.sample.phi_m_rad - phi_h);
        self.stats.max_abs_tau_h_nm = self.stats.max_abs_tau_h_nm.max(tau.abs());
        let um = self.measurement.measure(&self.config.rig, phi_h);
        self.encoder.od.set(od::ENCODER_POSITION, um.into());
        self.publish_sample();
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
            rig.motor_rpm(self.sample.phi_m_rate_rad_s).into(),
        );
    }

    fn send_tpdos(&mut self) {
        let rig = &self.config.rig;
        let mut frames = Vec::with_capacity(3);
        if self.drive.operational() {
            let od = &self.drive.od;
            let get = |a| od.get(a).unwrap_or(0);
            frames.push(
                DriveTpdo1 {
                    statusword: get(od::STATUSWORD) as u16,
                    position_inc: get(od::POSITION_ACTUAL) as i32,
                }
                .frame(cob::tpdo1(rig.drive_id)),
            );
            frames.push(
                DriveTpdo2 {
                    velocity_rpm: get(od::VELOCITY_ACTUAL) as i32,
                }
                .frame(cob::tpdo2(rig.drive_id)),
            );
        }
        if self.encoder.operational() {
            frames.push(
                EncoderTpdo1 {
                    position_um: self.encoder.od.get(od::ENCODER_POSITION).unwrap_or(0) as i32,
                }
                .frame(cob::tpdo1(rig.encoder_id)),
            );
        }
        for f in frames {
            self.send(f);
        }
    }
}
