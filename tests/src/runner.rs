//! Runs a scenario: the driver service and (except on the rig) the simulator in this
//! process, on the in-memory bus or a SocketCAN interface, in lockstep; then checks the
//! run's metrics and end state against the scenario's bounds.

use std::path::{Path, PathBuf};

use anyhow::Context;

use nalgebra::DVector;
use sea_canopen::bus::{Bus, MemoryBus, SocketCanBus};
use sea_driver::control_loop::LoopOptions;
use sea_driver::controller_check::check;
use sea_driver::service::{self, RunReport, ServiceConfig};
use sea_rig::Rig;
use sea_synth::closed_loop::{ClosedLoop, Input, Output};
use sea_synth::controller::Controller;
use sea_synth::plot::time_series::{TimeSeriesOptions, write_time_series};
use sea_synth::recording::{Recording, Rows};
use sea_synth::sampled::SampledLoop;
use sea_synth::simulate::{Chirp, simulate_chirp};
use vcan_sim::{
    BusFault, HandReport, Motion, ScheduledFault, SimConfig, SimSummary, SimThread, Simulator,
    Trigger,
};

use crate::scenario::Scenario;

/// With `deadlines`: how long a TPDO may stay missing (the rig's 3 ms would end a run
/// at a host's first stall of a few periods).
pub const DEADLINE_MISSING_TPDO_MS: u32 = 200;

/// With `deadlines`: late wake-ups in a row before a fault (the rig's 10).
pub const DEADLINE_LATE_STREAK_LIMIT: u32 = 1000;

/// The lockstep wait for a cycle's TPDOs in a scenario that drops some
/// (`[sim] drop_rate`): each lost one costs its cycle this long.
const LOCKSTEP_WAIT_WITH_DROPS: std::time::Duration = std::time::Duration::from_millis(50);

/// Where a scenario runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    /// Driver and simulator on the in-memory bus.
    Memory,
    /// Driver and simulator on a SocketCAN interface (vcan0).
    Simulated(String),
    /// The driver alone on the rig's interface (can0): the motion comes from the
    /// person at the handle, so bounds that compare with the analysis are skipped.
    Rig(String),
}

impl std::str::FromStr for Target {
    type Err = String;
    /// `mem`, `vcan0` (any SocketCAN interface, simulated), `rig:can0`.
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s {
            "mem" => Self::Memory,
            _ => match s.strip_prefix("rig:") {
                Some(i) if !i.is_empty() => Self::Rig(i.to_string()),
                Some(_) => return Err("rig:IFACE needs an interface, e.g. rig:can0".into()),
                None => Self::Simulated(s.to_string()),
            },
        })
    }
}

/// Options of a run.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Pace the loop at its rate (otherwise lockstep runs as fast as the bus answers).
    pub realtime: bool,
    /// Against the simulator: the loop as on the rig, in real time with its input
    /// deadline instead of lockstep (implies `realtime`). What it records then follows
    /// the host's timing, so the supervision is given a loaded host's room
    /// ([`DEADLINE_MISSING_TPDO_MS`], [`DEADLINE_LATE_STREAK_LIMIT`]).
    pub deadlines: bool,
    /// Record the run to this CSV file.
    pub record: Option<PathBuf>,
}

/// One checked bound.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Check {
    /// What is checked.
    pub metric: String,
    /// The bound, as text.
    pub bound: String,
    /// The measured value, as text.
    pub measured: String,
    /// Met.
    pub pass: bool,
}

/// A scenario's run and its checks.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Outcome {
    /// Scenario name.
    pub scenario: String,
    /// The driver's report.
    pub report: RunReport,
    /// `max |e|` of sea-synth's continuous-time simulation of the same loop and motion.
    pub analysis_max_abs_e_nm: Option<f64>,
    /// `max |e|` of sea-synth's sampled-loop model (ZOH, discrete K, one-sample delay).
    pub sampled_max_abs_e_nm: Option<f64>,
    /// With an arm: the hand's side of the run (the energy the actuator delivered to it,
    /// its motion per second), from the simulator.
    pub hand: Option<HandReport>,
    /// With an arm: the RMS handle velocity of the run's last second over its first's.
    pub hand_growth: Option<f64>,
    /// The checks.
    pub checks: Vec<Check>,
}

