//! `sea-rig`: the rig file: node ids, COB-IDs, encoder scalings and limits of one physical rig.
//! Every key is optional; left out, it keeps the default of the paper's rig.
//!
//! ```toml
//! plant = "my-plant.toml"        # sea-synth plant file (Ks, r, gear, G1); default: paper
//! rate_hz = 1000.0               # control rate
//! min_env_damping = 1.0          # N s/m the hand may be relied on to add
//! [drive]
//! node_id = 1
//! increments_per_rev = 2000      # motor encoder increments per motor revolution
//! direction = -1                 # +1 or -1: winch angle phi_m per positive motor turn
//! heartbeat_ms = 100
//! rpdo_timeout_ms = 20           # the drive stops by itself without RPDO1 (0x1400:05)
//! heartbeat_consumer_ms = 150    # ... or without the master's heartbeat (0x1016:01)
//! required = []                  # optional objects the drive must have (see below)
//! [drive.pdo]                    # mapping entries: index << 16 | sub-index << 8 | bits
//! tpdo1 = [0x60410010, 0x60640020]   # statusword, position actual value
//! tpdo2 = [0x606C0020]               # velocity actual value
//! rpdo1 = [0x60400010, 0x60FF0020]   # controlword, target velocity
//! [drive.identity]               # what the drive must report; a key left out is not
//! device_type = 0x00020192       #   checked: 0x1000 (bits 0-15: profile 402)
//! vendor = 0x00005EA0            # 0x1018:01 vendor-ID
//! product = 0x00000402           # 0x1018:02 product code
//! revision = 0x00010000          # 0x1018:03 revision number
//! [[drive.sdo]]                  # vendor objects, written in order and read back; none
//! index = 0x2000                 #   by default (this one is the simulator's RPDO timeout)
//! subindex = 0
//! size = 2                       # bytes: 1, 2 or 4
//! value = 20
//! deadline_ms = true             # a deadline in ms: lockstep runs write at least 5000
//! [encoder]
//! node_id = 2
//! heartbeat_ms = 100
//! resolution_um = 1.0            # the handle encoder's resolution (0x6004 counts um: >= 1)
//! noise_um = 0.5                 # its noise, RMS, um
//! [encoder.pdo]
//! tpdo1 = [0x60040020]           # position value
//! [encoder.identity]             # as [drive.identity]; profile 406
//! device_type = 0x00080196
//! vendor = 0x00005EA0
//! product = 0x00000406
//! revision = 0x00010000
//! [bus]
//! sync_cob_id = 0x080
//! bitrate = 1000000
//! heartbeat_timeout_periods = 3
//! master_id = 0x7F               # the driver's heartbeat is 0x700 + master_id
//! master_heartbeat_ms = 50
//! missing_tpdo_ms = 3            # a TPDO missing from every SYNC this long is a fault
//! [limits]
//! max_abs_tau_h_nm = 0.15        # |tau_h| beyond: a cable may go slack
//! handle_travel_m = 0.025        # either side of zero
//! max_handle_speed_m_s = 1.0     # a faster encoder step is a glitch
//! [quick_stop]
//! deceleration_rpm_s = 500000    # 0x6085, written at start-up: motor rpm per second
//! standstill_rpm = 20            # |velocity actual 0x606C| at or below this is at rest ...
//! standstill_ms = 10             # ... for this long: then disable voltage
//! timeout_margin_ms = 200        # beyond the ramp's own time: then disable voltage anyway
//! [sim]                          # what only the simulator uses (the driver ignores it)
//! backlash_rad = 0.001           # dead band between motor shaft and winch, rad of winch
//! ```
//!
//! Sensors ([`Sensors`]): the handle encoder's `resolution_um` and `noise_um` describe the
//! rig's encoder (its datasheet), and `[sim] backlash_rad` its gear; the driver neither
//! configures nor measures them, so it ignores them, and `vcan-sim` simulates them by
//! default (its `--noise`, `--quantization`, `--backlash` and a scenario's `[sim]` keys
//! override them). The motor encoder's resolution is `[drive] increments_per_rev`: the
//! driver scales 0x6064 by it and the simulator rounds the winch angle to it. An input
//! disturbance is not a property of a rig but an excitation a test applies, like the
//! hand's motion: it is a `vcan-sim --disturbance` flag and a scenario key only.
//!
//! The PDO layout keys may for now only name the layout the driver's PDO codecs decode
//! (`sea_canopen::pdo`, the defaults above); another is refused at load, naming the key.
//!
//! Every value is checked at load, on its own and against the others (node ids distinct,
//! SYNC on no node's COB-ID, the bus load at `rate_hz`, the deadlines against the
//! control period, the quick stop against the plant's top speed, the limits within a
//! hand's range: [`bounds`] gives each bound and why); the error lists every problem
//! of the file, each with its line and key.
//!
//! Identity (`[drive.identity]`, `[encoder.identity]`; the values above are the
//! simulator's): start-up reads each node's device type 0x1000 and identity 0x1018 and
//! refuses a node that reports another value for a key the file writes, before it
//! writes anything to either node. A `device_type` must name the node's profile in
//! bits 0-15 (402, 0x0192, for the drive; 406, 0x0196, for the encoder). Leave the
//! table out to accept any device at that node id (not recommended on a bus with other
//! devices). A generic template for real hardware: `driver/rig/examples/generic-cia402.toml`.
//!
//! The communication-loss objects the driver writes at start-up are optional: a drive
//! without one (SDO abort 0x06020000 or 0x06090011) is logged and start-up goes on.
//! `required` lists those that must be there (start-up then refuses a drive without
//! them): `consumer_heartbeat` (0x1016:01), `abort_connection_option` (0x6007),
//! `quick_stop_option` (0x605A), `rpdo_event_timer` (0x1400:05).
#![deny(missing_docs)]

use std::path::Path;

use sea_canopen::cob;
use sea_canopen::frame::{Frame, MAX_STANDARD_ID};
use sea_canopen::od::Address;
use sea_canopen::pdo::{self, Mapped};

pub mod bounds;
mod cross;
mod identity;
mod load;
mod node;
pub use identity::{ExpectedIdentity, FoundIdentity, IdentityDifference};
pub use node::{NodeRole, PerNode};

use sea_synth::plant::SeaPlant;
use sea_synth::toml_file::{self, FileError};

