//! [`Bus`] between endpoints in one process, with vcan's semantics.
//!
//! Each ordered pair of endpoints has its own single-producer single-consumer ring
//! (`rtrb`), so sending and receiving take no lock and allocate nothing; a bus-wide
//! sequence number restores the one global order of frames that a real bus has. A
//! receiver that finds its rings empty parks its thread until a sender unparks it.
//! An endpoint that asks for its own frames ([`Bus::set_receive_own`]) also gets them
//! through a ring of its own, numbered in the same sequence: like SocketCAN's
//! `CAN_RAW_RECV_OWN_MSGS`, each comes back in its place in the bus's order.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::Thread;
use std::time::{Duration, Instant};

use rtrb::{Consumer, Producer, RingBuffer};

use super::{Bus, BusError, Incoming};
use crate::frame::Frame;

/// Frames each endpoint can hold from each other endpoint before it drops (like a
/// socket's receive queue).
pub const RING_CAPACITY: usize = 4096;

/// The bus: only a factory of connected endpoints.
#[derive(Debug)]
pub struct MemoryBus;

/// What a receiver shares with its senders.
#[derive(Debug, Default)]
struct Inbox {
    /// The thread blocked in `recv`, registered at its first call.
    thread: OnceLock<Thread>,
    /// Frames dropped because a ring was full.
    dropped: AtomicU64,
}

/// A frame in flight with its bus-wide sequence number.
type Slot = (u64, Frame);

/// One endpoint of a [`MemoryBus`].
#[derive(Debug)]
pub struct MemoryEndpoint {
    seq: Arc<AtomicU64>,
    /// To every other endpoint: its ring and its inbox.
    tx: Vec<(Producer<Slot>, Arc<Inbox>)>,
    /// From every other endpoint.
    rx: Vec<Consumer<Slot>>,
    /// This endpoint's own frames, when `receive_own`: made once with the endpoint, so
    /// switching it on allocates nothing.
    own: (Producer<Slot>, Consumer<Slot>),
    receive_own: bool,
    inbox: Arc<Inbox>,
    name: String,
}

impl MemoryBus {
    /// `n` endpoints, each connected to all the others.
    pub fn with_endpoints(n: usize) -> Vec<MemoryEndpoint> {
        let seq = Arc::new(AtomicU64::new(0));
        let inboxes: Vec<Arc<Inbox>> = (0..n).map(|_| Arc::default()).collect();
        let mut eps: Vec<MemoryEndpoint> = (0..n)
            .map(|i| MemoryEndpoint {
                seq: seq.clone(),
                tx: Vec::new(),
                rx: Vec::new(),
                own: RingBuffer::new(RING_CAPACITY),
                receive_own: false,
                inbox: inboxes[i].clone(),
                name: format!("mem{i}"),
            })
            .collect();
        for i in 0..n {
            for j in 0..n {
                if i != j {
                    let (p, c) = RingBuffer::new(RING_CAPACITY);
                    eps[i].tx.push((p, inboxes[j].clone()));
                    eps[j].rx.push(c);
                }
            }
        }
        eps
    }

    /// Two connected endpoints.
    pub fn pair() -> (MemoryEndpoint, MemoryEndpoint) {
        let mut v = Self::with_endpoints(2);
        let b = v.pop().expect("two");
        let a = v.pop().expect("two");
        (a, b)
    }
}

impl MemoryEndpoint {
    /// Frames this endpoint lost because it did not read them fast enough.
    pub fn dropped(&self) -> u64 {
        self.inbox.dropped.load(Ordering::Relaxed)
    }

    /// The oldest waiting frame across all senders (this endpoint's own ring is the
    /// last index).
    fn pop_oldest(&mut self) -> Option<Frame> {
        let own = self.rx.len();
        let i = self
            .rx
            .iter()
            .chain(std::iter::once(&self.own.1))
            .enumerate()
            .filter_map(|(i, c)| c.peek().ok().map(|(s, _)| (*s, i)))
            .min()?
            .1;
        let ring = if i == own {
            &mut self.own.1
        } else {
            &mut self.rx[i]
        };
        ring.pop().ok().map(|(_, f)| f)
    }
}

