//! `sea-scenario`: runs acceptance scenarios and prints metric, bound, measured,
//! pass/fail.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;

use sea_acceptance::runner::{self, RunError, RunOptions, Target};
use sea_acceptance::scenario::Scenario;

/// Runs scenarios (tests/scenarios/*.toml by default) with the driver and the
/// simulator in lockstep, and checks each against its bounds.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Scenario files; default: every scenario in tests/scenarios.
    scenarios: Vec<PathBuf>,
    /// `mem` (in-memory bus), a SocketCAN interface with the simulator (`vcan0`), or
    /// `rig:can0` (the driver alone against the real rig).
    #[arg(long, default_value = "mem")]
    bus: Target,
    /// Workspace root the scenarios' controller paths are relative to.
    #[arg(long, default_value = ".")]
    root: PathBuf,
    /// Pace the loop in real time (default: lockstep as fast as the bus answers).
    #[arg(long)]
    realtime: bool,
    /// Run the loop as on the rig, in real time with its input deadline (0.7 of the
    /// period) instead of lockstep: a cycle whose TPDOs are late goes on without them.
    /// Its figures follow the host's timing: for measuring, not for judging.
    #[arg(long)]
    deadlines: bool,
    /// Write the checks as a Markdown table here.
    #[arg(long)]
    table: Option<PathBuf>,
    /// Write the Table 2 metrics of all runs as a Markdown table here.
    #[arg(long)]
    table2: Option<PathBuf>,
    /// Write the paper's Table 2 from the `table2-METHOD-ZD` scenarios here: ours beside
    /// the paper's values, and each of its orderings as reproduced or not.
    #[arg(long)]
    paper_table2: Option<PathBuf>,
    /// Record each run to DIR/<scenario>.csv (replacing that scenario's earlier
    /// recording and its .end.json sidecar).
    #[arg(long)]
    record_dir: Option<PathBuf>,
    /// Draw each run's time-domain figure (the paper's Figs. 6, 7, 10: phi_h, tau_h over
    /// tau_d, e, omega_d with its saturation) as DIR/<scenario>.svg, from its recording
    /// (in --record-dir, or a temporary one removed afterwards).
    #[arg(long, value_name = "DIR")]
    plot: Option<PathBuf>,
}

fn main() -> ExitCode {
    // No signal handler: SIGINT/SIGTERM end the runner at once, whatever it computes.
    // On the rig (`--bus rig:can0`) the drive's own RPDO deadline and consumer
    // heartbeat, configured at bring-up, then stop the motor.
    let args = Args::parse();
    match run(&args) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("sea-scenario: error: {e}");
            ExitCode::from(match e {
                RunError::Input(_) => 2,
                RunError::Run(_) => 1,
            })
        }
    }
}

/// Runs every scenario; `Ok(false)` when one is out of its bounds.
fn run(args: &Args) -> Result<bool, RunError> {
    let input = |what: &str, p: &std::path::Path, e: std::io::Error| {
        RunError::Input(anyhow::anyhow!("{what} {}: {e}", p.display()))
    };
    let scenarios = if args.scenarios.is_empty() {
        Scenario::all_in(&args.root.join("tests/scenarios"))
            .map_err(|e| RunError::Input(e.into()))?
    } else {
        args.scenarios
            .iter()
            .map(|p| Scenario::from_file(p))
            .collect::<Result<_, _>>()
            .map_err(|e| RunError::Input(e.into()))?
    };
    for s in &scenarios {
        runner::check_inputs(s, &args.root, &args.bus)?;
    }
    if let Some(d) = &args.record_dir {
        std::fs::create_dir_all(d).map_err(|e| input("--record-dir", d, e))?;
    }
    if let Some(d) = &args.plot {
        std::fs::create_dir_all(d).map_err(|e| input("--plot", d, e))?;
    }
    // Plots need recordings: without --record-dir, into a temporary folder.
    let scratch = (args.plot.is_some() && args.record_dir.is_none())
        .then(|| std::env::temp_dir().join(format!("sea-scenario-plot-{}", std::process::id())));
    if let Some(d) = &scratch {
        std::fs::create_dir_all(d).map_err(|e| input("the temporary recording folder", d, e))?;
    }
    let result = run_all(
        args,
        &scenarios,
        args.record_dir.as_ref().or(scratch.as_ref()),
    );
    if let Some(d) = &scratch {
        let _ = std::fs::remove_dir_all(d);
    }
    result
}

/// Runs `scenarios`, recording into `record_dir` when given, and reports.
fn run_all(
    args: &Args,
    scenarios: &[Scenario],
    record_dir: Option<&PathBuf>,
) -> Result<bool, RunError> {
    let input = |what: &str, p: &std::path::Path, e: std::io::Error| {
        RunError::Input(anyhow::anyhow!("{what} {}: {e}", p.display()))
    };
    let omega_max = runner::rig_of(&args.bus).plant.omega_max_rad_s;
    let mut outcomes = Vec::new();
    for s in scenarios {
        eprintln!(
            "sea-scenario: {} ({}) on {:?}",
            s.name, s.description, args.bus
        );
        let record = record_dir.map(|d| d.join(format!("{}.csv", s.name)));
        if let Some(p) = &record {
            // The recorder never truncates: an earlier run's recording is removed here.
            for f in [p.clone(), sea_driver::service::sidecar_path(p)] {
                match std::fs::remove_file(&f) {
                    Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                        return Err(input("--record-dir", &f, e));
                    }
                    _ => {}
                }
            }
        }
        let opts = RunOptions {
            realtime: args.realtime,
            deadlines: args.deadlines,
            record,
        };
        outcomes.push(runner::run(s, &args.root, &args.bus, &opts)?);
        if let (Some(dir), Some(csv)) = (&args.plot, &opts.record) {
            let svg = dir.join(format!("{}.svg", s.name));
            runner::plot_recording(s, csv, omega_max, &svg).map_err(RunError::Run)?;
            eprintln!("sea-scenario: wrote {}", svg.display());
        }
    }
    runner::cross_check(scenarios, &mut outcomes);
    let table = runner::table(&outcomes);
    print!("{table}");
    if let Some(p) = &args.table {
        std::fs::write(p, &table).map_err(|e| input("--table", p, e))?;
    }
    if let Some(p) = &args.table2 {
        std::fs::write(p, runner::table2(&outcomes)).map_err(|e| input("--table2", p, e))?;
    }
    if let Some(p) = &args.paper_table2 {
        std::fs::write(p, sea_acceptance::paper_table2::markdown(&outcomes))
            .map_err(|e| input("--paper-table2", p, e))?;
    }
    let failed: Vec<&str> = outcomes
        .iter()
        .filter(|o| !o.passed())
        .map(|o| o.scenario.as_str())
        .collect();
    if failed.is_empty() {
        eprintln!("sea-scenario: all {} scenarios passed", outcomes.len());
        Ok(true)
    } else {
        eprintln!("sea-scenario: FAILED: {}", failed.join(", "));
        Ok(false)
    }
}
