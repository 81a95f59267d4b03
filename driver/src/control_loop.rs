//! The control thread: one cycle per period, SYNC out, TPDOs in, the stiffness law,
//! RPDO1 out. Allocation-free and lock-free once running: frames are `Copy`, the laws
//! are preallocated, telemetry and commands cross on `rtrb` rings.
//!
//! Each cycle (paper Section 2, the loop): `tau_h = Ks (phi_m - phi_h)`,
//! `tau_d = -Zd phi_h`, `e = tau_d - tau_h`, `omega_d = K1 tau_h + K2 e` saturated at
//! the plant's limit, sent as the target velocity that the drive applies at the next
//! SYNC (the one-sample delay the sampled-data check assumed).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use rtrb::{Consumer, Producer, RingBuffer};

use crate::bringup::sync_frame;
use crate::control_law::ControlLaw;
pub use crate::estop_line::{EstopLine, EstopLog};
use crate::input_prediction::PositionTrack;
use crate::realtime::{Schedule, Wake, monotonic_ns};
use crate::telemetry::{
    Event, FLAG_LATE, FLAG_MISSING_DRIVE, FLAG_MISSING_ENCODER, FLAG_MISSING_VELOCITY,
    FLAG_SATURATED, FLAG_STALE, FLAGS_MISSING, FaultCause, LoopCommand, LoopState, Sample,
};
use sea_canopen::bus::{Bus, Incoming};
use sea_canopen::cia402::{Controlword, STATUSWORD_TARGET_REACHED, State as DriveState};
use sea_canopen::cob;
use sea_canopen::emcy::Emcy;
use sea_canopen::frame::Frame;
use sea_canopen::nmt::NmtState;
use sea_canopen::pdo::{DriveRpdo1, DriveTpdo1, DriveTpdo2, EncoderTpdo1};
use sea_rig::{NodeRole, PerNode, Rig};

/// The missing flags of the three TPDOs.
const ALL_TPDOS: u8 = FLAGS_MISSING;

/// How the loop is timed and supervised.
#[derive(Debug, Clone, Copy)]
pub struct LoopOptions {
    /// Lockstep: wait for each cycle's TPDOs without the wall-clock deadline (up to
    /// `lockstep_wait`), so a SYNC-locked simulation is reproducible on a noisy host.
    pub lockstep: bool,
    /// With `lockstep`, do not sleep between cycles: run as fast as the simulator
    /// answers (scripted tests; physics time is SYNC-counted either way).
    pub unpaced: bool,
    /// Start enabling at the first cycle (scripted runs): a command sent from outside
    /// would arrive after a host-dependent number of idle cycles.
    pub enable_at_start: bool,
    /// The bound on a lockstep wait.
    pub lockstep_wait: Duration,
    /// In real time, the TPDOs must be in by this fraction of the period. How long a
    /// TPDO may stay missing before it is a fault is the rig's `missing_tpdo_ms`.
    pub tpdo_deadline_fraction: f64,
    /// This many late cycles in a row (woken more than half a period late) are a fault,
    /// in real time (lockstep does not judge the host's timing).
    pub late_streak_limit: u32,
    /// Duration of the ramp to zero after a stop, s. Short: while the command ramps the
    /// motor keeps winding the spring (0.2 s wound it to the torque limit at 0 Ks).
    pub ramp_s: f64,
    /// Cycles the drive may take to reach a commanded state.
    pub state_change_cycles: u32,
    /// Shut down after this many cycles of rendering (`--duration` in cycles: counted
    /// by the loop itself, so a lockstep run is the same every time). A fault ends such
    /// a run too.
    pub render_cycles: Option<u64>,
}

impl Default for LoopOptions {
    fn default() -> Self {
        Self {
            lockstep: false,
            unpaced: false,
            enable_at_start: false,
            lockstep_wait: Duration::from_secs(2),
            tpdo_deadline_fraction: 0.7,
            late_streak_limit: 10,
            ramp_s: 0.02,
            state_change_cycles: 500,
            render_cycles: None,
        }
    }
}

/// One loaded controller: its law and its stiffness.
#[derive(Debug, Clone)]
pub struct LoopLaw {
    /// The law.
    pub law: ControlLaw,
    /// `Zd / Ks`.
    pub zd_ratio: f64,
}

/// A cycle that wakes more than this many periods late is a stall ([`Event::Stall`]).
pub const STALL_PERIODS: u64 = 10;

/// Counters the non-real-time side reads while the loop runs.
#[derive(Debug, Default)]
pub struct LoopCounters {
    /// The e-stop line's requests and what the loop did with them ([`EstopLine`]).
    pub estop: EstopLog,
    /// Samples dropped because the telemetry ring was full.
    pub samples_lost: AtomicU64,
    /// Events dropped because the event ring was full.
    pub events_lost: AtomicU64,
    /// Cycles run.
    pub cycles: AtomicU64,
    /// TPDOs that answered an earlier SYNC (received before this cycle's SYNC came
    /// back): too late for their own cycle, not used as this one's.
    pub stale_tpdos: AtomicU64,
    /// `CLOCK_MONOTONIC` of the last heartbeat of each slave, ns (0: none yet).
    pub heartbeat_ns: PerNode<AtomicU64>,
}

/// How many entries each ring between the loop and the service holds.
#[derive(Debug, Clone, Copy)]
pub struct RingCapacity {
    /// Per-cycle samples.
    pub samples: usize,
    /// Events.
    pub events: usize,
    /// Commands.
    pub commands: usize,
}

impl Default for RingCapacity {
    /// The service's: 65 s of samples at 1 kHz, so even a long stall of the host's
    /// non-real-time side loses nothing.
    fn default() -> Self {
        Self {
            samples: 1 << 16,
            events: 4096,
            commands: 256,
        }
    }
}

