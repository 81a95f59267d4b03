//! `sea-tui [--socket PATH] [--view]` and `sea-tui --demo [--motion M] [--controller K.toml ...]`.
//!
//! Exit status: 0 after a normal quit, 1 when the run failed (the terminal, the demo),
//! 2 for an input it cannot use (a bad flag, value or file), with one line on stderr
//! naming it.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;

use anyhow::Context;
use clap::Parser;

use sea_tui::demo::{DEFAULT_MOTION, Demo, DemoError, DemoOptions};
use sea_tui::session::{self, SessionOptions};
use vcan_sim::Motion;

/// Operator dashboard of the SEA rig: live charts and status of sea-driver, commands.
#[derive(Debug, Parser)]
#[command(name = "sea-tui", version)]
struct Args {
    /// The driver's socket (default: the driver's default, $XDG_RUNTIME_DIR/sea-driver.sock
    /// or /tmp/sea-driver-UID/sea-driver.sock, if it exists, else the installed service's
    /// /run/sea-driver/sea-driver.sock if that exists; with --demo, a fresh temporary path).
    #[arg(long)]
    socket: Option<PathBuf>,
    /// Read-only: the connection is made read-only and keys that act are refused.
    #[arg(long)]
    view: bool,
    /// Run the simulator and the driver in this process (in-memory bus) and show them.
    #[arg(long)]
    demo: bool,
    /// Demo: the hand's motion (chirp:F0:F1:AMP[:T], chirp-repeat:..., sine:HZ:RAD, file:F.csv).
    #[arg(long, default_value = DEFAULT_MOTION, requires = "demo")]
    motion: Motion,
    /// Demo: controller files to load instead of the shipped ones (the first in use).
    #[arg(long = "controller", value_name = "K.toml", requires = "demo")]
    controllers: Vec<PathBuf>,
    /// Demo: where `r` records (refused at start if it exists, unless --overwrite; a
    /// later recording goes to FILE-2.csv, FILE-3.csv, ...).
    #[arg(long, value_name = "FILE.csv", requires = "demo")]
    record: Option<PathBuf>,
    /// With --record: replace an existing FILE (and its .end.json sidecar).
    #[arg(long, requires = "record")]
    overwrite: bool,
    /// Demo: run controllers whose passivity deficit exceeds the rig's margin.
    #[arg(long, requires = "demo")]
    allow_nonpassive: bool,
    /// Demo: also load the paper's printed H-infinity controller, and run controllers
    /// that fail on a plant of the rig profile's family (simulation studies).
    #[arg(long, requires = "demo")]
    allow_nonrobust: bool,
    /// Demo: serve the socket without a dashboard, until SIGTERM or SIGINT (for a
    /// dashboard in another terminal, and the benchmark).
    #[arg(long, requires = "demo")]
    headless: bool,
    /// Redraws per second.
    #[arg(long, default_value_t = 30.0, value_parser = parse_fps)]
    fps: f64,
    /// Write the frame timing (JSON) to this file at exit.
    #[arg(long, value_name = "FILE.json")]
    stats: Option<PathBuf>,
}

/// Why `sea-tui` did not finish normally; each kind has its exit status.
enum Failure {
    /// An input it cannot use (flag, value, file): exit 2.
    Input(anyhow::Error),
    /// The run itself failed: exit 1.
    Run(anyhow::Error),
}

impl<E: Into<anyhow::Error>> From<E> for Failure {
    fn from(e: E) -> Self {
        Self::Run(e.into())
    }
}

/// `--fps`: a positive, finite rate.
fn parse_fps(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!(
            "`{s}` is not a positive number of redraws per second"
        )),
    }
}

