//! `sea-synth`: analysis and synthesis of SEA stiffness controllers.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use sea_synth::analysis::{AnalysisOptions, analyze, fig5_curves};
use sea_synth::baseline::{BaselineFigures, predict_table2, side_by_side};
use sea_synth::controller::Controller;
use sea_synth::plant::SeaPlant;
use sea_synth::plot::sweep::{SWEEP_FILE, SweepPoint, write_sweep};
use sea_synth::plot::time_series::{TimeSeriesOptions, write_time_series};
use sea_synth::recording::{Recording, Rows};
use sea_synth::requirements::{Profile, Requirements};
use sea_synth::sweep::{SweepError, SweepRow, parse_range, sweep};
use sea_synth::tune::structure::Structure;
use sea_synth::tune::{Progress, TuneError, TuneOptions, tune};

#[derive(Parser)]
#[command(
    name = "sea-synth",
    version,
    about = "Stiffness controllers for a cable-driven SEA (Yu, Zou & Sun, MSSP 2019)",
    after_help = "Exit status: 0 all checks met (plot: the figure written); 1 a requirement \
                  failed or tune/sweep found no feasible controller; 2 an input (file, flag, \
                  value, a recording's column) it cannot use."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Inputs shared by the commands.
#[derive(Args)]
struct Model {
    /// Plant file (TOML) overriding the paper's Table 1 and G1.
    #[arg(long)]
    plant: Option<PathBuf>,
    /// Requirement profile: `rig` (the paper's bounds plus command noise, a plant
    /// family with 1-2 samples of delay, gamma_2 headroom, the DC stiffness and the
    /// paper's PID as the baseline to beat), `rig-relaxed` (rig with gamma_5 = 0.35:
    /// the least relaxation with which a 0 Ks design beats the PID) or `paper`
    /// (Section 3 exactly).
    #[arg(long, default_value = "rig")]
    profile: Profile,
    /// Requirements file (TOML) overriding the profile's bounds.
    #[arg(long)]
    requirements: Option<PathBuf>,
    /// The controller to beat (`none`: no baseline): caps gamma_2 and the command
    /// noise by shares of its own figures at the stiffness; the rig profile's default
    /// is the paper's PID (controllers/paper-pid.toml, built in).
    #[arg(long)]
    baseline: Option<PathBuf>,
}

