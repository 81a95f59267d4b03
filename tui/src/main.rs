//! `sea-tui [--socket PATH] [--view]` and `sea-tui --demo [--motion M] [--controller K.toml ...]`.

use std::path::PathBuf;
use std::sync::atomic::Ordering;

use anyhow::{Context, bail};
use clap::Parser;

use sea_tui::demo::{DEFAULT_MOTION, Demo, DemoOptions};
use sea_tui::session::{self, SessionOptions};
use vcan_sim::Motion;

/// Operator dashboard of the SEA rig: live charts and status of sea-driver, commands.
#[derive(Debug, Parser)]
#[command(name = "sea-tui", version)]
struct Args {
    /// The driver's socket (default: the driver's default, $XDG_RUNTIME_DIR/sea-driver.sock
    /// or /tmp/sea-driver-UID.sock; with --demo, a fresh temporary path).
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
    /// Demo: where `r` records.
    #[arg(long, value_name = "FILE.csv", requires = "demo")]
    record: Option<PathBuf>,
    /// Demo: run controllers whose passivity deficit exceeds the rig's margin.
    #[arg(long, requires = "demo")]
    allow_nonpassive: bool,
    /// Demo: serve the socket without a dashboard, until SIGTERM or SIGINT (for a
    /// dashboard in another terminal, and the benchmark).
    #[arg(long, requires = "demo")]
    headless: bool,
    /// Redraws per second.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Write the frame timing (JSON) to this file at exit.
    #[arg(long, value_name = "FILE.json")]
    stats: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("cannot start the runtime")?;
    let stop = session::termination_flag(rt.handle()).context("cannot handle signals")?;
    let demo = if args.demo {
        let socket = args.socket.clone().unwrap_or_else(|| {
            std::env::temp_dir().join(format!("sea-tui-demo-{}.sock", std::process::id()))
        });
        Some(
            Demo::start(DemoOptions {
                controllers: args.controllers.clone(),
                motion: args.motion.clone(),
                socket,
                record: args.record.clone(),
                allow_nonpassive: args.allow_nonpassive,
            })
            .context("cannot start the demo")?,
        )
    } else {
        None
    };
    if args.headless {
        let Some(d) = demo.as_ref() else {
            bail!("--headless runs the demo: give --demo too");
        };
        eprintln!("sea-tui: demo driver serving {}", d.socket().display());
        while !stop.load(Ordering::SeqCst) && !d.finished() {
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    } else {
        let (socket, source) = match &demo {
            Some(d) => (d.socket().to_path_buf(), "demo".to_string()),
            None => {
                let s = args
                    .socket
                    .clone()
                    .unwrap_or_else(sea_driver::service::default_socket_path);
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
        let stats = session::run(&opts, rt.handle(), &stop).context("terminal")?;
        if let Some(p) = &args.stats {
            let json = serde_json::to_string_pretty(&stats)?;
            std::fs::write(p, json).with_context(|| format!("cannot write {}", p.display()))?;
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
