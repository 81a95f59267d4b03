//! What crosses between the control thread and the rest: per-cycle [`Sample`]s and
//! [`Event`]s out, [`LoopCommand`]s in. All `Copy`, carried by lock-free SPSC rings.
//! They are also the socket protocol's (`crate::protocol`): serialized by the driver,
//! deserialized by its clients.

use std::collections::BTreeSet;
use std::sync::Mutex;

use serde::{Deserialize, Deserializer, Serialize};

use sea_canopen::cia402;
use sea_canopen::emcy::Emcy;
use sea_canopen::nmt::NmtState;

use crate::protocol::field;

/// Sample flag: the cycle woke after its deadline.
pub const FLAG_LATE: u8 = 1 << 0;
/// Sample flag: the drive's TPDO1 (statusword, position) answering this cycle's SYNC
/// did not arrive by the cycle's deadline.
pub const FLAG_MISSING_DRIVE: u8 = 1 << 1;
/// Sample flag: the drive's TPDO2 (velocity) answering this cycle's SYNC did not arrive.
pub const FLAG_MISSING_VELOCITY: u8 = 1 << 2;
/// Sample flag: the encoder's TPDO1 answering this cycle's SYNC did not arrive.
pub const FLAG_MISSING_ENCODER: u8 = 1 << 3;
/// Sample flag: `omega_d` was clipped at the saturation.
pub const FLAG_SATURATED: u8 = 1 << 4;
/// Sample flag: a TPDO that answered an earlier SYNC arrived in this cycle, before this
/// cycle's SYNC (too late for its own cycle's deadline; not used as this cycle's).
pub const FLAG_STALE: u8 = 1 << 5;
/// Sample flags of a cycle not computed from its own SYNC's TPDOs: any one missing.
pub const FLAGS_MISSING: u8 = FLAG_MISSING_DRIVE | FLAG_MISSING_VELOCITY | FLAG_MISSING_ENCODER;

/// One control cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Sample {
    /// Cycle number since the loop started.
    pub cycle: u64,
    /// Loop time, s (`cycle / rate`).
    #[serde(deserialize_with = "field::f64")]
    pub t_s: f64,
    /// Handle angle `phi_h`, rad.
    #[serde(deserialize_with = "field::f64")]
    pub phi_h: f64,
    /// Winch angle `phi_m`, rad.
    #[serde(deserialize_with = "field::f64")]
    pub phi_m: f64,
    /// Spring torque `tau_h = Ks (phi_m - phi_h)`, Nm.
    #[serde(deserialize_with = "field::f64")]
    pub tau_h: f64,
    /// Desired torque `tau_d = -Zd phi_h`, Nm.
    #[serde(deserialize_with = "field::f64")]
    pub tau_d: f64,
    /// Error `e = tau_d - tau_h`, Nm.
    #[serde(deserialize_with = "field::f64")]
    pub e: f64,
    /// Commanded winch velocity `omega_d` (after saturation), rad/s.
    #[serde(deserialize_with = "field::f64")]
    pub omega_d: f64,
    /// Winch rate `d phi_m/dt` from the drive's velocity actual value, rad/s.
    #[serde(deserialize_with = "field::f64")]
    pub phi_m_rate: f64,
    /// The drive's statusword.
    pub statusword: u16,
    /// The loop's state.
    pub state: LoopState,
    /// Index of the controller in use.
    pub controller: u8,
    /// `FLAG_*` bits. With a position's TPDO missing, `phi_h` or `phi_m` (and the
    /// torques and error computed from it) is the loop's extrapolation
    /// ([`crate::input_prediction`]), which the controller took.
    pub flags: u8,
    /// How late the cycle woke, us.
    #[serde(deserialize_with = "field::f32")]
    pub late_us: f32,
    /// Time from wake-up to RPDO sent, us (waiting for the TPDOs included).
    #[serde(deserialize_with = "field::f32")]
    pub cycle_us: f32,
    /// Time from the last TPDO in to RPDO sent, us: the loop's own work per cycle.
    #[serde(deserialize_with = "field::f32")]
    pub compute_us: f32,
}