impl Outcome {
    /// All checks met.
    pub fn passed(&self) -> bool {
        self.checks.iter().all(|c| c.pass)
    }
}

/// Runs `s` with controllers resolved against `root`.
/// Why a scenario produced no outcome: its inputs (exit 2) or its run (exit 1).
#[derive(Debug)]
pub enum RunError {
    /// A file, motion or controller the scenario names cannot be used.
    Input(anyhow::Error),
    /// The run itself failed: the bus, start-up, the simulator.
    Run(anyhow::Error),
}

impl std::fmt::Display for RunError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RunError::Input(e) | RunError::Run(e) => write!(f, "{e:#}"),
        }
    }
}

/// Runs scenario `s` against `target`.
pub fn run(
    s: &Scenario,
    root: &Path,
    target: &Target,
    opts: &RunOptions,
) -> Result<Outcome, RunError> {
    let (cfg, sim_cfg, drops, analysis) =
        prepare(s, root, target, opts).map_err(RunError::Input)?;
    let (report, sim) = execute(target, cfg, sim_cfg, drops).map_err(RunError::Run)?;
    let analysis = (!matches!(target, Target::Rig(_)))
        .then_some(analysis)
        .flatten();
    let hand = sim.and_then(|s| s.hand);
    let mut checks = checks(s, &report, analysis);
    let hand_growth = hand.as_ref().and_then(|h| h.velocity_growth(s.duration_s));
    if let Some(h) = &hand {
        hand_checks(s, h, &mut checks);
    }
    Ok(Outcome {
        scenario: s.name.clone(),
        report,
        analysis_max_abs_e_nm: analysis.map(|a| a.0),
        sampled_max_abs_e_nm: analysis.map(|a| a.1),
        hand,
        hand_growth,
        checks,
    })
}

/// The rig a scenario runs with on `target`: against the simulator, its own rig file
/// (the paper's rig plus the simulated drive's vendor RPDO timeout 0x2000); on the real
/// rig, the paper's rig.
pub fn rig_of(target: &Target) -> Rig {
    match target {
        Target::Rig(_) => Rig::default(),
        _ => vcan_sim::rig(),
    }
}

/// Draws the recording of scenario `s` at `csv` as its time-domain figure (the paper's
/// Figs. 6, 7 and 10, `sea-synth plot`) while the loop ran (the records Table 2
/// counts): one column titled by the scenario's name under its description, `omega_d`'s
/// saturation at `omega_max_rad_s`; written to `svg`.
pub fn plot_recording(
    s: &Scenario,
    csv: &Path,
    omega_max_rad_s: f64,
    svg: &Path,
) -> anyhow::Result<()> {
    let mut run = Recording::from_file(csv, Rows::Running)?;
    run.name = s.name.clone();
    let opts = TimeSeriesOptions {
        title: Some(s.description.clone()),
        omega_max_rad_s,
    };
    write_time_series(svg, &[run], &opts).with_context(|| format!("writing {}", svg.display()))
}

/// Checks what scenario `s` names (its controller, at the target's rig, its motion and
/// disturbance) without running it, so that a bad input among several scenarios is
/// refused (exit 2) before any of them runs.
pub fn check_inputs(s: &Scenario, root: &Path, target: &Target) -> Result<(), RunError> {
    let input = |e: anyhow::Error| RunError::Input(e);
    let mut rig = rig_of(target);
    if let Some(r) = s.rate_hz {
        rig.rate_hz = r;
    }
    let path = root.join(&s.controller);
    let mut controller = Controller::from_file(&path).map_err(|e| input(e.into()))?;
    if let Some(z) = s.zd_ratio {
        controller.zd_ratio = z;
    }
    s.motion
        .parse::<Motion>()
        .with_context(|| format!("scenario {}: motion `{}`", s.name, s.motion))
        .map_err(input)?;
    if let Some(d) = &s.sim.disturbance {
        d.parse::<vcan_sim::motion::Disturbance>()
            .with_context(|| format!("scenario {}: disturbance", s.name))
            .map_err(input)?;
    }
    check(controller, &path, &rig, s.allow()).map_err(|e| input(e.into()))?;
    Ok(())
}