/// The loop's ends of the rings.
#[derive(Debug)]
pub struct LoopChannels {
    /// Per-cycle samples out.
    pub samples: Producer<Sample>,
    /// Events out.
    pub events: Producer<Event>,
    /// Commands in.
    pub commands: Consumer<LoopCommand>,
    /// Shared counters.
    pub counters: Arc<LoopCounters>,
}

/// The other ends, for the non-real-time side.
#[derive(Debug)]
pub struct ServiceChannels {
    /// Per-cycle samples in.
    pub samples: Consumer<Sample>,
    /// Events in.
    pub events: Consumer<Event>,
    /// Commands out.
    pub commands: Producer<LoopCommand>,
    /// Shared counters.
    pub counters: Arc<LoopCounters>,
}

impl LoopChannels {
    /// The rings between the loop and the service, with the sample ring written through
    /// once so that its pages are resident before the loop runs (the loop would
    /// otherwise take a page fault every few cycles while it first fills the ring).
    pub fn new(capacity: RingCapacity) -> (Self, ServiceChannels) {
        let (mut samples, mut sample_rx) = RingBuffer::new(capacity.samples);
        let (events, event_rx) = RingBuffer::new(capacity.events);
        let (command_tx, commands) = RingBuffer::new(capacity.commands);
        for _ in 0..capacity.samples {
            if samples.push(Sample::default()).is_err() || sample_rx.pop().is_err() {
                break;
            }
        }
        let counters = Arc::new(LoopCounters::default());
        let service = ServiceChannels {
            samples: sample_rx,
            events: event_rx,
            commands: command_tx,
            counters: counters.clone(),
        };
        let lp = Self {
            samples,
            events,
            commands,
            counters,
        };
        (lp, service)
    }
}

/// The loop's state with what each state owns; [`LoopState`] is what it publishes.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Idle {
        /// Cycles left of sending fault reset (bit 7) to a drive in CiA 402 Fault.
        fault_reset_cycles: u8,
    },
    Enabling,
    Running,
    Ramping(Ramp),
    Holding,
    /// Emergency stop, or the end of a run: quick stop held until standstill.
    QuickStop(StopHold),
    Disabling,
    /// A fault: quick stop held until standstill, then disable voltage until a reset.
    Fault(StopHold),
}

impl Phase {
    const IDLE: Phase = Phase::Idle {
        fault_reset_cycles: 0,
    };

    fn state(&self) -> LoopState {
        match self {
            Phase::Idle { .. } => LoopState::Idle,
            Phase::Enabling => LoopState::Enabling,
            Phase::Running => LoopState::Running,
            Phase::Ramping(_) => LoopState::Ramping,
            Phase::Holding => LoopState::Holding,
            Phase::QuickStop(_) => LoopState::QuickStop,
            Phase::Disabling => LoopState::Disabling,
            Phase::Fault(_) => LoopState::Fault,
        }
    }
}

/// A quick stop held until the drive is at rest: the controlword Quick stop while the
/// drive is in CiA 402 Quick stop active and ramps down at 0x6085, and Disable voltage
/// (transition 12, power off) only once it is at standstill, its power stage is off
/// already, or the deadline has passed. Removing the power mid-ramp would let the motor
/// coast with the hand on the handle.
#[derive(Debug, Clone, Copy, PartialEq)]
struct StopHold {
    /// Consecutive cycles in Quick stop active with a fresh velocity actual 0x606C within
    /// the rig's `standstill_rpm`.
    standstill_cycles: u32,
    /// The last cycle of holding without standstill: the rig's quick-stop timeout from
    /// the speed at the start of the stop and 0x6085, in cycles.
    deadline_cycle: u64,
    /// How the hold ended (`None`: still holding).
    ended: Option<StopEnd>,
    /// A reset came while holding: it takes effect when the hold ends.
    reset_pending: bool,
}

/// Why a quick-stop hold ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum StopEnd {
    /// Velocity actual within `standstill_rpm` for `standstill_ms`, in Quick stop active.
    Standstill,
    /// Statusword bit 10 (target reached) in Quick stop active.
    TargetReached,
    /// The drive had already switched its power stage off (Switch on disabled by its
    /// quick stop option code 0x605A, Fault, ...): nothing left to hold.
    PowerOff,
    /// No standstill by the deadline: power off regardless.
    TimedOut,
}

impl StopEnd {
    fn cause(self) -> &'static str {
        match self {
            StopEnd::Standstill => "quick stop at standstill (velocity actual): disable voltage",
            StopEnd::TargetReached => "quick stop at standstill (target reached): disable voltage",
            StopEnd::PowerOff => "quick stop: the drive's power stage is off",
            StopEnd::TimedOut => "quick stop timed out: disable voltage",
        }
    }
}

/// A linear ramp of `omega_d` to zero over a whole number of cycles.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Ramp {
    from_rad_s: f64,
    cycles: u64,
    done: u64,
}

impl Ramp {
    /// One cycle further: the command of this cycle, and whether the ramp is over.
    fn advance(&mut self) -> (f64, bool) {
        self.done += 1;
        let left = 1.0 - self.done as f64 / self.cycles as f64;
        (self.from_rad_s * left.max(0.0), self.done >= self.cycles)
    }
}

/// What the supervisor remembers from cycle to cycle.
#[derive(Debug, Clone, Copy)]
struct Watch {
    /// Consecutive cycles each TPDO was missing (drive TPDO1, drive TPDO2, encoder).
    missing: [u32; 3],
    /// SYNC time of the first cycle of each TPDO's current run of misses, ns.
    missing_since_ns: [u64; 3],
    late_streak: u32,
    /// Positions of the previous cycle (motor increments, encoder um), when fresh.
    prev_positions: PerNode<Option<i32>>,
    last_heartbeat_ns: PerNode<u64>,
    nmt: PerNode<Option<NmtState>>,
}

/// The latest process data received.
#[derive(Debug, Clone, Copy, Default)]
struct Inputs {
    statusword: u16,
    position_inc: i32,
    velocity_rpm: i32,
    position_um: i32,
}