/// Options of the synthesis, shared by `tune` and `sweep`.
#[derive(Args)]
struct Synthesis {
    /// Controller structure: order:N (N = 1..6), ss:N (shared poles), pid, pidf.
    #[arg(long, default_value = "order:3")]
    structure: Structure,
    /// Loop rate of the sampled-data constraints and the [discrete] table, Hz.
    #[arg(long, default_value_t = 1000.0)]
    rate: f64,
    /// Design in continuous time only, as the paper did (the sampled loop is reported,
    /// not constrained).
    #[arg(long)]
    continuous: bool,
    /// Number of random starts.
    #[arg(long, default_value_t = 5)]
    starts: usize,
    /// Seed of the random starts.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// No progress display.
    #[arg(long)]
    quiet: bool,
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
        #[command(flatten)]
        model: Model,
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
    /// Synthesize a fixed-structure controller meeting the requirements.
    Tune {
        /// Desired stiffness Zd/Ks.
        #[arg(long)]
        zd: f64,
        /// Bound on the weighted error: the optimizer minimizes the error and the result
        /// is refused if it does not reach this; without it, tune reports what it reached.
        #[arg(long)]
        gamma_e: Option<f64>,
        #[command(flatten)]
        model: Model,
        #[command(flatten)]
        synthesis: Synthesis,
        /// Also start from this controller (repeatable): a previous result, or one of a
        /// simpler structure that fits in the tuned one.
        #[arg(long)]
        start: Vec<PathBuf>,
        /// Write the result even if it fails a hard requirement (marked infeasible).
        #[arg(long)]
        allow_infeasible: bool,
        /// Output controller file.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Designs along error vs command noise vs command peak against the baseline, drawn
    /// as SVG with the baseline's and the marked controllers' points.
    Front {
        /// Desired stiffness Zd/Ks.
        #[arg(long)]
        zd: f64,
        #[command(flatten)]
        model: Model,
        #[command(flatten)]
        synthesis: Synthesis,
        /// Shares of the baseline's command noise, comma-separated.
        #[arg(long, value_delimiter = ',', default_values_t = [0.6, 0.8, 1.0])]
        noise_shares: Vec<f64>,
        /// Shares of the baseline's command peak, comma-separated.
        #[arg(long, value_delimiter = ',', default_values_t = [0.93, 1.0])]
        command_peak_shares: Vec<f64>,
        /// Also start from this controller (repeatable), and mark it on the plot.
        #[arg(long)]
        mark: Vec<PathBuf>,
        /// Output SVG file.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Tune every stiffness of a range, each warm-started from its neighbour.
    Sweep {
        /// Stiffness range START:END:STEP in units of Ks, e.g. 0:1:0.05 (0 <= START <
        /// END, 0 < STEP <= END - START), or one stiffness Z.
        #[arg(long)]
        zd: String,
        #[command(flatten)]
        model: Model,
        #[command(flatten)]
        synthesis: Synthesis,
        /// Directory for the controllers, the table and the plot (created if missing).
        #[arg(long, default_value = "sweep-out")]
        out_dir: PathBuf,
    },
    /// Draw recorded runs as the paper's time-domain figures (Figs. 6, 7, 10): phi_h,
    /// tau_h over tau_d, e, and omega_d with its saturation; one column per recording.
    Plot {
        /// Recordings (CSV with a header line, as sea-driver and sea-scenario write
        /// them; the columns t_s, phi_h_rad, tau_h_nm, tau_d_nm, e_nm, omega_d_rad_s
        /// are read by name), drawn side by side in this order.
        #[arg(required = true)]
        recordings: Vec<PathBuf>,
        /// Output SVG file (its folder is created if missing).
        #[arg(short, long)]
        output: PathBuf,
        /// Title above the figure.
        #[arg(long)]
        title: Option<String>,
        /// Saturation of omega_d drawn as dashed lines, rad/s (default: the plant's
        /// omega_max_rad_s, 44 for the paper's).
        #[arg(long)]
        omega_max: Option<f64>,
        /// Plant file (TOML) whose omega_max_rad_s is the saturation.
        #[arg(long)]
        plant: Option<PathBuf>,
        /// Draw every record; by default only those with the loop `running` (the
        /// rendering Table 2 counts, not the bring-up or the stop), when the recording
        /// has a `state` column.
        #[arg(long)]
        all_states: bool,
    },
}

/// Exit status: 0 all met; 1 a requirement failed, or tune or sweep found no feasible
/// controller; 2 an input it cannot use (clap's own usage errors exit 2 too).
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

/// Prints to stdout; a closed pipe (`| head`) is not an error.
fn print_stdout(text: &str) -> anyhow::Result<()> {
    match writeln!(std::io::stdout().lock(), "{text}") {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => Ok(r?),
    }
}

fn check_positive(what: &str, v: f64) -> anyhow::Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        anyhow::bail!("{what} {v}: give a positive number")
    }
}

fn check_rate(r: f64) -> anyhow::Result<f64> {
    sea_synth::controller::check_rate(r).map_err(|e| anyhow::anyhow!("--rate {r}: {e}"))
}

fn check_zd(z: f64) -> anyhow::Result<f64> {
    if z.is_finite() && z >= 0.0 {
        Ok(z)
    } else {
        anyhow::bail!("--zd {z}: give a stiffness ratio >= 0")
    }
}

fn load_model(model: &Model, zd: f64) -> anyhow::Result<(SeaPlant, Requirements)> {
    let plant = match &model.plant {
        Some(p) => SeaPlant::from_file(p)?,
        None => SeaPlant::default(),
    };
    let mut req = Requirements::of(model.profile, zd);
    if let Some(r) = &model.requirements {
        req.apply_file(r)?;
    }
    if let Some(b) = &model.baseline {
        req.set_baseline(b);
    }
    Ok((plant, req))
}

