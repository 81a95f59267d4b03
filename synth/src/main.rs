//! `sea-synth`: analysis (and, later, synthesis) of SEA stiffness controllers.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use sea_synth::analysis::{AnalysisOptions, analyze, fig5_curves};
use sea_synth::controller::Controller;
use sea_synth::plant::SeaPlant;
use sea_synth::requirements::Requirements;

#[derive(Parser)]
#[command(
    name = "sea-synth",
    version,
    about = "Stiffness controllers for a cable-driven SEA (Yu, Zou & Sun, MSSP 2019)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Check a controller against the paper's requirements and reproduce Section 4.2.
    Analyze {
        /// Controller file (TOML).
        controller: PathBuf,
        /// Desired stiffness Zd/Ks to analyse (default: the controller's own).
        #[arg(long)]
        zd: Option<f64>,
        /// Plant file (TOML) overriding the paper's Table 1 and G1.
        #[arg(long)]
        plant: Option<PathBuf>,
        /// Requirements file (TOML) overriding the paper's bounds.
        #[arg(long)]
        requirements: Option<PathBuf>,
        /// Print one JSON object instead of the table.
        #[arg(long)]
        json: bool,
        /// Write the panels of the paper's Fig. 5 as SVG into this directory.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Also check the sampled loop (ZOH plant, discrete controller, one-sample
        /// delay) at this rate, Hz; default: the rate of the file's [discrete] table.
        #[arg(long)]
        rate: Option<f64>,
    },
}

/// Exit status: 0 all met, 1 a requirement failed, 2 bad input.
fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("sea-synth: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Prints a line to stdout; a closed pipe (`| head`) is not an error.
fn print_stdout(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    match writeln!(std::io::stdout().lock(), "{text}") {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => Ok(r?),
    }
}

fn run(cli: Cli) -> anyhow::Result<bool> {
    match cli.command {
        Command::Analyze {
            controller,
            zd,
            plant,
            requirements,
            json,
            plot,
            rate,
        } => {
            if let Some(r) = rate
                && !(r.is_finite() && r > 0.0)
            {
                anyhow::bail!("--rate {r}: give a loop rate in Hz > 0");
            }
            let k = Controller::from_file(&controller)?;
            let plant = match plant {
                Some(p) => SeaPlant::from_file(&p)?,
                None => SeaPlant::default(),
            };
            let zd = match zd {
                Some(z) if !(z.is_finite() && z >= 0.0) => {
                    anyhow::bail!("--zd {z}: give a stiffness ratio >= 0")
                }
                Some(z) => z,
                None => k.zd_ratio,
            };
            let mut req = Requirements::paper(zd);
            if let Some(r) = requirements {
                req.apply_file(&r)?;
            }
            let opts = AnalysisOptions {
                rate_hz: rate,
                ..AnalysisOptions::default()
            };
            let a = analyze(&plant, &k, zd, &req, &opts)?;
            let text = if json {
                serde_json::to_string_pretty(&a)?
            } else {
                a.to_string()
            };
            print_stdout(&text)?;
            if let Some(dir) = plot {
                let curves = fig5_curves(&plant, &k, zd, &req, 0.01, 1000.0, 800)?;
                let files = sea_synth::plot::write_fig5(&dir, &curves, &a)
                    .with_context(|| format!("writing plots to {}", dir.display()))?;
                for f in files {
                    eprintln!("wrote {}", f.display());
                }
            }
            Ok(a.ok)
        }
    }
}