/// The control loop, ready to run on its own thread.
#[derive(Debug)]
pub struct ControlLoop<B: Bus> {
    bus: B,
    rig: Rig,
    opts: LoopOptions,
    laws: Vec<LoopLaw>,
    active: usize,
    ch: LoopChannels,
    // State of the run.
    cycle: u64,
    phase: Phase,
    /// Cycles since the phase last changed.
    in_phase: u32,
    /// A shutdown was asked: the stop sequence ends the run instead of holding.
    shutting_down: bool,
    /// Cycles rendered (Running), against `render_cycles`.
    rendered: u64,
    drive: Option<DriveState>,
    inputs: Inputs,
    /// The winch and handle angles as the law takes them: extrapolated on a cycle
    /// their TPDO missed (`input_prediction`).
    positions: PerNode<PositionTrack>,
    omega_d: f64,
    prev_controlword: u16,
    watch: Watch,
    next_master_heartbeat_ns: u64,
    /// The bus returns the loop's own frames (`Bus::set_receive_own`): this cycle's
    /// SYNC marks where its answers start. Without, the queue is drained before it.
    sync_echo: bool,
    /// SYNCs sent whose echo has not come back yet: while any, frames are older than
    /// this cycle's SYNC (after a cycle that gave up before its echo, more than one).
    /// An echo the socket lost (a receive-queue overrun) would leave every later TPDO
    /// stale: the missing-TPDO patience then stops the actuator, the safe side.
    syncs_in_flight: u32,
    /// When this cycle's SYNC was sent, ns.
    sync_ns: u64,
    period_ns: u64,
    /// When the loop started, ns (a real-time sample's `t_s` counts from it).
    start_ns: u64,
    /// The e-stop line, and the request count acted on.
    estop: EstopLine,
    estops_seen: u64,
    /// A fault of the drive's own (its EMCY, or it left Operation enabled): after the
    /// loop, the service reads the drive's error code and history over SDO.
    drive_faulted: bool,
}

impl<B: Bus> ControlLoop<B> {
    /// A loop over `bus` (already brought up) with the loaded `laws`, starting with the
    /// first.
    pub fn new(bus: B, rig: Rig, opts: LoopOptions, laws: Vec<LoopLaw>, ch: LoopChannels) -> Self {
        assert!(!laws.is_empty(), "at least one controller");
        let now = monotonic_ns();
        let period_ns = (1e9 / rig.rate_hz).round() as u64;
        let estop = EstopLine::new(ch.counters.clone());
        Self {
            bus,
            rig,
            opts,
            laws,
            active: 0,
            ch,
            cycle: 0,
            phase: if opts.enable_at_start {
                Phase::Enabling
            } else {
                Phase::IDLE
            },
            in_phase: 0,
            shutting_down: false,
            rendered: 0,
            drive: None,
            inputs: Inputs::default(),
            positions: PerNode::default(),
            omega_d: 0.0,
            prev_controlword: Controlword::DISABLE_VOLTAGE,
            watch: Watch {
                missing: [0; 3],
                missing_since_ns: [0; 3],
                late_streak: 0,
                prev_positions: PerNode::default(),
                last_heartbeat_ns: PerNode::both(now),
                nmt: PerNode::default(),
            },
            next_master_heartbeat_ns: now,
            sync_echo: false,
            syncs_in_flight: 0,
            sync_ns: now,
            period_ns,
            start_ns: now,
            estop,
            estops_seen: 0,
            drive_faulted: false,
        }
    }

    /// Runs until a [`LoopCommand::Shutdown`] has brought the drive to Switch on
    /// disabled (or the drive could not be reached). The loop is dropped by the caller,
    /// after it has left the cycle (its buffers are freed there, not in the loop).
    pub fn run(&mut self) {
        let period_ns = self.period_ns;
        // Frames received before this cycle's SYNC are told from its answers by the
        // SYNC's own echo in the bus's order (see `collect`).
        self.sync_echo = match self.bus.set_receive_own(true) {
            Ok(on) => on,
            Err(_) => {
                self.fault(FaultCause::Bus);
                false
            }
        };
        if !self.sync_echo {
            self.warn("the bus cannot return the SYNC: inputs are judged fresh by draining the queue before it");
        }
        let mut schedule = Schedule::start(period_ns);
        self.start_ns = monotonic_ns();
        let sync = sync_frame(&self.rig);
        let rpdo_cob = cob::rpdo1(self.rig.drive_id);
        loop {
            let wake = if self.opts.lockstep && self.opts.unpaced {
                Wake {
                    now_ns: monotonic_ns(),
                    late_ns: 0,
                    missed: 0,
                }
            } else {
                schedule.wait()
            };
            let mut flags = if wake.late_ns > period_ns / 2 {
                FLAG_LATE
            } else {
                0
            };
            self.cycle += 1;
            self.ch.counters.cycles.store(self.cycle, Ordering::SeqCst);
            if wake.late_ns > STALL_PERIODS * period_ns {
                self.event(Event::Stall {
                    cycle: self.cycle,
                    late_ms: (wake.late_ns / 1_000_000).min(u64::from(u32::MAX)) as u32,
                });
            }
            if !self.sync_echo {
                flags |= self.drain_before_sync();
            }
            self.sync_ns = monotonic_ns();
            if self.bus.send(&sync).is_err() {
                self.fault(FaultCause::Bus);
            } else if self.sync_echo {
                self.syncs_in_flight += 1;
            }
            flags |= self.collect(wake.now_ns, period_ns);
            let inputs_ns = monotonic_ns();
            self.supervise(flags);
            self.estop_line();
            while let Ok(cmd) = self.ch.commands.pop() {
                self.command(cmd);
            }
            if self.phase == Phase::Running {
                self.rendered += 1;
                if self.opts.render_cycles.is_some_and(|n| self.rendered > n) {
                    self.command(LoopCommand::Shutdown);
                }
            }
            let (controlword, saturated) = self.step();
            if saturated {
                flags |= FLAG_SATURATED;
            }
            let rpdo = DriveRpdo1 {
                controlword,
                target_rpm: self.rig.target_rpm(self.omega_d),
            };
            if self.bus.send(&rpdo.frame(rpdo_cob)).is_err() {
                self.fault(FaultCause::Bus);
            }
            self.prev_controlword = controlword;
            let done_ns = monotonic_ns();
            // The master's own heartbeat, which the drive's consumer watches.
            if done_ns >= self.next_master_heartbeat_ns {
                self.next_master_heartbeat_ns =
                    done_ns + u64::from(self.rig.master_heartbeat_ms) * 1_000_000;
                let hb = NmtState::Operational.heartbeat(self.rig.master_id);
                if self.bus.send(&hb).is_err() {
                    self.fault(FaultCause::Bus);
                }
            }
            self.publish(
                flags,
                wake.now_ns,
                wake.late_ns,
                done_ns.saturating_sub(wake.now_ns),
                done_ns.saturating_sub(inputs_ns),
            );
            if self.phase == Phase::Disabling
                && (self.drive == Some(DriveState::SwitchOnDisabled)
                    || self.in_phase > self.opts.state_change_cycles)
            {
                let _ = self.ch.events.push(Event::Ended {
                    cycle: self.cycle,
                    drive: self.drive,
                });
                // What follows (the release of the drive's watchdogs by SDO) must not
                // see the loop's own frames.
                if self.sync_echo {
                    let _ = self.bus.set_receive_own(false);
                }
                return;
            }
        }
    }

