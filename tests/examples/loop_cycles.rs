//! Benchmark: the bare control loop (`sea_driver::control_loop::ControlLoop`) against
//! the simulator on the in-memory bus, lockstep and unpaced, for a given number of
//! rendering cycles: as fast as the two threads can exchange SYNC / TPDOs / RPDO.
//! Prints one JSON line (cycles run, wall time of the loop, cycles/s, us per cycle, the
//! loop's own work per cycle from TPDOs in to RPDO sent, p50 and p99);
//! not a test. `bench/run-loop` runs it natively and under callgrind.
//!
//! `cargo run --release -p sea-acceptance --example loop_cycles -- [RENDER_CYCLES] [CONTROLLER.toml]`
//!
//! Threads, in creation order (callgrind `--separate-threads=yes` numbers them so):
//! 1 main (loads the controller, drains the telemetry rings), 2 the simulator, 3 the
//! control thread (bring-up, then the loop). The controller is loaded without the
//! sampled-data check (the loop's law is the same), to keep the valgrind run short.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Instant;

use sea_canopen::bus::MemoryBus;
use sea_driver::bringup::{BringUpOptions, bring_up};
use sea_driver::control_law::ControlLaw;
use sea_driver::control_loop::{ControlLoop, LoopChannels, LoopLaw, LoopOptions, RingCapacity};
use sea_driver::metrics::Percentiles;
use sea_driver::telemetry::{Event, LoopCommand};
use sea_rig::Rig;
use sea_synth::controller::Controller;
use vcan_sim::{Motion, SimConfig, SimThread, Simulator};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let render: u64 = args.next().map_or(Ok(10_000), |s| s.parse())?;
    let path = args.next().map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../controllers/paper-hinf-0.6.toml"),
        PathBuf::from,
    );
    let rig = Rig::default();
    let controller = Controller::from_file(&path)?;
    let law = ControlLaw::of(&controller, rig.rate_hz)?;
    let (mut driver_bus, sim_bus) = MemoryBus::pair();
    let sim = Simulator::new(
        Box::new(sim_bus),
        SimConfig {
            rig: rig.clone(),
            motion: "sine:1:0.5".parse::<Motion>()?,
            ..SimConfig::default()
        },
    )?;
    // Thread order (main, simulator, control) is how bench/run-loop tells the files apart.
    let sim = SimThread::spawn(sim, "simulator")?;

    let (ch, mut ends) = LoopChannels::new(RingCapacity::default());
    ends.commands
        .push(LoopCommand::Enable)
        .map_err(|_| anyhow::anyhow!("command ring full"))?;
    let opts = LoopOptions {
        lockstep: true,
        unpaced: true,
        render_cycles: Some(render),
        ..LoopOptions::default()
    };
    let zd_ratio = controller.zd_ratio;
    let control = std::thread::Builder::new()
        .name("control".into())
        .spawn(move || {
            bring_up(
                &mut driver_bus,
                &rig,
                &BringUpOptions {
                    lockstep: true,
                    ..BringUpOptions::default()
                },
                &mut |_| {},
                &mut |_| {},
            )?;
            let mut lp =
                ControlLoop::new(driver_bus, rig, opts, vec![LoopLaw { law, zd_ratio }], ch);
            let t0 = Instant::now();
            lp.run();
            let wall = t0.elapsed();
            Ok::<_, anyhow::Error>((wall, lp.into_bus()))
        })?;
    let (mut samples_seen, mut faults) = (0u64, 0u64);
    // The loop's own work per cycle (last TPDO in to RPDO sent), from the samples.
    let mut compute_us: Vec<f64> = Vec::with_capacity(render as usize + 10_000);
    let mut drain = |samples_seen: &mut u64, faults: &mut u64| {
        while let Ok(s) = ends.samples.pop() {
            *samples_seen += 1;
            compute_us.push(f64::from(s.compute_us));
        }
        while let Ok(e) = ends.events.pop() {
            *faults += u64::from(matches!(e, Event::Fault { .. }));
        }
    };
    while !control.is_finished() {
        drain(&mut samples_seen, &mut faults);
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let (wall, bus) = control
        .join()
        .map_err(|_| anyhow::anyhow!("control thread panicked"))??;
    drain(&mut samples_seen, &mut faults);
    drop(bus);
    sim.stop()?;
    let cycles = ends.counters.cycles.load(Ordering::Relaxed);
    let c = Percentiles::of(&mut compute_us);
    let s = wall.as_secs_f64();
    println!(
        "{{\"render_cycles\": {render}, \"cycles\": {cycles}, \"samples\": {samples_seen}, \"samples_lost\": {}, \"faults\": {faults}, \"wall_s\": {s:.6}, \"cycles_per_s\": {:.1}, \"us_per_cycle\": {:.3}, \"compute_us_p50\": {:.2}, \"compute_us_p99\": {:.2}}}",
        ends.counters.samples_lost.load(Ordering::Relaxed),
        cycles as f64 / s,
        1e6 * s / cycles as f64,
        c.p50,
        c.p99
    );
    anyhow::ensure!(faults == 0, "the loop faulted");
    Ok(())
}
