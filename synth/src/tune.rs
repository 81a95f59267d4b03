//! Structured multi-band H-infinity synthesis with guaranteed passivity (paper Sec. 3.3).
//!
//! [`tune`] minimizes the weighted error peak `max |W_e T_{phi_h e}|` over `[0, w_e]`
//! for a fixed controller structure, subject to the hard requirements as constraints:
//! passivity over the whole axis, the control, disturbance and noise bounds, stability,
//! and, unless purely continuous, stability and a bounded passivity deficit of the loop
//! as it runs (ZOH plant, Tustin controller, one-sample delay). Each of several seeded
//! starts is optimized by the SQP of [`sqp`] on the frequency samples of [`problem`]:
//! all for a few iterations, then the better half on (successive halving), then the
//! best two to convergence. The starts run in parallel, and the best is kept by a rule
//! that does not depend on which finished first, so a seed always gives the same
//! controller.
//!
//! `SEA_TUNE_DEBUG=1` in the environment prints each run's result on stderr, after
//! each of its rounds.

pub mod problem;
pub mod qp;
pub mod sqp;
pub mod structure;

use std::collections::BTreeMap;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crate::analysis::{
    Analysis, AnalysisError, AnalysisOptions, SAMPLED_GRID_POINTS, analyze, spec_peak,
};
use crate::controller::{Controller, Design};
use crate::plant::SeaPlant;
use crate::requirements::{Requirements, SpecKind};
use crate::rng::SplitMix64;
use crate::robust::{PlantVariant, check_family};
use crate::sampled::{SampledReport, analyze_sampled};
use problem::Problem;
use sqp::{SqpOptions, SqpRun};
use structure::Structure;

/// Options of [`tune`].
#[derive(Debug, Clone, PartialEq)]
pub struct TuneOptions {
    /// The controller structure.
    pub structure: Structure,
    /// Desired stiffness `Zd / Ks`.
    pub zd_ratio: f64,
    /// The (soft) bound on the weighted error; `None` minimizes it and reports it.
    pub gamma_e: Option<f64>,
    /// Loop rate of the sampled-data constraints and of the `[discrete]` table, Hz.
    pub rate_hz: f64,
    /// Design in continuous time only (the paper's design); the sampled loop is still
    /// reported, not constrained.
    pub continuous: bool,
    /// Number of random starts. 5: with the `pidf` warm start, six runs fill three
    /// rounds of two cores. Against 8, the weighted errors over seeds 1-4 (rig profile)
    /// were within 6 % at 0 to 0.9 Ks (geometric means) for a quarter fewer iterations.
    pub starts: usize,
    /// Seed of the starts.
    pub seed: u64,
    /// Worker threads (0: one per available core).
    pub threads: usize,
    /// Parameter vectors to start from besides the random ones (a warm start, e.g. the
    /// neighbouring stiffness of a sweep).
    pub warm_starts: Vec<Vec<f64>>,
    /// For `order:N`, first tune a filtered PID and start from it too (continuation in
    /// the structure: the richer structure then starts from a good basin).
    pub pidf_warm_start: bool,
    /// Restarts from perturbations of the best start (basin hopping).
    pub hops: usize,
    /// Iterations of each screened start and hop before the best are polished: most
    /// starts end far from the best one's basin, and a short run tells them apart. Not
    /// shorter than 150: at 60 the rig profile's errors were as good (within the spread
    /// between seeds) for 35 % fewer iterations, but the paper profile's 0.6 Ks error
    /// was 5x worse (0.0032 against 0.00060): its starts are still far apart at 60.
    pub screen_iter: usize,
    /// Iterations every start and hop makes before only the better half of them (by
    /// the SQP's merit) goes on to `screen_iter`: successive halving. At 50 the
    /// eventual best two of a 0.6 Ks round were both among the better half.
    pub first_rung_iter: usize,
    /// How many of the best screened results then go on, up to `sqp.max_iter`
    /// iterations in all.
    pub polish: usize,
    /// Local optimizer options.
    pub sqp: SqpOptions,
}