    /// Whether the drive faulted by itself during the run (its EMCY, or it left
    /// Operation enabled), so that its own error record is worth reading.
    pub fn drive_faulted(&self) -> bool {
        self.drive_faulted
    }

    /// The bus back, once the loop has run.
    pub fn into_bus(self) -> B {
        self.bus
    }

    /// Receives until this cycle's three TPDOs are in (or the deadline); returns the
    /// missing flags, and [`FLAG_STALE`] when a TPDO of an earlier SYNC came in.
    ///
    /// Which TPDOs answer this cycle's SYNC: a standard drive echoes nothing of the
    /// SYNC in its PDOs, so the loop asks the bus for its own frames and its SYNC comes
    /// back in its place in the bus's order (SocketCAN `CAN_RAW_RECV_OWN_MSGS`; on a CAN
    /// controller the echo comes once the SYNC is on the wire). A frame received before
    /// that echo was on the bus before this SYNC: a TPDO among them answered an earlier
    /// SYNC (it came after its own cycle's deadline) and is counted stale, its values
    /// kept as the newest known but the cycle not counted as having it. Only frames
    /// after the echo are this cycle's. A TPDO delayed past a later SYNC cannot be told
    /// from that SYNC's answer by any master of a standard drive; it is not claimed.
    ///
    /// After a cycle that missed a TPDO, the first answer after this SYNC's echo may be
    /// the previous SYNC's, late (a node that fell behind answers every SYNC, in order):
    /// in real time such a cycle takes answers until its deadline, the newest of each
    /// TPDO winning. Its RPDO still goes out before the next SYNC, where the drive
    /// applies it.
    fn collect(&mut self, woke_ns: u64, period_ns: u64) -> u8 {
        let mut got = 0u8;
        let mut stale = 0u8;
        let deadline_ns = if self.opts.lockstep {
            woke_ns + self.opts.lockstep_wait.as_nanos() as u64
        } else {
            woke_ns + (period_ns as f64 * self.opts.tpdo_deadline_fraction) as u64
        };
        // The supervisor's miss counts are still the last cycle's here.
        let missed_last_cycle = self.watch.missing.iter().any(|&m| m > 0);
        let until_deadline = !self.opts.lockstep && missed_last_cycle;
        while got != ALL_TPDOS || until_deadline {
            let left = deadline_ns.saturating_sub(monotonic_ns());
            let f = match self.bus.recv(Duration::from_nanos(left)) {
                Ok(Some(Incoming::Frame(f))) => f,
                Ok(Some(Incoming::Error(class))) => {
                    self.error_frame(class);
                    continue;
                }
                Ok(None) => break,
                Err(_) => {
                    self.fault(FaultCause::Bus);
                    break;
                }
            };
            if self.sync_echo && f.id() == self.rig.sync_cob_id {
                self.syncs_in_flight = self.syncs_in_flight.saturating_sub(1);
                continue;
            }
            let this_cycle = self.syncs_in_flight == 0;
            stale |= self.take(&f, this_cycle, &mut got);
        }
        (ALL_TPDOS & !got) | stale
    }

    /// Without the SYNC's echo: takes what is queued before the SYNC goes out, so that
    /// frames left from earlier cycles are not taken for this one's (a frame that comes
    /// between this drain and the send still would be: the echo closes that gap).
    /// Returns [`FLAG_STALE`] when a TPDO was among them.
    fn drain_before_sync(&mut self) -> u8 {
        let mut stale = 0u8;
        let mut none = 0u8;
        loop {
            match self.bus.recv(Duration::ZERO) {
                Ok(Some(Incoming::Frame(f))) => stale |= self.take(&f, false, &mut none),
                Ok(Some(Incoming::Error(class))) => self.error_frame(class),
                Ok(None) => return stale,
                Err(_) => {
                    self.fault(FaultCause::Bus);
                    return stale;
                }
            }
        }
    }

    fn error_frame(&mut self, class: u32) {
        if class & sea_canopen::bus::FATAL_ERROR_CLASSES != 0 {
            self.fault(FaultCause::ErrorFrame { class });
        }
    }

