//! `sea-driver`: the CANopen master and stiffness control loop of the SEA rig.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;

use sea_canopen::bus::SocketCanBus;
use sea_driver::bringup::BringUpOptions;
use sea_driver::control_loop::LoopOptions;
use sea_driver::controller_check::{Allow, load_checked};
use sea_driver::service::{self, RealtimeOptions, ServiceConfig};
use sea_driver::termination;
use sea_rig::{Rig, check_rate};

/// Runs the stiffness controller on the rig: brings the CANopen bus up (NMT, SDO),
/// checks the controller at the loop rate, cycles SYNC / TPDO / RPDO, and serves the
/// dashboard on a Unix socket.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// SocketCAN interface (vcan0, can0).
    #[arg(long)]
    can: String,
    /// Controller file; repeat to load several (the first is used at start).
    #[arg(long = "controller", required = true)]
    controllers: Vec<PathBuf>,
    /// Rig file (node ids, scalings, margins); default: the paper's rig.
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Loop rate, Hz (overrides the rig file).
    #[arg(long)]
    rate: Option<f64>,
    /// Stop after this much loop time of rendering, s.
    #[arg(long)]
    duration: Option<f64>,
    /// Record every cycle to this CSV file (refused if it exists, unless --overwrite).
    /// A later recording of the same run (socket `record` off, then on) goes to
    /// FILE-2.csv, FILE-3.csv, ..., the first free name.
    #[arg(long)]
    record: Option<PathBuf>,
    /// With --record: replace an existing FILE (and its .end.json sidecar).
    #[arg(long, requires = "record")]
    overwrite: bool,
    /// Dashboard socket (default $XDG_RUNTIME_DIR/sea-driver.sock or /tmp/sea-driver-UID/sea-driver.sock).
    #[arg(long)]
    socket: Option<PathBuf>,
    /// Serve no socket.
    #[arg(long, conflicts_with = "socket")]
    no_socket: bool,
    /// Enable the drive as soon as the bus is up (scripted runs); otherwise wait for
    /// the dashboard's enable.
    #[arg(long)]
    enable: bool,
    /// Lockstep with a SYNC-locked simulator: wait for each cycle's TPDOs without the
    /// wall-clock deadline (reproducible runs on a noisy host).
    #[arg(long)]
    lockstep: bool,
    /// With --lockstep: no wall-clock pacing at all, the next SYNC goes out as soon as
    /// the RPDO is sent, so the loop runs as fast as the simulator answers (benchmarks
    /// and scripted runs; physics time is SYNC-counted either way).
    #[arg(long, requires = "lockstep")]
    unpaced: bool,
    /// Run a controller whose sampled passivity deficit exceeds the rig's
    /// min_env_damping (simulation studies only).
    #[arg(long)]
    allow_nonpassive: bool,
    /// Run a controller that is unstable, or needs more than min_env_damping, on a
    /// plant of the rig profile's family (as `sea-synth analyze --rate` checks it):
    /// simulation studies only; logged, and shown on the dashboard.
    #[arg(long)]
    allow_nonrobust: bool,
    /// Run although the rig file switches off one of the drive's watchdogs
    /// (`rpdo_timeout_ms = 0`, `heartbeat_consumer_ms = 0`, a `[[drive.sdo]]` deadline of
    /// 0): logged as a warning. Without it such a rig is refused (exit 2).
    #[arg(long)]
    allow_disabled_watchdog: bool,
    /// SCHED_FIFO priority of the control thread (1..=99).
    #[arg(long, value_parser = clap::value_parser!(i32).range(1..=99))]
    fifo: Option<i32>,
    /// Pin the control thread to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
    /// Lock the process's memory (mlockall).
    #[arg(long)]
    mlock: bool,
    /// In real time, this many cycles in a row woken over half a period late are a
    /// fault (default 10). A host that cannot keep the rate (an emulated test guest)
    /// needs more to be measured at all; a rig keeps the default.
    #[arg(long, value_name = "CYCLES", value_parser = clap::value_parser!(u32).range(1..))]
    late_streak_limit: Option<u32>,
    /// How long to wait for the nodes' boot-up, ms.
    #[arg(long, default_value_t = 3000)]
    boot_timeout_ms: u64,
    /// Write the run report as JSON to this file.
    #[arg(long)]
    summary: Option<PathBuf>,
    /// Socket connections served at once (default 16; lowered to fit the process's
    /// file limit, RLIMIT_NOFILE, less 32 descriptors the driver keeps for itself).
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..))]
    max_clients: Option<u16>,
    /// No log lines on stderr but warnings and errors.
    #[arg(long)]
    quiet: bool,
    /// The log's level (`error`, `warn`, `info`, `debug`) or any `RUST_LOG` directive;
    /// default `RUST_LOG`, else `info`. Under systemd the lines carry journald's
    /// priorities.
    #[arg(long, value_name = "LEVEL", conflicts_with = "quiet")]
    log_level: Option<String>,
}

