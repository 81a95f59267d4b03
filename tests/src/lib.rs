//! Acceptance scenarios of the whole stack. A scenario is data (`tests/scenarios/*.toml`):
//! a controller, a motion, simulator options, a duration, and the bounds the run's
//! Table 2 metrics and end state must meet. [`runner`] executes one on the in-memory
//! bus or a SocketCAN interface (with `vcan-sim` on the same bus, or against the real
//! rig) and checks it.
#![deny(missing_docs)]

pub mod harness;
pub mod paper_table2;
pub mod runner;
pub mod scenario;