    /// One received frame: a TPDO's values into the inputs (its bit into `got` when it
    /// answers this cycle's SYNC), heartbeats and EMCYs to the supervisor. Returns
    /// [`FLAG_STALE`] for a TPDO of an earlier SYNC.
    fn take(&mut self, f: &Frame, this_cycle: bool, got: &mut u8) -> u8 {
        let (d, e) = (self.rig.drive_id, self.rig.encoder_id);
        let id = f.id();
        // A TPDO of an earlier SYNC is taken as the previous cycle's answer.
        let observe = |track: &mut PositionTrack, cycle: u64, value: f64| {
            if this_cycle {
                track.observe(cycle, value);
            } else {
                track.observe_stale(cycle.saturating_sub(1), value);
            }
        };
        let bit = if id == cob::tpdo1(d) {
            DriveTpdo1::decode(f.data()).map_or(0, |p| {
                self.inputs.statusword = p.statusword;
                self.inputs.position_inc = p.position_inc;
                let phi_m = self.rig.phi_m_rad(p.position_inc);
                observe(&mut self.positions.drive, self.cycle, phi_m);
                FLAG_MISSING_DRIVE
            })
        } else if id == cob::tpdo2(d) {
            DriveTpdo2::decode(f.data()).map_or(0, |p| {
                self.inputs.velocity_rpm = p.velocity_rpm;
                FLAG_MISSING_VELOCITY
            })
        } else if id == cob::tpdo1(e) {
            EncoderTpdo1::decode(f.data()).map_or(0, |p| {
                self.inputs.position_um = p.position_um;
                let phi_h = self.rig.phi_h_rad(p.position_um);
                observe(&mut self.positions.encoder, self.cycle, phi_h);
                FLAG_MISSING_ENCODER
            })
        } else {
            if let Some((node, st)) = NmtState::decode(f) {
                self.heartbeat(node, st);
            } else if id == cob::emcy(d) || id == cob::emcy(e) {
                let node = (id - cob::emcy(0)) as u8;
                if let Some(m) = Emcy::decode(f.data()) {
                    let _ = self.ch.events.push(Event::emcy(self.cycle, node, &m));
                    // 0x0000 is "error reset": informational.
                    if m.code != 0 {
                        self.fault(FaultCause::Emcy { node, code: m.code });
                    }
                }
            }
            0
        };
        if bit == 0 {
            0
        } else if this_cycle {
            *got |= bit;
            0
        } else {
            self.ch.counters.stale_tpdos.fetch_add(1, Ordering::Relaxed);
            FLAG_STALE
        }
    }

    /// Encoder steps faster than physics, travel and torque limits.
    fn supervise_mechanics(&mut self, missing: u8) {
        let dt = self.rig.dt_s();
        let lim = self.rig.limits;
        let r = self.rig.plant.winch_radius_m;
        let fresh = PerNode {
            drive: missing & FLAG_MISSING_DRIVE == 0,
            encoder: missing & FLAG_MISSING_ENCODER == 0,
        };
        let now = PerNode {
            drive: self.inputs.position_inc,
            encoder: self.inputs.position_um,
        };
        // The most a position may move in one period, in its own units, plus a count of
        // quantization: the motor at twice its velocity limit, the hand at its speed.
        let one_rad_inc = self.rig.position_inc(1.0).unsigned_abs() as f64;
        let max_step = PerNode {
            drive: 2.0 * self.rig.plant.omega_max_rad_s * dt * one_rad_inc + 1.0,
            encoder: lim.max_handle_speed_m_s * dt * 1e6 + 1.0,
        };
        for role in NodeRole::ALL {
            if !fresh[role] {
                self.watch.prev_positions[role] = None;
                continue;
            }
            if let Some(p) = self.watch.prev_positions[role]
                && (f64::from(now[role]) - f64::from(p)).abs() > max_step[role]
            {
                let node = self.rig.node_ids()[role];
                self.fault(FaultCause::EncoderStep { node });
            }
            self.watch.prev_positions[role] = Some(now[role]);
        }
        let s = self.signals();
        if fresh.encoder && (s.phi_h * r).abs() > lim.handle_travel_m {
            self.fault(FaultCause::TravelLimit);
        }
        if fresh.drive && fresh.encoder && s.tau_h.abs() > lim.max_abs_tau_h_nm {
            self.fault(FaultCause::TorqueLimit);
        }
    }

    /// Missing TPDOs against the rig's patience `missing_tpdo_ms`, a time: a TPDO
    /// missing from every SYNC sent over that long is a fault. The time runs from the
    /// first SYNC it did not answer to the end of this cycle's period, so a stall of the
    /// loop itself (periods without a SYNC) is not held against the node unless the
    /// node also misses the SYNCs around it; half a period of slack keeps the SYNCs'
    /// jitter from moving the fault by a cycle (3 ms at 1 kHz: the third missed cycle).
    /// In lockstep, which does not judge the host's timing, the same patience counts
    /// cycles at the nominal rate, so a run faults at the same cycle every time.
    fn supervise_tpdos(&mut self, missing: u8) {
        let nodes = [self.rig.drive_id, self.rig.drive_id, self.rig.encoder_id];
        let patience_ns = u64::from(self.rig.missing_tpdo_ms) * 1_000_000;
        let period_ns = self.period_ns;
        let patience_cycles = patience_ns.div_ceil(period_ns).max(1);
        for (i, bit) in [
            FLAG_MISSING_DRIVE,
            FLAG_MISSING_VELOCITY,
            FLAG_MISSING_ENCODER,
        ]
        .into_iter()
        .enumerate()
        {
            if missing & bit == 0 {
                self.watch.missing[i] = 0;
                continue;
            }
            if self.watch.missing[i] == 0 {
                self.watch.missing_since_ns[i] = self.sync_ns;
            }
            self.watch.missing[i] = self.watch.missing[i].saturating_add(1);
            let exceeded = if self.opts.lockstep {
                u64::from(self.watch.missing[i]) >= patience_cycles
            } else {
                let span_ns =
                    self.sync_ns.saturating_sub(self.watch.missing_since_ns[i]) + period_ns;
                span_ns + period_ns / 2 > patience_ns
            };
            if exceeded {
                self.fault(FaultCause::MissingTpdo { node: nodes[i] });
            }
        }
    }