/// Exit status: 2 for an input that cannot be used (flag, value, rig or controller
/// file: nothing was enabled), 1 for a run that failed (start-up, a fault, the bus),
/// 0 otherwise.
#[tokio::main(flavor = "multi_thread", worker_threads = 1)]
async fn main() -> ExitCode {
    let args = Args::parse();
    // From the start, so that a signal during the controller checks or the bring-up
    // ends the process too: the first asks for the orderly stop (ramp, quick stop,
    // disable voltage); if that has not ended within the grace, the process exits
    // (143/130) and the drive's own RPDO deadline and consumer heartbeat, configured at
    // bring-up, quick-stop the motor (sea_driver::termination).
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    if let Err(e) = termination::watch(
        "sea-driver",
        false,
        move |_| {
            let _ = stop_tx.send(true);
        },
        || {},
    ) {
        eprintln!("sea-driver: error: cannot watch SIGINT/SIGTERM: {e}");
        return ExitCode::from(1);
    }
    let cfg = match configure(&args) {
        Ok(cfg) => cfg,
        Err(e) => {
            eprintln!("sea-driver: error: {e:#}");
            return ExitCode::from(2);
        }
    };
    let level = args.log_level.as_deref().or(args.quiet.then_some("warn"));
    if let Err(e) = sea_driver::logging::init(level) {
        eprintln!("sea-driver: error: {e}");
        return ExitCode::from(2);
    }
    match run(&args, cfg, stop_rx).await {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("sea-driver: error: {e:#}");
            ExitCode::from(1)
        }
    }
}

/// The service's configuration from the flags and files, or what is wrong with them.
fn configure(args: &Args) -> anyhow::Result<ServiceConfig> {
    if args.can == "mem" {
        anyhow::bail!(
            "--can mem: the in-memory bus exists only inside one process; run the driver and the simulator together with `sea-scenario --bus mem` or `sea-tui --demo`, or use a vcan interface"
        );
    }
    let mut rig = match &args.rig {
        Some(p) => Rig::from_file(p)?,
        None => Rig::default(),
    };
    if let Some(r) = args.rate {
        rig.rate_hz = check_rate(r).map_err(|m| anyhow::anyhow!("--rate: {m}"))?;
        // The rig's rules that depend on the rate (bus load, deadlines of a period).
        let problems = rig.problems();
        if !problems.is_empty() {
            anyhow::bail!("--rate {r}: {}", problems.join("; also "));
        }
    }
    check_watchdogs(args, &rig)?;
    if let Some(d) = args.duration
        && !(d.is_finite() && d > 0.0)
    {
        anyhow::bail!("--duration must be a positive number of seconds, got {d}");
    }
    if let Some(p) = &args.record {
        service::check_record_path(p, args.overwrite)?;
    }
    let socket_limits = socket_limits(args)?;
    let mut controllers = Vec::new();
    for p in &args.controllers {
        let allow = Allow {
            nonpassive: args.allow_nonpassive,
            nonrobust: args.allow_nonrobust,
        };
        let c = load_checked(p, &rig, allow)?;
        if !args.quiet {
            let s = &c.sampled;
            eprintln!(
                "sea-driver: {} ({}, Zd = {} Ks): at {} Hz with a {}-sample command delay: stable (radius {:.4}), needs {:.3} N s/m of hand damping (margin {} N s/m){}",
                c.controller.name,
                p.display(),
                c.controller.zd_ratio,
                rig.rate_hz,
                s.delay_samples,
                s.spectral_radius,
                s.b_def_n_s_per_m,
                rig.min_env_damping,
                if c.nonpassive_allowed {
                    ": NOT PASSIVE at this rate, running under --allow-nonpassive"
                } else {
                    ""
                }
            );
            let f = &c.family;
            if f.ok {
                eprintln!(
                    "sea-driver: {}: stable and passive on all {} plants of the rig profile's family (worst {}: needs {:.3} N s/m)",
                    c.controller.name, f.plants, f.worst, f.worst_report.b_def_n_s_per_m
                );
            } else {
                eprintln!(
                    "sea-driver: WARNING: {}: fails on {} of {} plants of the rig profile's family (worst {}): NOT ROBUST, running under --allow-nonrobust (simulation studies only)",
                    c.controller.name, f.failing, f.plants, f.worst
                );
            }
        }
        controllers.push(c);
    }
    let socket = if args.no_socket {
        None
    } else {
        Some(
            args.socket
                .clone()
                .unwrap_or_else(service::default_socket_path),
        )
    };
    let cfg = ServiceConfig {
        rig,
        controllers,
        record: args.record.clone(),
        socket,
        socket_limits,
        systemd: service::SystemdNotify::from_env(),
        rig_file: args.rig.clone(),
        duration_s: args.duration,
        enable_at_start: args.enable,
        loop_opts: LoopOptions {
            lockstep: args.lockstep,
            unpaced: args.unpaced,
            late_streak_limit: args
                .late_streak_limit
                .unwrap_or(LoopOptions::default().late_streak_limit),
            ..LoopOptions::default()
        },
        realtime: RealtimeOptions {
            fifo_priority: args.fifo,
            cpu: args.cpu,
            lock_memory: args.mlock,
        },
        bring_up: BringUpOptions {
            boot_timeout: Duration::from_millis(args.boot_timeout_ms),
            ..BringUpOptions::default()
        },
        log: !args.quiet,
    };
    Ok(cfg)
}

