//! Structured multi-band H-infinity synthesis with guaranteed passivity (paper Sec. 3.3).
//!
//! [`tune`] minimizes the weighted error peak `max |W_e T_{phi_h e}|` over `[0, w_e]`
//! for a fixed controller structure, subject to the hard requirements as constraints:
//! passivity over the whole axis, the control, disturbance and noise bounds, stability,
//! and, unless purely continuous, stability and a bounded passivity deficit of the loop
//! as it runs (ZOH plant, Tustin controller, one-sample delay). Each of several seeded
//! starts is optimized by the SQP of [`sqp`] on the frequency samples of [`problem`];
//! the starts run in parallel, and the best is kept by a rule that does not depend on
//! which finished first, so a seed always gives the same controller.
//!
//! `SEA_TUNE_DEBUG=1` in the environment prints each start's result on stderr.

pub mod problem;
pub mod qp;
pub mod sqp;
pub mod structure;

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crate::analysis::{Analysis, AnalysisError, AnalysisOptions, analyze, spec_peak};
use crate::controller::{Controller, Design};
use crate::plant::SeaPlant;
use crate::requirements::{Requirements, SpecKind};
use crate::rng::SplitMix64;
use crate::robust::check_family;
use problem::Problem;
use sqp::{SqpOptions, minimize};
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
    /// Number of random starts.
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
    /// Iterations of each start and hop before the best are polished: most starts end
    /// far from the best one's basin, and a short run tells them apart. Not shorter
    /// than 150: at 60 the rig profile's errors were as good (within the spread between
    /// seeds) for 35 % fewer iterations, but the paper profile's 0.6 Ks error was 5x
    /// worse (0.0032 against 0.00060): its starts are still far apart at 60.
    pub screen_iter: usize,
    /// How many of the best screened results then run up to `sqp.max_iter` more
    /// iterations.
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
            starts: 8,
            seed: 1,
            threads: 0,
            warm_starts: Vec::new(),
            pidf_warm_start: true,
            hops: 4,
            screen_iter: 150,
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
    let total = n_first + opts.hops + opts.polish;
    let screen = SqpOptions {
        max_iter: opts.screen_iter.min(opts.sqp.max_iter),
        ..opts.sqp.clone()
    };
    let threads = worker_threads(opts.threads);
    let mut results: Vec<StartResult> = Vec::with_capacity(total);
    let report = |results: &[StartResult]| {
        let feasible = results.iter().filter(|r| r.violation <= sqp::VIOLATION_TOL);
        let best_gamma_e = feasible.map(|r| r.objective).reduce(f64::min);
        let best_worst_ratio = results
            .iter()
            .map(|r| 1.0 + r.violation)
            .fold(f64::INFINITY, f64::min);
        progress(Progress {
            done: results.len(),
            total,
            best_gamma_e,
            best_worst_ratio,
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
    run_parallel(
        &pr,
        0..n_first,
        threads,
        &first,
        &screen,
        &mut results,
        &report,
    );
    // Round 2: basin hopping, restarts from random perturbations of the best so far
    // (multiplicative, 30%), which finds better local minima near a good one.
    if opts.hops > 0
        && let Some(best) = best_of(&results).map(|b| b.theta.clone())
    {
        let hop = |i: usize| perturb(&pr, &best, opts.seed, i);
        run_parallel(
            &pr,
            n_first..n_first + opts.hops,
            threads,
            &hop,
            &screen,
            &mut results,
            &report,
        );
    }
    // Round 3: the best screened results run on, to convergence or `max_iter` more.
    let mut ranked: Vec<&StartResult> = results.iter().filter(|r| !r.theta.is_empty()).collect();
    ranked.sort_by(|a, b| better(a, b));
    let polish: Vec<Vec<f64>> = ranked
        .iter()
        .take(opts.polish)
        .map(|r| r.theta.clone())
        .collect();
    let first_polish = n_first + opts.hops;
    let again = |i: usize| polish.get(i - first_polish).cloned();
    run_parallel(
        &pr,
        first_polish..first_polish + polish.len(),
        threads,
        &again,
        &opts.sqp,
        &mut results,
        &report,
    );
    let best = best_of(&results).ok_or(TuneError::NoStart(st))?;
    let (mut theta, mut index) = (best.theta.clone(), best.index);
    // Round 4: the family's dense check. A plant between the constrained vertices that
    // fails joins them, and the best result is polished again on the larger set.
    if let (Some(rate), Some(family)) = (rate, req.family.as_ref()) {
        let dense = family.dense();
        for round in 0..MAX_FAMILY_ROUNDS {
            let k = st.controller(&theta, "candidate", opts.zd_ratio);
            let check = check_family(
                plant,
                &k.discrete_at(rate),
                opts.zd_ratio,
                &dense,
                req.min_env_damping,
                1000,
            )
            .map_err(AnalysisError::from)?;
            if check.ok || variants.contains(&check.worst) {
                break;
            }
            variants.push(check.worst);
            let pr = Problem::new(st, plant, opts.zd_ratio, req, Some(rate), &variants);
            let at = results.len() + round;
            let from = theta.clone();
            let mut more = Vec::new();
            run_parallel(
                &pr,
                at..at + 1,
                1,
                &|_| Some(from.clone()).filter(|t| pr.is_stable(t)),
                &opts.sqp,
                &mut more,
                &|_| {},
            );
            match more.first() {
                Some(m) if !m.theta.is_empty() && m.violation <= sqp::VIOLATION_TOL => {
                    theta = m.theta.clone();
                    index = m.index;
                }
                _ => break,
            }
            results.extend(more);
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

/// Rounds of the family's dense check and re-polish after the starts.
const MAX_FAMILY_ROUNDS: usize = 3;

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

/// Optimizes the starts `jobs` (made by `make`) on `threads` workers, appending the
/// results in completion order and calling `report` after each.
fn run_parallel(
    pr: &Problem,
    jobs: std::ops::Range<usize>,
    threads: usize,
    make: &(dyn Fn(usize) -> Option<Vec<f64>> + Sync),
    sqp: &SqpOptions,
    results: &mut Vec<StartResult>,
    report: &dyn Fn(&[StartResult]),
) {
    let next = AtomicUsize::new(jobs.start);
    let (tx, rx) = mpsc::channel::<StartResult>();
    std::thread::scope(|scope| {
        for _ in 0..threads.min(jobs.len()).max(1) {
            let tx = tx.clone();
            let next = &next;
            let end = jobs.end;
            scope.spawn(move || {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= end {
                        break;
                    }
                    let r = match make(i).and_then(|t| minimize(pr, t, sqp).ok()) {
                        Some(r) => StartResult {
                            index: i,
                            objective: r.eval.objective * pr.objective_scale,
                            violation: r.eval.violation,
                            iterations: r.iterations,
                            theta: r.theta,
                        },
                        None => StartResult {
                            index: i,
                            theta: Vec::new(),
                            objective: f64::INFINITY,
                            violation: f64::INFINITY,
                            iterations: 0,
                        },
                    };
                    if tx.send(r).is_err() {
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
            results.push(r);
            report(results);
        }
    });
}

/// Builds the controller file of a result and checks it independently of the optimizer.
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
    let aopts = AnalysisOptions {
        rate_hz: Some(opts.rate_hz),
        ..AnalysisOptions::default()
    };
    let reached =
        spec_peak(plant, &k, opts.zd_ratio, &used, SpecKind::E, &aopts)?.unwrap_or(f64::NAN);
    used.gamma_1 = match opts.gamma_e {
        Some(g) => g,
        None => round_up(reached),
    };
    let analysis = analyze(plant, &k, opts.zd_ratio, &used, &aopts)?;
    let mut failures = Vec::new();
    // An error bound asked for is a requirement of the request: not reaching it is a
    // refusal too (the bound stays soft in the optimization, which minimizes it).
    if let Some(g) = opts.gamma_e
        && reached > g
    {
        failures.push(format!("e peak {reached:.6} > requested --gamma-e {g}"));
    }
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
    if let Some(sm) = &analysis.sampled
        && !opts.continuous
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