    fn heartbeat(&mut self, node: u8, st: NmtState) {
        let Some(role) = self.rig.role_of(node) else {
            return;
        };
        let now = monotonic_ns();
        self.watch.last_heartbeat_ns[role] = now;
        self.ch.counters.heartbeat_ns[role].store(now, Ordering::Relaxed);
        if self.watch.nmt[role] != Some(st) {
            self.watch.nmt[role] = Some(st);
            self.event(Event::Nmt {
                cycle: self.cycle,
                node,
                state: st,
            });
        }
    }

    /// Missing TPDOs, late cycles, heartbeats, plausibility and limits, and the drive's
    /// state.
    fn supervise(&mut self, missing: u8) {
        self.supervise_mechanics(missing);
        self.supervise_tpdos(missing);
        self.watch.late_streak = if missing & FLAG_LATE != 0 {
            self.watch.late_streak + 1
        } else {
            0
        };
        if !self.opts.lockstep && self.watch.late_streak >= self.opts.late_streak_limit {
            self.fault(FaultCause::LateCycles);
        }
        let now = monotonic_ns();
        for role in NodeRole::ALL {
            let timeout_ns = u64::from(self.rig.heartbeat_ms()[role])
                * 1_000_000
                * u64::from(self.rig.heartbeat_timeout_periods);
            if now.saturating_sub(self.watch.last_heartbeat_ns[role]) > timeout_ns {
                let node = self.rig.node_ids()[role];
                self.fault(FaultCause::HeartbeatTimeout { node });
                // One report per loss: the age restarts.
                self.watch.last_heartbeat_ns[role] = now;
            }
        }
        if missing & FLAG_MISSING_DRIVE == 0 {
            let drive = DriveState::from_statusword(self.inputs.statusword);
            if drive != self.drive {
                self.drive = drive;
                self.event(Event::Drive {
                    cycle: self.cycle,
                    state: drive,
                    statusword: self.inputs.statusword,
                });
            }
        }
        let tracking = matches!(
            self.phase,
            Phase::Running | Phase::Ramping(_) | Phase::Holding
        );
        if tracking && self.drive != Some(DriveState::OperationEnabled) {
            self.fault(FaultCause::DriveLeftOperation {
                statusword: self.inputs.statusword,
            });
        }
    }

    /// Acts on e-stop requests pulled since the last cycle ([`EstopLine`]): one quick
    /// stop, however many were pulled.
    fn estop_line(&mut self) {
        if self.estop.take(&mut self.estops_seen, self.cycle) {
            self.command(LoopCommand::EmergencyStop);
        }
    }

    fn command(&mut self, cmd: LoopCommand) {
        let refused = self.apply(cmd).err();
        self.event(Event::Command {
            cycle: self.cycle,
            command: cmd,
            refused,
        });
    }