/// The driver's and the simulator's configuration for `s`, and sea-synth's references.
#[allow(clippy::type_complexity)]
fn prepare(
    s: &Scenario,
    root: &Path,
    target: &Target,
    opts: &RunOptions,
) -> anyhow::Result<(
    ServiceConfig,
    SimConfig,
    Option<ScheduledFault>,
    Option<(f64, f64)>,
)> {
    let mut rig = rig_of(target);
    if !matches!(target, Target::Rig(_)) {
        // A loaded host stalls threads for hundreds of ms: the simulated nodes'
        // heartbeats stay supervised, with 3 s of patience instead of 300 ms.
        rig.heartbeat_timeout_periods = 30;
        if opts.deadlines {
            rig.missing_tpdo_ms = DEADLINE_MISSING_TPDO_MS;
        }
    }
    if let Some(r) = s.rate_hz {
        rig.rate_hz = r;
    }
    let path = root.join(&s.controller);
    let mut controller = Controller::from_file(&path)?;
    if let Some(z) = s.zd_ratio {
        controller.zd_ratio = z;
    }
    let motion: Motion = s
        .motion
        .parse()
        .with_context(|| format!("scenario {}: motion `{}`", s.name, s.motion))?;
    let analysis = reference_max_abs_e(&rig, &controller, &s.motion)?;
    let checked = check(controller, &path, &rig, s.allow())?;
    let cfg = ServiceConfig {
        rig: rig.clone(),
        controllers: vec![checked],
        record: opts.record.clone(),
        socket: None,
        socket_limits: Default::default(),
        systemd: Default::default(),
        rig_file: None,
        duration_s: Some(s.duration_s),
        enable_at_start: true,
        loop_opts: LoopOptions {
            lockstep: !(matches!(target, Target::Rig(_)) || opts.deadlines),
            unpaced: !(opts.realtime || opts.deadlines),
            late_streak_limit: if opts.deadlines {
                DEADLINE_LATE_STREAK_LIMIT
            } else {
                LoopOptions::default().late_streak_limit
            },
            // A lost TPDO is waited for this long in lockstep before its cycle goes on
            // without it (the simulator answers within microseconds on the in-memory
            // bus and within milliseconds in the test guest).
            lockstep_wait: if s.sim.drop_rate.is_some() {
                LOCKSTEP_WAIT_WITH_DROPS
            } else {
                LoopOptions::default().lockstep_wait
            },
            ..LoopOptions::default()
        },
        realtime: Default::default(),
        bring_up: Default::default(),
        log: false,
    };
    if matches!(target, Target::Rig(_)) && s.arm.is_some() {
        anyhow::bail!(
            "scenario {}: an [arm] is simulated; on the rig the hand is the person's",
            s.name
        );
    }
    if matches!(target, Target::Rig(_)) && s.sim.drop_rate.is_some() {
        anyhow::bail!(
            "scenario {}: `[sim] drop_rate` is injected by the simulator; on the rig the bus loses what it loses",
            s.name
        );
    }
    let drops = s.sim.drop_rate.map(|rate| ScheduledFault {
        injection: BusFault::DropRate { rate }.into(),
        at: Trigger::MotionTime(0.0),
    });
    let sim_cfg = SimConfig {
        rig,
        motion,
        arm: s.arm.map(|a| a.arm()),
        noise_um: s.sim.noise_um,
        quantization_um: s.sim.quantization_um,
        backlash_rad: s.sim.backlash_rad,
        disturbance: match &s.sim.disturbance {
            Some(d) => Some(
                d.parse()
                    .with_context(|| format!("scenario {}: disturbance", s.name))?,
            ),
            None => None,
        },
        seed: s.sim.seed.unwrap_or(1),
        free_run: false,
    };
    Ok((cfg, sim_cfg, drops, analysis))
}

