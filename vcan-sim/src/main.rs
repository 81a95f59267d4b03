//! `vcan-sim`: the simulated drive, handle encoder and physics of the SEA rig on a
//! SocketCAN interface. See the `vcan_sim` library for the behaviour on the bus.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use sea_canopen::bus::SocketCanBus;
use sea_rig::Rig;
use vcan_sim::control::ControlServer;
use vcan_sim::dictionary::Dictionary;
use vcan_sim::{Arm, Disturbance, Motion, ScheduledFault, SimConfig, Simulator, eds};

/// Simulated drive (CiA 402), handle encoder (CiA 406) and physics of the cable-driven
/// SEA on a CAN bus, for running `sea-driver` without hardware.
#[derive(Debug, Parser)]
#[command(name = "vcan-sim", version)]
struct Args {
    /// SocketCAN interface (e.g. vcan0).
    #[arg(long, value_name = "IFACE", required_unless_present = "write_eds")]
    can: Option<String>,
    /// Hand motion: chirp:F0:F1:AMP[:DURATION_S], sine:HZ:RAD or file:PATH.csv
    /// (CSV with a header naming the columns t_s and phi_h_rad, in any order, others
    /// ignored: a `sea-driver --record` file replays).
    /// With --arm, the arm's reference.
    #[arg(long, default_value = "chirp:0:6:1.0")]
    motion: Motion,
    /// The hand as an impedance: the handle coupled to a passive arm of mass M (kg),
    /// damping B (N s/m) and stiffness K (N/m) to a reference that follows --motion:
    /// m x'' = -b x' - k (x - x_ref) + F. Default: the hand is a motion source.
    #[arg(long, value_name = "M:B:K")]
    arm: Option<Arm>,
    /// Gaussian noise on the handle encoder, standard deviation in um (default: the rig
    /// file's [encoder] noise_um, 0.5).
    #[arg(long, value_name = "UM")]
    noise: Option<f64>,
    /// Resolution of the handle encoder, um (default: the rig file's [encoder]
    /// resolution_um, 1; 0 or 1: the position value's 1 um).
    #[arg(long, value_name = "UM")]
    quantization: Option<f64>,
    /// Dead band between motor shaft and winch, rad (default: the rig file's [sim]
    /// backlash_rad, 0.001).
    #[arg(long, value_name = "RAD")]
    backlash: Option<f64>,
    /// Input disturbance added to the velocity command: sine:HZ:RAD_S or step:T_S:RAD_S.
    #[arg(long)]
    disturbance: Option<Disturbance>,
    /// Seed of the encoder noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Rig file (node ids, COB-IDs, scalings, rate, plant); default: the paper's rig.
    #[arg(long, value_name = "RIG.toml")]
    rig: Option<PathBuf>,
    /// Step the physics on the simulator's own clock instead of once per SYNC.
    #[arg(long, conflicts_with = "lockstep")]
    free_run: bool,
    /// Step once per SYNC: the default, accepted so the driver's flag can be passed to
    /// both.
    #[arg(long)]
    lockstep: bool,
    /// Stop after this many seconds of wall-clock time.
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Write drive.eds and encoder.eds for the rig into DIR and exit.
    #[arg(long, value_name = "DIR")]
    write_eds: Option<PathBuf>,
    /// Inject a fault, one per flag: FAULT[@sync:N|@t:S] with FAULT one of drop:RATE,
    /// burst:N, delay:NODE:N, duplicate:N, corrupt:dlc|payload[:N], flood:FRAMES[:N],
    /// heartbeat:NODE:on|off, emcy:NODE:CODE, fault:CODE,
    /// leave[:switch-on-disabled|quick-stop], glitch:UM[:N], slow:MS, clear (NODE:
    /// drive or encoder; N: SYNCs). E.g. --fault burst:5@sync:2000 --fault drop:0.01.
    #[arg(long, value_name = "SPEC")]
    fault: Vec<ScheduledFault>,
    /// Serve the runtime control on this Unix socket: one fault per line in the
    /// --fault syntax with spaces (`burst 5`, `heartbeat drive off`, `help`), answered
    /// `ok` or `error: ...`.
    #[arg(long, value_name = "PATH")]
    control: Option<PathBuf>,
}

/// Why `vcan-sim` did not succeed, which its exit code tells.
enum Failure {
    /// An input it cannot use (a rig file, an option's value): exit code 2, like the
    /// flags and values clap refuses.
    Input(anyhow::Error),
    /// The run failed (the bus, the control socket, an output file): exit code 1.
    Run(anyhow::Error),
}

fn main() -> ExitCode {
    let (e, code) = match run(Args::parse()) {
        Ok(()) => return ExitCode::SUCCESS,
        Err(Failure::Input(e)) => (e, 2),
        Err(Failure::Run(e)) => (e, 1),
    };
    eprintln!("vcan-sim: {e:#}");
    ExitCode::from(code)
}