    /// Applies a command in the current state, or says why not.
    fn apply(&mut self, cmd: LoopCommand) -> Result<(), &'static str> {
        use LoopState::*;
        match (cmd, self.phase.state()) {
            (LoopCommand::Enable, Idle) => self.go(Phase::Enabling, "enable command"),
            (LoopCommand::Enable, Holding) => {
                self.laws[self.active].law.reset();
                self.go(Phase::Running, "enable command");
            }
            (LoopCommand::Enable, Fault | QuickStop) => {
                return Err("stopped by a fault or emergency stop: reset first");
            }
            (LoopCommand::Enable, Enabling | Running) => {}
            (LoopCommand::Enable, Ramping | Disabling) => return Err("busy stopping"),
            (LoopCommand::Stop, Running) => self.start_ramp(),
            (LoopCommand::Stop, Enabling) => self.go(Phase::IDLE, "stop command"),
            (LoopCommand::Stop, _) => {}
            (LoopCommand::EmergencyStop, Fault | Disabling | QuickStop) => {}
            (LoopCommand::EmergencyStop, _) => {
                let hold = self.stop_hold();
                self.omega_d = 0.0;
                self.go(Phase::QuickStop(hold), "emergency stop");
            }
            (LoopCommand::SetController(i), state) if state.at_rest() => {
                if usize::from(i) >= self.laws.len() {
                    return Err("no loaded controller with that index");
                }
                self.active = usize::from(i);
                self.laws[self.active].law.reset();
                self.event(Event::ControllerSwitched {
                    cycle: self.cycle,
                    index: i,
                });
            }
            (LoopCommand::SetController(_), _) => {
                return Err("controllers switch only at rest: stop first");
            }
            (LoopCommand::Reset, Fault | QuickStop | Idle) => match &mut self.phase {
                // Still stopping: the reset waits for the hold's end (power stays on
                // until standstill), then takes effect.
                Phase::QuickStop(h) | Phase::Fault(h) if h.ended.is_none() => {
                    h.reset_pending = true;
                }
                _ => self.reset(),
            },
            (LoopCommand::Reset, _) => {}
            (LoopCommand::Shutdown, state) => {
                self.shutting_down = true;
                match state {
                    Running => self.start_ramp(),
                    // A quick stop or fault ends in Disabling once its hold has ended.
                    Ramping | QuickStop | Disabling | Fault => {}
                    Holding => {
                        let hold = self.stop_hold();
                        self.go(Phase::QuickStop(hold), "shutdown");
                    }
                    Idle | Enabling => self.go(Phase::Disabling, "shutdown"),
                }
            }
        }
        Ok(())
    }

    /// The state machine's output for this cycle: the controlword, and `omega_d` set.
    /// Returns (controlword, saturated).
    fn step(&mut self) -> (u16, bool) {
        self.in_phase += 1;
        let mut saturated = false;
        let cw = match self.phase {
            Phase::Idle { fault_reset_cycles } => {
                self.omega_d = 0.0;
                if fault_reset_cycles > 0 {
                    let left = fault_reset_cycles - 1;
                    self.phase = Phase::Idle {
                        fault_reset_cycles: left,
                    };
                    // 0 first, then bit 7: the drive acts on the rising edge.
                    if self.prev_controlword & Controlword::FAULT_RESET == 0 && left < 2 {
                        Controlword::FAULT_RESET
                    } else {
                        Controlword::DISABLE_VOLTAGE
                    }
                } else {
                    Controlword::DISABLE_VOLTAGE
                }
            }
            Phase::Enabling => {
                self.omega_d = 0.0;
                match self.drive {
                    Some(DriveState::OperationEnabled) => {
                        self.laws[self.active].law.reset();
                        self.go(Phase::Running, "drive in operation enabled");
                        Controlword::ENABLE_OPERATION
                    }
                    Some(DriveState::Fault | DriveState::FaultReactionActive) => {
                        self.go(Phase::IDLE, "drive in fault");
                        self.warn("the drive is in fault: reset it first");
                        Controlword::DISABLE_VOLTAGE
                    }
                    _ if self.in_phase > self.opts.state_change_cycles => {
                        self.warn("the drive did not reach operation enabled");
                        self.go(Phase::IDLE, "enable timed out");
                        Controlword::DISABLE_VOLTAGE
                    }
                    Some(s) => s
                        .next_towards_enabled()
                        .unwrap_or(Controlword::DISABLE_VOLTAGE),
                    None => Controlword::DISABLE_VOLTAGE,
                }
            }
            Phase::Running => {
                let s = self.signals();
                let law = &mut self.laws[self.active].law;
                let u = law.step(s.tau_h, s.e);
                if !(u.is_finite() && law.is_finite()) {
                    self.fault(FaultCause::NonFinite);
                    self.omega_d = 0.0;
                    Controlword::QUICK_STOP
                } else {
                    let max = self.rig.plant.omega_max_rad_s;
                    saturated = u.abs() > max;
                    self.omega_d = u.clamp(-max, max);
                    Controlword::ENABLE_OPERATION
                }
            }
            Phase::Ramping(mut ramp) => {
                let (omega_d, done) = ramp.advance();
                self.omega_d = omega_d;
                self.phase = Phase::Ramping(ramp);
                if done {
                    if self.shutting_down {
                        let hold = self.stop_hold();
                        self.go(Phase::QuickStop(hold), "ramp done, shutting down");
                    } else {
                        self.go(Phase::Holding, "ramp done");
                    }
                }
                Controlword::ENABLE_OPERATION
            }
            Phase::Holding => {
                self.omega_d = 0.0;
                Controlword::ENABLE_OPERATION
            }
            Phase::QuickStop(hold) | Phase::Fault(hold) => {
                // omega_d = 0 at once, quick stop until standstill, then disable voltage.
                self.omega_d = 0.0;
                let hold = self.advance_hold(hold);
                self.phase = match self.phase {
                    Phase::Fault(_) => Phase::Fault(hold),
                    _ => Phase::QuickStop(hold),
                };
                match hold.ended {
                    None => Controlword::QUICK_STOP,
                    Some(end) => {
                        if self.shutting_down {
                            self.go(Phase::Disabling, end.cause());
                        } else if hold.reset_pending {
                            self.reset();
                        }
                        Controlword::DISABLE_VOLTAGE
                    }
                }
            }
            Phase::Disabling => {
                self.omega_d = 0.0;
                Controlword::DISABLE_VOLTAGE
            }
        };
        (cw, saturated)
    }

    /// A quick-stop hold starting now. Its deadline is the rig's quick-stop timeout for
    /// the speed at the start of the stop: the larger of the velocity actual and the
    /// target last commanded (where the drive's ramp starts), at most twice the motor's
    /// velocity limit (a larger reading is not a speed the ramp starts from).
    fn stop_hold(&self) -> StopHold {
        let limit_rpm = f64::from(self.rig.target_rpm(2.0 * self.rig.plant.omega_max_rad_s)).abs();
        let speed_rpm = f64::from(self.inputs.velocity_rpm.unsigned_abs())
            .max(f64::from(self.rig.target_rpm(self.omega_d)).abs())
            .min(limit_rpm);
        let timeout_ms = self.rig.quick_stop.timeout_ms(speed_rpm);
        StopHold {
            standstill_cycles: 0,
            deadline_cycle: self.cycle + self.cycles_of_ms(timeout_ms),
            ended: None,
            reset_pending: false,
        }
    }

    /// A time of the rig file in whole cycles at the loop's rate (rounded up).
    fn cycles_of_ms(&self, ms: f64) -> u64 {
        (ms * 1e-3 * self.rig.rate_hz).ceil() as u64
    }

    /// One cycle of a quick-stop hold: counts standstill in Quick stop active (fresh
    /// 0x606C within `standstill_rpm` for `standstill_ms`, or target reached, bit 10),
    /// sees a drive whose power stage is already off, and ends at the deadline.
    fn advance_hold(&mut self, mut h: StopHold) -> StopHold {
        if h.ended.is_some() {
            return h;
        }
        let q = self.rig.quick_stop;
        let fresh_status = self.watch.missing[0] == 0;
        let fresh_velocity = self.watch.missing[1] == 0;
        let end = match self.drive {
            Some(DriveState::QuickStopActive) => {
                let within = self.inputs.velocity_rpm.unsigned_abs() <= q.standstill_rpm;
                h.standstill_cycles = if fresh_velocity && within {
                    h.standstill_cycles + 1
                } else {
                    0
                };
                let need = self.cycles_of_ms(f64::from(q.standstill_ms)).max(1);
                if fresh_status && self.inputs.statusword & STATUSWORD_TARGET_REACHED != 0 {
                    Some(StopEnd::TargetReached)
                } else if u64::from(h.standstill_cycles) >= need {
                    Some(StopEnd::Standstill)
                } else {
                    None
                }
            }
            Some(
                DriveState::SwitchOnDisabled
                | DriveState::NotReadyToSwitchOn
                | DriveState::ReadyToSwitchOn
                | DriveState::SwitchedOn
                | DriveState::Fault,
            ) => Some(StopEnd::PowerOff),
            // Not in Quick stop active yet, in its own fault reaction ramp, or unknown.
            _ => None,
        };
        let end = end.or_else(|| (self.cycle >= h.deadline_cycle).then_some(StopEnd::TimedOut));
        if end == Some(StopEnd::TimedOut) {
            self.warn("the drive did not report standstill within the quick-stop timeout: voltage disabled with the motor possibly turning");
        }
        h.ended = end;
        h
    }

    /// The operator's reset: to Idle, with a fault-reset pulse for a drive in CiA 402
    /// Fault (bit 7 acts on its rising edge).
    fn reset(&mut self) {
        let in_fault = matches!(
            self.drive,
            Some(DriveState::Fault | DriveState::FaultReactionActive)
        );
        let fault_reset_cycles = if in_fault { 3 } else { 0 };
        self.go(Phase::Idle { fault_reset_cycles }, "operator reset");
    }

    /// Spring torque, desired torque and error of this cycle, from its own positions
    /// where they came and from their extrapolation where they did not.
    fn signals(&self) -> Signals {
        let phi_h = (self.positions.encoder.at(self.cycle))
            .unwrap_or_else(|| self.rig.phi_h_rad(self.inputs.position_um));
        let phi_m = (self.positions.drive.at(self.cycle))
            .unwrap_or_else(|| self.rig.phi_m_rad(self.inputs.position_inc));
        let ks = self.rig.plant.ks_nm_per_rad;
        let tau_h = ks * (phi_m - phi_h);
        let tau_d = -self.laws[self.active].zd_ratio * ks * phi_h;
        Signals {
            phi_h,
            phi_m,
            tau_h,
            tau_d,
            e: tau_d - tau_h,
        }
    }

    fn publish(&mut self, flags: u8, woke_ns: u64, late_ns: u64, cycle_ns: u64, compute_ns: u64) {
        let s = self.signals();
        // Lockstep: the physics time, SYNC-counted. Real time: the clock's, which a
        // stall or skipped periods advance as they did the hand's.
        let t_s = if self.opts.lockstep {
            self.cycle as f64 / self.rig.rate_hz
        } else {
            woke_ns.saturating_sub(self.start_ns) as f64 / 1e9
        };
        let sample = Sample {
            cycle: self.cycle,
            t_s,
            phi_h: s.phi_h,
            phi_m: s.phi_m,
            tau_h: s.tau_h,
            tau_d: s.tau_d,
            e: s.e,
            omega_d: self.omega_d,
            phi_m_rate: self
                .rig
                .phi_m_rate_rad_s(f64::from(self.inputs.velocity_rpm)),
            statusword: self.inputs.statusword,
            state: self.phase.state(),
            controller: self.active as u8,
            flags,
            late_us: late_ns as f32 / 1e3,
            cycle_us: cycle_ns as f32 / 1e3,
            compute_us: compute_ns as f32 / 1e3,
        };
        if self.ch.samples.push(sample).is_err() {
            self.ch
                .counters
                .samples_lost
                .fetch_add(1, Ordering::Relaxed);
        }
    }

    fn start_ramp(&mut self) {
        let ramp = Ramp {
            from_rad_s: self.omega_d,
            cycles: ((self.opts.ramp_s * self.rig.rate_hz).round() as u64).max(1),
            done: 0,
        };
        self.go(Phase::Ramping(ramp), "stop: ramping to zero");
    }

    fn fault(&mut self, cause: FaultCause) {
        if matches!(self.phase, Phase::Fault(_) | Phase::Disabling) {
            return;
        }
        // A quick stop under way goes on (its deadline and standstill count); a reset
        // asked during it is void: this fault needs its own.
        let hold = match self.phase {
            Phase::QuickStop(h) => StopHold {
                reset_pending: false,
                ..h
            },
            _ => self.stop_hold(),
        };
        self.omega_d = 0.0;
        self.drive_faulted |= match cause {
            FaultCause::Emcy { node, .. } => node == self.rig.drive_id,
            FaultCause::DriveLeftOperation { .. } => true,
            _ => false,
        };
        self.event(Event::Fault {
            cycle: self.cycle,
            cause,
        });
        self.go(Phase::Fault(hold), "fault");
        // A scripted run (a duration) cannot go on after a fault: end it, disabled.
        if self.opts.render_cycles.is_some() {
            self.shutting_down = true;
        }
    }

    fn warn(&mut self, what: &'static str) {
        self.event(Event::Warning {
            cycle: self.cycle,
            what,
        });
    }

    /// Enters `to`. Entering the state the loop is already in only replaces what the
    /// state carries (a reset in Idle restarts its fault-reset pulse): no event, and
    /// the time in the state runs on.
    fn go(&mut self, to: Phase, cause: &'static str) {
        let (from, to_state) = (self.phase.state(), to.state());
        self.phase = to;
        if to_state == from {
            return;
        }
        self.in_phase = 0;
        self.event(Event::State {
            cycle: self.cycle,
            from,
            to: to_state,
            cause,
        });
    }

    fn event(&mut self, e: Event) {
        if self.ch.events.push(e).is_err() {
            self.ch.counters.events_lost.fetch_add(1, Ordering::Relaxed);
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Signals {
    phi_h: f64,
    phi_m: f64,
    tau_h: f64,
    tau_d: f64,
    e: f64,
}
