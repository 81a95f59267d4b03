//! The transport: a CAN bus endpoint the driver and the simulator send and receive on.
//!
//! Two implementations with the same semantics as the kernel's vcan: every frame sent
//! on one endpoint reaches every other endpoint, in order, and not the sender itself
//! unless it asked for its own frames ([`Bus::set_receive_own`]).
//! [`SocketCanBus`] is a raw SocketCAN socket (`vcan0`, `can0`); [`MemoryBus`] connects
//! endpoints in one process (the embedded demo and the fast tests).

mod memory;
mod socketcan;

use std::time::Duration;

pub use memory::{MemoryBus, MemoryEndpoint};
pub use socketcan::SocketCanBus;

use crate::frame::Frame;

/// What a receive returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Incoming {
    /// A data frame.
    Frame(Frame),
    /// A controller error frame (SocketCAN `CAN_ERR_FLAG`): its error class bits
    /// (`CAN_ERR_*` of `linux/can/error.h`, for example 0x40 bus-off).
    Error(u32),
}

/// Error-frame classes (`linux/can/error.h`) that stop the actuator: everything except
/// lost arbitration (normal on a shared bus) and "restarted" (a report).
pub const FATAL_ERROR_CLASSES: u32 = 0x001 | 0x004 | 0x008 | 0x010 | 0x020 | 0x040 | 0x080;

/// The names of the classes set in an error frame's class bits.
pub fn error_class_names(class: u32) -> String {
    const NAMES: [(u32, &str); 9] = [
        (0x001, "TX timeout"),
        (0x002, "lost arbitration"),
        (0x004, "controller problem (error warning/passive)"),
        (0x008, "protocol violation"),
        (0x010, "transceiver"),
        (0x020, "no ACK"),
        (0x040, "bus-off"),
        (0x080, "bus error"),
        (0x100, "controller restarted"),
    ];
    let v: Vec<&str> = NAMES
        .iter()
        .filter(|(b, _)| class & b != 0)
        .map(|(_, n)| *n)
        .collect();
    if v.is_empty() {
        format!("class {class:#x}")
    } else {
        v.join(", ")
    }
}

/// A transport failure.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The interface could not be opened.
    #[error(
        "cannot open CAN interface `{iface}` (is it up? `ip link set {iface} up`; for a virtual bus: `modprobe vcan && ip link add {iface} type vcan`)"
    )]
    Open {
        /// Interface name.
        iface: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// A send or receive failed.
    #[error("CAN {op} failed")]
    Io {
        /// `send`, `receive` or `configure`.
        op: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// Every other endpoint of an in-memory bus is gone.
    #[error("the in-memory bus has no other endpoint left")]
    Closed,
}

/// One endpoint on a CAN bus.
pub trait Bus: Send {
    /// Sends a frame. Never blocks for long: a full transmit queue is an error.
    fn send(&mut self, frame: &Frame) -> Result<(), BusError>;

    /// Waits up to `timeout` for the next frame; `Ok(None)` when none came. The wait is
    /// to the microsecond (a 300 us timeout waits 300 us, not 0 or 1 ms), and a frame
    /// that is skipped (not for CANopen) does not restart it.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Incoming>, BusError>;

    /// With `on`, `recv` also returns the frames this endpoint sends, each in its place
    /// in the bus's one order of frames (SocketCAN `CAN_RAW_RECV_OWN_MSGS`: on a real
    /// controller the echo comes when the frame has been sent on the wire). The control
    /// loop uses it to tell what was received before its SYNC from what answers it: a
    /// standard drive echoes nothing of the SYNC in its PDOs. Returns `Ok(false)` when
    /// this bus cannot (the default, for wrappers that do not forward it); the loop
    /// then falls back to draining the receive queue before it sends the SYNC.
    fn set_receive_own(&mut self, on: bool) -> Result<bool, BusError> {
        let _ = on;
        Ok(false)
    }

    /// A short name for logs (`vcan0`, `mem`).
    fn name(&self) -> &str;
}