fn main() -> ExitCode {
    let args = match Args::try_parse() {
        Ok(a) => a,
        Err(e) if !e.use_stderr() => {
            // --help, --version.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            // clap's first paragraph names the flag and the value; the rest is advice.
            let text = e.render().to_string();
            let what: Vec<&str> = text
                .lines()
                .map(str::trim)
                .take_while(|l| !l.is_empty())
                .collect();
            eprintln!("sea-tui: {}", what.join(" ").trim_start_matches("error: "));
            return ExitCode::from(2);
        }
    };
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Input(e)) => {
            eprintln!("sea-tui: {e:#}");
            ExitCode::from(2)
        }
        Err(Failure::Run(e)) => {
            eprintln!("sea-tui: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> Result<(), Failure> {
    // Opened first, so that an unusable path is refused before anything runs.
    let stats_file = args
        .stats
        .as_ref()
        .map(|p| {
            std::fs::File::create(p)
                .with_context(|| format!("--stats: cannot write {}", p.display()))
        })
        .transpose()
        .map_err(Failure::Input)?;
    // A recording never overwrites a file: refused now, not when `r` is pressed.
    if let Some(p) = &args.record {
        sea_driver::service::check_record_path(p, args.overwrite)
            .map_err(|e| Failure::Input(e.into()))?;
    }
    let demo_socket = args.demo.then(|| {
        args.socket.clone().unwrap_or_else(|| {
            std::env::temp_dir().join(format!("sea-tui-demo-{}.sock", std::process::id()))
        })
    });
    // Before anything computes: a signal during the demo's controller checks ends the
    // process too (a hard exit removes the demo's scratch files, and its socket if it is
    // its own or stale: never another demo's that runs on the same path).
    let socket = demo_socket.clone();
    let scratch = args.demo.then(sea_tui::demo::scratch_dir);
    let stop = session::termination_flag(move || {
        if let Some(p) = &socket {
            sea_driver::service::remove_if_stale_or_ours(p);
        }
        if let Some(p) = &scratch {
            let _ = std::fs::remove_dir_all(p);
        }
    })
    .context("cannot handle signals")?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("cannot start the runtime")?;
    let demo = if let Some(socket) = demo_socket {
        let started = Demo::start(DemoOptions {
            controllers: args.controllers.clone(),
            motion: args.motion.clone(),
            socket,
            record: args.record.clone(),
            allow_nonpassive: args.allow_nonpassive,
            allow_nonrobust: args.allow_nonrobust,
        });
        Some(match started {
            Ok(d) => {
                // Once the demo runs: a demo that cannot start keeps the old recording.
                if let Some(p) = &args.record
                    && args.overwrite
                {
                    sea_driver::service::remove_old_record(p)?;
                }
                d
            }
            // A controller file that cannot be read, or is refused.
            Err(e @ DemoError::Controller(_)) => return Err(Failure::Input(e.into())),
            Err(e) => {
                return Err(anyhow::Error::new(e)
                    .context("cannot start the demo")
                    .into());
            }
        })
    } else {
        None
    };
    match &demo {
        // clap holds --headless to --demo.
        Some(d) if args.headless => {
            eprintln!("sea-tui: demo driver serving {}", d.socket().display());
            while !stop.load(Ordering::SeqCst) && !d.finished() {
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
        }
        _ => {
            let (socket, source) = match &demo {
                Some(d) => (d.socket().to_path_buf(), "demo".to_string()),
                None => {
                    let s = args
                        .socket
                        .clone()
                        .unwrap_or_else(sea_tui::client::default_socket);
                    let label = s.display().to_string();
                    (s, label)
                }
            };
            let opts = SessionOptions {
                socket,
                source,
                view_only: args.view,
                fps: args.fps,
            };
            let stats =
                session::run(&opts, rt.handle(), &stop).context("cannot run on this terminal")?;
            if let (Some(f), Some(p)) = (stats_file, &args.stats) {
                serde_json::to_writer_pretty(f, &stats)
                    .with_context(|| format!("cannot write {}", p.display()))?;
            }
        }
    }
    if let Some(d) = demo {
        let report = d.stop().context("the demo ended badly")?;
        if !report.faults.is_empty() {
            eprintln!("sea-tui: the demo run had faults:");
            for f in &report.faults {
                eprintln!("  {f}");
            }
        }
    }
    Ok(())
}
