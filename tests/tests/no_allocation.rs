//! The control loop allocates nothing once it cycles: a counting global allocator
//! counts the allocations made on the control thread while it runs a full closed-loop
//! session (enable, rendering, ramp, quick stop, disable) against the simulator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use sea_acceptance::harness::{patient, shipped};
use sea_canopen::bus::MemoryBus;
use sea_driver::bringup::{BringUpOptions, bring_up};
use sea_driver::control_loop::{ControlLoop, LoopChannels, LoopLaw, LoopOptions, RingCapacity};
use sea_driver::telemetry::{Event, LoopCommand};
use sea_rig::Rig;
use vcan_sim::{SimConfig, SimThread, Simulator};

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn counting() -> bool {
    COUNTING.try_with(Cell::get).unwrap_or(false)
}

#[allow(unsafe_code)]
// SAFETY: forwards to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if counting() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        if counting() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if counting() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn the_control_thread_does_not_allocate_while_cycling() {
    let rig = patient(Rig::default());
    let k = shipped("paper-hinf-0.6.toml", &rig);
    let (mut driver_bus, sim_bus) = MemoryBus::pair();
    let sim = Simulator::new(Box::new(sim_bus), SimConfig::default()).unwrap();
    let sim = SimThread::spawn(sim, "vcan-sim").unwrap();

    let (ch, mut ends) = LoopChannels::new(RingCapacity::default());
    ends.commands.push(LoopCommand::Enable).unwrap();
    let opts = LoopOptions {
        lockstep: true,
        unpaced: true,
        render_cycles: Some(3000),
        ..LoopOptions::default()
    };
    let control = std::thread::spawn(move || {
        bring_up(
            &mut driver_bus,
            &rig,
            &BringUpOptions {
                lockstep: true,
                ..BringUpOptions::default()
            },
            &mut |_| {},
            &mut |_| {},
        )
        .unwrap();
        let laws = vec![LoopLaw {
            law: k.law,
            zd_ratio: k.controller.zd_ratio,
        }];
        let mut lp = ControlLoop::new(driver_bus, rig, opts, laws, ch);
        COUNTING.with(|c| c.set(true));
        lp.run();
        COUNTING.with(|c| c.set(false));
        lp.into_bus()
    });
    // Drain the rings as the service would, so they never fill.
    let mut n = 0u64;
    let mut ended = false;
    while !control.is_finished() {
        while ends.samples.pop().is_ok() {
            n += 1;
        }
        while let Ok(e) = ends.events.pop() {
            ended |= matches!(e, Event::Ended { .. });
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let bus = control.join().unwrap();
    while ends.samples.pop().is_ok() {
        n += 1;
    }
    while let Ok(e) = ends.events.pop() {
        ended |= matches!(e, Event::Ended { .. });
    }
    drop(bus);
    sim.stop().unwrap();
    assert!(ended, "the loop ran to its end");
    assert!(n > 3000, "{n} samples");
    assert_eq!(ends.counters.samples_lost.load(Ordering::Relaxed), 0);
    assert_eq!(
        ALLOCATIONS.load(Ordering::Relaxed),
        0,
        "allocations on the control thread"
    );
}
