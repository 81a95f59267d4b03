//! `sea-tui`: the operator's dashboard for the cable-driven SEA. It connects to a
//! running `sea-driver` through its Unix socket (JSON lines), draws live charts of what
//! the actuator renders and the driver's status, and sends the operator's commands
//! (enable, stop, emergency stop, controller switch, recording), each answered by the
//! driver. `--demo` runs the simulator and the driver in-process on the in-memory bus
//! and shows the same dashboard through the same socket. The messages are the driver's
//! own protocol types (`sea_driver::protocol`), and the dashboard commands only a
//! driver of its protocol version.
#![deny(missing_docs)]

pub mod app;
pub mod client;
pub mod demo;
#[cfg(test)]
mod fixtures;
pub mod history;
pub mod session;
pub mod ui;
