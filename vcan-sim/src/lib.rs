//! `vcan-sim`: the rig's motor drive (CiA 402, node 1), handle encoder (CiA 406, node 2)
//! and physics on a CAN bus, so that `sea-driver` runs without hardware.
//!
//! The nodes are CANopen slaves of the driver (NMT master and SYNC producer): NMT,
//! expedited SDO over the object dictionaries of [`dictionary`] (the same ones the EDS
//! files under `vcan-sim/eds/` describe), heartbeats, EMCY and the rig's PDOs. The
//! physics is the paper's plant (Yu, Zou & Sun, MSSP 2019, eq. 15) split at the springs:
//! the drive's velocity loop `phi_m = V(s)/s (omega_d + d)` with
//! `V(s) = G1(s) (s + p) / Ks`, stepped by an exact zero-order hold once per SYNC, and the
//! spring torque `tau_h = Ks (phi_m - phi_h)` against a hand that is a motion source.
//!
//! Like real drives, the simulated drive watches its master ([`watchdog`]: RPDO timeout
//! 0x2000:00, consumer heartbeat 0x1016:01), and faults can be injected on the bus and in
//! the nodes ([`fault`]: `--fault`, [`SimHandle::inject`], the [`control`] socket).
#![deny(missing_docs)]

pub mod control;
pub mod dictionary;
pub mod drive;
pub mod eds;
pub mod encoder;
pub mod fault;
pub mod motion;
pub mod node;
pub mod physics;
pub mod sim_thread;
pub mod simulator;
pub mod watchdog;

pub use fault::{
    BusFault, Corruption, Injection, LeaveTo, NodeFault, ParseFaultError, ScheduledFault, Trigger,
};
pub use motion::{Disturbance, Motion, MotionError};
pub use node::NodeRole;
pub use sim_thread::SimThread;
pub use simulator::{SimConfig, SimError, SimHandle, SimSummary, Simulator};