/// [`load_model`] with the baseline's caps applied at `rate` (its figures returned).
fn load_model_at(
    model: &Model,
    zd: f64,
    rate: f64,
) -> anyhow::Result<(SeaPlant, Requirements, Option<BaselineFigures>)> {
    let (plant, mut req) = load_model(model, zd)?;
    let fig = sea_synth::baseline::apply(&plant, &mut req, zd, rate)?;
    Ok((plant, req, fig))
}

fn tune_options(s: &Synthesis, zd: f64) -> anyhow::Result<TuneOptions> {
    if s.starts == 0 {
        anyhow::bail!("--starts 0: give at least one start");
    }
    Ok(TuneOptions {
        structure: s.structure,
        zd_ratio: zd,
        rate_hz: check_rate(s.rate)?,
        continuous: s.continuous,
        starts: s.starts,
        seed: s.seed,
        ..TuneOptions::default()
    })
}

/// The progress line: rewritten in place on a terminal, one line per start otherwise.
fn progress_printer(quiet: bool) -> impl Fn(Progress) + Sync {
    let tty = std::io::stderr().is_terminal();
    move |p: Progress| {
        if quiet {
            return;
        }
        let best = p.best_gamma_e.map_or("none feasible yet".to_string(), |g| {
            format!("best gamma_e {g:.6}")
        });
        let line = format!(
            "tune: start {}/{} done, {best}, worst hard ratio {:.4}, {:.1} s",
            p.done,
            p.total,
            p.best_worst_ratio,
            p.elapsed.as_secs_f64()
        );
        let mut err = std::io::stderr().lock();
        let _ = if tty {
            write!(
                err,
                "\r{line}\x1b[K{}",
                if p.done == p.total { "\n" } else { "" }
            )
        } else {
            writeln!(err, "{line}")
        };
    }
}

/// A run that found no controller to check: said on stderr, exit status 1.
fn failed(e: &dyn std::error::Error) -> anyhow::Result<bool> {
    eprintln!("sea-synth: {e}");
    Ok(false)
}

fn write_file(path: &Path, text: &str) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// What the baseline set and how the result compares with it.
fn baseline_report(
    plant: &SeaPlant,
    req: &Requirements,
    zd: f64,
    rate: f64,
    r: &sea_synth::tune::TuneResult,
    b: &BaselineFigures,
) -> anyhow::Result<String> {
    let share = req.baseline.clone().unwrap_or_default();
    let mut s = format!(
        "baseline {}: command peak max |T_phi_u| {:.3} rad/s per rad, so gamma_2 {:.3} -> {:.3} ({:.0} %); command noise {:.4} rad/s RMS per cycle, so its bound {} -> {:.4} ({:.0} %); unweighted error peak {:.6} Nm/rad (this design {:.6}: {})\n",
        b.name,
        b.command_peak,
        b.gamma_2[0],
        b.gamma_2[1],
        100.0 * share.command_peak_share,
        b.du_rms_rad_s,
        b.max_du_rms_rad_s[0].map_or("none".to_string(), |v| format!("{v:.4}")),
        b.max_du_rms_rad_s[1].unwrap_or(f64::NAN),
        100.0 * share.noise_share,
        b.error_peak,
        r.analysis.error_peak_unweighted,
        if r.analysis.error_peak_unweighted < b.error_peak {
            "better"
        } else {
            "NOT better"
        }
    );
    if let (Some(ours), Some(theirs)) = (
        predict_table2(plant, &r.controller, zd, req, rate)?,
        b.table2,
    ) {
        s += &side_by_side(&ours, &theirs, &b.name);
    }
    Ok(s.trim_end().to_string())
}