/// The rig: the plant model and how its signals are carried on the bus.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// Physical parameters and `G1` (paper Table 1, eq. 15).
    pub plant: SeaPlant,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Damping the hand is relied on to add, N s/m: the largest sampled passivity
    /// deficit `b_def` a controller may have to be run. A rig file's is 0..=20
    /// ([`bounds::MAX_ENV_DAMPING_N_S_PER_M`]: the top of human arm damping).
    pub min_env_damping: f64,
    /// Drive node id (CiA 402).
    pub drive_id: u8,
    /// Encoder node id (CiA 406).
    pub encoder_id: u8,
    /// Motor encoder increments per motor revolution: a whole number, in a rig file
    /// 1..=2^24 ([`bounds::MAX_INCREMENTS_PER_REV`]).
    pub increments_per_rev: f64,
    /// Sign of the winch angle `phi_m` per positive motor revolution. The paper's `G1`
    /// has a negative gain (a positive `omega_d` lowers `tau_h`), so a drive that turns
    /// positively for a positive target moves `phi_m` negatively: -1.
    pub direction: f64,
    /// Producer heartbeat time configured on the drive, ms.
    pub drive_heartbeat_ms: u16,
    /// Producer heartbeat time configured on the encoder, ms.
    pub encoder_heartbeat_ms: u16,
    /// A node is lost after this many heartbeat periods without one (at most 10 s in
    /// all: [`bounds::MAX_HEARTBEAT_LOSS_MS`]).
    pub heartbeat_timeout_periods: u32,
    /// COB-ID of SYNC.
    pub sync_cob_id: u16,
    /// Bus bit rate, bit/s (for bus-load figures): the cyclic frames at `rate_hz` may
    /// take at most [`bounds::MAX_BUS_LOAD_PERCENT`] of it ([`Rig::bus_load_percent`]).
    pub bitrate: u32,
    /// The driver's own node id as NMT master: its heartbeat is 0x700 + this.
    pub master_id: u8,
    /// Period of the master's heartbeat, ms (at most [`bounds::MAX_DEADLINE_MS`]).
    pub master_heartbeat_ms: u16,
    /// The drive's RPDO deadline, ms, written at start-up to RPDO1's event timer
    /// 0x1400:05 (CiA 301): without RPDO1 for this long the drive stops by itself. 0: not
    /// configured. Else two control periods to 1000 ms
    /// ([`bounds::MIN_NODE_DEADLINE_PERIODS`], [`bounds::MAX_DEADLINE_MS`]).
    pub drive_rpdo_timeout_ms: u16,
    /// The drive's consumer heartbeat time for the master (0x1016:01), ms. 0: not
    /// configured. Else more than `master_heartbeat_ms` plus one control period (the
    /// loop sends the heartbeat between cycles), and at most 1000 ms.
    pub drive_heartbeat_consumer_ms: u16,
    /// Safety limits of the mechanics.
    pub limits: Limits,
    /// The missing-TPDO patience, ms: a TPDO that answers none of the SYNCs sent over
    /// this long stops the actuator. 3 ms: three cycles at 1 kHz, as the driver always
    /// had; a node on a real bus answers within microseconds, so three missed answers
    /// in a row are a failure, not jitter, and the drive runs on the last command for
    /// that long (at 44 rad/s, 0.13 rad of winch, 6 mNm of spring). A host that stalls
    /// for tens of ms (a shared VM) needs more, and says so in its rig file. One control
    /// period to 1000 ms ([`bounds::MAX_DEADLINE_MS`]).
    pub missing_tpdo_ms: u32,
    /// How a quick stop ends (CiA 402 Quick stop active until standstill).
    pub quick_stop: QuickStop,
    /// The PDO layout configured at start-up.
    pub pdo: PdoLayout,
    /// Vendor-specific SDO writes to the drive at start-up, in order (`[[drive.sdo]]`).
    pub drive_sdo: Vec<VendorSdo>,
    /// The optional communication-loss objects this drive must have.
    pub required: Vec<LossObject>,
    /// The identity each node must report at start-up (`[drive.identity]`,
    /// `[encoder.identity]`): checked before anything is configured; none by default.
    pub identity: PerNode<ExpectedIdentity>,
    /// The sensors and the gear as the simulator reproduces them (`[encoder]
    /// resolution_um`, `noise_um`, `[sim] backlash_rad`); the driver ignores them.
    pub sensors: Sensors,
}

/// What the rig's sensors and gear add to the ideal signals: the handle encoder's
/// resolution and noise and the backlash between the motor shaft and the winch. The
/// simulator reproduces them; the driver ignores them (it neither configures nor measures
/// them). The defaults are a realistic rig: a 1 um linear encoder with 0.5 um RMS of
/// noise, and 1 mrad of backlash at the winch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensors {
    /// Resolution of the handle encoder, um (`[encoder] resolution_um`; >= 1: the
    /// position value 0x6004 counts whole micrometres). The reading is
    /// `round(x / q) q`, then whole micrometres.
    pub encoder_resolution_um: f64,
    /// Standard deviation of the handle encoder's noise, um (`[encoder] noise_um`),
    /// white and Gaussian, added before the rounding.
    pub encoder_noise_um: f64,
    /// Width of the dead band between the motor shaft and the winch, rad of winch angle
    /// (`[sim] backlash_rad`).
    pub backlash_rad: f64,
}

impl Rig {
    /// The rig's measurement chain as sea-synth's command-noise requirement takes it
    /// ([`sea_synth::robust::Sensors`]): the handle encoder of `[encoder]` and the motor
    /// encoder's `[drive] increments_per_rev`.
    pub fn noise_sensors(&self) -> sea_synth::robust::Sensors {
        sea_synth::robust::Sensors {
            handle_resolution_um: self.sensors.encoder_resolution_um,
            handle_noise_um: self.sensors.encoder_noise_um,
            motor_increments_per_rev: self.increments_per_rev,
        }
    }
}

impl Sensors {
    /// Ideal sensors: the 1 um of the position value, no noise, no backlash.
    pub const IDEAL: Sensors = Sensors {
        encoder_resolution_um: 1.0,
        encoder_noise_um: 0.0,
        backlash_rad: 0.0,
    };
}

impl Default for Sensors {
    /// 1 um resolution, 0.5 um RMS noise, 1 mrad backlash.
    fn default() -> Self {
        Self {
            encoder_resolution_um: 1.0,
            encoder_noise_um: 0.5,
            backlash_rad: 0.001,
        }
    }
}

/// The PDO mappings written at start-up (CiA 301 0x1600 / 0x1A00 records).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PdoLayout {
    /// Drive TPDO1 (0x1A00).
    pub drive_tpdo1: Vec<Mapped>,
    /// Drive TPDO2 (0x1A01).
    pub drive_tpdo2: Vec<Mapped>,
    /// Drive RPDO1 (0x1600).
    pub drive_rpdo1: Vec<Mapped>,
    /// Encoder TPDO1 (0x1A00).
    pub encoder_tpdo1: Vec<Mapped>,
}

