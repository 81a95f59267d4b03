//! `sea-driver`: the CANopen master and real-time stiffness control loop of the
//! cable-driven SEA (Yu, Zou & Sun, MSSP 2019), and the bus layer it shares with
//! `vcan-sim`.
#![deny(missing_docs)]

pub mod bringup;
pub mod control_law;
pub mod control_loop;
pub mod controller_check;
pub mod drive_errors;
pub mod estop_line;
pub mod input_prediction;
pub mod logging;
pub mod metrics;
pub mod protocol;
pub mod realtime;
pub mod service;
pub mod telemetry;
pub mod termination;
