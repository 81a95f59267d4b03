//! The control loop allocates nothing once it cycles, nor does the simulator's physics
//! step: a counting global allocator counts the allocations made on the threads under
//! test while the control thread runs a full closed-loop session (enable, rendering,
//! ramp, quick stop, disable) against the simulator, and while the mechanics (powered
//! and coasting), the arm and the handle encoder step through thousands of periods.
//! The count is shared: a test that runs beside another counts the other's too, so a
//! zero holds for both.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use sea_acceptance::harness::{paper, patient};
use sea_canopen::bus::MemoryBus;
use sea_driver::bringup::{BringUpOptions, bring_up};
use sea_driver::control_loop::{ControlLoop, LoopChannels, LoopLaw, LoopOptions, RingCapacity};
use sea_driver::telemetry::{Event, LoopCommand};
use sea_rig::Rig;
use vcan_sim::arm::ArmDynamics;
use vcan_sim::encoder::Measurement;
use vcan_sim::physics::{DriveModel, Mechanics};
use vcan_sim::{Arm, SimConfig, SimThread, Simulator};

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
    let k = paper("paper-hinf-0.6.toml", &rig);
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

#[test]
fn the_physics_step_does_not_allocate() {
    let rig = Rig::default();
    let dt = rig.dt_s();
    let model = DriveModel::new(&rig.plant).unwrap();
    let mut mech = Mechanics::new(&model, dt, 0.001).unwrap();
    let arm = Arm {
        mass_kg: 0.5,
        damping_n_s_per_m: 1.0,
        stiffness_n_per_m: 100.0,
    };
    let p = &rig.plant;
    let mut hand = ArmDynamics::new(arm, p.ks_nm_per_rad, p.winch_radius_m, dt, 0.0, 0.0).unwrap();
    let mut encoder = Measurement::new(0.5, 1.0, 1);
    let mut checksum = 0i64;
    COUNTING.with(|c| c.set(true));
    for k in 1..=5000u32 {
        let t = f64::from(k) * dt;
        let u = 10.0 * (std::f64::consts::TAU * 3.0 * t).sin();
        if (2000..2100).contains(&k) {
            mech.coast();
        } else if k == 2100 {
            // The power-on after coasting rebuilds the loop's state once (a transition,
            // not a cycle): outside the count.
            COUNTING.with(|c| c.set(false));
            mech.step(u);
            COUNTING.with(|c| c.set(true));
        } else {
            mech.step(u);
        }
        let s = mech.sample();
        let phi_h = hand.step(
            s.phi_m_rad,
            0.3 * (std::f64::consts::TAU * t).sin(),
            Some(t),
        );
        checksum += i64::from(encoder.measure(&rig, phi_h));
    }
    COUNTING.with(|c| c.set(false));
    assert_eq!(
        ALLOCATIONS.load(Ordering::Relaxed),
        0,
        "checksum {checksum}"
    );
    assert_eq!(hand.report().seconds.len(), 5);
}
