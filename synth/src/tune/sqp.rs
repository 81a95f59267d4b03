//! A trust-region SQP for the epigraph form of the min-max synthesis problem.
//!
//! At each iterate the active and near-active frequency samples of every target give
//! a local model: minimize `t + d' B d / 2 + rho s` over the step `d` subject to
//! `f_j + g_j' d <= t` (objective samples), `c_k + h_k' d <= s` (constraints), `s >= 0`
//! and `|d|_inf <= Delta`. This is the "smooth epigraph SQP over the active
//! frequencies" of the non-smooth H-infinity literature (Apkarian & Noll 2006; Curtis,
//! Mitchell & Overton's BFGS-SQP, 2017): the max of smooth functions is made smooth by
//! the extra variable `t`, and `B` is a damped-BFGS model of the Lagrangian's curvature.
//! Steps are accepted on the exact merit `F + rho max(0, C)` (the true peaks, not the
//! model's), by backtracking; steps that destabilize the loop are rejected, so every
//! iterate has a stable loop. The small dense QP is solved by Clarabel.
//!
//! `SEA_SQP_DEBUG=1` in the environment traces every iteration and line-search trial
//! on stderr.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use nalgebra::{DMatrix, DVector};

use crate::tune::problem::{Evaluation, Problem, Sample, Target};

/// Options of the local optimizer.
#[derive(Debug, Clone, PartialEq)]
pub struct SqpOptions {
    /// Most iterations.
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
            max_iter: 600,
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
}

/// Constraint violation below which the merit does not count it: constraints are kept
/// to within this of their (tightened, [`crate::tune::problem::BOUND_MARGIN`]) bounds.
/// Without it the curvature of the peaks (the Maratos effect) makes every full step
/// trade a 1e-5 violation against real progress, and the steps shrink to nothing.
pub const VIOLATION_TOL: f64 = 5e-4;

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
fn csc(m: &DMatrix<f64>, upper_only: bool) -> CscMatrix<f64> {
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

/// Solves the QP model at `samples`.
fn qp_step(
    problem_targets: &[Target],
    samples: &[Sample],
    b: &DMatrix<f64>,
    delta: f64,
    rho: f64,
    merit0: f64,
    phase: Phase,
) -> Option<Step> {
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
        rhs[r0 + 1 + 2 * j] = delta;
        a[(r0 + 2 + 2 * j, j)] = -1.0;
        rhs[r0 + 2 + 2 * j] = delta;
    }
    let mut pm = DMatrix::zeros(nx, nx);
    pm.view_mut((0, 0), (p, p)).copy_from(b);
    let mut q = vec![0.0; nx];
    q[it] = 1.0;
    q[is] = rho;
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(200)
        .build()
        .ok()?;
    let cones = [NonnegativeConeT(rows)];
    let mut solver =
        DefaultSolver::new(&csc(&pm, true), &q, &csc(&a, false), &rhs, &cones, settings).ok()?;
    solver.solve();
    if !matches!(
        solver.solution.status,
        SolverStatus::Solved | SolverStatus::AlmostSolved
    ) {
        return None;
    }
    let x = &solver.solution.x;
    let d = DVector::from_iterator(p, x[..p].iter().copied());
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
        duals: solver.solution.z[..samples.len()].to_vec(),
        slack: x[is],
    })
}

/// Gradient of the Lagrangian `sum_j lambda_j grad_j` over the samples.
fn lagrangian_grad(samples: &[Sample], duals: &[f64], p: usize) -> DVector<f64> {
    let mut g = DVector::zeros(p);
    for (s, l) in samples.iter().zip(duals) {
        for (j, v) in s.grad.iter().enumerate() {
            g[j] += l * v;
        }
    }
    g
}

