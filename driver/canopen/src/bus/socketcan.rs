//! [`Bus`] over a raw SocketCAN socket.

use std::io::ErrorKind;
use std::time::Duration;

use socketcan::{CanFrame, CanSocket, EmbeddedFrame, Socket, SocketOptions, StandardId};

use super::{Bus, BusError, Incoming};
use crate::frame::Frame;

/// A raw CAN socket bound to one interface, receiving data and error frames.
#[derive(Debug)]
pub struct SocketCanBus {
    socket: CanSocket,
    iface: String,
}

impl SocketCanBus {
    /// Opens and binds a raw socket on `iface`, with all error frames delivered.
    pub fn open(iface: &str) -> Result<Self, BusError> {
        let open_err = |source| BusError::Open {
            iface: iface.to_string(),
            source,
        };
        let socket = CanSocket::open(iface).map_err(open_err)?;
        socket.set_error_filter_accept_all().map_err(open_err)?;
        Ok(Self {
            socket,
            iface: iface.to_string(),
        })
    }
}

impl Bus for SocketCanBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        let id = StandardId::new(frame.id()).expect("Frame ids are 11-bit");
        let f = CanFrame::new(id, frame.data()).expect("Frame payloads are at most 8 bytes");
        self.socket
            .write_frame(&f)
            .map_err(|source| BusError::Io { op: "send", source })
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Incoming>, BusError> {
        loop {
            let f = match self.socket.read_frame_timeout(timeout) {
                Ok(f) => f,
                Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => {
                    return Ok(None);
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(source) => {
                    return Err(BusError::Io {
                        op: "receive",
                        source,
                    });
                }
            };
            return Ok(Some(match f {
                CanFrame::Data(d) => match d.id() {
                    socketcan::Id::Standard(id) => {
                        Incoming::Frame(Frame::new(id.as_raw(), d.data()).expect("classic frame"))
                    }
                    // CANopen uses standard ids only: skip extended frames of other users.
                    socketcan::Id::Extended(_) => continue,
                },
                CanFrame::Error(e) => Incoming::Error(e.error_bits()),
                CanFrame::Remote(_) => continue,
            }));
        }
    }

    fn name(&self) -> &str {
        &self.iface
    }
}