impl Default for TuneOptions {
    fn default() -> Self {
        Self {
            structure: Structure::Order(3),
            zd_ratio: 0.6,
            gamma_e: None,
            rate_hz: 1000.0,
            continuous: false,
            starts: 5,
            seed: 1,
            threads: 0,
            warm_starts: Vec::new(),
            pidf_warm_start: true,
            hops: 4,
            screen_iter: 150,
            first_rung_iter: 50,
            polish: 2,
            sqp: SqpOptions::default(),
        }
    }
}

/// Errors of the synthesis.
#[derive(Debug, thiserror::Error)]
pub enum TuneError {
    /// No start gave a stable loop to begin from.
    #[error("no stabilizing start found for {0}: the plant may be unstable; give a warm start")]
    NoStart(Structure),
    /// The result could not be analysed.
    #[error(transparent)]
    Analysis(#[from] AnalysisError),
    /// An option is out of range.
    #[error("{0}")]
    BadOption(String),
}

/// Progress of a running synthesis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Starts finished.
    pub done: usize,
    /// Starts in all.
    pub total: usize,
    /// Best weighted error peak among feasible results so far.
    pub best_gamma_e: Option<f64>,
    /// Best worst-case hard-requirement ratio so far (`<= 1` feasible).
    pub best_worst_ratio: f64,
    /// Time since the start.
    pub elapsed: Duration,
}

/// The outcome of [`tune`].
#[derive(Debug, Clone)]
pub struct TuneResult {
    /// The controller, with `[design]` and `[discrete]` tables.
    pub controller: Controller,
    /// Its analysis (with the sampled loop at the design rate).
    pub analysis: Analysis,
    /// Every hard requirement met (by the analysis, not the optimizer's own numbers).
    pub feasible: bool,
    /// The requirements that failed, with their peaks and bounds.
    pub failures: Vec<String>,
    /// The optimizer's parameters of the result.
    pub theta: Vec<f64>,
    /// The weighted error peak reached, `max |W_e T_{phi_h e}|` on `[0, w_e]`.
    pub gamma_e: f64,
    /// Which run gave it (warm starts first, then random starts, then hops).
    pub best_start: usize,
    /// Local optimizations run.
    pub runs: usize,
    /// Wall time.
    pub elapsed: Duration,
}

struct StartResult {
    index: usize,
    theta: Vec<f64>,
    objective: f64,
    violation: f64,
    iterations: usize,
    /// The run, to resume (`None` where the start gave no stable loop).
    run: Option<SqpRun>,
}

impl StartResult {
    fn of(index: usize, pr: &Problem, run: Option<SqpRun>) -> Self {
        match run {
            Some(run) => Self {
                index,
                theta: run.theta().to_vec(),
                objective: run.eval().objective * pr.objective_scale,
                violation: run.eval().violation,
                iterations: run.iterations(),
                run: Some(run),
            },
            None => Self {
                index,
                theta: Vec::new(),
                objective: f64::INFINITY,
                violation: f64::INFINITY,
                iterations: 0,
                run: None,
            },
        }
    }
}