impl Bus for MemoryEndpoint {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        let seq = self.seq.fetch_add(1, Ordering::Relaxed);
        if self.receive_own && self.own.0.push((seq, *frame)).is_err() {
            self.inbox.dropped.fetch_add(1, Ordering::Relaxed);
        }
        let mut delivered = false;
        for (p, inbox) in &mut self.tx {
            if p.is_abandoned() {
                continue;
            }
            delivered = true;
            if p.push((seq, *frame)).is_err() {
                inbox.dropped.fetch_add(1, Ordering::Relaxed);
            }
            if let Some(t) = inbox.thread.get() {
                t.unpark();
            }
        }
        if delivered || self.tx.is_empty() {
            Ok(())
        } else {
            Err(BusError::Closed)
        }
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Incoming>, BusError> {
        // Register before looking, so a frame sent in between unparks us.
        let me = self.inbox.thread.get_or_init(std::thread::current);
        debug_assert_eq!(
            me.id(),
            std::thread::current().id(),
            "a memory endpoint receives on one thread"
        );
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(f) = self.pop_oldest() {
                return Ok(Some(Incoming::Frame(f)));
            }
            if !self.rx.is_empty() && self.rx.iter().all(|c| c.is_abandoned()) {
                return Err(BusError::Closed);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            std::thread::park_timeout(deadline - now);
        }
    }

    fn set_receive_own(&mut self, on: bool) -> Result<bool, BusError> {
        self.receive_own = on;
        if !on {
            // Own frames not yet read are forgotten, as a socket option change would.
            while self.own.1.pop().is_ok() {}
        }
        Ok(true)
    }

    fn name(&self) -> &str {
        &self.name
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u16) -> Frame {
        Frame::new(id, &[id as u8]).unwrap()
    }

    fn recv_id(ep: &mut MemoryEndpoint) -> Option<u16> {
        match ep.recv(Duration::from_millis(200)).unwrap() {
            Some(Incoming::Frame(f)) => Some(f.id()),
            _ => None,
        }
    }

    #[test]
    fn every_other_endpoint_gets_every_frame_in_global_order() {
        let mut eps = MemoryBus::with_endpoints(3);
        eps[0].send(&frame(0x80)).unwrap();
        eps[1].send(&frame(0x181)).unwrap();
        eps[0].send(&frame(0x201)).unwrap();
        let mut c = eps.pop().unwrap();
        assert_eq!(
            (recv_id(&mut c), recv_id(&mut c), recv_id(&mut c)),
            (Some(0x80), Some(0x181), Some(0x201))
        );
        let mut b = eps.pop().unwrap();
        assert_eq!(
            (recv_id(&mut b), recv_id(&mut b)),
            (Some(0x80), Some(0x201))
        );
        // The sender does not hear itself.
        let mut a = eps.pop().unwrap();
        assert_eq!(recv_id(&mut a), Some(0x181));
        assert_eq!(a.recv(Duration::ZERO).unwrap(), None);
    }

    #[test]
    fn wakes_a_blocked_receiver_from_another_thread() {
        let (mut a, mut b) = MemoryBus::pair();
        let t = std::thread::spawn(move || recv_id(&mut b));
        std::thread::sleep(Duration::from_millis(20));
        a.send(&frame(0x123)).unwrap();
        assert_eq!(t.join().unwrap(), Some(0x123));
    }

    #[test]
    fn own_frames_come_back_in_their_place_in_the_bus_order() {
        let (mut a, mut b) = MemoryBus::pair();
        b.send(&frame(0x181)).unwrap(); // before a asked: stays b's only
        assert!(a.set_receive_own(true).unwrap());
        a.send(&frame(0x80)).unwrap();
        b.send(&frame(0x182)).unwrap();
        a.send(&frame(0x201)).unwrap();
        let got: Vec<_> = std::iter::from_fn(|| match a.recv(Duration::ZERO).unwrap() {
            Some(Incoming::Frame(f)) => Some(f.id()),
            _ => None,
        })
        .collect();
        assert_eq!(got, [0x181, 0x80, 0x182, 0x201]);
        // b does not hear its own, nor a twice.
        assert_eq!(
            (
                recv_id(&mut b),
                recv_id(&mut b),
                b.recv(Duration::ZERO).unwrap()
            ),
            (Some(0x80), Some(0x201), None)
        );
        // Off again: a's own frames stop, and one not read is dropped.
        a.send(&frame(0x80)).unwrap();
        assert!(a.set_receive_own(false).unwrap());
        a.send(&frame(0x80)).unwrap();
        assert_eq!(a.recv(Duration::ZERO).unwrap(), None);
    }

    #[test]
    fn full_ring_counts_drops_and_dead_peers_close_the_bus() {
        let (mut a, mut b) = MemoryBus::pair();
        for _ in 0..RING_CAPACITY + 5 {
            a.send(&frame(1)).unwrap();
        }
        assert_eq!(b.dropped(), 5);
        drop(a);
        let mut n = 0;
        while let Ok(Some(_)) = b.recv(Duration::ZERO) {
            n += 1;
        }
        assert_eq!(n, RING_CAPACITY);
        assert!(matches!(b.recv(Duration::ZERO), Err(BusError::Closed)));
    }
}