impl Default for PdoLayout {
    /// The layout of `sea_canopen::pdo`'s codecs.
    fn default() -> Self {
        Self {
            drive_tpdo1: pdo::DRIVE_TPDO1_MAPPING.to_vec(),
            drive_tpdo2: pdo::DRIVE_TPDO2_MAPPING.to_vec(),
            drive_rpdo1: pdo::DRIVE_RPDO1_MAPPING.to_vec(),
            encoder_tpdo1: pdo::ENCODER_TPDO1_MAPPING.to_vec(),
        }
    }
}

/// One `[[drive.sdo]]` entry: an expedited SDO download to the drive, read back after.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VendorSdo {
    /// Object index and sub-index.
    pub addr: Address,
    /// Size in bytes: 1, 2 or 4.
    pub size: u8,
    /// The value, as its `size` little-endian bytes (a negative value in the file is
    /// written in two's complement).
    pub value: u32,
    /// The value is a deadline in ms: lockstep runs write at least
    /// `LOCKSTEP_RPDO_TIMEOUT_MS` (the driver's) instead.
    pub deadline_ms: bool,
}

/// An optional communication-loss object the driver writes at start-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LossObject {
    /// 0x1016:01 consumer heartbeat time for the master (CiA 301).
    ConsumerHeartbeat,
    /// 0x6007 abort connection option code (CiA 402).
    AbortConnectionOption,
    /// 0x605A quick stop option code (CiA 402).
    QuickStopOption,
    /// 0x1400:05 RPDO1 event timer, the RPDO deadline (CiA 301).
    RpdoEventTimer,
}

impl LossObject {
    /// All four, in the order they are written.
    pub const ALL: [LossObject; 4] = [
        Self::ConsumerHeartbeat,
        Self::AbortConnectionOption,
        Self::QuickStopOption,
        Self::RpdoEventTimer,
    ];

    /// The name in the rig file's `required`.
    pub fn key(self) -> &'static str {
        match self {
            Self::ConsumerHeartbeat => "consumer_heartbeat",
            Self::AbortConnectionOption => "abort_connection_option",
            Self::QuickStopOption => "quick_stop_option",
            Self::RpdoEventTimer => "rpdo_event_timer",
        }
    }
}

/// What the mechanics allow; beyond, the supervisor stops the actuator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest spring torque `|tau_h|`, Nm: beyond, a cable could go slack. In a rig
    /// file at most 140 N at the handle ([`bounds::MAX_HANDLE_FORCE_N`] times the winch
    /// radius).
    pub max_abs_tau_h_nm: f64,
    /// Handle travel either side of zero, m (in a rig file at most
    /// [`bounds::MAX_HANDLE_TRAVEL_M`]).
    pub handle_travel_m: f64,
    /// Fastest a hand can move the handle, m/s: a larger encoder step between two
    /// cycles is a glitch, not motion (in a rig file at most
    /// [`bounds::MAX_HANDLE_SPEED_M_S`]).
    pub max_handle_speed_m_s: f64,
}

impl Default for Limits {
    /// 0.15 Nm (3 rad of spring deflection, 22 mm of cable stretch), +-25 mm of travel,
    /// 1 m/s (a fast reach; the paper's 6 Hz chirp of 1 rad peaks at 0.27 m/s).
    fn default() -> Self {
        Self {
            max_abs_tau_h_nm: 0.15,
            handle_travel_m: 0.025,
            max_handle_speed_m_s: 1.0,
        }
    }
}

impl Default for Rig {
    fn default() -> Self {
        Self {
            plant: SeaPlant::default(),
            rate_hz: 1000.0,
            min_env_damping: 1.0,
            drive_id: 1,
            encoder_id: 2,
            increments_per_rev: 2000.0,
            direction: -1.0,
            drive_heartbeat_ms: 100,
            encoder_heartbeat_ms: 100,
            heartbeat_timeout_periods: 3,
            sync_cob_id: cob::SYNC,
            bitrate: 1_000_000,
            master_id: 0x7F,
            master_heartbeat_ms: 50,
            drive_rpdo_timeout_ms: 20,
            drive_heartbeat_consumer_ms: 150,
            limits: Limits::default(),
            quick_stop: QuickStop::default(),
            pdo: PdoLayout::default(),
            drive_sdo: Vec::new(),
            required: Vec::new(),
            identity: PerNode::default(),
            missing_tpdo_ms: 3,
            sensors: Sensors::default(),
        }
    }
}

impl Rig {
    /// Reads a rig file; a relative `plant` path is relative to the rig file.
    pub fn from_file(path: &Path) -> Result<Self, FileError> {
        let text = toml_file::read_text(path)?;
        Self::from_text(path, &text)
    }

    /// Reads the text of a rig file; `path` names it in errors and anchors a relative
    /// `plant` path. Each value is checked on its own and against the others (the
    /// bounds: [`bounds`]); the error lists every problem, each at its key's line
    /// ([`FileError::also`]), the first in file order first.
    pub fn from_text(path: &Path, text: &str) -> Result<Self, FileError> {
        load::rig_of_text(path, text)
    }

    /// Winch angle `phi_m` (rad) of a motor position in increments.
    pub fn phi_m_rad(&self, position_inc: i32) -> f64 {
        self.direction * f64::from(position_inc) * std::f64::consts::TAU
            / (self.increments_per_rev * self.plant.gear_ratio)
    }

    /// Motor position in increments of a winch angle (rounded: the encoder's resolution).
    pub fn position_inc(&self, phi_m_rad: f64) -> i32 {
        (self.direction * phi_m_rad * self.increments_per_rev * self.plant.gear_ratio
            / std::f64::consts::TAU)
            .round() as i32
    }

    /// Target velocity 0x60FF in motor rpm for a winch velocity command `omega_d`
    /// (rad/s): `omega_d` times the gear ratio, in rev/min, rounded. The drive tracks it
    /// positively; `phi_m` then moves by `direction` per motor turn, which with the
    /// paper's negative `G1` (`direction = -1`) is `d phi_m/dt ~ -omega_d`.
    pub fn target_rpm(&self, omega_d_rad_s: f64) -> i32 {
        (-self.direction * omega_d_rad_s * self.plant.gear_ratio * 60.0 / std::f64::consts::TAU)
            .round() as i32
    }

