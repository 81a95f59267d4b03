//! The SocketCAN receive on a real-kernel `vcan0` (feature `vcan-tests`; run inside the
//! qemu guest by `tests/vcan/acceptance.sh`, never on a host without CAN):
//! sub-millisecond waits and the own-frame echo the control loop relies on.
//!
//! What is judged is the contract, not the host's speed: a wait must never end early
//! (the kernel's `ppoll` contract, and what the bug broke: 300 us became 0). How late it
//! ends is the guest's business (TCG on shared cores), so the waits' median and worst
//! are printed beside a plain 300 us sleep's on the same guest, as a ratio, and not
//! judged.
#![cfg(feature = "vcan-tests")]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use sea_canopen::bus::{Bus, Incoming, SocketCanBus};
use sea_canopen::frame::Frame;

const IFACE: &str = "vcan0";

/// One test at a time on the bus: each judges what it alone sends (the idle-bus wait
/// must see nothing), and cargo runs tests on parallel threads.
static BUS: Mutex<()> = Mutex::new(());

fn exclusive() -> MutexGuard<'static, ()> {
    BUS.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Drains whatever another test or process left on the socket.
fn drain(bus: &mut SocketCanBus) {
    while let Ok(Some(_)) = bus.recv(Duration::ZERO) {}
}

fn id(i: Option<Incoming>) -> Option<u16> {
    match i {
        Some(Incoming::Frame(f)) => Some(f.id()),
        _ => None,
    }
}

#[test]
fn a_300_us_wait_on_an_idle_bus_never_ends_early() {
    let _bus = exclusive();
    let mut bus = SocketCanBus::open(IFACE).unwrap();
    drain(&mut bus);
    let wait = Duration::from_micros(300);
    let mut took: Vec<Duration> = (0..50)
        .map(|_| {
            let t0 = Instant::now();
            let got = bus.recv(wait).unwrap();
            let dt = t0.elapsed();
            assert_eq!(got, None, "nothing is sent on {IFACE} during this test");
            assert!(
                dt >= wait,
                "returned after {dt:?}, before the {wait:?} asked"
            );
            dt
        })
        .collect();
    // The baseline: the same wait as a sleep, which no socket is involved in.
    let mut slept: Vec<Duration> = (0..50)
        .map(|_| {
            let t0 = Instant::now();
            std::thread::sleep(wait);
            t0.elapsed()
        })
        .collect();
    took.sort();
    slept.sort();
    let (min, med, max) = (took[0], took[took.len() / 2], took[took.len() - 1]);
    let sleep_med = slept[slept.len() / 2];
    println!(
        "300 us wait on an idle {IFACE}: min {min:?}, median {med:?}, max {max:?} (50 waits); \
         a 300 us sleep's median {sleep_med:?}; ratio of the medians {:.2}",
        med.as_secs_f64() / sleep_med.as_secs_f64()
    );
}

#[test]
fn a_frame_sent_200_us_into_a_wait_is_returned() {
    let _bus = exclusive();
    let mut rx = SocketCanBus::open(IFACE).unwrap();
    let mut tx = SocketCanBus::open(IFACE).unwrap();
    drain(&mut rx);
    let f = Frame::new(0x5A5, &[1, 2, 3]).unwrap();
    let t0 = Instant::now();
    let sender = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_micros(200));
        tx.send(&f).unwrap();
        t0.elapsed()
    });
    // Generous: the frame must come within this wait, however slow the guest.
    let got = rx.recv(Duration::from_secs(2)).unwrap();
    let dt = t0.elapsed();
    let sent = sender.join().unwrap();
    println!("frame sent {sent:?} into the wait returned after {dt:?}");
    assert_eq!(got, Some(Incoming::Frame(f)));
    assert!(dt >= Duration::from_micros(200), "returned after {dt:?}");
}

#[test]
fn skipped_frames_do_not_restart_the_wait() {
    let _bus = exclusive();
    // Extended-id frames are skipped by the receive; a stream of them must not keep it
    // waiting past its deadline.
    let mut rx = SocketCanBus::open(IFACE).unwrap();
    drain(&mut rx);
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let flood = std::thread::spawn(move || {
        use socketcan::{CanFrame, CanSocket, EmbeddedFrame, ExtendedId, Socket};
        let sock = CanSocket::open(IFACE).unwrap();
        let f = CanFrame::new(ExtendedId::new(0x1FFF_FFF2).unwrap(), &[0]).unwrap();
        while !s.load(Ordering::Relaxed) {
            let _ = sock.write_frame(&f);
            std::thread::sleep(Duration::from_micros(50));
        }
    });
    let t0 = Instant::now();
    let got = rx.recv(Duration::from_millis(20)).unwrap();
    let dt = t0.elapsed();
    stop.store(true, Ordering::Relaxed);
    flood.join().unwrap();
    println!("20 ms wait under a stream of extended frames: {dt:?}");
    assert_eq!(got, None);
    assert!(dt >= Duration::from_millis(20));
    // A restart per frame (every ~50 us) would never end while the stream runs.
    assert!(
        dt < Duration::from_millis(500),
        "the wait restarted: {dt:?}"
    );
}

#[test]
fn own_frames_come_back_in_bus_order_when_asked() {
    let _bus = exclusive();
    let mut a = SocketCanBus::open(IFACE).unwrap();
    let mut b = SocketCanBus::open(IFACE).unwrap();
    drain(&mut a);
    drain(&mut b);
    let long = Duration::from_secs(2);
    // Off (the default): a does not hear itself.
    a.send(&Frame::new(0x080, &[]).unwrap()).unwrap();
    b.send(&Frame::new(0x181, &[0]).unwrap()).unwrap();
    assert_eq!(id(a.recv(long).unwrap()), Some(0x181));
    assert_eq!(id(b.recv(long).unwrap()), Some(0x080));
    // On: a's SYNC comes back between the frame b sent before it and the one after.
    assert!(a.set_receive_own(true).unwrap());
    b.send(&Frame::new(0x182, &[0]).unwrap()).unwrap();
    a.send(&Frame::new(0x080, &[]).unwrap()).unwrap();
    assert_eq!(id(b.recv(long).unwrap()), Some(0x080));
    b.send(&Frame::new(0x183, &[0]).unwrap()).unwrap();
    let got = [
        id(a.recv(long).unwrap()),
        id(a.recv(long).unwrap()),
        id(a.recv(long).unwrap()),
    ];
    assert_eq!(got, [Some(0x182), Some(0x080), Some(0x183)]);
    // Off again.
    assert!(a.set_receive_own(false).unwrap());
    a.send(&Frame::new(0x080, &[]).unwrap()).unwrap();
    assert_eq!(a.recv(Duration::from_millis(50)).unwrap(), None);
}
