//! Soak: a long closed-loop session at 1 kHz on the in-memory bus, paced in real time
//! (lockstep, so the host's stalls delay cycles instead of faulting the run), recorded.
//! Every cycle must reach the recording, no fault may happen, and the process's memory
//! must not grow once warmed up. Short by default (20 s); `SEA_SOAK_S=600` (or
//! `.ci/run --soak`) runs the full 10 minutes.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use sea_acceptance::harness::{paper, patient};
use sea_canopen::bus::MemoryBus;
use sea_driver::control_loop::LoopOptions;
use sea_driver::service::{self, RecordingEnd, ServiceConfig, sidecar_path};
use vcan_sim::{SimConfig, SimThread, Simulator};

/// Resident set size of this process, kB.
fn rss_kb() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap()
}

#[test]
fn a_long_session_loses_nothing_and_does_not_grow() {
    let seconds: f64 = std::env::var("SEA_SOAK_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    let rig = patient(vcan_sim::rig());
    let k = paper("paper-hinf-0.6.toml", &rig);
    let (driver, sim_bus) = MemoryBus::pair();
    let sim = Simulator::new(
        Box::new(sim_bus),
        SimConfig {
            motion: "sine:1.5:0.8".parse().unwrap(),
            ..SimConfig::default()
        },
    )
    .unwrap();
    let sim = SimThread::spawn(sim, "vcan-sim").unwrap();
    let record = std::env::temp_dir().join(format!("sea-soak-{}.csv", std::process::id()));
    let cfg = ServiceConfig {
        record: Some(record.clone()),
        duration_s: Some(seconds),
        enable_at_start: true,
        loop_opts: LoopOptions {
            lockstep: true,
            ..LoopOptions::default()
        },
        ..ServiceConfig::new(rig, vec![k])
    };
    // Memory after warm-up (the first tenth of the run, at least 2 s) and at its peak.
    let done = Arc::new(AtomicBool::new(false));
    let done2 = done.clone();
    let sampler = std::thread::spawn(move || {
        let t0 = Instant::now();
        let warm = Duration::from_secs_f64((seconds / 10.0).max(2.0));
        let (mut warm_kb, mut peak_kb) = (None, 0);
        while !done2.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(200));
            if t0.elapsed() >= warm {
                let now = rss_kb();
                warm_kb.get_or_insert(now);
                peak_kb = peak_kb.max(now);
            }
        }
        (warm_kb, peak_kb)
    });
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let (_stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let report = rt.block_on(service::run(driver, cfg, stop_rx)).unwrap();
    done.store(true, Ordering::Relaxed);
    let (warm_kb, peak_kb) = sampler.join().unwrap();
    sim.stop().unwrap();

    assert!(report.faults.is_empty(), "{:?}", report.faults);
    assert_eq!(report.samples_lost, 0);
    assert_eq!(report.records, Some((report.cycles, 0)));
    let text = std::fs::read_to_string(&record).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len() as u64, report.cycles + 1, "header + records");
    let end: RecordingEnd =
        serde_json::from_str(&std::fs::read_to_string(sidecar_path(&record)).unwrap()).unwrap();
    assert_eq!(
        (end.records, end.lost, end.stopped_by),
        (report.cycles, 0, None)
    );
    // The sidecar names the run: the controller's file and digest, the rate.
    assert_eq!(end.run.rate_hz, 1000.0);
    assert_eq!(end.run.controllers.len(), 1);
    assert!(
        end.run.controllers[0]
            .file
            .path
            .ends_with("paper-hinf-0.6.toml")
    );
    assert_eq!(
        end.run.controllers[0].file.sha256.as_ref().map(String::len),
        Some(64)
    );
    assert!(
        end.run.controllers[0].study,
        "the paper's controller runs as a study"
    );
    // Every cycle number once, in order.
    for (i, l) in lines[1..].iter().enumerate() {
        assert!(l.starts_with(&format!("{},", i + 1)), "line {}: {l}", i + 2);
    }
    assert!(report.table2.samples as f64 >= seconds * 1000.0 - 1.0);
    let warm_kb = warm_kb.expect("the run outlasted its warm-up");
    // A fixed-memory run (the sample ring is prefaulted, statistics are fixed-size):
    // allow 2 MB of allocator slack over the warm-up figure.
    assert!(
        peak_kb <= warm_kb + 2 * 1024,
        "memory grew from {warm_kb} kB to {peak_kb} kB"
    );
    eprintln!(
        "soak: {} cycles in {seconds} s, {} late, rss {warm_kb} -> {peak_kb} kB",
        report.cycles, report.late_cycles
    );
    let _ = std::fs::remove_file(&record);
    let _ = std::fs::remove_file(sidecar_path(&record));
}