/// The driver's report and, unless on the rig, the simulator's summary.
fn execute(
    target: &Target,
    cfg: ServiceConfig,
    sim_cfg: SimConfig,
    drops: Option<ScheduledFault>,
) -> anyhow::Result<(RunReport, Option<SimSummary>)> {
    Ok(match target {
        Target::Memory => {
            let (driver, sim) = MemoryBus::pair();
            with_sim(driver, Box::new(sim), sim_cfg, drops, cfg)?
        }
        Target::Simulated(iface) => {
            let driver = SocketCanBus::open(iface)?;
            let sim = SocketCanBus::open(iface)?;
            with_sim(driver, Box::new(sim), sim_cfg, drops, cfg)?
        }
        Target::Rig(iface) => (drive(SocketCanBus::open(iface)?, cfg)?, None),
    })
}

/// sea-synth's references for a chirp motion (`None` for others): `max |e|` of the
/// continuous-time loop (the foundation's analysis) and of the sampled loop as it runs
/// (ZOH plant, the discrete controller, the one-sample delay; sea_synth::sampled).
fn reference_max_abs_e(
    rig: &Rig,
    k: &Controller,
    motion: &str,
) -> anyhow::Result<Option<(f64, f64)>> {
    let Some(rest) = motion.strip_prefix("chirp:") else {
        return Ok(None);
    };
    let v: Vec<f64> = rest
        .split(':')
        .map(str::parse)
        .collect::<Result<_, _>>()
        .with_context(|| format!("chirp `{motion}`"))?;
    let chirp = Chirp {
        f0_hz: v[0],
        f1_hz: v[1],
        amplitude_rad: v[2],
        duration_s: v.get(3).copied().unwrap_or(10.0),
    };
    let cl = ClosedLoop::with_zd(&rig.plant, k, k.zd_ratio)?;
    let continuous = simulate_chirp(&cl, &chirp, rig.dt_s())?.max_abs_e();
    let sl = SampledLoop::new(&rig.plant, &k.discrete_at(rig.rate_hz), k.zd_ratio)?;
    let sys = sl
        .sys
        .subsystem(&[Output::E as usize], &[Input::PhiH as usize]);
    let n = sys.order();
    let mut x = DVector::<f64>::zeros(n);
    let mut max_e: f64 = 0.0;
    let steps = (chirp.duration_s * rig.rate_hz).round() as usize;
    for i in 0..=steps {
        let phi_h = chirp.value(i as f64 * rig.dt_s());
        let e = (&sys.c * &x)[0] + sys.d[(0, 0)] * phi_h;
        max_e = max_e.max(e.abs());
        x = &sys.a * &x + &sys.b * phi_h;
    }
    Ok(Some((continuous, max_e)))
}

fn drive<B: Bus + 'static>(bus: B, cfg: ServiceConfig) -> anyhow::Result<RunReport> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let (_stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    Ok(rt.block_on(service::run(bus, cfg, stop_rx))?)
}

fn with_sim<B: Bus + 'static>(
    driver: B,
    sim_bus: Box<dyn Bus>,
    sim_cfg: SimConfig,
    drops: Option<ScheduledFault>,
    cfg: ServiceConfig,
) -> anyhow::Result<(RunReport, Option<SimSummary>)> {
    let sim = Simulator::new(sim_bus, sim_cfg)?;
    if let Some(f) = drops {
        sim.handle().schedule(f);
    }
    let sim = SimThread::spawn(sim, "vcan-sim")?;
    let report = drive(driver, cfg);
    let summary = sim.stop().context("the simulator failed")?;
    Ok((report?, Some(summary)))
}