/// The start of index `i` (warm starts first, then seeded random ones): denominators
/// with real poles log-uniform over a decade either side of 1000 rad/s, numerators
/// drawn with the sign of `G1(0)` so that the error feedback starts out negative, the
/// whole shrunk toward `K = 0` (stabilizing for the open-loop stable plant) until the
/// loop is stable.
fn start_point(pr: &Problem, st: Structure, seed: u64, i: usize, sign: f64) -> Option<Vec<f64>> {
    let mut r = SplitMix64::new(seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let poles: Vec<f64> = (0..st.start_poles())
        .map(|_| (r.next_f64() * 4.0 - 2.0).exp())
        .collect();
    let draws: Vec<f64> = (0..st.dim()).map(|_| sign * r.next_f64()).collect();
    let mut gain = 1.0;
    for _ in 0..40 {
        let th = st.start(&poles, &draws, gain);
        if pr.is_stable(&th) {
            return Some(th);
        }
        gain *= 0.3;
    }
    None
}

/// Synthesizes a controller for `opts.zd_ratio` on `plant` against `req`, reporting
/// each finished start to `progress`.
pub fn tune(
    plant: &SeaPlant,
    req: &Requirements,
    opts: &TuneOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<TuneResult, TuneError> {
    crate::controller::check_rate(opts.rate_hz)
        .map_err(|e| TuneError::BadOption(format!("rate: {e}")))?;
    if opts.starts == 0 && opts.warm_starts.is_empty() {
        return Err(TuneError::BadOption("give at least one start".into()));
    }
    let t0 = Instant::now();
    let st = opts.structure;
    let mut warm_starts = opts.warm_starts.clone();
    if opts.pidf_warm_start && matches!(st, Structure::Order(n) if n >= 2) {
        let pidf = TuneOptions {
            structure: Structure::Pidf,
            starts: opts.starts.clamp(4, 8),
            warm_starts: Vec::new(),
            pidf_warm_start: false,
            hops: 2,
            ..opts.clone()
        };
        if let Ok(r) = tune(plant, req, &pidf, &|_| {})
            && r.feasible
            && let Some(th) = st.theta_of(&r.controller)
        {
            warm_starts.push(th);
        }
    }
    let opts = &TuneOptions {
        warm_starts,
        ..opts.clone()
    };
    let rate = (!opts.continuous).then_some(opts.rate_hz);
    let mut variants = req
        .family
        .as_ref()
        .map(|f| f.vertices())
        .unwrap_or_default();
    let pr = Problem::new(st, plant, opts.zd_ratio, req, rate, &variants);
    let sign = plant.g1.dc_sign();
    let n_first = opts.warm_starts.len() + opts.starts;
    let screen_iter = opts.screen_iter.min(opts.sqp.max_iter);
    let rung = opts.first_rung_iter.min(screen_iter);
    // The runs that go on past the first rung (see [`Screen`]).
    let halved = |n: usize, warm: usize| {
        if rung < screen_iter {
            survivors(n, warm)
        } else {
            0
        }
    };
    let n_warm = opts.warm_starts.len();
    let total = n_first + halved(n_first, n_warm) + opts.hops + halved(opts.hops, 0) + opts.polish;
    let threads = worker_threads(opts.threads);
    let mut results: Vec<StartResult> = Vec::with_capacity(n_first + opts.hops);
    // Runs finished, the best feasible error and the best worst ratio so far.
    let so_far = std::sync::Mutex::new((0, None::<f64>, f64::INFINITY));
    let report = |r: &StartResult| {
        let Ok(mut so_far) = so_far.lock() else {
            return;
        };
        let (done, best_gamma_e, best_worst_ratio) = &mut *so_far;
        *done += 1;
        if r.violation <= sqp::VIOLATION_TOL {
            *best_gamma_e = Some(best_gamma_e.map_or(r.objective, |b: f64| b.min(r.objective)));
        }
        *best_worst_ratio = best_worst_ratio.min(1.0 + r.violation);
        progress(Progress {
            done: *done,
            total,
            best_gamma_e: *best_gamma_e,
            best_worst_ratio: *best_worst_ratio,
            elapsed: t0.elapsed(),
        });
    };
    // Round 1: the warm starts and the seeded random starts.
    let first = |i: usize| {
        if i < opts.warm_starts.len() {
            Some(opts.warm_starts[i].clone()).filter(|t| t.len() == st.dim() && pr.is_stable(t))
        } else {
            start_point(&pr, st, opts.seed, i - opts.warm_starts.len(), sign)
        }
    };
    let screen = Screen {
        pr: &pr,
        sqp: &opts.sqp,
        threads,
        rung,
        screen_iter,
        warm: n_warm,
        report: &report,
    };
    screen.run(0..n_first, &first, &mut results);
    // Round 2: basin hopping, restarts from random perturbations of the best so far
    // (multiplicative, 30%), which finds better local minima near a good one.
    if opts.hops > 0
        && let Some(best) = best_of(&results).map(|b| b.theta.clone())
    {
        let hop = |i: usize| perturb(&pr, &best, opts.seed, i);
        screen.run(n_first..n_first + opts.hops, &hop, &mut results);
    }
    // Round 3: the best screened results run on, to convergence or `max_iter` in all.
    results.sort_by(better);
    let polish: Vec<StartResult> = results
        .drain(..opts.polish.min(results.len()))
        .filter(|r| r.run.is_some())
        .collect();
    // Resumed, not restarted: the run keeps its curvature model and trust region (a
    // fresh restart from the same points reached the same errors at 0 to 0.9 Ks).
    let more = opts.sqp.max_iter.saturating_sub(screen_iter);
    resume(&pr, polish, threads, &opts.sqp, more, &mut results, &report);
    let best = best_of(&results).ok_or(TuneError::NoStart(st))?;
    let (mut theta, mut index) = (best.theta.clone(), best.index);
    // Round 4: the analysis' own checks of the sampled loops. A plant of the family's
    // dense set that fails joins the constrained ones; a deficit peak that a
    // constrained loop's grid missed (narrower than its spacing: a warm-started sweep
    // point at 0.85 Ks passed the grid with a peak of 1.084 N s/m at 223 Hz) gets
    // samples of its own. The best result is then polished again on the larger problem.
    if let Some(rate) = rate {
        let dense = req.family.as_ref().map(|f| f.dense());
        let mut pins: Vec<(PlantVariant, f64)> = Vec::new();
        for round in 0..MAX_CHECK_ROUNDS {
            let k = st
                .controller(&theta, "candidate", opts.zd_ratio)
                .discrete_at(rate);
            let nominal = analyze_sampled(
                plant,
                &k,
                opts.zd_ratio,
                req.min_env_damping,
                SAMPLED_GRID_POINTS,
            )
            .map_err(AnalysisError::from)?;
            let family = dense
                .as_ref()
                .map(|d| {
                    check_family(
                        plant,
                        &k,
                        opts.zd_ratio,
                        d,
                        req.min_env_damping,
                        analysis_options(opts).family_grid_points,
                    )
                })
                .transpose()
                .map_err(AnalysisError::from)?;
            let w = |r: &SampledReport| 2.0 * std::f64::consts::PI * r.b_def_hz;
            if !nominal.ok {
                if !nominal.stable {
                    break;
                }
                pins.push((PlantVariant::NOMINAL, w(&nominal)));
            } else if let Some(f) = family.filter(|f| !f.ok) {
                if !variants.contains(&f.worst) {
                    variants.push(f.worst);
                } else if f.worst_report.stable {
                    pins.push((f.worst, w(&f.worst_report)));
                } else {
                    break;
                }
            } else {
                break;
            }
            let mut pr = Problem::new(st, plant, opts.zd_ratio, req, Some(rate), &variants);
            pr.pin_sampled_frequencies(&pins);
            let run = Some(theta.clone())
                .filter(|t| pr.is_stable(t))
                .and_then(|t| SqpRun::start(&pr, t, &opts.sqp).ok())
                .map(|mut run| {
                    run.advance(&pr, &opts.sqp, opts.sqp.max_iter);
                    run
                });
            let m = StartResult::of(results.len() + round, &pr, run);
            if m.run.is_none() || m.violation > sqp::VIOLATION_TOL {
                break;
            }
            theta = m.theta.clone();
            index = m.index;
            results.push(m);
        }
    }
    let mut r = finish(plant, req, opts, theta, index, t0)?;
    r.runs = results.len();
    Ok(r)
}

/// The worker threads of a [`TuneOptions::threads`] value: `0` is one per available
/// core.
pub fn worker_threads(requested: usize) -> usize {
    match requested {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
}

/// Rounds of the sampled loops' check and re-polish after the starts.
const MAX_CHECK_ROUNDS: usize = 3;

/// The best result: feasible with the least objective, else the least violation; ties
/// go to the lower index, so the choice does not depend on which thread finished first.
fn best_of(results: &[StartResult]) -> Option<&StartResult> {
    results
        .iter()
        .filter(|r| !r.theta.is_empty())
        .min_by(|a, b| better(a, b))
}

/// The order of [`best_of`]: feasible before infeasible, then by objective (feasible)
/// or violation (infeasible), then by index.
fn better(a: &StartResult, b: &StartResult) -> std::cmp::Ordering {
    let fa = a.violation <= sqp::VIOLATION_TOL;
    let fb = b.violation <= sqp::VIOLATION_TOL;
    fb.cmp(&fa)
        .then(if fa {
            a.objective.total_cmp(&b.objective)
        } else {
            a.violation.total_cmp(&b.violation)
        })
        .then(a.index.cmp(&b.index))
}

/// A stable random perturbation of `theta` (hop `i`): each parameter scaled by
/// `1 + 0.3 u`, `u` uniform in [-1, 1], halving the spread until the loop is stable.
fn perturb(pr: &Problem, theta: &[f64], seed: u64, i: usize) -> Option<Vec<f64>> {
    let mut r = SplitMix64::new(
        seed.wrapping_add(0xA076_1D64_78BD_642F) ^ (i as u64).wrapping_mul(0xE703_7ED1_A0B4_28DB),
    );
    let u: Vec<f64> = theta.iter().map(|_| 2.0 * r.next_f64() - 1.0).collect();
    let mut spread = 0.3;
    for _ in 0..8 {
        let t: Vec<f64> = theta
            .iter()
            .zip(&u)
            .map(|(t, u)| t * (1.0 + spread * u))
            .collect();
        if pr.is_stable(&t) {
            return Some(t);
        }
        spread *= 0.5;
    }
    None
}

/// The screening of a set of starts by successive halving: every start makes
/// `rung` iterations, then the warm starts and the better half (by merit) go on to
/// `screen_iter`.
struct Screen<'a> {
    pr: &'a Problem,
    sqp: &'a SqpOptions,
    threads: usize,
    rung: usize,
    screen_iter: usize,
    /// Runs of index below this are warm starts.
    warm: usize,
    report: &'a (dyn Fn(&StartResult) + Sync),
}

impl Screen<'_> {
    /// Screens the starts `jobs` (made by `make`), appending their results.
    fn run(
        &self,
        jobs: std::ops::Range<usize>,
        make: &(dyn Fn(usize) -> Option<Vec<f64>> + Sync),
        results: &mut Vec<StartResult>,
    ) {
        let mut round = Vec::with_capacity(jobs.len());
        let n = jobs.len();
        let start = |i: usize| {
            let run = make(i).and_then(|t| SqpRun::start(self.pr, t, self.sqp).ok());
            let run = run.map(|mut run| {
                run.advance(self.pr, self.sqp, self.rung);
                run
            });
            StartResult::of(i, self.pr, run)
        };
        on_workers(
            jobs.collect(),
            self.threads,
            &start,
            &mut round,
            self.report,
        );
        if self.rung < self.screen_iter {
            // Ranked on the SQP's own merit with its initial penalty: after a few dozen
            // iterations most starts still violate some bound by 1e-4..1e-3, and
            // feasibility first (as for the final choice) would keep a start that is
            // feasible but far from the best basin over one that nearly is in it.
            let merit = |r: &StartResult| {
                r.objective / self.pr.objective_scale + self.sqp.penalty * r.violation.max(0.0)
            };
            // Warm starts (a previous result, the neighbour of a sweep) always go on:
            // they are the continuation the caller asked for.
            let warm = |r: &StartResult| r.index < self.warm;
            round.sort_by(|a, b| {
                warm(b)
                    .cmp(&warm(a))
                    .then(merit(a).total_cmp(&merit(b)))
                    .then(a.index.cmp(&b.index))
            });
            let keep = survivors(n, round.iter().filter(|r| warm(r)).count());
            let on: Vec<StartResult> = round.drain(..keep).collect();
            resume(
                self.pr,
                on,
                self.threads,
                self.sqp,
                self.screen_iter - self.rung,
                &mut round,
                self.report,
            );
        }
        results.extend(round);
    }
}

/// How many of `n` screened runs, `warm` of them warm starts, go on past the first
/// rung: the warm starts and the better half.
fn survivors(n: usize, warm: usize) -> usize {
    n.div_ceil(2).max(warm)
}

/// Resumes `runs` on `threads` workers for up to `more` iterations each, appending the
/// results.
fn resume(
    pr: &Problem,
    runs: Vec<StartResult>,
    threads: usize,
    sqp: &SqpOptions,
    more: usize,
    results: &mut Vec<StartResult>,
    report: &(dyn Fn(&StartResult) + Sync),
) {
    let go_on = |r: StartResult| {
        let run = r.run.map(|mut run| {
            run.advance(pr, sqp, more);
            run
        });
        StartResult::of(r.index, pr, run)
    };
    on_workers(runs, threads, &go_on, results, report);
}

/// Runs `work` on each of `items` on `threads` workers, appending the results in
/// completion order and reporting each.
fn on_workers<T: Send>(
    items: Vec<T>,
    threads: usize,
    work: &(dyn Fn(T) -> StartResult + Sync),
    results: &mut Vec<StartResult>,
    report: &(dyn Fn(&StartResult) + Sync),
) {
    let workers = threads.min(items.len()).max(1);
    let queue = std::sync::Mutex::new(items.into_iter());
    let (tx, rx) = mpsc::channel::<StartResult>();
    std::thread::scope(|scope| {
        for _ in 0..workers {
            let tx = tx.clone();
            let queue = &queue;
            scope.spawn(move || {
                loop {
                    // The lock is held only to take the next item.
                    let next = queue.lock().map(|mut q| q.next()).unwrap_or(None);
                    let Some(item) = next else { break };
                    if tx.send(work(item)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for r in rx {
            if std::env::var_os("SEA_TUNE_DEBUG").is_some() {
                eprintln!(
                    "start {}: objective {:.6} violation {:.3e} iterations {}",
                    r.index, r.objective, r.violation, r.iterations
                );
            }
            report(&r);
            results.push(r);
        }
    });
}

/// The hard requirements the analysis finds failed, each with its figure and bound:
/// the gains and passivity, the closed loop's stability, the sampled loop (unless the
/// design is `continuous`), and, where the requirements bound them, the command noise
/// and every plant of the family. The last two were once left out here, and a 0.9 Ks
/// result whose family corner had `b_def` 1.013 N s/m was written as feasible.
fn hard_failures(analysis: &Analysis, continuous: bool) -> Vec<String> {
    let mut failures = Vec::new();
    for s in &analysis.specs {
        if s.name != SpecKind::E && !s.ok {
            failures.push(format!(
                "{} peak {:.6} > bound {}",
                s.name.name(),
                s.peak,
                s.bound.unwrap_or(f64::NAN)
            ));
        }
    }
    if !analysis.stable {
        failures.push("closed loop unstable".into());
    }
    if !analysis.dc_stiffness_ok
        && let Some(tol) = analysis.requirements.dc_stiffness_tol
    {
        failures.push(format!(
            "DC stiffness Z(0)/Ks = {:.4}, more than {tol:.4} from Zd/Ks = {}",
            analysis.dc_stiffness_ratio.unwrap_or(f64::NAN),
            analysis.zd_ratio
        ));
    }
    if let Some(sm) = &analysis.sampled
        && !continuous
        && !sm.ok
    {
        failures.push(format!(
            "sampled loop at {} Hz: {}b_def {:.3} N s/m > {} N s/m",
            sm.rate_hz,
            if sm.stable { "" } else { "unstable; " },
            sm.b_def_n_s_per_m,
            sm.min_env_damping
        ));
    }
    if let Some(c) = &analysis.command_noise
        && let Some(bound) = c.max_du_rms_rad_s
        && !c.ok
    {
        let du = c.noise.as_ref().map_or(f64::NAN, |n| n.du_rms_rad_s);
        failures.push(format!(
            "command noise: omega_d changes {du:.3} rad/s RMS per cycle > {bound:.3} rad/s"
        ));
    }
    if let Some(f) = &analysis.family
        && analysis.requirements.family.is_some()
        && !f.ok
    {
        failures.push(format!(
            "plant family: {} of {} plants fail, worst {} with b_def {:.3} N s/m{}",
            f.failing,
            f.plants,
            f.worst,
            f.worst_report.b_def_n_s_per_m,
            if f.worst_report.stable {
                ""
            } else {
                ", unstable"
            }
        ));
    }
    failures
}

/// Builds the controller file of a result and checks it independently of the optimizer.
/// The options of the result's analysis, which the last round's checks use too.
fn analysis_options(opts: &TuneOptions) -> AnalysisOptions {
    AnalysisOptions {
        rate_hz: Some(opts.rate_hz),
        ..AnalysisOptions::default()
    }
}

fn finish(
    plant: &SeaPlant,
    req: &Requirements,
    opts: &TuneOptions,
    theta: Vec<f64>,
    best_start: usize,
    t0: Instant,
) -> Result<TuneResult, TuneError> {
    let st = opts.structure;
    let name = format!("tuned {st}, Zd = {} Ks", opts.zd_ratio);
    let mut k = st.controller(&theta, &name, opts.zd_ratio);
    k.discrete = Some(k.discrete_at(opts.rate_hz));
    // The error bound the result is checked against: the one asked for, or the one
    // reached (rounded up in the fourth digit, so the written file re-analyses as met).
    let mut used = req.clone();
    let aopts = analysis_options(opts);
    let reached =
        spec_peak(plant, &k, opts.zd_ratio, &used, SpecKind::E, &aopts)?.unwrap_or(f64::NAN);
    used.gamma_1 = match opts.gamma_e {
        Some(g) => g,
        None => round_up(reached),
    };
    let analysis = analyze(plant, &k, opts.zd_ratio, &used, &aopts)?;
    let mut failures = hard_failures(&analysis, opts.continuous);
    // An error bound asked for is a requirement of the request: not reaching it is a
    // refusal too (the bound stays soft in the optimization, which minimizes it).
    if let Some(g) = opts.gamma_e
        && reached > g
    {
        failures.insert(0, format!("e peak {reached:.6} > requested --gamma-e {g}"));
    }
    let feasible = failures.is_empty();
    let mut peaks: BTreeMap<String, f64> = analysis
        .specs
        .iter()
        .filter(|s| s.peak.is_finite())
        .map(|s| (s.name.name().to_string(), s.peak))
        .collect();
    peaks.insert("error_unweighted".into(), analysis.error_peak_unweighted);
    if let Some(sm) = &analysis.sampled {
        peaks.insert("b_def_n_s_per_m".into(), sm.b_def_n_s_per_m);
    }
    k.design = Some(Design {
        structure: st.to_string(),
        seed: opts.seed,
        starts: opts.starts as u32,
        feasible,
        continuous: opts.continuous,
        rate_hz: opts.rate_hz,
        requirements: used,
        peaks,
    });
    Ok(TuneResult {
        controller: k,
        analysis,
        feasible,
        failures,
        theta,
        gamma_e: reached,
        best_start,
        runs: 0,
        elapsed: t0.elapsed(),
    })
}

/// Rounds up to four significant digits.
fn round_up(v: f64) -> f64 {
    if !(v.is_finite() && v > 0.0) {
        return v;
    }
    let e = v.log10().floor() - 3.0;
    let scale = 10f64.powf(e);
    (v / scale).ceil() * scale
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;

    /// The paper's printed 0.6 Ks controller meets every gain bound and the sampled
    /// nominal loop's, but not the rig profile's plant family (58 of 98 plants fail),
    /// nor a command-noise bound tighter than its 0.0745 rad/s: both must be named.
    #[test]
    fn the_family_and_the_command_noise_are_hard_requirements() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../controllers/paper-hinf-0.6.toml"
        );
        let k = Controller::from_file(Path::new(path)).unwrap();
        let plant = SeaPlant::default();
        let mut req = Requirements::rig(0.6);
        req.gamma_1 = 1.0;
        let aopts = AnalysisOptions {
            rate_hz: Some(1000.0),
            ..AnalysisOptions::default()
        };
        let a = analyze(&plant, &k, 0.6, &req, &aopts).unwrap();
        let failures = hard_failures(&a, false);
        assert_eq!(failures.len(), 1, "{failures:?}");
        assert!(
            failures[0].starts_with("plant family: 58 of 98"),
            "{failures:?}"
        );
        req.command_noise.as_mut().unwrap().max_du_rms_rad_s = 0.05;
        let a = analyze(&plant, &k, 0.6, &req, &aopts).unwrap();
        let failures = hard_failures(&a, false);
        assert!(
            failures
                .iter()
                .any(|f| f.starts_with("command noise: omega_d changes 0.07")),
            "{failures:?}"
        );
        // Without a family in the requirements it is reported, not required.
        req.family = None;
        req.command_noise = None;
        let a = analyze(&plant, &k, 0.6, &req, &aopts).unwrap();
        assert_eq!(hard_failures(&a, false), Vec::<String>::new());
    }
}