fn run(cli: Cli) -> anyhow::Result<bool> {
    match cli.command {
        Command::Analyze {
            controller,
            zd,
            model,
            json,
            plot,
            rate,
        } => {
            let k = Controller::from_file(&controller)?;
            if let Some(r) = rate {
                k.check_rate(r)
                    .map_err(|e| anyhow::anyhow!("--rate {r}: {e}"))?;
            }
            let zd = check_zd(zd.unwrap_or(k.zd_ratio))?;
            let at = rate
                .or(k.discrete.as_ref().map(|d| d.rate_hz))
                .unwrap_or(sea_synth::requirements::RIG_RATE_HZ);
            let (plant, req, _) = load_model_at(&model, zd, at)?;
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
        Command::Tune {
            zd,
            gamma_e,
            model,
            synthesis,
            start,
            allow_infeasible,
            output,
        } => {
            let zd = check_zd(zd)?;
            let mut opts = tune_options(&synthesis, zd)?;
            let (plant, req, base) = load_model_at(&model, zd, opts.rate_hz)?;
            for f in &start {
                let k = Controller::from_file(f)?;
                let theta = opts.structure.theta_of(&k).ok_or_else(|| {
                    anyhow::anyhow!(
                        "--start {}: this controller does not fit the structure {}",
                        f.display(),
                        opts.structure
                    )
                })?;
                opts.warm_starts.push(theta);
            }
            opts.gamma_e = gamma_e
                .map(|g| check_positive("--gamma-e", g))
                .transpose()?;
            let r = match tune(&plant, &req, &opts, &progress_printer(synthesis.quiet)) {
                Ok(r) => r,
                Err(e @ TuneError::NoStart(_)) => return failed(&e),
                Err(e) => return Err(e.into()),
            };
            print_stdout(&r.analysis.to_string())?;
            if let Some(b) = &base {
                print_stdout(&baseline_report(&plant, &req, zd, opts.rate_hz, &r, b)?)?;
            }
            if !r.feasible {
                eprintln!(
                    "sea-synth: no {} controller meets the hard requirements at Zd = {zd} Ks: {}",
                    opts.structure,
                    r.failures.join("; ")
                );
                if !allow_infeasible {
                    eprintln!(
                        "sea-synth: not writing {} (use --allow-infeasible to write it marked infeasible)",
                        output.display()
                    );
                    return Ok(false);
                }
            }
            write_file(&output, &r.controller.to_toml())?;
            eprintln!(
                "wrote {} (gamma_e {:.6}, unweighted error peak {:.6} Nm/rad, from run {} of {} \
                 random starts, warm starts and hops, {:.2} s)",
                output.display(),
                r.gamma_e,
                r.analysis.error_peak_unweighted,
                r.best_start,
                r.runs,
                r.elapsed.as_secs_f64()
            );
            Ok(r.feasible)
        }
        Command::Front {
            zd,
            model,
            synthesis,
            noise_shares,
            command_peak_shares,
            mark,
            output,
        } => {
            let zd = check_zd(zd)?;
            for v in noise_shares.iter().chain(&command_peak_shares) {
                check_positive("a share", *v)?;
            }
            let mut opts = tune_options(&synthesis, zd)?;
            let (plant, req) = load_model(&model, zd)?;
            let mut marks = Vec::new();
            let mut at = req.clone();
            sea_synth::baseline::apply(&plant, &mut at, zd, opts.rate_hz)?;
            for f in &mark {
                let k = Controller::from_file(f)?;
                if let Some(theta) = opts.structure.theta_of(&k) {
                    opts.warm_starts.push(theta);
                }
                let a = analyze(
                    &plant,
                    &k,
                    zd,
                    &at,
                    &AnalysisOptions {
                        rate_hz: Some(opts.rate_hz),
                        ..AnalysisOptions::default()
                    },
                )?;
                let mut p = sea_synth::front::point_of(&a);
                p.label = f
                    .file_stem()
                    .map_or(k.name.clone(), |s| s.to_string_lossy().into_owned());
                marks.push(p);
            }
            let fo = sea_synth::front::FrontOptions {
                noise_shares,
                command_peak_shares,
            };
            let (designs, base) = sea_synth::front::front(&plant, &req, &opts, &fo)?;
            let mut text = "| design | feasible | unweighted error peak (Nm/rad) | command noise (rad/s per cycle) | command peak (rad/s per rad) |\n|---|---|---|---|---|\n".to_string();
            for (p, _) in &designs {
                text += &format!(
                    "| {} | {} | {:.5} | {:.3} | {:.2} |\n",
                    p.label,
                    if p.feasible { "yes" } else { "no" },
                    p.error_peak,
                    p.du_rms_rad_s,
                    p.command_peak
                );
            }
            for p in std::iter::once(&base).chain(&marks) {
                text += &format!(
                    "| {} (marked) | | {:.5} | {:.3} | {:.2} |\n",
                    p.label, p.error_peak, p.du_rms_rad_s, p.command_peak
                );
            }
            print_stdout(text.trim_end())?;
            let pts: Vec<_> = designs.iter().map(|(p, _)| p.clone()).collect();
            let mut all_marks = vec![base];
            all_marks.extend(marks);
            sea_synth::front::write_front_svg(
                &output,
                &format!(
                    "Zd = {zd} Ks: error against command noise and peak, against the baseline"
                ),
                &pts,
                &all_marks,
            )
            .with_context(|| format!("writing {}", output.display()))?;
            eprintln!("wrote {} ({} designs)", output.display(), pts.len());
            Ok(designs.iter().any(|(p, _)| p.feasible))
        }
        Command::Sweep {
            zd,
            model,
            synthesis,
            out_dir,
        } => {
            let zds = parse_range(&zd).map_err(|e| anyhow::anyhow!("--zd {zd}: {e}"))?;
            let (plant, _) = load_model(&model, 0.0)?;
            let base = tune_options(&synthesis, 0.0)?;
            let cases = zds
                .iter()
                .map(|&z| load_model_at(&model, z, base.rate_hz).map(|(_, r, _)| (z, r)))
                .collect::<anyhow::Result<Vec<_>>>()?;
            let rows = sweep(&plant, &cases, &base, &out_dir, &|row: &SweepRow| {
                if !synthesis.quiet {
                    eprintln!(
                        "sweep: Zd = {:.2} Ks: {} gamma_e {:.5}, error peak {:.5} Nm/rad, {:.2} s",
                        row.zd_ratio,
                        if row.feasible {
                            "feasible,"
                        } else {
                            "INFEASIBLE,"
                        },
                        row.gamma_e,
                        row.error_unweighted,
                        row.seconds
                    );
                }
            });
            let rows = match rows {
                Ok(rows) => rows,
                Err(e @ SweepError::Tune(_, TuneError::NoStart(_))) => return failed(&e),
                Err(e) => return Err(e.into()),
            };
            let points: Vec<SweepPoint> = rows
                .iter()
                .map(|r| SweepPoint {
                    zd_ratio: r.zd_ratio,
                    gamma_e: r.gamma_e,
                    error_unweighted: r.error_unweighted,
                })
                .collect();
            write_sweep(&out_dir, &points)
                .with_context(|| format!("writing {}", out_dir.join(SWEEP_FILE).display()))?;
            print_stdout(&sea_synth::sweep::table_markdown(&rows))?;
            Ok(rows.iter().all(|r| r.feasible))
        }
        Command::Plot {
            recordings,
            output,
            title,
            omega_max,
            plant,
            all_states,
        } => {
            let rows = if all_states { Rows::All } else { Rows::Running };
            let omega_max_rad_s = match (omega_max, &plant) {
                (Some(w), _) => check_positive("--omega-max", w)?,
                (None, Some(p)) => SeaPlant::from_file(p)?.omega_max_rad_s,
                (None, None) => SeaPlant::default().omega_max_rad_s,
            };
            let runs = recordings
                .iter()
                .map(|p| Recording::from_file(p, rows))
                .collect::<Result<Vec<_>, _>>()?;
            let opts = TimeSeriesOptions {
                title,
                omega_max_rad_s,
            };
            write_time_series(&output, &runs, &opts)
                .with_context(|| format!("writing {}", output.display()))?;
            eprintln!(
                "wrote {} ({} recording{})",
                output.display(),
                runs.len(),
                if runs.len() == 1 { "" } else { "s" }
            );
            Ok(true)
        }
    }
}