/// The control loop's own state (the operator's view of the actuator).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LoopState {
    /// Cycling, drive not enabled; waiting for an enable command.
    #[default]
    Idle,
    /// Stepping the drive through the CiA 402 enable sequence.
    Enabling,
    /// Rendering the desired stiffness.
    Running,
    /// Ramping `omega_d` to zero after a stop.
    Ramping,
    /// Drive enabled, commanded to zero velocity.
    Holding,
    /// Quick stop commanded (emergency stop or the end of a run).
    QuickStop,
    /// Disabling the drive before exit.
    Disabling,
    /// A fault stopped the actuator; needs an operator reset.
    Fault,
}

impl LoopState {
    /// The "at rest" rule: the motor is not rendering a stiffness nor being stepped
    /// through a transition (idle, holding, quick stop, fault), so the loop may switch
    /// controllers without a jump in `omega_d`; the loop refuses a switch in any other
    /// state, and the dashboard tells the operator which way it will go.
    pub fn at_rest(self) -> bool {
        matches!(
            self,
            Self::Idle | Self::Holding | Self::QuickStop | Self::Fault
        )
    }
}

/// Why the loop stopped the actuator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultCause {
    /// A node's TPDO was missing from every SYNC for longer than the rig's patience
    /// (`missing_tpdo_ms`).
    MissingTpdo {
        /// Node id.
        node: u8,
    },
    /// No heartbeat from a node within its timeout.
    HeartbeatTimeout {
        /// Node id.
        node: u8,
    },
    /// A node sent an EMCY.
    Emcy {
        /// Node id.
        node: u8,
        /// Error code.
        code: u16,
    },
    /// The drive left Operation enabled on its own.
    DriveLeftOperation {
        /// The statusword it reported.
        statusword: u16,
    },
    /// A non-finite value in the controller.
    NonFinite,
    /// An encoder moved farther in one cycle than the mechanics allow.
    EncoderStep {
        /// Node id.
        node: u8,
    },
    /// The handle is beyond its travel.
    TravelLimit,
    /// The spring torque is beyond its range (a cable may go slack).
    TorqueLimit,
    /// Too many late cycles in a row.
    LateCycles,
    /// The bus failed (send or receive error).
    Bus,
    /// A CAN error frame (bus-off, error passive...): its class bits.
    ErrorFrame {
        /// `CAN_ERR_*` bits.
        class: u32,
    },
}

/// A command to the control thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LoopCommand {
    /// Enable the drive and start rendering.
    Enable,
    /// Ramp to zero and hold.
    Stop,
    /// Quick stop now.
    EmergencyStop,
    /// Switch to the loaded controller of this index (refused unless at rest).
    SetController(u8),
    /// Clear a fault or an emergency stop (the actuator stays disabled).
    Reset,
    /// Ramp to zero, quick stop, disable voltage, end the loop.
    Shutdown,
}

/// One of the loop's fixed texts in an [`Event`]. An alias rather than `&'static str`
/// written out: serde's derive would borrow a `&str` field from the input, which a
/// `'static` one cannot be; a client interns the texts it reads instead.
pub type Text = &'static str;