    /// The `omega_d` (rad/s at the winch) a target velocity in motor rpm stands for.
    pub fn omega_d_rad_s(&self, target_rpm: f64) -> f64 {
        -self.direction * target_rpm * std::f64::consts::TAU / (60.0 * self.plant.gear_ratio)
    }

    /// Motor velocity (rpm, rounded, as 0x606C reports it) of a winch rate `d phi_m/dt`.
    pub fn motor_rpm(&self, phi_m_rate_rad_s: f64) -> i32 {
        (self.direction * phi_m_rate_rad_s * self.plant.gear_ratio * 60.0 / std::f64::consts::TAU)
            .round() as i32
    }

    /// Winch rate `d phi_m/dt` (rad/s) of a motor velocity in rpm.
    pub fn phi_m_rate_rad_s(&self, motor_rpm: f64) -> f64 {
        self.direction * motor_rpm * std::f64::consts::TAU / (60.0 * self.plant.gear_ratio)
    }

    /// Handle angle `phi_h = x / r` (rad) of an encoder reading in micrometres.
    pub fn phi_h_rad(&self, position_um: i32) -> f64 {
        f64::from(position_um) * 1e-6 / self.plant.winch_radius_m
    }

    /// Encoder reading (micrometres, rounded) of a handle angle.
    pub fn position_um(&self, phi_h_rad: f64) -> i32 {
        (phi_h_rad * self.plant.winch_radius_m * 1e6).round() as i32
    }

    /// The slaves' node ids.
    pub fn node_ids(&self) -> PerNode<u8> {
        PerNode {
            drive: self.drive_id,
            encoder: self.encoder_id,
        }
    }

    /// Which slave has node id `id`, if either.
    pub fn role_of(&self, id: u8) -> Option<NodeRole> {
        NodeRole::ALL
            .into_iter()
            .find(|&r| self.node_ids()[r] == id)
    }

    /// The producer heartbeat times configured on the slaves, ms.
    pub fn heartbeat_ms(&self) -> PerNode<u16> {
        PerNode {
            drive: self.drive_heartbeat_ms,
            encoder: self.encoder_heartbeat_ms,
        }
    }

    /// Control period, s.
    pub fn dt_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// The motor's top speed, rpm: the plant's `omega_max_rad_s` (the saturation of
    /// `omega_d`, at the winch) times the gear ratio, the speed [`Rig::target_rpm`]
    /// commands at the saturation.
    pub fn max_motor_rpm(&self) -> f64 {
        self.plant.omega_max_rad_s * self.plant.gear_ratio * 60.0 / std::f64::consts::TAU
    }

    /// The frames of one cycle, in the order they go: SYNC, the drive's TPDO1 and TPDO2
    /// and the encoder's TPDO1 (the answers to it), the drive's RPDO1 (the command); each
    /// as long as its PDO layout maps, with zero data.
    pub fn cycle_frames(&self) -> [Frame; 5] {
        let zeros = [0u8; 8];
        let frame = |id: u16, mapped: &[Mapped]| {
            let bytes: usize = mapped.iter().map(|m| usize::from(m.bits)).sum::<usize>() / 8;
            Frame::new(id & MAX_STANDARD_ID, &zeros[..bytes.min(8)])
                .expect("the id is masked to 11 bits and the length to 8")
        };
        let (d, e) = (self.drive_id, self.encoder_id);
        [
            frame(self.sync_cob_id, &[]),
            frame(cob::tpdo1(d), &self.pdo.drive_tpdo1),
            frame(cob::tpdo2(d), &self.pdo.drive_tpdo2),
            frame(cob::tpdo1(e), &self.pdo.encoder_tpdo1),
            frame(cob::rpdo1(d), &self.pdo.drive_rpdo1),
        ]
    }

    /// Bits on the wire per cycle, worst case with bit stuffing
    /// ([`Frame::wire_bits_max`] of [`Rig::cycle_frames`]; 475 at the defaults).
    pub fn cycle_bits(&self) -> u32 {
        self.cycle_frames().iter().map(Frame::wire_bits_max).sum()
    }

    /// The rules between values a rig file is held to at load (node ids, SYNC, bus load,
    /// deadlines against the period, the quick stop and the limits against the plant:
    /// [`bounds`]), checked on this rig as it is; each problem's message, none when it
    /// passes. A rig loaded from a file passes; one changed after, as `sea-driver --rate`
    /// changes `rate_hz`, should be checked again with this.
    pub fn problems(&self) -> Vec<String> {
        load::rules_of(self)
    }

    /// Bus load of the cyclic traffic at `rate_hz`, percent of `bitrate`, worst case (bit
    /// stuffing): 47.5 % at the defaults (1 kHz, 1 Mbit/s). A rig file is refused beyond
    /// [`bounds::MAX_BUS_LOAD_PERCENT`] at its `rate_hz`.
    pub fn bus_load_percent(&self, rate_hz: f64) -> f64 {
        100.0 * f64::from(self.cycle_bits()) * rate_hz / f64::from(self.bitrate)
    }
}

/// A supervision a rig file switches off with a 0: `[drive] rpdo_timeout_ms`,
/// `[drive] heartbeat_consumer_ms`, or a `[[drive.sdo]]` deadline (`deadline_ms = true`)
/// of value 0. The driver refuses to start with one unless told to run without it
/// (`sea-driver --allow-disabled-watchdog`). (`heartbeat_ms`, `master_heartbeat_ms`,
/// `heartbeat_timeout_periods` and `missing_tpdo_ms` cannot be 0: refused at load.)
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DisabledWatchdog {
    /// The table: `drive` or `drive.sdo`.
    pub table: &'static str,
    /// The key set to 0.
    pub key: &'static str,
    /// For `[[drive.sdo]]`: which entry, 0-based.
    pub entry: Option<usize>,
    /// What no longer watches the master, and what that leaves.
    pub what: String,
}

impl std::fmt::Display for DisabledWatchdog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.entry {
            Some(n) => write!(f, "`[[{}]]` entry {} `{} = 0`", self.table, n + 1, self.key)?,
            None => write!(f, "`[{}] {} = 0`", self.table, self.key)?,
        }
        write!(f, " switches off {}", self.what)
    }
}

impl DisabledWatchdog {
    /// The 1-based line of the key in the rig file's `text`, where it is written.
    pub fn line_in(&self, text: &str) -> Option<usize> {
        toml_file::entry_key_line(text, self.table, self.entry.unwrap_or(0), self.key)
    }
}

