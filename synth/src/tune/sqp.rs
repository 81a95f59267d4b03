//! A trust-region SQP for the epigraph form of the min-max synthesis problem.
//!
//! At each iterate the active and near-active frequency samples of every target give
//! a local model: minimize `t + d' B d / 2 + rho s` over the step `d` subject to
//! `f_j + g_j' d <= t` (objective samples), `c_k + h_k' d <= s` (constraints), `s >= 0`
//! and `|d_j| <= Delta max(1, |theta_j|)` (a trust region relative to each parameter).
//! This is the "smooth epigraph SQP over the active frequencies" of the non-smooth
//! H-infinity literature (Apkarian & Noll 2006; Curtis, Mitchell & Overton 2017): the
//! max of smooth functions is made smooth by the extra variable `t`. `B` is the
//! Lagrangian's Hessian at the samples the last step was active on, with the curvature
//! the peaks' own motion adds ([`Problem::lagrangian_hessian`]), made positive
//! definite. It replaced a damped-BFGS model, which learned the strong curvature of
//! the passivity boundary near a lightly damped mode too slowly.
//! Steps are accepted on the exact merit `F + rho max(0, C)` (the true peaks, not the
//! model's), by backtracking after one second-order correction; steps that destabilize
//! the loop are rejected, so every iterate has a stable loop. The small dense QP is
//! solved by the interior point of [`qp`], with Clarabel as its fallback.
//!
//! `SEA_SQP_DEBUG=1` in the environment traces every iteration and line-search trial
//! on stderr.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use nalgebra::{DMatrix, DVector};

use crate::tune::problem::{Evaluation, Problem, Sample, Target};
use crate::tune::qp;

/// Options of the local optimizer.
#[derive(Debug, Clone, PartialEq)]
pub struct SqpOptions {
    /// Most iterations. The synthesis' polish stops here: with the curvature model of
    /// [`CURVATURE_FLOOR`], 300 in all left the weighted errors within 4 % of those at
    /// 600 (rig profile, seeds 1-4) and took a quarter fewer iterations at 0.9 Ks.
    pub max_iter: usize,
    /// Stop when the model predicts less merit decrease than this.
    pub tol: f64,
    /// Initial and largest trust-region radius (infinity norm, scaled parameters).
    pub trust_init: f64,
    /// Largest trust-region radius.
    pub trust_max: f64,
    /// Initial penalty on constraint violation.
    pub penalty: f64,
}

impl Default for SqpOptions {
    fn default() -> Self {
        Self {
            max_iter: 300,
            tol: 1e-8,
            trust_init: 0.2,
            trust_max: 4.0,
            penalty: 100.0,
        }
    }
}

/// The local optimum found from one start.
#[derive(Debug, Clone)]
pub struct SqpResult {
    /// Parameters.
    pub theta: Vec<f64>,
    /// The problem at `theta`.
    pub eval: Evaluation,
    /// Iterations used.
    pub iterations: usize,
    /// Why the iteration stopped.
    pub stop: SqpStop,
}

/// Why [`minimize`] stopped. Every loop of it is bounded: at most
/// [`SqpOptions::max_iter`] iterations, each with at most 7 line-search trials and one
/// second-order correction, and at most three QPs, each at most 80 iterations of the
/// dense interior point ([`qp::QpOptions::max_iter`]) and 200 of its fallback
/// (Clarabel's `max_iter`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SqpStop {
    /// The model predicts no further decrease.
    Converged,
    /// [`SqpOptions::max_iter`] iterations were made (the screening rounds of the
    /// synthesis stop there on purpose): the best iterate so far.
    IterationLimit,
    /// The QP subproblem could not be solved, even with the curvature model reset and a
    /// smaller trust region.
    QpFailed,
    /// A sample of the local model (a peak or its gradient) is NaN or infinite.
    NonFiniteModel,
    /// No step was accepted until the trust region shrank below 1e-7.
    TrustRegionCollapsed,
    /// Feasible, and the objective fell by less than [`STALL_REL`] over the last
    /// [`STALL_WINDOW`] accepted steps: the iteration creeps (along a curved
    /// constraint, typically) and more of it buys too little.
    Stalled,
}

