//! [`Bus`] over a raw SocketCAN socket.
//!
//! The receive waits with `ppoll(2)` and a nanosecond `timespec` (through nix's safe
//! wrapper), not socketcan's `read_frame_timeout`: that one converts its `Duration` to
//! whole milliseconds, so the control loop's 0.7-period wait at 1 kHz became a
//! `poll(0)` and the loop went on with the previous cycle's inputs. The time left is
//! recomputed from one deadline after each skipped frame, so frames that are not for
//! CANopen (extended ids, remote frames) cannot stretch the wait. No allocation, no
//! lock: one `PollFd` on the stack per wait.

use std::io::ErrorKind;
use std::os::fd::AsFd;
use std::time::{Duration, Instant};

use nix::errno::Errno;
use nix::poll::{PollFd, PollFlags, ppoll};
use nix::sys::time::TimeSpec;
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

    /// Waits until a frame can be read or `deadline` has passed; `false` on timeout.
    /// A signal restarts the wait with the time that is left.
    fn wait_readable(&self, deadline: Instant) -> Result<bool, BusError> {
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let mut fds = [PollFd::new(self.socket.as_fd(), PollFlags::POLLIN)];
            match ppoll(&mut fds, Some(TimeSpec::from_duration(left)), None) {
                Ok(0) => return Ok(false),
                Ok(_) => return Ok(true),
                Err(Errno::EINTR) => continue,
                Err(e) => {
                    return Err(BusError::Io {
                        op: "receive",
                        source: e.into(),
                    });
                }
            }
        }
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
        let deadline = Instant::now() + timeout;
        loop {
            if !self.wait_readable(deadline)? {
                return Ok(None);
            }
            // Readable: this read does not block (the loop is the socket's one reader).
            let f = match self.socket.read_frame() {
                Ok(f) => f,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) if e.kind() == ErrorKind::WouldBlock => continue,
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

    fn set_receive_own(&mut self, on: bool) -> Result<bool, BusError> {
        // Loopback is on by default (other sockets on this host see our frames); the
        // own-messages option adds this socket to the receivers of its own frames.
        let err = |source| BusError::Io {
            op: "configure",
            source,
        };
        if on {
            self.socket.set_loopback(true).map_err(err)?;
        }
        self.socket.set_recv_own_msgs(on).map_err(err)?;
        Ok(true)
    }

    fn name(&self) -> &str {
        &self.iface
    }
}