/// The socket's limits: `--max-clients`, under the process's file limit.
fn socket_limits(args: &Args) -> anyhow::Result<service::SocketLimits> {
    let mut limits = service::SocketLimits::default();
    if let Some(n) = args.max_clients {
        limits.max_clients = usize::from(n);
    }
    let (fitted, warning) = limits.fitted_to_process().map_err(anyhow::Error::msg)?;
    if let Some(w) = warning
        && !args.quiet
    {
        eprintln!("sea-driver: warning: {w}");
    }
    Ok(fitted)
}

/// A rig file that switches off one of the drive's watchdogs is refused, naming each
/// (file, line, key), unless `--allow-disabled-watchdog`, which logs them as warnings:
/// without them a driver that dies leaves the drive running on its last command.
fn check_watchdogs(args: &Args, rig: &Rig) -> anyhow::Result<()> {
    let off = rig.disabled_watchdogs();
    if off.is_empty() {
        return Ok(());
    }
    let text = args
        .rig
        .as_ref()
        .and_then(|p| std::fs::read_to_string(p).ok());
    let lines: Vec<String> = off
        .iter()
        .map(|w| {
            let at = match (&args.rig, &text) {
                (Some(p), Some(t)) => match w.line_in(t) {
                    Some(l) => format!("{}:{l}: ", p.display()),
                    None => format!("{}: ", p.display()),
                },
                _ => String::new(),
            };
            format!("{at}{w}")
        })
        .collect();
    if !args.allow_disabled_watchdog {
        anyhow::bail!(
            "{}; set it, or pass --allow-disabled-watchdog to run without it",
            lines.join(";\nsea-driver: error: ")
        );
    }
    for l in &lines {
        eprintln!("sea-driver: WARNING: {l}; running under --allow-disabled-watchdog");
    }
    Ok(())
}

/// Runs the service to its end; `Ok(false)` when a fault stopped the actuator.
async fn run(
    args: &Args,
    cfg: ServiceConfig,
    stop_rx: tokio::sync::watch::Receiver<bool>,
) -> anyhow::Result<bool> {
    let bus = SocketCanBus::open(&args.can)?;
    if let Some(p) = &args.record
        && args.overwrite
    {
        service::remove_old_record(p)?;
    }
    let report = service::run(bus, cfg, stop_rx).await?;
    println!("{report}");
    for p in &report.recording_problems {
        tracing::error!("{p}");
    }
    if let Some(p) = &args.summary {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("cannot write the summary {}", p.display()))?;
    }
    // A recording that lost records is a failed run too, once its report is out.
    Ok(report.faults.is_empty() && report.recording_problems.is_empty())
}