/// Something that happened in the loop, for the log and the dashboard.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// The loop changed state.
    State {
        /// Cycle.
        cycle: u64,
        /// Old state.
        from: LoopState,
        /// New state.
        to: LoopState,
        /// Why.
        #[serde(deserialize_with = "static_text")]
        cause: Text,
    },
    /// The drive's CiA 402 state changed.
    Drive {
        /// Cycle.
        cycle: u64,
        /// New state (None: a statusword no state matches).
        #[serde(deserialize_with = "field::option")]
        state: Option<cia402::State>,
        /// The statusword.
        statusword: u16,
    },
    /// A heartbeat showed a node in a new NMT state.
    Nmt {
        /// Cycle.
        cycle: u64,
        /// Node id.
        node: u8,
        /// The state.
        state: NmtState,
    },
    /// An EMCY from a node.
    Emcy {
        /// Cycle.
        cycle: u64,
        /// Node id.
        node: u8,
        /// Error code.
        code: u16,
        /// Error register.
        register: u8,
        /// What the code means.
        #[serde(deserialize_with = "static_text")]
        meaning: Text,
    },
    /// A fault stopped the actuator.
    Fault {
        /// Cycle.
        cycle: u64,
        /// The cause.
        cause: FaultCause,
    },
    /// The controller in use changed.
    ControllerSwitched {
        /// Cycle.
        cycle: u64,
        /// Index among the loaded controllers.
        index: u8,
    },
    /// The loop's answer to a command, in the order the commands came.
    Command {
        /// Cycle.
        cycle: u64,
        /// The command.
        command: LoopCommand,
        /// Why it was refused (`None`: accepted).
        #[serde(deserialize_with = "static_text_opt")]
        refused: Option<Text>,
    },
    /// Something the loop could not do on its own initiative (the drive did not
    /// enable, went to fault while enabling).
    Warning {
        /// Cycle.
        cycle: u64,
        /// What.
        #[serde(deserialize_with = "static_text")]
        what: Text,
    },
    /// The loop woke this late, more than
    /// [`STALL_PERIODS`](crate::control_loop::STALL_PERIODS) periods: the host did not
    /// run it (a stopped process, a stalled VM, swapping). The drive held the last
    /// command meanwhile; the physics time of a lockstep run did not advance.
    Stall {
        /// The first cycle after the stall.
        cycle: u64,
        /// How late it woke, ms.
        late_ms: u32,
    },
    /// The loop ended (after shutdown): the drive is disabled.
    Ended {
        /// Cycle.
        cycle: u64,
        /// The drive's final CiA 402 state.
        #[serde(deserialize_with = "field::option")]
        drive: Option<cia402::State>,
    },
}

impl Event {
    /// An [`Event::Emcy`] from a decoded message.
    pub fn emcy(cycle: u64, node: u8, e: &Emcy) -> Self {
        Self::Emcy {
            cycle,
            node,
            code: e.code,
            register: e.register,
            meaning: e.description(),
        }
    }
}

/// Most distinct texts a client keeps from the driver's events (see [`static_text`]).
const MAX_TEXTS: usize = 4096;

/// The texts read back so far, each leaked once.
static TEXTS: Mutex<BTreeSet<&'static str>> = Mutex::new(BTreeSet::new());

/// Reads one of an [`Event`]'s texts (a state change's cause, a refusal, a warning, an
/// EMCY's meaning). They are `&'static str` so that an event stays `Copy` and the
/// control thread never allocates; a client reading them back interns each distinct
/// text once. A driver has a fixed set of them: past [`MAX_TEXTS`] distinct ones the
/// line is refused as a decode error rather than memory growing without bound.
fn static_text<'de, D: Deserializer<'de>>(d: D) -> Result<Text, D::Error> {
    let s = String::deserialize(d)?;
    let mut texts = TEXTS
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some(&t) = texts.get(s.as_str()) {
        return Ok(t);
    }
    if texts.len() >= MAX_TEXTS {
        return Err(serde::de::Error::custom(format_args!(
            "more than {MAX_TEXTS} distinct event texts: not a sea-driver"
        )));
    }
    let t: Text = Box::leak(s.into_boxed_str());
    texts.insert(t);
    Ok(t)
}

/// [`static_text`] for an optional text (`null`: none).
fn static_text_opt<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Text>, D::Error> {
    #[derive(Deserialize)]
    struct Present(#[serde(deserialize_with = "static_text")] Text);
    Ok(Option::<Present>::deserialize(d)?.map(|t| t.0))
}