impl Rig {
    /// The watchdogs this rig switches off (none at the defaults).
    pub fn disabled_watchdogs(&self) -> Vec<DisabledWatchdog> {
        let mut v = Vec::new();
        if self.drive_rpdo_timeout_ms == 0 {
            v.push(DisabledWatchdog {
                table: "drive",
                key: "rpdo_timeout_ms",
                entry: None,
                what: "the drive's RPDO deadline (RPDO1's event timer 0x1400:05 is not written): \
                       a driver that stops sending leaves the drive running on its last command \
                       unless the consumer heartbeat catches it (default 20 ms)"
                    .into(),
            });
        }
        if self.drive_heartbeat_consumer_ms == 0 {
            v.push(DisabledWatchdog {
                table: "drive",
                key: "heartbeat_consumer_ms",
                entry: None,
                what: "the drive's consumer heartbeat for the master (0x1016:01 is not written): \
                       a driver that dies leaves the drive running unless the RPDO deadline \
                       catches it (default 150 ms)"
                    .into(),
            });
        }
        for (n, e) in self.drive_sdo.iter().enumerate() {
            if e.deadline_ms && e.value == 0 {
                v.push(DisabledWatchdog {
                    table: "drive.sdo",
                    key: "value",
                    entry: Some(n),
                    what: format!(
                        "the vendor deadline {:#06x}:{:02x} (`deadline_ms = true`, written as 0)",
                        e.addr.index, e.addr.sub
                    ),
                });
            }
        }
        v
    }
}

/// How the master ends a quick stop (rig file `[quick_stop]`): it holds the controlword
/// Quick stop while the drive is in CiA 402 Quick stop active and ramps down at 0x6085,
/// until the drive is at standstill (velocity actual 0x606C within `standstill_rpm` for
/// `standstill_ms`, the master's counterpart of the drive's velocity threshold
/// 0x606F/0x6070, or the statusword's target reached, bit 10) or the timeout, and only
/// then sends Disable voltage. Times are ms; the loop converts them to cycles at the
/// rig's rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuickStop {
    /// Quick stop deceleration 0x6085 written to the drive at start-up, motor rpm/s
    /// (CiA 402 gives 0x6085 in the drive's acceleration unit, velocity unit per second;
    /// this rig's velocity unit is motor rpm, as in 0x606C and 0x60FF). In a rig file
    /// enough to stop from the motor's top speed within
    /// [`bounds::MAX_QUICK_STOP_RAMP_MS`].
    pub deceleration_rpm_s: u32,
    /// Largest |velocity actual 0x606C| counted as standstill, motor rpm (in a rig file
    /// at most [`bounds::MAX_STANDSTILL_SHARE`] of the motor's top speed).
    pub standstill_rpm: u32,
    /// How long the velocity must stay within `standstill_rpm`, ms (at most
    /// [`bounds::MAX_QUICK_STOP_HOLD_MS`]).
    pub standstill_ms: u32,
    /// Added to the ramp's own time (speed at the start of the stop / deceleration) and
    /// `standstill_ms`: past that the master disables voltage even without standstill,
    /// ms. Covers the drive's velocity loop settling after its ramp (the paper's `V(s)`
    /// settles in about 0.1 s) and a few cycles of bus latency. At most
    /// [`bounds::MAX_QUICK_STOP_HOLD_MS`].
    pub timeout_margin_ms: u32,
}

impl Default for QuickStop {
    /// 500,000 rpm/s: full speed (44 rad/s at the winch, 5,882 motor rpm) to rest in
    /// 11.8 ms; at rest within 20 rpm (0.15 rad/s at the winch) for 10 ms; 200 ms margin.
    fn default() -> Self {
        Self {
            deceleration_rpm_s: 500_000,
            standstill_rpm: 20,
            standstill_ms: 10,
            timeout_margin_ms: 200,
        }
    }
}

impl QuickStop {
    /// The time the drive's ramp takes from `speed_rpm` (motor rpm) to zero, ms.
    pub fn ramp_ms(&self, speed_rpm: f64) -> f64 {
        1000.0 * speed_rpm.abs() / f64::from(self.deceleration_rpm_s.max(1))
    }

    /// After this long in a quick stop begun at `speed_rpm` (motor rpm) the master
    /// disables voltage even if the drive never reported standstill, ms: the ramp's time
    /// plus the standstill time plus the margin.
    pub fn timeout_ms(&self, speed_rpm: f64) -> f64 {
        self.ramp_ms(speed_rpm) + f64::from(self.standstill_ms) + f64::from(self.timeout_margin_ms)
    }
}