/// Checks every input before the bus is opened, so that a bad one is refused (exit
/// code 2) without a CAN interface.
fn run(args: Args) -> Result<(), Failure> {
    let rig = match &args.rig {
        Some(p) => Rig::from_file(p).map_err(|e| Failure::Input(e.into()))?,
        None => Rig::default(),
    };
    if let Some(dir) = &args.write_eds {
        return write_eds(&rig, dir).map_err(Failure::Run);
    }
    let (iface, config) = inputs(&args, rig).map_err(Failure::Input)?;
    simulate(&args, &iface, config).map_err(Failure::Run)
}

/// Writes the EDS files of the rig's nodes into `dir`.
fn write_eds(rig: &Rig, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (od, info) in [
        (Dictionary::drive(rig), eds::DRIVE),
        (Dictionary::encoder(rig), eds::ENCODER),
    ] {
        let p = dir.join(info.file_name);
        std::fs::write(&p, eds::render(&od, &info))
            .with_context(|| format!("writing {}", p.display()))?;
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// The interface and the checked configuration of a simulation.
fn inputs(args: &Args, rig: Rig) -> Result<(String, SimConfig)> {
    let iface = args.can.clone().expect("clap requires --can");
    if iface == "mem" {
        bail!(
            "`--can mem`: the in-memory bus only exists inside one process; run the simulator in-process instead (`sea-tui --demo`, or the driver's tests), or give a SocketCAN interface such as vcan0"
        );
    }
    if let Some(d) = args.duration
        && !(d.is_finite() && d > 0.0)
    {
        bail!("--duration must be a positive number of seconds, got {d}");
    }
    let config = SimConfig {
        rig,
        motion: args.motion.clone(),
        arm: args.arm,
        noise_um: args.noise,
        quantization_um: args.quantization,
        backlash_rad: args.backlash,
        disturbance: args.disturbance,
        seed: args.seed,
        free_run: args.free_run,
    };
    config.check()?;
    Ok((iface, config))
}

/// Runs the simulator on `iface` until a signal or the end of `--duration`.
fn simulate(args: &Args, iface: &str, config: SimConfig) -> Result<()> {
    let bus = SocketCanBus::open(iface)?;
    let startup = format!(
        "vcan-sim on {iface}: drive node {} (CiA 402), encoder node {} (CiA 406), SYNC {:#05x}, {} Hz {}, {} {}, encoder {} um noise {} um, backlash {} rad{}",
        config.rig.drive_id,
        config.rig.encoder_id,
        config.rig.sync_cob_id,
        config.rig.rate_hz,
        if config.free_run {
            "free-running"
        } else {
            "SYNC-locked"
        },
        config.arm.map_or("motion".to_string(), |a| format!(
            "arm {a} (m:b:k) following"
        )),
        config.motion,
        config.sensors().encoder_resolution_um,
        config.sensors().encoder_noise_um,
        config.sensors().backlash_rad,
        config
            .disturbance
            .map(|d| format!(", disturbance {d}"))
            .unwrap_or_default(),
    );
    let sim = Simulator::new(Box::new(bus), config)?;
    let handle = sim.handle();
    for f in &args.fault {
        handle.schedule(*f);
    }
    let control = match &args.control {
        Some(p) => Some(ControlServer::start(p, handle)?),
        None => None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    spawn_signal_watcher(stop.clone())?;
    if let Some(d) = args.duration {
        let stop = stop.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_secs_f64(d));
            stop.store(true, Ordering::Relaxed);
        });
    }
    println!("{startup}");
    for f in &args.fault {
        println!("vcan-sim: fault {f}");
    }
    if let Some(c) = &control {
        println!("vcan-sim: control socket {}", c.path().display());
    }
    let summary = sim.run(stop)?;
    drop(control);
    println!("vcan-sim: {summary}");
    Ok(())
}

/// Sets `stop` on SIGINT or SIGTERM, from a one-thread tokio runtime.
fn spawn_signal_watcher(stop: Arc<AtomicBool>) -> Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the signal watcher")?;
    std::thread::spawn(move || {
        rt.block_on(async move {
            use tokio::signal::unix::{SignalKind, signal};
            let (Ok(mut int), Ok(mut term)) = (
                signal(SignalKind::interrupt()),
                signal(SignalKind::terminate()),
            ) else {
                eprintln!("vcan-sim: cannot watch SIGINT/SIGTERM; stop with --duration");
                return;
            };
            tokio::select! {
                _ = int.recv() => {}
                _ = term.recv() => {}
            }
            stop.store(true, Ordering::Relaxed);
        });
    });
    Ok(())
}
