//! `sea-driver`: the CANopen master and real-time stiffness control loop of the
//! cable-driven SEA (Yu, Zou & Sun, MSSP 2019), and the bus layer it shares with
//! `vcan-sim`.
#![deny(missing_docs)]

pub mod bus;
pub mod canopen;
pub mod frame;
pub mod rig;
