//! What crosses between the control thread and the rest: per-cycle [`Sample`]s and
//! [`Event`]s out, [`LoopCommand`]s in. All `Copy`, carried by lock-free SPSC rings.

use serde::Serialize;

use sea_canopen::cia402;
use sea_canopen::emcy::Emcy;
use sea_canopen::nmt::NmtState;

/// Sample flag: the cycle woke after its deadline.
pub const FLAG_LATE: u8 = 1 << 0;
/// Sample flag: the drive's TPDO1 (statusword, position) did not arrive this cycle.
pub const FLAG_MISSING_DRIVE: u8 = 1 << 1;
/// Sample flag: the drive's TPDO2 (velocity) did not arrive this cycle.
pub const FLAG_MISSING_VELOCITY: u8 = 1 << 2;
/// Sample flag: the encoder's TPDO1 did not arrive this cycle.
pub const FLAG_MISSING_ENCODER: u8 = 1 << 3;
/// Sample flag: `omega_d` was clipped at the saturation.
pub const FLAG_SATURATED: u8 = 1 << 4;

/// One control cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Sample {
    /// Cycle number since the loop started.
    pub cycle: u64,
    /// Loop time, s (`cycle / rate`).
    pub t_s: f64,
    /// Handle angle `phi_h`, rad.
    pub phi_h: f64,
    /// Winch angle `phi_m`, rad.
    pub phi_m: f64,
    /// Spring torque `tau_h = Ks (phi_m - phi_h)`, Nm.
    pub tau_h: f64,
    /// Desired torque `tau_d = -Zd phi_h`, Nm.
    pub tau_d: f64,
    /// Error `e = tau_d - tau_h`, Nm.
    pub e: f64,
    /// Commanded winch velocity `omega_d` (after saturation), rad/s.
    pub omega_d: f64,
    /// Winch rate `d phi_m/dt` from the drive's velocity actual value, rad/s.
    pub phi_m_rate: f64,
    /// The drive's statusword.
    pub statusword: u16,
    /// The loop's state.
    pub state: LoopState,
    /// Index of the controller in use.
    pub controller: u8,
    /// `FLAG_*` bits.
    pub flags: u8,
    /// How late the cycle woke, us.
    pub late_us: f32,
    /// Time from wake-up to RPDO sent, us (waiting for the TPDOs included).
    pub cycle_us: f32,
    /// Time from the last TPDO in to RPDO sent, us: the loop's own work per cycle.
    pub compute_us: f32,
}

/// The control loop's own state (the operator's view of the actuator).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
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
    /// At rest: the motor is not rendering, so the loop accepts a controller switch
    /// (idle, holding at zero, quick-stopped or faulted).
    pub fn at_rest(self) -> bool {
        matches!(
            self,
            LoopState::Idle | LoopState::Holding | LoopState::QuickStop | LoopState::Fault
        )
    }
}

/// Why the loop stopped the actuator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultCause {
    /// A node's TPDO missed this many consecutive cycles.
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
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

/// Something that happened in the loop, for the log and the dashboard.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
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
        cause: &'static str,
    },
    /// The drive's CiA 402 state changed.
    Drive {
        /// Cycle.
        cycle: u64,
        /// New state (None: a statusword no state matches).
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
        meaning: &'static str,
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
        refused: Option<&'static str>,
    },
    /// Something the loop could not do on its own initiative (the drive did not
    /// enable, went to fault while enabling).
    Warning {
        /// Cycle.
        cycle: u64,
        /// What.
        what: &'static str,
    },
    /// The loop ended (after shutdown): the drive is disabled.
    Ended {
        /// Cycle.
        cycle: u64,
        /// The drive's final CiA 402 state.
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