/// Accepted steps over which a feasible iteration must improve its objective by
/// [`STALL_REL`] to go on.
pub const STALL_WINDOW: usize = 30;

/// Relative objective decrease over [`STALL_WINDOW`] steps below which the iteration
/// stops as [`SqpStop::Stalled`]: polishing 0.6 Ks from 0.00228 to 0.00226 took 450
/// iterations, a quarter of a synthesis' time for 1 % of its error.
pub const STALL_REL: f64 = 5e-4;

/// Why [`minimize`] could not start.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum SqpError {
    /// A start parameter is NaN or infinite: refused before iterating.
    #[error("start parameter {index} is {value}: give finite start parameters")]
    NonFiniteStart {
        /// Its index.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// The loop at the start is unstable, or its peaks cannot be evaluated.
    #[error(
        "the loop at the start parameters is unstable or cannot be evaluated: start from a stabilizing controller"
    )]
    UnstableStart,
}

/// Constraint violation below which the merit does not count it: constraints are kept
/// to within this of their (tightened, [`crate::tune::problem::BOUND_MARGIN`]) bounds.
/// Without it the curvature of the peaks (the Maratos effect) makes every full step
/// trade a 1e-5 violation against real progress, and the steps shrink to nothing.
pub const VIOLATION_TOL: f64 = 5e-4;

/// Half-width in `ln w` over which the curvature of a moving peak is measured for the
/// model. The envelope `max_w f` of a flat peak bends sharply only within a tiny
/// neighbourhood: at a relative step of 1e-4 its curvature is already 5x below the
/// limit value (see the test `lagrangian_hessian_is_the_hessian_of_the_moving_peak`),
/// and the steps taken are 1e-3..1e-1. The limit value (a stencil of 1e-4) made the
/// model too stiff: from the same seeds, the weighted errors at 0, 0.3, 0.6 and 0.9 Ks
/// were 0.0167, 0.00161, 0.00109 and 0.00011, against 0.0109, 0.00141, 0.00048 and
/// 0.000048 with this stencil (about 10 % of the frequency).
const PEAK_CURVATURE_STENCIL: f64 = 0.1;

/// Floor of the curvature model's eigenvalues relative to its largest ([`positive_definite`]).
/// The largest is set by the stiffest controller coefficients (1e4 and more), and the
/// directions the iteration slides along a curved constraint boundary have a Lagrangian
/// curvature of 1e-3 or less, some of it negative. A floor of 1e-6 of the largest made
/// those directions 100x stiffer than they are: at 0.9 Ks the polish crept 450
/// iterations at a constant 0.004 of the trust region, each step's decrease exactly the
/// linear prediction (the model overestimated the curvature along it by 160x). At 1e-10,
/// under the rig profile over seeds 1-4, the weighted errors were 2-2.8x lower at
/// 0.9 Ks and 2-10 % lower at 0 to 0.6 Ks (geometric means), for as many iterations;
/// the trust region holds the steps the model no longer does.
const CURVATURE_FLOOR: f64 = 1e-10;

/// Worst constraint value above which an iteration starts (or stays) in the feasibility
/// phase.
const FEASIBILITY_PHASE_ABOVE: f64 = 0.05;

/// What the iteration minimizes: first the worst constraint (to reach the feasible set
/// from a random start, where the objective would only pull the other way), then the
/// objective subject to the constraints.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Feasibility,
    Optimality,
}

fn merit(e: &Evaluation, rho: f64, phase: Phase) -> f64 {
    match phase {
        Phase::Feasibility => e.violation,
        Phase::Optimality => e.objective + rho * (e.violation - VIOLATION_TOL).max(0.0),
    }
}