/// The hand's figures of a run with an arm: reported always, checked where the scenario
/// bounds them (`max_hand_energy_j`, `hand_growth_max`, `hand_growth_min`,
/// `min_hand_energy_last_s_j`).
fn hand_checks(s: &Scenario, h: &HandReport, out: &mut Vec<Check>) {
    let report = |metric: String, measured: String| Check {
        metric,
        bound: "(reported)".into(),
        measured,
        pass: true,
    };
    out.push(report(
        format!(
            "hand: energy delivered to it, end (arm {} m:b:k) (J)",
            h.arm
        ),
        format!("{:.4e}", h.energy_j),
    ));
    let Some((first, last)) = h.first_and_last(s.duration_s) else {
        return;
    };
    out.push(report(
        "hand: RMS velocity, first second (m/s)".into(),
        format!("{:.6}", first.rms_velocity_m_s),
    ));
    out.push(report(
        format!(
            "hand: RMS velocity, last second [{:.0}, {:.0}) s (m/s)",
            last.start_s,
            last.start_s + last.duration_s
        ),
        format!("{:.6}", last.rms_velocity_m_s),
    ));
    let growth = last.rms_velocity_m_s / first.rms_velocity_m_s;
    let e = &s.expect;
    // Energies in J with four significant digits; the growth as a plain ratio.
    let show = |metric: &str, v: f64| {
        if metric.ends_with("(J)") {
            format!("{v:.4e}")
        } else {
            format!("{v:.4}")
        }
    };
    for (metric, upper, lower, v) in [
        (
            "hand: energy delivered, max over the run (J)",
            e.max_hand_energy_j,
            None,
            h.max_energy_j,
        ),
        (
            "hand: energy delivered in the last second (J)",
            None,
            e.min_hand_energy_last_s_j,
            last.energy_j,
        ),
        (
            "hand: growth, RMS velocity last / first second",
            e.hand_growth_max,
            e.hand_growth_min,
            growth,
        ),
    ] {
        if upper.is_none() && lower.is_none() {
            out.push(report(metric.into(), show(metric, v)));
        }
        for (b, is_upper) in [(upper, true), (lower, false)] {
            if let Some(b) = b {
                out.push(Check {
                    metric: metric.into(),
                    bound: format!("{} {b}", if is_upper { "<=" } else { ">=" }),
                    measured: show(metric, v),
                    pass: if is_upper { v <= b } else { v >= b },
                });
            }
        }
    }
}

fn checks(s: &Scenario, r: &RunReport, analysis: Option<(f64, f64)>) -> Vec<Check> {
    let t = &r.table2;
    let mut out = Vec::new();
    let mut upper = |metric: &str, bound: Option<f64>, v: f64| {
        if let Some(b) = bound {
            out.push(Check {
                metric: metric.into(),
                bound: format!("<= {b}"),
                measured: format!("{v:.6}"),
                pass: v <= b,
            });
        }
    };
    let e = &s.expect;
    upper("max |e| (Nm)", e.max_abs_e_nm, t.max_abs_e_nm);
    upper("SSE ((Nm)^2)", e.sse_nm2, t.sse_nm2);
    upper(
        "max |omega_d| (rad/s)",
        e.max_abs_omega_d_rad_s,
        t.max_abs_omega_d_rad_s,
    );
    upper(
        "omega_d change per cycle, RMS (rad/s)",
        e.max_du_rms_rad_s,
        t.du_rms_rad_s,
    );
    if let Some(b) = e.snr_omega_d_db_min {
        out.push(Check {
            metric: "SNR of omega_d (dB)".into(),
            bound: format!(">= {b}"),
            measured: format!("{:.2}", t.snr_omega_d_db),
            pass: t.snr_omega_d_db >= b,
        });
    }
    for (tol, a, what) in [
        (
            e.max_abs_e_vs_analysis,
            analysis.map(|a| a.0),
            "continuous-time analysis",
        ),
        (
            e.max_abs_e_vs_sampled,
            analysis.map(|a| a.1),
            "sampled-loop model",
        ),
    ] {
        if let (Some(tol), Some(a)) = (tol, a) {
            let rel = t.max_abs_e_nm / a - 1.0;
            let floor = e.e_floor_nm.unwrap_or(0.0);
            let bound = if floor > 0.0 {
                format!("within {:.1} % + {floor:e} Nm", tol * 100.0)
            } else {
                format!("within {:.1} %", tol * 100.0)
            };
            out.push(Check {
                metric: format!("max |e| vs {what} ({a:.6} Nm)"),
                bound,
                measured: format!("{:+.2} %", rel * 100.0),
                pass: (t.max_abs_e_nm - a).abs() <= floor + tol * a,
            });
        }
    }
    if let Some(want) = &e.end_drive_state {
        let got = r
            .final_drive_state
            .map_or("unknown".to_string(), |s| s.to_string());
        out.push(Check {
            metric: "drive state at the end".into(),
            bound: want.clone(),
            measured: got.clone(),
            pass: &got == want,
        });
    }
    if let Some(n) = e.faults {
        out.push(Check {
            metric: "faults".into(),
            bound: format!("= {n}"),
            measured: r.faults.len().to_string(),
            pass: r.faults.len() == n,
        });
    }
    out.push(Check {
        metric: "samples lost".into(),
        bound: "= 0".into(),
        measured: r.samples_lost.to_string(),
        pass: r.samples_lost == 0,
    });
    out
}

