//! Benchmark: lateness of the driver's real-time loop against a bare absolute-deadline
//! timer loop measured in the same run (the host's own limit), on the in-memory bus
//! with the simulator, at 1 and 2 kHz. Prints a Markdown table; not a test.
//!
//! Supervision of missing TPDOs is off (the rig's `missing_tpdo_ms = u32::MAX`) and the
//! heartbeat timeout is 1000 periods (100 s), so that a host stall of several
//! milliseconds does not fault the loop and end the measurement; missing cycles are
//! still counted and printed.
//!
//! `cargo run --release -p sea-acceptance --example loop_timing -- [SECONDS]`

use std::path::Path;

use sea_canopen::bus::MemoryBus;
use sea_driver::control_loop::LoopOptions;
use sea_driver::controller_check::{Allow, load_checked};

/// The paper's printed controller fails on plants of the rig profile's family: run as a
/// study (`--allow-nonrobust`).
const STUDY: Allow = Allow {
    nonpassive: false,
    nonrobust: true,
};
use sea_driver::metrics::Percentiles;
use sea_driver::realtime::Schedule;
use sea_driver::service::{self, ServiceConfig};
use sea_rig::Rig;
use vcan_sim::{Motion, SimConfig, SimThread, Simulator};

fn bare(rate_hz: f64, seconds: f64) -> Percentiles {
    let mut s = Schedule::start((1e9 / rate_hz) as u64);
    let n = (rate_hz * seconds) as usize;
    let mut late: Vec<f64> = (0..n).map(|_| s.wait().late_ns as f64 / 1e3).collect();
    Percentiles::of(&mut late)
}

fn driver(rate_hz: f64, seconds: f64) -> anyhow::Result<service::RunReport> {
    let rig = Rig {
        rate_hz,
        heartbeat_timeout_periods: 1000,
        missing_tpdo_ms: u32::MAX,
        ..Rig::default()
    };
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../controllers/paper-hinf-0.6.toml");
    let k = load_checked(&path, &rig, STUDY)?;
    let (d, s) = MemoryBus::pair();
    let sim = Simulator::new(
        Box::new(s),
        SimConfig {
            rig: rig.clone(),
            motion: "sine:1:0.5".parse::<Motion>()?,
            ..SimConfig::default()
        },
    )?;
    let sim = SimThread::spawn(sim, "vcan-sim")?;
    let cfg = ServiceConfig {
        rig,
        controllers: vec![k],
        record: None,
        socket: None,
        socket_limits: Default::default(),
        systemd: Default::default(),
        rig_file: None,
        duration_s: Some(seconds),
        enable_at_start: true,
        loop_opts: LoopOptions::default(),
        realtime: Default::default(),
        bring_up: Default::default(),
        log: false,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let (_tx, rx) = tokio::sync::watch::channel(false);
    let r = rt.block_on(service::run(d, cfg, rx))?;
    let _ = sim.stop();
    Ok(r)
}

fn main() -> anyhow::Result<()> {
    let seconds: f64 = std::env::args().nth(1).map_or(Ok(60.0), |s| s.parse())?;
    println!(
        "{seconds} s per case; supervision of missing TPDOs off so a host stall does not end the measurement; missing cycles still counted; heartbeat timeout 1000 periods"
    );
    println!();
    println!(
        "| rate | loop | lateness p50 (us) | p99 | p99.9 | max | late cycles | missing-TPDO cycles |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for rate in [1000.0, 2000.0] {
        let b = bare(rate, seconds);
        let r = driver(rate, seconds)?;
        let d = r.late_us;
        println!(
            "| {rate} Hz | bare timer | {:.1} | {:.1} | {:.1} | {:.1} | | |",
            b.p50, b.p99, b.p999, b.max
        );
        println!(
            "| {rate} Hz | driver + sim (mem bus) | {:.1} | {:.1} | {:.1} | {:.1} | {} | {} |",
            d.p50, d.p99, d.p999, d.max, r.late_cycles, r.missing_cycles
        );
        println!(
            "| {rate} Hz | ratio driver / bare | {:.2} | {:.2} | {:.2} | {:.2} | | |",
            d.p50 / b.p50,
            d.p99 / b.p99,
            d.p999 / b.p999,
            d.max / b.max
        );
        println!(
            "| {rate} Hz | driver: wake to RPDO sent (us) | {:.1} | {:.1} | {:.1} | {:.1} | bus load {:.1} % | faults {} |",
            r.cycle_us.p50,
            r.cycle_us.p99,
            r.cycle_us.p999,
            r.cycle_us.max,
            r.bus_load_percent,
            r.faults.len()
        );
        println!(
            "| {rate} Hz | driver: compute, last TPDO in to RPDO sent (us) | {:.2} | {:.2} | {:.2} | {:.1} | cycles {} | samples lost {} |",
            r.compute_us.p50,
            r.compute_us.p99,
            r.compute_us.p999,
            r.compute_us.max,
            r.cycles,
            r.samples_lost
        );
    }
    Ok(())
}