/// Minimizes the problem's objective subject to its constraints from `theta0`, whose
/// loop must be stable. Returns `None` if it is not.
pub fn minimize(problem: &Problem, theta0: Vec<f64>, opts: &SqpOptions) -> Option<SqpResult> {
    let targets = problem.targets();
    let p = theta0.len();
    let mut theta = theta0;
    let mut eval = problem.evaluate(&theta, true)?;
    let mut b = DMatrix::<f64>::identity(p, p);
    let mut delta = opts.trust_init;
    let mut rho = opts.penalty;
    let mut memory: Vec<Sample> = Vec::new();
    let mut elastic = 0;
    let mut rechecks = 0;
    // Far from feasible, restore feasibility first; near it, the merit handles it.
    let mut phase = if eval.violation > FEASIBILITY_PHASE_ABOVE {
        Phase::Feasibility
    } else {
        Phase::Optimality
    };
    // Non-monotone acceptance (Grippo, Lampariello & Lucidi 1986): a step may raise the
    // merit above the current one as long as it stays below the worst of the last few.
    let mut history: std::collections::VecDeque<f64> = std::collections::VecDeque::new();
    let mut iterations = 0;
    for it in 0..opts.max_iter {
        iterations = it + 1;
        // The model's samples: this iterate's peaks plus the last iterate's frequencies,
        // which keeps a peak that moved from being forgotten (and damps zig-zag).
        let mut samples = eval.samples.clone();
        samples.extend(problem.resample(&theta, &memory));
        let m0 = merit(&eval, rho, phase);
        let debug = std::env::var_os("SEA_SQP_DEBUG").is_some();
        // An interior-point QP can fail on a badly conditioned model: retry with the
        // curvature model reset to a scaled identity, then with a smaller region.
        let step = qp_step(&targets, &samples, &b, delta, rho, m0, phase)
            .or_else(|| {
                let scale = (b.trace() / p as f64).clamp(1e-6, 1e6);
                b = DMatrix::identity(p, p) * scale;
                qp_step(&targets, &samples, &b, delta, rho, m0, phase)
            })
            .or_else(|| {
                delta *= 0.1;
                qp_step(&targets, &samples, &b, delta, rho, m0, phase)
            });
        let Some(step) = step else {
            if debug {
                eprintln!("it {it}: QP failed");
            }
            break;
        };
        if debug {
            eprintln!(
                "it {it}: obj {:.6} viol {:.3e} pred {:.3e} delta {:.3e} |d| {:.3e} rho {:.1} nsamp {}",
                eval.objective,
                eval.violation,
                step.predicted,
                delta,
                step.d.amax(),
                rho,
                samples.len()
            );
        }
        if step.predicted <= opts.tol * (1.0 + m0.abs())
            && (delta < 1e-6 || step.d.amax() < 0.5 * delta)
        {
            // Converged (a tiny predicted decrease with room to move). From the
            // feasibility phase, go on to optimize if the point is feasible enough.
            if phase == Phase::Feasibility && eval.violation <= FEASIBILITY_PHASE_ABOVE {
                phase = Phase::Optimality;
                history.clear();
                b = DMatrix::identity(p, p);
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
            let ev = problem.evaluate(&trial, false);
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
            if let Some(e) = ev
                && merit(&e, rho, phase) <= reference - 1e-4 * alpha * step.predicted.max(0.0)
            {
                accepted = Some((trial, e));
                break;
            }
            alpha *= 0.5;
        }
        let Some((trial, e)) = accepted else {
            delta *= 0.25;
            if delta < 1e-7 {
                break;
            }
            continue;
        };
        // Damped BFGS (Powell) on the Lagrangian at the same samples.
        let s_vec = DVector::from_iterator(p, trial.iter().zip(&theta).map(|(a, b)| a - b));
        let g_old = lagrangian_grad(&samples, &step.duals, p);
        let g_new = lagrangian_grad(&problem.resample(&trial, &samples), &step.duals, p);
        let y = g_new - g_old;
        let bs = &b * &s_vec;
        let sbs = s_vec.dot(&bs);
        let sy = s_vec.dot(&y);
        if sbs > 1e-16 {
            let theta_d = if sy >= 0.2 * sbs {
                1.0
            } else {
                0.8 * sbs / (sbs - sy)
            };
            let r = &y * theta_d + &bs * (1.0 - theta_d);
            let sr = s_vec.dot(&r);
            if sr > 1e-16 {
                b = &b - (&bs * bs.transpose()) / sbs + (&r * r.transpose()) / sr;
            }
        }
        // Trust region: grow after full steps that hit it, shrink after backtracking.
        let step_len = step.d.amax() * alpha;
        if alpha == 1.0 && step.d.amax() >= 0.9 * delta {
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
        let e = if it % 8 == 7 {
            problem.evaluate(&trial, true).unwrap_or(e)
        } else {
            e
        };
        history.push_back(m0);
        if history.len() > 4 {
            history.pop_front();
        }
        memory = eval.samples.clone();
        theta = trial;
        eval = e;
        // Feasible with some room: optimize from here, with a fresh model.
        if phase == Phase::Feasibility && eval.violation <= 0.0 {
            phase = Phase::Optimality;
            history.clear();
            b = DMatrix::identity(p, p);
            delta = opts.trust_init;
        }
    }
    Some(SqpResult {
        theta,
        eval,
        iterations,
    })
}