/// Adds the cross-scenario checks (`better_than`) once all have run.
pub fn cross_check(scenarios: &[Scenario], outcomes: &mut [Outcome]) {
    let metrics: Vec<(String, f64, f64)> = outcomes
        .iter()
        .map(|o| {
            (
                o.scenario.clone(),
                o.report.table2.max_abs_e_nm,
                o.report.table2.sse_nm2,
            )
        })
        .collect();
    for o in outcomes.iter_mut() {
        let Some(s) = scenarios.iter().find(|s| s.name == o.scenario) else {
            continue;
        };
        let (other, with_max_e) = match (&s.expect.better_than, &s.expect.sse_below) {
            (Some(o), _) => (o, true),
            (None, Some(o)) => (o, false),
            (None, None) => continue,
        };
        let (me_e, me_sse) = (o.report.table2.max_abs_e_nm, o.report.table2.sse_nm2);
        match metrics.iter().find(|(n, ..)| n == other) {
            Some((_, e, sse)) => {
                if with_max_e {
                    o.checks.push(Check {
                        metric: format!("max |e| below {other}'s"),
                        bound: format!("< {e:.6}"),
                        measured: format!("{me_e:.6}"),
                        pass: me_e < *e,
                    });
                }
                o.checks.push(Check {
                    metric: format!("SSE below {other}'s"),
                    bound: format!("< {sse:.6}"),
                    measured: format!("{me_sse:.6}"),
                    pass: me_sse < *sse,
                });
            }
            None => o.checks.push(Check {
                metric: format!("better than {other}"),
                bound: "that scenario in the same run".into(),
                measured: "not run".into(),
                pass: false,
            }),
        }
    }
}

/// The checks of all outcomes as a Markdown table.
pub fn table(outcomes: &[Outcome]) -> String {
    let mut s =
        String::from("| scenario | metric | bound | measured | result |\n|---|---|---|---|---|\n");
    for o in outcomes {
        for c in &o.checks {
            s += &format!(
                "| {} | {} | {} | {} | {} |\n",
                o.scenario,
                c.metric,
                c.bound,
                c.measured,
                if c.pass { "pass" } else { "FAIL" }
            );
        }
    }
    s
}

/// The paper's Table 2 layout for the outcomes: one row per scenario.
pub fn table2(outcomes: &[Outcome]) -> String {
    let mut s = String::from(
        "| scenario | max abs e (Nm) | SSE ((Nm)^2) | max abs omega_d (rad/s) | SNR of omega_d (dB) | omega_d change per cycle, RMS (rad/s) |\n|---|---|---|---|---|---|\n",
    );
    for o in outcomes {
        let t = &o.report.table2;
        s += &format!(
            "| {} | {:.5} | {:.5} | {:.2} | {:.1} | {:.3} |\n",
            o.scenario,
            t.max_abs_e_nm,
            t.sse_nm2,
            t.max_abs_omega_d_rad_s,
            t.snr_omega_d_db,
            t.du_rms_rad_s
        );
    }
    s
}