/// Whether a sample is a row of the epigraph `<= t` (else a constraint `<= s`), and
/// whether it takes part at all.
fn row_kind(target: Target, phase: Phase) -> Option<bool> {
    match (phase, target == Target::Objective) {
        (Phase::Feasibility, true) => None,
        (Phase::Feasibility, false) => Some(true),
        (Phase::Optimality, is_obj) => Some(is_obj),
    }
}

/// Dense to compressed-column, dropping exact zeros.
pub(crate) fn csc(m: &DMatrix<f64>, upper_only: bool) -> CscMatrix<f64> {
    let (rows, cols) = m.shape();
    let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
    for j in 0..cols {
        for i in 0..rows {
            if upper_only && i > j {
                break;
            }
            let v = m[(i, j)];
            if v != 0.0 {
                rowval.push(i);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}

struct Step {
    d: DVector<f64>,
    /// Model merit decrease.
    predicted: f64,
    /// Multipliers of the sample rows.
    duals: Vec<f64>,
    /// The elastic slack the model needed (0 when its constraints could all be met).
    slack: f64,
}

/// Solves the QP model at `samples`; `None` when it cannot (both solvers fail, see
/// [`solve_qp`], or the model has a NaN or infinite entry, which is not passed on).
fn qp_step(
    problem_targets: &[Target],
    samples: &[Sample],
    b: &DMatrix<f64>,
    radius: &[f64],
    rho: f64,
    merit0: f64,
    phase: Phase,
) -> Option<Step> {
    if !(finite_samples(samples)
        && b.iter().all(|v| v.is_finite())
        && radius.iter().all(|r| r.is_finite())
        && rho.is_finite())
    {
        return None;
    }
    let p = b.nrows();
    // Variables x = [d (p), t, s].
    let nx = p + 2;
    let (it, is) = (p, p + 1);
    let rows = samples.len() + 1 + 2 * p;
    let mut a = DMatrix::zeros(rows, nx);
    let mut rhs = vec![0.0; rows];
    for (r, s) in samples.iter().enumerate() {
        for (j, g) in s.grad.iter().enumerate() {
            a[(r, j)] = *g;
        }
        match row_kind(problem_targets[s.target], phase) {
            Some(true) => a[(r, it)] = -1.0,
            Some(false) => a[(r, is)] = -1.0,
            // Left out: a zero row with a loose right-hand side.
            None => {
                a.row_mut(r).fill(0.0);
                rhs[r] = 1.0;
                continue;
            }
        }
        rhs[r] = -s.value;
    }
    let r0 = samples.len();
    a[(r0, is)] = -1.0;
    for j in 0..p {
        a[(r0 + 1 + 2 * j, j)] = 1.0;
        rhs[r0 + 1 + 2 * j] = radius[j];
        a[(r0 + 2 + 2 * j, j)] = -1.0;
        rhs[r0 + 2 + 2 * j] = radius[j];
    }
    let mut pm = DMatrix::zeros(nx, nx);
    pm.view_mut((0, 0), (p, p)).copy_from(b);
    let mut q = DVector::zeros(nx);
    q[it] = 1.0;
    q[is] = rho;
    let (x, z) = solve_qp(&pm, &q, &a, &DVector::from_vec(rhs))?;
    let d = DVector::from_iterator(p, x.iter().take(p).copied());
    // Model merit at d (linear parts only): max_j (f_j + g_j d) + rho max(0, max_k (c_k + h_k d)).
    let (mut fm, mut cm) = (f64::NEG_INFINITY, 0.0f64);
    for s in samples {
        let v = s.value + s.grad.iter().zip(d.iter()).map(|(g, x)| g * x).sum::<f64>();
        match row_kind(problem_targets[s.target], phase) {
            Some(true) => fm = fm.max(v),
            Some(false) => cm = cm.max(v),
            None => {}
        }
    }
    let model = match phase {
        Phase::Feasibility => fm,
        Phase::Optimality => fm + rho * (cm - VIOLATION_TOL).max(0.0),
    };
    let predicted = merit0 - model;
    Some(Step {
        d,
        predicted,
        duals: z.iter().take(samples.len()).copied().collect(),
        slack: x[is],
    })
}

/// Solves the model's QP `min x' P x / 2 + q' x` s.t. `A x <= b`, returning the
/// minimizer and the rows' multipliers: by the dense interior point of [`qp`] from
/// `x = 0`, and where that does not converge by Clarabel (200 iterations), which
/// regularizes and refines its KKT system and so copes with a worse conditioned model.
fn solve_qp(
    pm: &DMatrix<f64>,
    q: &DVector<f64>,
    a: &DMatrix<f64>,
    b: &DVector<f64>,
) -> Option<(DVector<f64>, DVector<f64>)> {
    let x0 = DVector::zeros(q.len());
    if let Ok(sol) = qp::solve(pm, q, a, b, &x0, &qp::QpOptions::default()) {
        return Some((sol.x, sol.z));
    }
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(200)
        .build()
        .ok()?;
    let cones = [NonnegativeConeT(a.nrows())];
    let mut solver = DefaultSolver::new(
        &csc(pm, true),
        q.as_slice(),
        &csc(a, false),
        b.as_slice(),
        &cones,
        settings,
    )
    .ok()?;
    solver.solve();
    matches!(
        solver.solution.status,
        SolverStatus::Solved | SolverStatus::AlmostSolved
    )
    .then(|| {
        (
            DVector::from_column_slice(&solver.solution.x),
            DVector::from_column_slice(&solver.solution.z),
        )
    })
}

/// Per-parameter size of the trust region in units of `delta`: relative to the parameter
/// (coefficients of one controller span 1..1000 in the scaled units of
/// [`crate::tune::structure`], so an absolute box would let the large ones move by a
/// relative 1e-5 per step), and at least 1 so that a parameter can cross zero.
fn trust_scale(theta: &[f64]) -> Vec<f64> {
    theta.iter().map(|t| t.abs().max(1.0)).collect()
}

/// Largest step component relative to its trust-region size.
fn rel_amax(d: &DVector<f64>, scale: &[f64]) -> f64 {
    d.iter()
        .zip(scale)
        .map(|(d, s)| d.abs() / s)
        .fold(0.0, f64::max)
}

/// The curvature model to start from: the identity in the relative units of
/// [`trust_scale`].
fn initial_curvature(theta: &[f64]) -> DMatrix<f64> {
    DMatrix::from_diagonal(&DVector::from_iterator(
        theta.len(),
        trust_scale(theta).iter().map(|s| 1.0 / (s * s)),
    ))
}

/// `h` with its eigenvalues raised to a floor: [`CURVATURE_FLOOR`] of the largest, and at
/// least 1e-8 of the relative-unit identity of [`initial_curvature`], so that the QP is
/// convex and directions of no curvature are held by the trust region.
///
/// The decomposition is bounded ([`crate::lti::eigen::symmetric_eigen`]); where it fails
/// (a non-finite `h`, or no convergence) the model falls back to [`initial_curvature`].
fn positive_definite(h: DMatrix<f64>, theta: &[f64]) -> DMatrix<f64> {
    let Ok(eig) = crate::lti::eigen::symmetric_eigen(h) else {
        return initial_curvature(theta);
    };
    let top = eig.eigenvalues.amax();
    let floor = (CURVATURE_FLOOR * top).max(1e-12);
    let d = DMatrix::from_diagonal(&eig.eigenvalues.map(|l| l.max(floor)));
    let b = &eig.eigenvectors * d * eig.eigenvectors.transpose();
    let b = (&b + b.transpose()) * 0.5;
    b + initial_curvature(theta) * 1e-8
}

/// True when every sample's value and gradient are finite.
fn finite_samples(samples: &[Sample]) -> bool {
    samples
        .iter()
        .all(|s| s.value.is_finite() && s.grad.iter().all(|g| g.is_finite()))
}

/// Minimizes the problem's objective subject to its constraints from `theta0`, whose
/// loop must be stable: [`SqpError`] if it is not, or if `theta0` is not finite. The
/// iteration is bounded (see [`SqpStop`]); the result says why it stopped.
pub fn minimize(
    problem: &Problem,
    theta0: Vec<f64>,
    opts: &SqpOptions,
) -> Result<SqpResult, SqpError> {
    let mut run = SqpRun::start(problem, theta0, opts)?;
    run.advance(problem, opts, opts.max_iter);
    Ok(run.result())
}

/// An iteration of [`minimize`] that can be stopped and resumed with its whole state
/// (iterate, curvature model, trust region, penalty, memory of samples): the
/// synthesis runs every start a little, then only the better ones on, and a resumed
/// run goes on exactly as one that was never stopped.
#[derive(Debug, Clone)]
pub struct SqpRun {
    theta: Vec<f64>,
    eval: Evaluation,
    b: DMatrix<f64>,
    delta: f64,
    rho: f64,
    memory: Vec<Sample>,
    elastic: usize,
    rechecks: usize,
    phase: Phase,
    /// Non-monotone acceptance (Grippo, Lampariello & Lucidi 1986): a step may raise
    /// the merit above the current one as long as it stays below the worst of these,
    /// the last few merits.
    history: std::collections::VecDeque<f64>,
    /// The objective after each accepted feasible step of the optimality phase.
    trail: std::collections::VecDeque<f64>,
    iterations: usize,
    stop: Option<SqpStop>,
}

impl SqpRun {
    /// A run at `theta0`, not yet iterated: [`SqpError`] if its loop is unstable or
    /// `theta0` is not finite.
    pub fn start(problem: &Problem, theta0: Vec<f64>, opts: &SqpOptions) -> Result<Self, SqpError> {
        if let Some((index, &value)) = theta0.iter().enumerate().find(|(_, t)| !t.is_finite()) {
            return Err(SqpError::NonFiniteStart { index, value });
        }
        let eval = problem
            .evaluate(&theta0, true)
            .ok_or(SqpError::UnstableStart)?;
        // Far from feasible, restore feasibility first; near it, the merit handles it.
        let phase = if eval.violation > FEASIBILITY_PHASE_ABOVE {
            Phase::Feasibility
        } else {
            Phase::Optimality
        };
        Ok(Self {
            b: initial_curvature(&theta0),
            theta: theta0,
            eval,
            delta: opts.trust_init,
            rho: opts.penalty,
            memory: Vec::new(),
            elastic: 0,
            rechecks: 0,
            phase,
            history: Default::default(),
            trail: Default::default(),
            iterations: 0,
            stop: None,
        })
    }

    /// The current iterate.
    pub fn theta(&self) -> &[f64] {
        &self.theta
    }

    /// The problem at the current iterate.
    pub fn eval(&self) -> &Evaluation {
        &self.eval
    }

    /// Iterations made so far.
    pub fn iterations(&self) -> usize {
        self.iterations
    }

    /// The run's outcome so far.
    pub fn result(self) -> SqpResult {
        SqpResult {
            theta: self.theta,
            eval: self.eval,
            iterations: self.iterations,
            stop: self.stop.unwrap_or(SqpStop::IterationLimit),
        }
    }

    /// Makes up to `more` iterations, fewer if the run stops (see [`SqpStop`]); nothing
    /// once it has stopped.
    pub fn advance(&mut self, problem: &Problem, opts: &SqpOptions, more: usize) {
        if self.stop.is_some() {
            return;
        }
        let targets = problem.targets();
        let p = self.theta.len();
        let mut theta = std::mem::take(&mut self.theta);
        let mut eval = self.eval.clone();
        let mut b = std::mem::replace(&mut self.b, DMatrix::zeros(0, 0));
        let (mut delta, mut rho, mut phase) = (self.delta, self.rho, self.phase);
        let (mut elastic, mut rechecks) = (self.elastic, self.rechecks);
        let mut memory = std::mem::take(&mut self.memory);
        let mut history = std::mem::take(&mut self.history);
        let mut trail = std::mem::take(&mut self.trail);
        let mut stop = None;
        let first = self.iterations;
        for it in first..first + more {
            self.iterations = it + 1;
            // The model's samples: this iterate's peaks plus the last iterate's frequencies,
            // which keeps a peak that moved from being forgotten (and damps zig-zag).
            let mut samples = eval.samples.clone();
            samples.extend(problem.resample(&theta, &memory, true, Some(&eval)));
            // A NaN or infinite sample would reach the QP solver: stop at this iterate.
            if !finite_samples(&samples) {
                stop = Some(SqpStop::NonFiniteModel);
                break;
            }
            let m0 = merit(&eval, rho, phase);
            let scale = trust_scale(&theta);
            let radius = |delta: f64| -> Vec<f64> { scale.iter().map(|s| delta * s).collect() };
            let debug = std::env::var_os("SEA_SQP_DEBUG").is_some();
            // An interior-point QP can fail on a badly conditioned model: retry with the
            // curvature model reset to a scaled identity, then with a smaller region.
            let step = qp_step(&targets, &samples, &b, &radius(delta), rho, m0, phase)
                .or_else(|| {
                    let mean = (b.trace() / p as f64).clamp(1e-6, 1e6);
                    b = DMatrix::identity(p, p) * mean;
                    qp_step(&targets, &samples, &b, &radius(delta), rho, m0, phase)
                })
                .or_else(|| {
                    delta *= 0.1;
                    qp_step(&targets, &samples, &b, &radius(delta), rho, m0, phase)
                });
            let Some(step) = step else {
                if debug {
                    eprintln!("it {it}: QP failed");
                }
                stop = Some(SqpStop::QpFailed);
                break;
            };
            if debug {
                eprintln!(
                    "it {it}: obj {:.6} viol {:.3e} pred {:.3e} delta {:.3e} |d| {:.3e} rho {:.1} nsamp {}",
                    eval.objective,
                    eval.violation,
                    step.predicted,
                    delta,
                    rel_amax(&step.d, &scale),
                    rho,
                    samples.len()
                );
            }
            if step.predicted <= opts.tol * (1.0 + m0.abs())
                && (delta < 1e-6 || rel_amax(&step.d, &scale) < 0.5 * delta)
            {
                // Converged (a tiny predicted decrease with room to move). From the
                // feasibility phase, go on to optimize if the point is feasible enough.
                if phase == Phase::Feasibility && eval.violation <= FEASIBILITY_PHASE_ABOVE {
                    phase = Phase::Optimality;
                    history.clear();
                    b = initial_curvature(&theta);
                    delta = opts.trust_init;
                    continue;
                }
                // Before stopping, check the grid against the exact peaks: a peak the grid
                // missed becomes a sample and the iteration goes on from it.
                if let Some(exact) = problem.evaluate(&theta, true)
                    && exact.violation > eval.violation.max(0.0) + 1e-9
                    && rechecks < 3
                {
                    rechecks += 1;
                    eval = exact;
                    continue;
                }
                stop = Some(SqpStop::Converged);
                break;
            }
            let mut alpha = 1.0;
            let mut accepted = None;
            while alpha >= 1.0 / 64.0 {
                let trial: Vec<f64> = theta
                    .iter()
                    .zip(step.d.iter())
                    .map(|(t, d)| t + alpha * d)
                    .collect();
                let mut ev = problem.trial(&trial);
                if debug {
                    match &ev {
                        None => eprintln!("   alpha {alpha}: unstable"),
                        Some(e) => eprintln!(
                            "   alpha {alpha}: obj {:.6} viol {:.3e} merit {:.6} vs {:.6}",
                            e.objective,
                            e.violation,
                            merit(e, rho, phase),
                            m0
                        ),
                    }
                }
                let reference = history.iter().copied().fold(m0, f64::max);
                let sufficient = |e: &Evaluation, alpha: f64| {
                    merit(e, rho, phase) <= reference - 1e-4 * alpha * step.predicted.max(0.0)
                };
                if let Some(e) = ev.take_if(|e| sufficient(e, alpha)) {
                    accepted = Some((trial, e));
                    break;
                }
                // A rejected full step gets one second-order correction (Nocedal & Wright,
                // Sec. 18.3): the model again, with each sample's value taken at the trial
                // point less its linear part, so that the step also cancels the curvature of
                // the constraints it ran into (the Maratos effect: a good step rejected only
                // because a curved constraint it follows is violated to second order).
                if alpha == 1.0 {
                    let at_trial = problem.resample(&trial, &samples, false, ev.as_ref());
                    let corrected: Vec<Sample> = samples
                        .iter()
                        .zip(&at_trial)
                        .map(|(s, t)| Sample {
                            value: t.value
                                - s.grad
                                    .iter()
                                    .zip(step.d.iter())
                                    .map(|(g, d)| g * d)
                                    .sum::<f64>(),
                            ..s.clone()
                        })
                        .collect();
                    if let Some(soc) =
                        qp_step(&targets, &corrected, &b, &radius(delta), rho, m0, phase)
                    {
                        let trial: Vec<f64> =
                            theta.iter().zip(soc.d.iter()).map(|(t, d)| t + d).collect();
                        if let Some(e) = problem.trial(&trial) {
                            if debug {
                                eprintln!(
                                    "   soc: obj {:.6} viol {:.3e} merit {:.6}",
                                    e.objective,
                                    e.violation,
                                    merit(&e, rho, phase)
                                );
                            }
                            if sufficient(&e, 1.0) {
                                accepted = Some((trial, e));
                                break;
                            }
                        }
                    }
                }
                alpha *= 0.5;
            }
            let Some((trial, e)) = accepted else {
                delta *= 0.25;
                if delta < 1e-7 {
                    stop = Some(SqpStop::TrustRegionCollapsed);
                    break;
                }
                continue;
            };
            // The curvature model: the Lagrangian's Hessian at the new iterate, from the
            // step's multipliers on its samples, made positive definite.
            let rows: Vec<(&Sample, f64)> =
                samples.iter().zip(step.duals.iter().copied()).collect();
            if rows.iter().any(|r| r.1 > 1e-12) {
                b = positive_definite(
                    problem.lagrangian_hessian(&trial, &rows, PEAK_CURVATURE_STENCIL),
                    &trial,
                );
            } else {
                b = initial_curvature(&trial);
            }
            // Trust region: grow after full steps that hit it, shrink after backtracking.
            let step_len = rel_amax(&step.d, &scale) * alpha;
            if alpha == 1.0 && rel_amax(&step.d, &scale) >= 0.9 * delta {
                delta = (2.0 * delta).min(opts.trust_max);
            } else if alpha < 1.0 {
                delta = step_len.max(1e-6);
            }
            // The penalty must exceed the constraint multipliers for the merit to be exact;
            // the elastic slack caps them at rho, so grow rho only while the model keeps
            // needing the slack (a linearization that cannot be satisfied), and boundedly.
            if step.slack > 1e-9 {
                elastic += 1;
                if elastic >= 3 && rho < 1e5 {
                    rho *= 2.0;
                    elastic = 0;
                }
            } else {
                elastic = 0;
            }
            // Every few iterations, check the grid against the exact peaks.
            let e = match (it % 8 == 7)
                .then(|| problem.evaluate(&trial, true))
                .flatten()
            {
                Some(exact) => exact,
                None => problem.accept(&trial, e),
            };
            history.push_back(m0);
            if history.len() > 4 {
                history.pop_front();
            }
            // The command noise is an integral over its whole grid, not a peak: the new
            // iterate's own sample of it is the only one to keep.
            memory = eval
                .samples
                .iter()
                .filter(|s| !matches!(targets[s.target], Target::CommandNoise(_)))
                .cloned()
                .collect();
            theta = trial;
            eval = e;
            if phase == Phase::Optimality && eval.violation <= VIOLATION_TOL {
                trail.push_back(eval.objective);
                if trail.len() > STALL_WINDOW
                    && let Some(old) = trail.pop_front()
                    && old - eval.objective < STALL_REL * eval.objective.abs()
                {
                    stop = Some(SqpStop::Stalled);
                    break;
                }
            } else {
                trail.clear();
            }
            // Feasible with some room: optimize from here, with a fresh model.
            if phase == Phase::Feasibility && eval.violation <= 0.0 {
                phase = Phase::Optimality;
                history.clear();
                b = initial_curvature(&theta);
                delta = opts.trust_init;
            }
        }
        self.theta = theta;
        self.eval = eval;
        self.b = b;
        (self.delta, self.rho, self.phase) = (delta, rho, phase);
        (self.elastic, self.rechecks) = (elastic, rechecks);
        self.memory = memory;
        self.history = history;
        self.trail = trail;
        self.stop = stop;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::SeaPlant;
    use crate::requirements::Requirements;
    use crate::tune::structure::Structure;

    fn problem() -> Problem {
        Problem::new(
            Structure::Order(2),
            &SeaPlant::default(),
            0.6,
            &Requirements::paper(0.6),
            Some(1000.0),
            &[],
        )
    }

    fn small_start() -> Vec<f64> {
        crate::tune::problem::tests::small_random_start(Structure::Order(2))
    }

    #[test]
    fn a_non_finite_start_is_refused_before_iterating() {
        // On the old code the NaN reached the closed loop's poles, whose unbounded
        // eigenvalue iteration never returned.
        let r = crate::lti::eigen::within_20_s(|| {
            let pr = problem();
            let mut theta = vec![0.1; Structure::Order(2).dim()];
            theta[1] = f64::NAN;
            minimize(&pr, theta, &SqpOptions::default()).map(|r| r.iterations)
        });
        assert!(
            matches!(r, Err(SqpError::NonFiniteStart { index: 1, value }) if value.is_nan()),
            "{r:?}"
        );
    }

    /// A run stopped after 7 iterations and resumed for 13 more ends where one run of
    /// 20 does, to the last bit: the synthesis' successive halving relies on it.
    #[test]
    fn a_resumed_run_goes_on_as_one_never_stopped() {
        let pr = problem();
        let theta = small_start();
        let opts = SqpOptions {
            max_iter: 20,
            ..SqpOptions::default()
        };
        let whole = minimize(&pr, theta.clone(), &opts).unwrap();
        let mut run = SqpRun::start(&pr, theta, &opts).unwrap();
        run.advance(&pr, &opts, 7);
        assert_eq!(run.iterations(), 7);
        run.advance(&pr, &opts, 13);
        let resumed = run.result();
        assert_eq!(resumed.iterations, whole.iterations);
        assert_eq!(resumed.theta, whole.theta);
        assert_eq!(resumed.eval.objective, whole.eval.objective);
        assert_ne!(resumed.theta, small_start(), "the run moved");
    }

    #[test]
    fn the_iteration_stops_at_its_bound_and_says_so() {
        let pr = problem();
        let theta = small_start();
        let opts = SqpOptions {
            max_iter: 2,
            ..SqpOptions::default()
        };
        let res = minimize(&pr, theta, &opts).unwrap();
        assert_eq!(res.iterations, 2);
        assert_eq!(res.stop, SqpStop::IterationLimit);
    }

    #[test]
    fn a_non_finite_model_is_not_passed_to_the_qp() {
        let s = Sample {
            target: 0,
            w: 1.0,
            value: f64::NAN,
            grad: vec![1.0],
        };
        let b = DMatrix::identity(1, 1);
        let step = qp_step(
            &[Target::Objective],
            &[s],
            &b,
            &[1.0],
            1.0,
            0.0,
            Phase::Optimality,
        );
        assert!(step.is_none());
    }
}