/// Checks a control rate: 10 Hz..10 kHz (beyond, a CAN bus cannot carry the PDOs).
pub fn check_rate(r: f64) -> Result<f64, String> {
    if r.is_finite() && (10.0..=10_000.0).contains(&r) {
        Ok(r)
    } else {
        Err(format!("the control rate must be 10..=10000 Hz, got {r}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn write(name: &str, text: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("sea-rig-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn watchdogs_switched_off_by_a_zero_are_listed_with_their_lines() {
        assert_eq!(Rig::default().disabled_watchdogs(), Vec::new());
        let text = "rate_hz = 1000.0\n\
                    [drive]\n\
                    heartbeat_consumer_ms = 150\n\
                    rpdo_timeout_ms = 0\n\
                    [[drive.sdo]]\n\
                    index = 0x2000\nsubindex = 0\nsize = 2\nvalue = 20\ndeadline_ms = true\n\
                    [[drive.sdo]]\n\
                    index = 0x2001\nsubindex = 0\nsize = 2\nvalue = 0\ndeadline_ms = true\n\
                    [[drive.sdo]]\n\
                    index = 0x2002\nsubindex = 0\nsize = 2\nvalue = 0\n";
        let rig = Rig::from_text(Path::new("rig.toml"), text).unwrap();
        let off = rig.disabled_watchdogs();
        assert_eq!(off.len(), 2, "{off:?}");
        assert_eq!(
            (off[0].key, off[0].line_in(text)),
            ("rpdo_timeout_ms", Some(4))
        );
        assert!(
            off[0].to_string().starts_with(
                "`[drive] rpdo_timeout_ms = 0` switches off the drive's RPDO deadline"
            )
        );
        // The second vendor entry (the third is not a deadline).
        assert_eq!((off[1].entry, off[1].line_in(text)), (Some(1), Some(15)));
        assert!(off[1].to_string().contains("0x2001:00"), "{}", off[1]);
        let both = Rig::from_text(
            Path::new("rig.toml"),
            "[drive]\nheartbeat_consumer_ms = 0\nrpdo_timeout_ms = 0\n",
        )
        .unwrap();
        let keys: Vec<_> = both.disabled_watchdogs().iter().map(|w| w.key).collect();
        assert_eq!(keys, ["rpdo_timeout_ms", "heartbeat_consumer_ms"]);
    }

    #[test]
    fn scalings_invert_and_follow_the_issue() {
        let rig = Rig::default();
        // 2000 inc per motor turn, 14:1: one winch turn is 28,000 increments.
        assert_eq!(rig.position_inc(-std::f64::consts::TAU), 28_000);
        assert!((rig.phi_m_rad(28_000) + std::f64::consts::TAU).abs() < 1e-12);
        // omega_d = 1 rad/s at the winch is 14 rad/s at the motor = 133.7 rpm; the
        // motor turning at it moves phi_m at -1 rad/s (the paper's negative G1).
        assert_eq!(rig.target_rpm(1.0), 134);
        assert!((rig.omega_d_rad_s(133.690) - 1.0).abs() < 1e-4);
        assert_eq!(rig.motor_rpm(-1.0), 134);
        assert!((rig.phi_m_rate_rad_s(133.690) + 1.0).abs() < 1e-4);
        // phi_h = x / 7.25 mm.
        assert_eq!(rig.position_um(1.0), 7250);
        assert!((rig.phi_h_rad(7250) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_rig_file_overrides_and_refuses_bad_keys() {
        let p = write(
            "ok.toml",
            "rate_hz = 500.0\n[drive]\nnode_id = 5\ndirection = 1\n",
        );
        let rig = Rig::from_file(&p).unwrap();
        assert_eq!((rig.rate_hz, rig.drive_id, rig.direction), (500.0, 5, 1.0));
        assert_eq!(rig.encoder_id, 2);

        let p = write("unknown.toml", "[drive]\nnode = 5\n");
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("unknown field `node`"), "{e}");
        let p = write("id.toml", "[encoder]\nnode_id = 1\n");
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("both have node id 1"), "{e}");
        let p = write("dir.toml", "[drive]\ndirection = 2\n");
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("dir.toml:2") && e.contains("1 or -1"), "{e}");
        let p = write("rate.toml", "rate_hz = 0.0\n");
        assert!(
            Rig::from_file(&p)
                .unwrap_err()
                .to_string()
                .contains("10..=10000 Hz")
        );
    }
    #[test]
    fn the_quick_stop_table_sets_the_stop_and_refuses_no_ramp() {
        let p = write(
            "qs.toml",
            "[quick_stop]\ndeceleration_rpm_s = 100000\nstandstill_rpm = 5\nstandstill_ms = 20\ntimeout_margin_ms = 50\n",
        );
        let q = Rig::from_file(&p).unwrap().quick_stop;
        assert_eq!(
            q,
            QuickStop {
                deceleration_rpm_s: 100_000,
                standstill_rpm: 5,
                standstill_ms: 20,
                timeout_margin_ms: 50,
            }
        );
        // 5,000 rpm at 100,000 rpm/s: a 50 ms ramp, then 20 ms at rest, 50 ms margin.
        assert!((q.ramp_ms(-5000.0) - 50.0).abs() < 1e-12);
        assert!((q.timeout_ms(5000.0) - 120.0).abs() < 1e-12);
        let p = write("qs0.toml", "[quick_stop]\ndeceleration_rpm_s = 0\n");
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("qs0.toml:2") && e.contains("must be > 0"), "{e}");
        let p = write("qsx.toml", "[quick_stop]\nstandstill_s = 1\n");
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("unknown field `standstill_s`"), "{e}");
    }

    #[test]
    fn pdo_layout_keys_take_only_what_the_codecs_decode() {
        let p = write(
            "pdo-ok.toml",
            "[drive.pdo]\ntpdo1 = [0x60410010, 0x60640020]\nrpdo1 = [0x60400010, 0x60FF0020]\n[encoder.pdo]\ntpdo1 = [0x60040020]\n",
        );
        assert_eq!(Rig::from_file(&p).unwrap().pdo, PdoLayout::default());
        let p = write(
            "pdo-bad.toml",
            "[drive]\nnode_id = 1\n[drive.pdo]\ntpdo2 = [0x606C0010]\n",
        );
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(
            e.contains("pdo-bad.toml:4")
                && e.contains("`[drive.pdo] tpdo2` = [0x606c0010]")
                && e.contains("cannot decode")
                && e.contains("0x606c:00 (32 bits)"),
            "{e}"
        );
        let p = write("pdo-enc.toml", "[encoder.pdo]\ntpdo1 = []\n");
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("`[encoder.pdo] tpdo1` = []"), "{e}");
        let p = write("pdo-key.toml", "[drive.pdo]\ntpdo3 = [1]\n");
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("unknown field `tpdo3`"), "{e}");
    }

    #[test]
    fn vendor_sdos_and_required_objects_are_parsed_and_checked() {
        let rig = Rig::default();
        assert!(rig.drive_sdo.is_empty() && rig.required.is_empty());
        let p = write(
            "sdo-ok.toml",
            "[drive]\nrequired = [\"rpdo_event_timer\", \"quick_stop_option\"]\n\
             [[drive.sdo]]\nindex = 0x2000\nsubindex = 0\nsize = 2\nvalue = 20\ndeadline_ms = true\n\
             [[drive.sdo]]\nindex = 0x2001\nsubindex = 3\nsize = 1\nvalue = -1\n",
        );
        let rig = Rig::from_file(&p).unwrap();
        assert_eq!(
            rig.required,
            vec![LossObject::RpdoEventTimer, LossObject::QuickStopOption]
        );
        assert_eq!(
            rig.drive_sdo,
            vec![
                VendorSdo {
                    addr: Address {
                        index: 0x2000,
                        sub: 0
                    },
                    size: 2,
                    value: 20,
                    deadline_ms: true
                },
                VendorSdo {
                    addr: Address {
                        index: 0x2001,
                        sub: 3
                    },
                    size: 1,
                    value: 0xFF,
                    deadline_ms: false
                },
            ]
        );
        for (name, text, want) in [
            (
                "req.toml",
                "[drive]\nrequired = [\"rpdo_timer\"]\n",
                "`[drive] required` names `rpdo_timer`, which is none of consumer_heartbeat",
            ),
            (
                "size.toml",
                "[[drive.sdo]]\nindex = 0x2000\nsubindex = 0\nsize = 3\nvalue = 1\n",
                "entry 1 (0x2000:00): `size` must be 1, 2 or 4",
            ),
            (
                "fit.toml",
                "[[drive.sdo]]\nindex = 0x2000\nsubindex = 0\nsize = 1\nvalue = 256\n",
                "`value` 256 does not fit in 1 bytes",
            ),
            (
                "pdoidx.toml",
                "[[drive.sdo]]\nindex = 0x1A00\nsubindex = 0\nsize = 1\nvalue = 0\n",
                "PDO parameters, set by the `pdo` keys",
            ),
            (
                "dl.toml",
                "[[drive.sdo]]\nindex = 0x2000\nsubindex = 0\nsize = 1\nvalue = 20\ndeadline_ms = true\n",
                "a `deadline_ms` entry needs `size` 2 or 4",
            ),
            (
                "missing.toml",
                "[[drive.sdo]]\nindex = 0x2000\nsize = 2\nvalue = 20\n",
                "missing field `subindex`",
            ),
        ] {
            let e = Rig::from_file(&write(name, text)).unwrap_err().to_string();
            assert!(e.contains(want), "{name}: {e}");
        }
    }

    #[test]
    fn a_sync_cob_id_a_node_uses_is_refused() {
        let p = write("sync181.toml", "[bus]\nsync_cob_id = 0x181\n");
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(
            e.contains("sync181.toml:2") && e.contains("drive's TPDO1"),
            "{e}"
        );
        let p = write(
            "sync-enc.toml",
            "[encoder]\nnode_id = 3\n[bus]\nsync_cob_id = 0x703\n",
        );
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("encoder's heartbeat"), "{e}");
        let p = write("sync-ok.toml", "[bus]\nsync_cob_id = 0x090\n");
        assert_eq!(Rig::from_file(&p).unwrap().sync_cob_id, 0x090);
    }

    #[test]
    fn the_default_rig_is_the_rig_profile_s_sensors() {
        // sea-synth's rig profile bounds the command noise of these sensors: the two
        // descriptions of one rig must not drift apart.
        assert_eq!(
            Rig::default().noise_sensors(),
            sea_synth::robust::Sensors::default()
        );
    }

    #[test]
    fn the_sensors_default_to_a_realistic_rig_and_are_read_and_checked() {
        let s = Rig::default().sensors;
        assert_eq!(
            (s.encoder_resolution_um, s.encoder_noise_um, s.backlash_rad),
            (1.0, 0.5, 0.001)
        );
        let p = write(
            "sensors.toml",
            "[encoder]\nresolution_um = 5.0\nnoise_um = 0.0\n[sim]\nbacklash_rad = 0.0\n",
        );
        let s = Rig::from_file(&p).unwrap().sensors;
        assert_eq!(
            s,
            Sensors {
                encoder_resolution_um: 5.0,
                ..Sensors::IDEAL
            }
        );
        for (name, text, want) in [
            (
                "res.toml",
                "[encoder]\nnode_id = 2\nresolution_um = 0.5\n",
                "res.toml:3: `[encoder] resolution_um` must be >= 1 um",
            ),
            (
                "noise.toml",
                "[encoder]\nnoise_um = -1.0\n",
                "noise.toml:2: `[encoder] noise_um` must be a number >= 0 um, got -1",
            ),
            (
                "backlash.toml",
                "[sim]\nbacklash_rad = nan\n",
                "backlash.toml:2: `[sim] backlash_rad` must be a number >= 0 rad, got NaN",
            ),
            (
                "simkey.toml",
                "[sim]\nnoise_um = 1.0\n",
                "unknown field `noise_um`",
            ),
        ] {
            let e = Rig::from_file(&write(name, text)).unwrap_err().to_string();
            assert!(e.contains(want), "{name}: {e}");
        }
    }

    #[test]
    fn the_missing_tpdo_patience_is_a_time_in_ms() {
        assert_eq!(Rig::default().missing_tpdo_ms, 3);
        let p = write("patience.toml", "[bus]\nmissing_tpdo_ms = 200\n");
        assert_eq!(Rig::from_file(&p).unwrap().missing_tpdo_ms, 200);
        let p = write("patience0.toml", "[bus]\nmissing_tpdo_ms = 0\n");
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(
            e.contains("patience0.toml:2") && e.contains(">= 1 ms"),
            "{e}"
        );
    }

    /// The values of issue 21 that each used to reach the bus open: one file, every
    /// problem at once, in file order, each with its line and key; the first line on
    /// stderr (the whole error is one line) names the first.
    #[test]
    fn several_problems_come_out_at_once_each_with_its_line_and_key() {
        let text = "rate_hz = 100.0\n\
                    min_env_damping = 1e9\n\
                    [drive]\n\
                    increments_per_rev = 1.5\n\
                    rpdo_timeout_ms = 1\n\
                    [bus]\n\
                    master_id = 1\n\
                    bitrate = 125000\n\
                    missing_tpdo_ms = 100000\n\
                    [limits]\n\
                    handle_travel_m = 1e9\n\
                    [quick_stop]\n\
                    standstill_rpm = 100000\n\
                    timeout_margin_ms = 4000000000\n";
        let e = Rig::from_text(Path::new("rig.toml"), text).unwrap_err();
        let got: Vec<(Option<usize>, &str)> = e
            .problems()
            .map(|p| {
                let key = p.message.split('`').nth(1).unwrap_or("");
                (p.line, key)
            })
            .collect();
        assert_eq!(
            got,
            [
                (Some(2), "min_env_damping"),
                (Some(4), "[drive] increments_per_rev"),
                (Some(5), "[drive] rpdo_timeout_ms"),
                (Some(7), "[bus] master_id"),
                (Some(9), "[bus] missing_tpdo_ms"),
                (Some(11), "[limits] handle_travel_m"),
                (Some(13), "[quick_stop] standstill_rpm"),
                (Some(14), "[quick_stop] timeout_margin_ms"),
            ],
            "{e}"
        );
        let shown = e.to_string();
        assert!(!shown.contains('\n'), "{shown}");
        assert!(
            shown.starts_with("rig.toml:2: `min_env_damping` must be 0..=20 N s/m, got 1e9"),
            "{shown}"
        );
        assert_eq!(shown.matches("; also rig.toml:").count(), 7, "{shown}");
        // 125 kbit/s at 100 Hz is 38 %: within the bound; at 1 kHz it would not be.
        assert!(!shown.contains("bus load"), "{shown}");
        let at_1k = text.replace("rate_hz = 100.0", "rate_hz = 1000.0");
        let e = Rig::from_text(Path::new("rig.toml"), &at_1k).unwrap_err();
        assert!(
            e.problems().any(|p| p.message.contains("380.0 % bus load")),
            "{e}"
        );
    }

    /// The figures `sea-driver` reports: 475 bits a cycle, 47.5 % of 1 Mbit/s at 1 kHz.
    #[test]
    fn the_bus_load_counts_the_five_frames_of_a_cycle() {
        let rig = Rig::default();
        let lens: Vec<usize> = rig.cycle_frames().iter().map(|f| f.data().len()).collect();
        assert_eq!(lens, [0, 6, 4, 4, 6]);
        let ids: Vec<u16> = rig.cycle_frames().iter().map(Frame::id).collect();
        assert_eq!(ids, [0x080, 0x181, 0x281, 0x182, 0x201]);
        assert_eq!(rig.cycle_bits(), 475);
        assert!((rig.bus_load_percent(1000.0) - 47.5).abs() < 1e-9);
        let slow = Rig {
            bitrate: 125_000,
            ..Rig::default()
        };
        assert!((slow.bus_load_percent(1000.0) - 380.0).abs() < 1e-9);
        assert!((rig.max_motor_rpm() - 5882.4).abs() < 0.1);
    }

    /// The rig files the project ships and writes: the simulator's, the hardware
    /// template (as shipped and with its identity filled in), the slow test
    /// guest's variants (`tests/vcan/acceptance.sh`, `bench/loop_vcan.sh`, as they
    /// write them) and the defaults as this crate's and the README's references list
    /// them (with the plant file they name).
    #[test]
    fn the_shipped_and_documented_rig_files_pass() {
        let sim = include_str!("../../../vcan-sim/rig.toml");
        let guest = format!("{sim}[bus]\nheartbeat_timeout_periods = 30\n");
        let realtime = "[bus]\nheartbeat_timeout_periods = 30\nmissing_tpdo_ms = 200\n[drive]\nrpdo_timeout_ms = 500\nheartbeat_consumer_ms = 1000\n";
        let pydrive = "[bus]\nheartbeat_timeout_periods = 30\n[drive]\nrpdo_timeout_ms = 0\n";
        let bench = "[bus]\nheartbeat_timeout_periods = 100\n";
        let strict = format!("min_env_damping = 0.1\n{guest}");
        let dir = std::env::temp_dir().join(format!("sea-rig-docs-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for plant in ["plant.toml", "my-plant.toml"] {
            std::fs::write(dir.join(plant), "gear_ratio = 14.0\n").unwrap();
        }
        let documented = |source: &str, prefix: &str| -> String {
            let start = source.find(&format!("{prefix}```toml\n")).unwrap();
            source[start..]
                .lines()
                .skip(1)
                .take_while(|l| !l.trim_start_matches(prefix).starts_with("```"))
                .map(|l| {
                    l.strip_prefix(prefix)
                        .unwrap_or(l.trim_start_matches("//!"))
                })
                .collect::<Vec<_>>()
                .join("\n")
                + "\n"
        };
        let crate_doc = documented(include_str!("lib.rs"), "//! ");
        let template = include_str!("../examples/generic-cia402.toml");
        // The template with its identity filled in, as an integrator would.
        let filled = template
            .replace("# device_type = 0x00020192", "device_type = 0x00020192")
            .replace("# vendor = 0x00000000", "vendor = 0x00000000");
        let readme = documented(include_str!("../../../README.md"), "");
        for (name, text) in [
            ("vcan-sim/rig.toml", sim.to_string()),
            ("rig-guest.toml", guest.clone()),
            ("rig-realtime.toml", realtime.to_string()),
            ("rig-pydrive.toml", pydrive.to_string()),
            ("rig-bench-guest.toml", bench.to_string()),
            ("rig-strict.toml", strict),
            ("sea-rig's reference", crate_doc),
            (
                "driver/rig/examples/generic-cia402.toml",
                template.to_string(),
            ),
            ("the template, filled in", filled),
            ("README's reference", readme),
        ] {
            let rig = Rig::from_text(&dir.join("rig.toml"), &text)
                .unwrap_or_else(|e| panic!("{name}: {e}\n{text}"));
            assert_eq!(rig.rate_hz, 1000.0, "{name}");
        }
    }

    /// A rig changed after loading is checked again by `problems`: the defaults at
    /// 2 kHz (as `--rate 2000` sets) load 1 Mbit/s at 95 %; at 100 Hz the default
    /// missing-TPDO patience of 3 ms is shorter than the 10 ms period.
    #[test]
    fn a_rig_changed_after_loading_is_checked_again() {
        assert_eq!(Rig::default().problems(), Vec::<String>::new());
        assert_eq!(vcan_sim_rig().problems(), Vec::<String>::new());
        let fast = Rig {
            rate_hz: 2000.0,
            ..Rig::default()
        };
        let p = fast.problems();
        assert_eq!(p.len(), 1, "{p:?}");
        assert!(
            p[0].starts_with("`[bus] bitrate` = 1000000 bit/s carries")
                && p[0].contains("95.0 % bus load"),
            "{p:?}"
        );
        let slow = Rig {
            rate_hz: 100.0,
            ..Rig::default()
        };
        assert_eq!(
            slow.problems(),
            [
                "`[bus] missing_tpdo_ms` = 3 ms is shorter than one control period (10 ms at `rate_hz` = 100 Hz): a TPDO answers one SYNC a period; give at least 10 ms"
            ]
        );
    }

    /// The simulator's rig file states the identity its nodes report; the template
    /// writes no vendor object and checks no identity until it is filled in.
    #[test]
    fn the_simulator_s_file_states_its_identity_and_the_template_none() {
        let sim = vcan_sim_rig();
        assert_eq!(
            sim.identity.drive,
            ExpectedIdentity {
                device_type: Some(0x0002_0192),
                vendor: Some(0x5EA0),
                product: Some(0x0402),
                revision: Some(0x0001_0000),
            }
        );
        assert_eq!(sim.identity.encoder.product, Some(0x0406));
        assert!(include_str!("../../../vcan-sim/rig.toml").starts_with(
            "# vcan-sim/rig.toml: THE SIMULATOR'S RIG FILE, not a template for hardware"
        ));
        let template = Rig::from_text(
            Path::new("generic-cia402.toml"),
            include_str!("../examples/generic-cia402.toml"),
        )
        .unwrap();
        assert!(template.drive_sdo.is_empty(), "no vendor object");
        assert!(template.identity.drive.is_empty() && template.identity.encoder.is_empty());
        assert_eq!(template, Rig::default(), "the template writes the defaults");
    }

    /// The simulator's rig, as `vcan_sim::rig()` loads it.
    fn vcan_sim_rig() -> Rig {
        Rig::from_text(
            Path::new("vcan-sim/rig.toml"),
            include_str!("../../../vcan-sim/rig.toml"),
        )
        .unwrap()
    }
}
