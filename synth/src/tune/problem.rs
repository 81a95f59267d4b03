//! The synthesis problem as a semi-infinite program over frequency: the requirements of
//! Section 3 evaluated at frequencies, with their exact gradients in the parameters.
//!
//! At a frequency `w` every requirement is a function of the plant's response `P(j w)`
//! (fixed) and the controller's `K(j w)` (tuned). With the generalized plant of
//! [`crate::closed_loop`] and `K` a 1x2 row, the loop transfer from input `i` to output
//! `o` is `T = P_oi + P_ou M (K P_yi)`, `M = (1 - K P_yu)^-1`, and its derivative is
//! `dT = P_ou M (dK r)`, `r = P_yi + P_yu M (K P_yi)`: the Clarke gradient of `|T(j w0)|`
//! at an active peak `w0` used by Apkarian & Noll; its Hessian follows from `K`'s second
//! derivatives the same way ([`LoopCurvature`]). Peaks are found on a fixed grid
//! (evaluated from precomputed `P(j w)`, `K` once per distinct grid point), those near
//! the top or the bound refined to the exact local maxima by Brent's method, and
//! checked against the Hamiltonian peak of the closed loop so that no peak between grid
//! points is missed.

use std::f64::consts::PI;

use nalgebra::{DMatrix, DVector};
use num_complex::Complex64;

use crate::analysis::spec_transfer;
use crate::closed_loop::{ClosedLoop, Input, Output};
use crate::controller::{Controller, DiscreteController};
use crate::lti::root_radius::{poly_from_roots, roots_within};
use crate::lti::{FrequencyResponse, StateSpace, poly_add, poly_mul, polyval};

use crate::norms::{Band, PeakOptions, band_peak, log_grid_rad_s};
use crate::plant::SeaPlant;
use crate::requirements::{Requirements, SpecKind};
use crate::robust::{PlantVariant, Sensors};
use crate::sampled::{SampledLoop, sampled_path};
use crate::tune::structure::{KEval, Point, Structure};

/// Lowest frequency of the grids, Hz: bands that start at 0 start here. The gains are
/// flat below the slowest dynamics (0.038 Hz, G1's pole at 0.2394 rad/s), so the
/// difference from w = 0 is of order (w / 0.2394)^2 ~ 1e-9, and an integrator in `K`
/// stays finite to evaluate.
const LOWEST_HZ: f64 = 1e-6;

/// Damping below which a negative rendered damping is taken as zero by the optimizer,
/// N s/m at the handle. A loop that renders a spring is lossless at its ends (`Re Zbar`
/// decays like `1/w^2` at high frequency), where a deficit of this size has no gradient
/// to remove and no physical weight: 1e-4 N s/m is 1e-4 of the default margin, and
/// changes `|S|` by about 1e-8, within the analysis' `passivity_tol`.
pub const PASSIVITY_SLACK_N_S_PER_M: f64 = 1e-4;

/// The unit of a strict passivity constraint's value, N s/m at the handle. The SQP
/// tolerates constraint values up to [`crate::tune::sqp::VIOLATION_TOL`], so this sets
/// the deficit it lets pass (5e-5 N s/m beyond the slack, which `analyze` accepts with
/// a wide margin: its `passivity_tol` of 1e-6 on the scattering peak is about 1e-2
/// N s/m). It was 1e-3 N s/m: then the strong curvature of the passivity boundary near
/// a lightly damped closed-loop mode broke that tolerance at every step of a few 1e-3
/// relative, and the iteration crept along the boundary (at 0.6 Ks, a random start's
/// weighted error after 600 iterations 0.011 against 0.0016).
pub const PASSIVITY_UNIT_N_S_PER_M: f64 = 0.1;

/// Relative margin by which the optimizer tightens each gain bound, so that a solution
/// accepted within the merit's tolerance ([`crate::tune::sqp`]) still meets the bound
/// itself.
pub const BOUND_MARGIN: f64 = 1e-3;

/// The slowest decay rate the optimizer keeps the loop to, rad/s (a time constant of
/// 1000 s): a margin from the imaginary axis, not a performance requirement.
pub const STABILITY_MARGIN_RAD_S: f64 = 0.1;

/// Stability enters the SQP's model as a sample once the slowest mode is within this
/// of the axis, rad/s, so that steps steer away from the boundary instead of being
/// rejected.
pub const STABILITY_SAMPLE_WITHIN_RAD_S: f64 = 10.0;

/// The decay rate, rad/s, below which a sampled loop's poles are not located: below the
/// sample threshold ([`STABILITY_SAMPLE_WITHIN_RAD_S`] from the margin), where only
/// the verdict matters. Each of the family's loops is first tested against the slowest
/// decay found so far (or this floor) by a root-radius test on its characteristic
/// polynomial (`O(n^2)`), and located by a Schur decomposition (`O(10 n^3)`) only when
/// it may be slower: locating every plant's poles at every iterate was a fifth of the
/// synthesis time.
pub const SAMPLED_DECAY_FLOOR_RAD_S: f64 =
    -(STABILITY_SAMPLE_WITHIN_RAD_S + STABILITY_MARGIN_RAD_S + 0.1);

/// Points of a cluster added around a missed deficit peak
/// ([`Problem::pin_sampled_frequencies`]).
const PIN_CLUSTER: usize = 5;

/// Spacing of a pinned cluster, in `ln w` (0.2 %: the 4000-point scan of the analysis
/// is 0.3 % apart up to Nyquist, so the cluster resolves what it found).
const PIN_SPACING: f64 = 2e-3;

/// Tolerance of the peak refinement between grid points, in `ln w`: the peak's
/// frequency to about 1e-6 relative, its value to about `f_ww 1e-12`.
const PEAK_TOL_LN_W: f64 = 1e-6;

/// Most evaluations of one peak refinement.
const PEAK_MAX_EVALUATIONS: usize = 30;

/// Points of the command-noise integral's grid up to Nyquist (0.83 Hz apart at 1 kHz:
/// several points across a closed-loop resonance of 0.1 damping at 10 Hz and above,
/// where the noise passes; the analysis checks the result exactly).
pub const NOISE_GRID_POINTS: usize = 600;

/// What a group of samples measures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// The objective: `|W_e T_{phi e}| / scale` on `[0, w_e]` (to be minimized).
    Objective,
    /// A gain bound, normalized: `|T| / bound - 1 <= 0`.
    Gain(SpecKind, f64),
    /// Continuous passivity: `-Re Zbar / r^2 <= 0`, N s/m.
    Passivity,
    /// Sampled passivity deficit: `-Re Zbar_d / r^2 - limit <= 0`, N s/m.
    SampledPassivity(f64),
    /// Stability: the slowest closed-loop decay rate, `max Re p + margin <= 0`, rad/s.
    Stability,
    /// Command noise: the RMS change of `omega_d` per cycle from the sensors, through
    /// the nominal sampled loop (an integral over its whole grid, not a peak), per unit
    /// of the bound (rad/s), less 1.
    CommandNoise(f64),
    /// The DC stiffness: `|T_{phi_h e}(j w0)| / bound - 1 <= 0` at one frequency
    /// `w0` = [`DC_HZ`] (the bound `dc_stiffness_tol Ks`, Nm/rad), i.e.
    /// `|Z(0) - Zd| <= tol Ks` (eq. 3 at `s = 0`).
    ///
    /// An inequality on the loop's DC gain, not integral action in `K`: an integrator
    /// would fix `Z(0) = Zd` exactly but adds a closed-loop mode near the origin (the
    /// paper's PID has one at -0.01 rad/s, inside the 0.1 rad/s stability margin), and
    /// changes the structures whose tuned designs are the warm starts; an equality
    /// would take a degree of freedom from every random start's restoration phase. The
    /// tolerance is one sample of one magnitude constraint, linear-fractional in
    /// `K(0)` like the gain bounds, with their exact gradient and Hessian.
    Dc(f64),
}

/// The frequency of the DC-stiffness sample, Hz: far below every closed-loop mode
/// (at least [`STABILITY_MARGIN_RAD_S`] from the axis), so that `|T(j w0)|` equals
/// `|T(0)|` to about `(2 pi DC_HZ / 0.1)^2`, 4e-9; not 0, where the plant's motor
/// integrator makes `G1` infinite.
pub const DC_HZ: f64 = 1e-6;

impl Target {
    /// Short name, for reports.
    pub fn name(&self) -> &'static str {
        match self {
            Target::Objective => "e",
            Target::Gain(k, _) => k.name(),
            Target::Passivity => "passivity",
            Target::SampledPassivity(_) => "b_def",
            Target::Stability => "stability",
            Target::CommandNoise(_) => "du_noise",
            Target::Dc(_) => "dc",
        }
    }
}

/// The plant side of the loop at one frequency.
#[derive(Debug, Clone)]
struct PlantPoint {
    w: f64,
    /// `P(j w)`, outputs `[tau_h, e, u, y, e_m]` x inputs `[phi_h, d, n, u, e_h, e_m]`
    /// (the last two: errors of the measured `phi_h` and `phi_m`, rad).
    p: [[Complex64; 6]; 5],
    /// `W_e(j w)` (1 where unused).
    we: Complex64,
    at: Point,
}

/// One evaluated sample: a target at a frequency, its value and gradient.
#[derive(Debug, Clone)]
pub struct Sample {
    /// Index of the target in [`Problem::targets`].
    pub target: usize,
    /// Frequency, rad/s.
    pub w: f64,
    /// Value (objective, or constraint `<= 0`).
    pub value: f64,
    /// Gradient in the parameters.
    pub grad: Vec<f64>,
}

/// The problem evaluated at a parameter vector.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// The objective's peak (scaled).
    pub objective: f64,
    /// Largest constraint value (`<= 0` when feasible).
    pub violation: f64,
    /// Largest constraint value per target (the objective's entry is its peak).
    pub per_target: Vec<f64>,
    /// The active and near-active samples.
    pub samples: Vec<Sample>,
    /// The loop of the slowest decay (`None`: the continuous one, else the sampled
    /// model's index), for its stability sample.
    pub slowest_loop: Option<usize>,
}

struct Group {
    target: Target,
    grid: Vec<PlantPoint>,
    /// Each grid point's entry in [`Problem::k_points`] (empty for the noise's grid,
    /// which no other group shares).
    k_index: Vec<usize>,
    /// The sampled model of [`Problem::models`] it is evaluated on; `None`: continuous.
    model: Option<usize>,
}

/// One sampled plant the constraints see: a variant's delay and ZOH `G1`.
struct Model {
    variant: PlantVariant,
    /// `G1'(e^{j w dt}) z^-delay`.
    path: FrequencyResponse,
    /// The same path as a realization, for the stability check.
    path_ss: StateSpace,
    /// The path as `num / den` in `z` (highest power first; `den` the characteristic
    /// polynomial of `path_ss`, delays included), for the closed loop's characteristic
    /// polynomial in [`Problem::sampled_decay`].
    path_tf: (Vec<f64>, Vec<f64>),
    ks: f64,
    zd_ratio: f64,
}

/// The synthesis problem for one stiffness.
pub struct Problem {
    /// The structure being tuned.
    pub structure: Structure,
    plant: SeaPlant,
    zd_ratio: f64,
    req: Requirements,
    /// The objective is divided by this (the paper's gamma_1 for the stiffness).
    pub objective_scale: f64,
    /// Sampled-loop rate, when the sampled constraints are on.
    pub rate_hz: Option<f64>,
    /// `G1(j w)`, the path `u -> tau_h` of the generalized plant.
    cont: FrequencyResponse,
    /// The sampled models: the nominal plant first, then the family's variants.
    models: Vec<Model>,
    /// Sampling period of the models, s.
    dt_s: f64,
    /// `(sigma_h, sigma_m)`, rad RMS: the measurement errors of the command-noise target.
    noise_sigma: (f64, f64),
    ks: f64,
    we: FrequencyResponse,
    groups: Vec<Group>,
    /// The distinct points of the groups' grids where `K` is evaluated.
    k_points: Vec<Point>,
    r2: f64,
}

impl std::fmt::Debug for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Problem")
            .field("structure", &self.structure)
            .field("zd_ratio", &self.zd_ratio)
            .field("rate_hz", &self.rate_hz)
            .finish_non_exhaustive()
    }
}

/// `P(j w)` of [`crate::closed_loop::generalized_plant_with`] from the response `g` of
/// its path `u -> tau_h`: every entry is `g`, a constant, or zero (the test
/// `frequency_domain_values_agree_with_the_state_space_analysis` holds the two together).
/// The last two columns are the measurement errors of `crate::robust`'s noise loop.
fn plant_matrix(g: Complex64, ks: f64, zd_ratio: f64) -> [[Complex64; 6]; 5] {
    let c = |v: f64| Complex64::new(v, 0.0);
    let zd = zd_ratio * ks;
    let o = c(0.0);
    [
        [c(-ks), g, o, g, o, o],                           // tau_h
        [c(ks - zd), -g, o, -g, o, o],                     // e = tau_d - tau_h
        [o, o, o, c(1.0), o, o],                           // u
        [c(-ks), g, c(1.0), g, c(-ks), c(ks)],             // y = tau_h + n
        [c(ks - zd), -g, c(-1.0), -g, c(ks - zd), c(-ks)], // e_m = tau_d - y
    ]
}

/// A sampled path's transfer function `num / den` (highest power first): `den` the
/// characteristic polynomial of its realization (so that the closed loop's
/// characteristic polynomial has exactly the realized loop's poles), `num = G den`
/// interpolated at the `n + 1` roots of unity (exact for a numerator of degree `<= n`).
fn path_polynomials(
    path_ss: &StateSpace,
    path: &FrequencyResponse,
    dt_s: f64,
) -> (Vec<f64>, Vec<f64>) {
    let poles = crate::lti::eigen::eigenvalues(&path_ss.a)
        .expect("a checked plant's path has finite poles");
    let den = poly_from_roots(&poles);
    let n = den.len();
    let values: Vec<Complex64> = (0..n)
        .map(|k| {
            let theta = 2.0 * PI * k as f64 / n as f64;
            path.siso(theta / dt_s) * polyval(&den, Complex64::from_polar(1.0, theta))
        })
        .collect();
    // Inverse DFT: the coefficient of z^j, lowest power first.
    let lowest_first: Vec<f64> = (0..n)
        .map(|j| {
            let sum: Complex64 = values
                .iter()
                .enumerate()
                .map(|(k, v)| v * Complex64::from_polar(1.0, -2.0 * PI * (j * k) as f64 / n as f64))
                .sum();
            sum.re / n as f64
        })
        .collect();
    (lowest_first.into_iter().rev().collect(), den)
}

/// `asinh(x)` without the standard library's `hypot` (it guards an overflow that
/// `x^2` reaches only beyond 1e154, handled apart): the passivity targets take it at
/// every grid point, and `hypot` was 4 % of the synthesis time.
fn asinh(x: f64) -> f64 {
    let a = x.abs();
    let r = if a < 1e150 {
        // ln(a + sqrt(a^2 + 1)) = ln_1p(a + a^2 / (1 + sqrt(1 + a^2))), exact near 0.
        (a + a * a / (1.0 + (1.0 + a * a).sqrt())).ln_1p()
    } else {
        a.ln() + std::f64::consts::LN_2
    };
    r.copysign(x)
}

/// The loop's parts at one point for `T` from input `i` to output `o` (see the module
/// docs): `T`, `M = (1 - K P_yu)^-1`, `r = P_yi + P_yu M (K P_yi)` and `f = P_ou M`,
/// so that `dT = f (dK r)`.
fn loop_parts(
    p: &[[Complex64; 6]; 5],
    k: &[Complex64; 2],
    i: usize,
    o: usize,
) -> (Complex64, Complex64, [Complex64; 2], Complex64) {
    const U: usize = 3;
    let pyu = [p[3][U], p[4][U]];
    let m = 1.0 / (1.0 - (k[0] * pyu[0] + k[1] * pyu[1]));
    let kyi = k[0] * p[3][i] + k[1] * p[4][i];
    let t = p[o][i] + p[o][U] * m * kyi;
    let r = [p[3][i] + pyu[0] * m * kyi, p[4][i] + pyu[1] * m * kyi];
    (t, m, r, p[o][U] * m)
}

/// `T` from input `i` to output `o` and its parameter gradient.
fn loop_transfer(
    p: &[[Complex64; 6]; 5],
    k: &KEval,
    i: usize,
    o: usize,
) -> (Complex64, Vec<Complex64>) {
    let (t, _, r, f) = loop_parts(p, &k.k, i, o);
    let dt =
        k.dk.iter()
            .map(|d| f * (d[0] * r[0] + d[1] * r[1]))
            .collect();
    (t, dt)
}

fn io(kind: SpecKind) -> (usize, usize) {
    match kind {
        SpecKind::E | SpecKind::Passivity => (Input::PhiH as usize, Output::E as usize),
        SpecKind::U => (Input::PhiH as usize, Output::U as usize),
        SpecKind::D => (Input::D as usize, Output::TauH as usize),
        SpecKind::Du => (Input::D as usize, Output::U as usize),
        SpecKind::N => (Input::N as usize, Output::TauH as usize),
        SpecKind::Nu => (Input::N as usize, Output::U as usize),
    }
}

/// The loop transfer a frequency target measures, `(input, output)`; `None` for the
/// targets that are no value at one frequency.
fn target_io(target: Target) -> Option<(usize, usize)> {
    match target {
        Target::Objective | Target::Dc(_) => Some(io(SpecKind::E)),
        Target::Gain(kind, _) => Some(io(kind)),
        Target::Passivity | Target::SampledPassivity(_) => {
            Some((Input::PhiH as usize, Output::TauH as usize))
        }
        Target::Stability | Target::CommandNoise(_) => None,
    }
}

/// A target's value from its scan value ([`Problem::scan_value`]): the identity, and
/// for passivity `asinh`, which keeps the sign (feasibility), stays linear near the
/// bound, and keeps the deficits of 1e4 N s/m that a random start renders at low
/// frequency from swamping the model.
fn value_of_scan(target: Target, x: f64) -> f64 {
    match target {
        Target::Passivity | Target::SampledPassivity(_) => asinh(x),
        _ => x,
    }
}

/// The slope of [`value_of_scan`] at `x`.
fn scan_slope(target: Target, x: f64) -> f64 {
    match target {
        Target::Passivity | Target::SampledPassivity(_) => 1.0 / (1.0 + x * x).sqrt(),
        _ => 1.0,
    }
}

/// `T` from input `i` to output `o` at the controller's value `k`, without gradient:
/// the grid scans'.
fn loop_value(p: &[[Complex64; 6]; 5], k: &[Complex64; 2], i: usize, o: usize) -> Complex64 {
    const U: usize = 3;
    let m = 1.0 / (1.0 - (k[0] * p[3][U] + k[1] * p[4][U]));
    p[o][i] + p[o][U] * m * (k[0] * p[3][i] + k[1] * p[4][i])
}

/// What the Hessian of `T` from input `i` to output `o` is made of: with
/// `M = (1 - K P_yu)^-1`, `r = P_yi + P_yu M (K P_yi)`, `gamma_j = dK_j r` and
/// `beta_j = dK_j P_yu`, `dT_j = P_ou M gamma_j` and
/// `d2T_jk = P_ou M (M (gamma_j beta_k + gamma_k beta_j)) + P_ou (d2K_jk r)`.
struct LoopCurvature {
    t: Complex64,
    dt: Vec<Complex64>,
    /// `P_ou M`.
    f: Complex64,
    m: Complex64,
    r: [Complex64; 2],
    gamma: Vec<Complex64>,
    beta: Vec<Complex64>,
}

impl LoopCurvature {
    fn new(p: &[[Complex64; 6]; 5], k: &KEval, i: usize, o: usize) -> Self {
        const U: usize = 3;
        let (t, m, r, f) = loop_parts(p, &k.k, i, o);
        let gamma: Vec<Complex64> = k.dk.iter().map(|d| d[0] * r[0] + d[1] * r[1]).collect();
        let beta =
            k.dk.iter()
                .map(|d| d[0] * p[3][U] + d[1] * p[4][U])
                .collect();
        Self {
            t,
            dt: gamma.iter().map(|g| f * g).collect(),
            f,
            m,
            r,
            gamma,
            beta,
        }
    }

    /// `Re(w d2T)`, the Hessian of the real part of `w T` (upper triangle and
    /// mirrored), with `second` the structure's second derivatives.
    fn re_hessian(&self, w: Complex64, second: &[(usize, usize, [Complex64; 2])]) -> DMatrix<f64> {
        let n = self.gamma.len();
        let wfm = w * self.f * self.m;
        let g: Vec<Complex64> = self.gamma.iter().map(|g| wfm * g).collect();
        let mut h = DMatrix::zeros(n, n);
        for a in 0..n {
            for b in a..n {
                let v = (g[a] * self.beta[b]).re + (g[b] * self.beta[a]).re;
                h[(a, b)] = v;
                h[(b, a)] = v;
            }
        }
        let wf = w * self.f;
        for &(a, b, d2) in second {
            let v = (wf * (d2[0] * self.r[0] + d2[1] * self.r[1])).re;
            h[(a, b)] += v;
            if a != b {
                h[(b, a)] += v;
            }
        }
        h
    }
}

impl Problem {
    /// Sets up the problem. `rate_hz = None` is the purely continuous design; with a
    /// rate, the sampled loop is constrained on the nominal plant and on each of
    /// `variants` (stability and passivity deficit), and the command noise when the
    /// requirements bound it.
    pub fn new(
        structure: Structure,
        plant: &SeaPlant,
        zd_ratio: f64,
        req: &Requirements,
        rate_hz: Option<f64>,
        variants: &[PlantVariant],
    ) -> Self {
        let cont = FrequencyResponse::new(&plant.g1_state_space());
        let we = FrequencyResponse::new(&req.weight_e.state_space());
        let dt_s = rate_hz.map_or(1e-3, |r| 1.0 / r);
        let mut models = Vec::new();
        if rate_hz.is_some() {
            // The nominal loop first (the noise target's); a variant of the nominal
            // drive and delay only tightens its deficit bound by its spring factor.
            let mut all = vec![PlantVariant::NOMINAL];
            for v in variants {
                let nominal_drive = PlantVariant {
                    spring: v.spring,
                    ..PlantVariant::NOMINAL
                };
                if *v == nominal_drive {
                    all[0].spring = all[0].spring.max(v.spring);
                } else {
                    all.push(*v);
                }
            }
            for variant in all {
                let path_ss = sampled_path(&variant.apply(plant), dt_s, variant.delay_samples)
                    .expect("a checked plant discretizes");
                let path = FrequencyResponse::new(&path_ss);
                models.push(Model {
                    variant,
                    path_tf: path_polynomials(&path_ss, &path, dt_s),
                    path,
                    path_ss,
                    ks: plant.ks_nm_per_rad,
                    zd_ratio,
                });
            }
        }
        let sensors: Sensors = req.command_noise.map(|c| c.sensors).unwrap_or_default();
        let mut pr = Self {
            structure,
            plant: plant.clone(),
            zd_ratio,
            req: req.clone(),
            objective_scale: crate::requirements::paper_gamma_1(zd_ratio),
            rate_hz,
            cont,
            models,
            dt_s,
            noise_sigma: (sensors.handle_rms_rad(plant), sensors.motor_rms_rad(plant)),
            ks: plant.ks_nm_per_rad,
            we,
            groups: Vec::new(),
            k_points: Vec::new(),
            r2: plant.winch_radius_m * plant.winch_radius_m,
        };
        let mut groups: Vec<Group> = Vec::new();
        let mut add = |target: Target, lo_hz: f64, hi_hz: f64, n: usize, model: Option<usize>| {
            let grid = log_grid_rad_s(lo_hz, hi_hz, n)
                .into_iter()
                .map(|w| pr.plant_point(w, model))
                .collect();
            groups.push(Group {
                target,
                grid,
                k_index: Vec::new(),
                model,
            });
        };
        add(Target::Objective, LOWEST_HZ, req.w_e_hz, 140, None);
        for spec in req.specs() {
            let Some(bound) = spec.bound else { continue };
            let lo = spec.band.lo_rad_s / (2.0 * PI);
            let hi = if spec.band.hi_rad_s.is_finite() {
                spec.band.hi_rad_s / (2.0 * PI)
            } else {
                1e5
            };
            match spec.kind {
                SpecKind::Passivity => add(Target::Passivity, LOWEST_HZ, 1e5, 440, None),
                SpecKind::E => {}
                kind => add(
                    Target::Gain(kind, bound),
                    lo.max(LOWEST_HZ),
                    hi,
                    if hi <= 10.0 { 120 } else { 300 },
                    None,
                ),
            }
        }
        if let Some(tol) = req.dc_stiffness_tol {
            add(Target::Dc(tol * plant.ks_nm_per_rad), DC_HZ, DC_HZ, 1, None);
        }
        if let Some(rate) = rate_hz {
            for m in 0..pr.models.len() {
                let limit = pr.models[m].variant.felt_damping_limit(req.min_env_damping);
                add(
                    Target::SampledPassivity(limit),
                    1e-3,
                    rate / 2.0 * 0.9999,
                    if m == 0 { 400 } else { 200 },
                    Some(m),
                );
            }
            if let Some(cn) = req.command_noise {
                // Midpoints of a uniform grid in w dt over (0, pi): the discrete H2
                // integral (1/pi) int_0^pi |T|^2 d(w dt) as a mean.
                let grid = (0..NOISE_GRID_POINTS)
                    .map(|i| {
                        let theta = (i as f64 + 0.5) * PI / NOISE_GRID_POINTS as f64;
                        pr.plant_point(theta / pr.dt_s, Some(0))
                    })
                    .collect();
                groups.push(Group {
                    target: Target::CommandNoise(cn.max_du_rms_rad_s),
                    grid,
                    k_index: Vec::new(),
                    model: Some(0),
                });
            }
        }
        pr.groups = groups;
        pr.index_k_points();
        pr
    }

    /// Indexes the controller's distinct grid points: the family's sampled loops share
    /// one grid, on which `K` is evaluated once an iterate instead of once a model.
    fn index_k_points(&mut self) {
        self.k_points.clear();
        let mut index: std::collections::HashMap<(u64, bool), usize> = Default::default();
        for g in self.groups.iter_mut() {
            if matches!(g.target, Target::CommandNoise(_)) {
                continue;
            }
            g.k_index = g
                .grid
                .iter()
                .map(|pp| {
                    *index
                        .entry((pp.w.to_bits(), g.model.is_some()))
                        .or_insert_with(|| {
                            self.k_points.push(pp.at);
                            self.k_points.len() - 1
                        })
                })
                .collect();
        }
    }

    /// Adds frequencies to the sampled-passivity grid of the model of each `variant`
    /// (the nominal plant's: [`PlantVariant::NOMINAL`]): a deficit peak narrower than
    /// the grid's spacing, found by the analysis' denser scan, then has samples of its
    /// own (a cluster of five, 0.2 % apart). Pins of a variant that is not constrained
    /// are ignored.
    pub fn pin_sampled_frequencies(&mut self, pins: &[(PlantVariant, f64)]) {
        let mut changed = false;
        for &(variant, w) in pins {
            let m = if variant == PlantVariant::NOMINAL {
                Some(0)
            } else {
                self.models.iter().position(|m| m.variant == variant)
            };
            let (Some(m), true) = (m, w.is_finite() && w > 0.0) else {
                continue;
            };
            let points: Vec<PlantPoint> = (0..PIN_CLUSTER)
                .map(|i| {
                    let k = i as f64 - (PIN_CLUSTER / 2) as f64;
                    self.plant_point(w * (k * PIN_SPACING).exp(), Some(m))
                })
                .collect();
            for g in self.groups.iter_mut() {
                if matches!(g.target, Target::SampledPassivity(_)) && g.model == Some(m) {
                    g.grid.extend(points.iter().cloned());
                    g.grid.sort_by(|a, b| a.w.total_cmp(&b.w));
                    g.grid.dedup_by(|a, b| a.w == b.w);
                    changed = true;
                }
            }
        }
        if changed {
            self.index_k_points();
        }
    }

    /// The sampled plants constrained, nominal first.
    pub fn variants(&self) -> Vec<PlantVariant> {
        self.models.iter().map(|m| m.variant).collect()
    }

    /// The command-noise target: the RMS change of the command per cycle (rad/s) over
    /// the bound, less 1, and its gradient, from the group's whole grid.
    fn noise_value(&self, g: &Group, bound: f64, theta: &[f64], grad: bool) -> (f64, Vec<f64>) {
        let (sh, sm) = self.noise_sigma;
        let (sh2, sm2) = (sh * sh, sm * sm);
        let n = g.grid.len() as f64;
        let mut s2 = 0.0;
        let mut ds2 = vec![0.0; if grad { theta.len() } else { 0 }];
        for pp in &g.grid {
            // |1 - z^-1|^2 = 2 - 2 cos(w dt): the change from the previous sample.
            let diff = 2.0 - 2.0 * (pp.w * self.dt_s).cos();
            if !grad {
                let k = self.structure.k_at(theta, pp.at);
                for (input, var) in [(4, sh2), (5, sm2)] {
                    let t = loop_value(&pp.p, &k, input, Output::U as usize);
                    s2 += var * t.norm_sqr() * diff / n;
                }
                continue;
            }
            let k = self.structure.eval_with(theta, pp.at, true);
            for (input, var) in [(4, sh2), (5, sm2)] {
                let (t, dt) = loop_transfer(&pp.p, &k, input, Output::U as usize);
                s2 += var * t.norm_sqr() * diff / n;
                for (acc, d) in ds2.iter_mut().zip(&dt) {
                    *acc += var * 2.0 * (t.conj() * d).re * diff / n;
                }
            }
        }
        let h = s2.sqrt();
        let scale = bound * (1.0 - BOUND_MARGIN);
        let g = if grad && h > 0.0 {
            ds2.iter().map(|d| d / (2.0 * h) / scale).collect()
        } else {
            Vec::new()
        };
        (h / scale - 1.0, g)
    }

    /// The targets, in the order of [`Evaluation::per_target`].
    pub fn targets(&self) -> Vec<Target> {
        let mut t: Vec<Target> = self.groups.iter().map(|g| g.target).collect();
        t.push(Target::Stability);
        t
    }

    fn plant_point(&self, w: f64, model: Option<usize>) -> PlantPoint {
        if let Some(m) = model {
            let m = &self.models[m];
            PlantPoint {
                w,
                p: plant_matrix(m.path.siso(w), m.ks, m.zd_ratio),
                we: Complex64::new(1.0, 0.0),
                at: Point::sampled(Complex64::from_polar(1.0, w * self.dt_s), self.dt_s),
            }
        } else {
            PlantPoint {
                w,
                p: plant_matrix(self.cont.siso(w), self.ks, self.zd_ratio),
                we: self.we.siso(w),
                at: Point::continuous(Complex64::new(0.0, w)),
            }
        }
    }

    /// Value (and gradient when `grad`) of `target` at one plant point.
    fn value(&self, target: Target, pp: &PlantPoint, theta: &[f64], grad: bool) -> (f64, Vec<f64>) {
        let Some((i, o)) = target_io(target) else {
            // Neither stability (a spectral abscissa) nor the noise (an integral,
            // [`Self::noise_value`]) is a value at one frequency, and no sample of
            // either is evaluated here; a NaN would make the SQP reject the step.
            return (f64::NAN, Vec::new());
        };
        if !grad {
            let k = self.structure.k_at(theta, pp.at);
            let x = self.scan_value(target, pp, loop_value(&pp.p, &k, i, o));
            return (value_of_scan(target, x), Vec::new());
        }
        let k = self.structure.eval_with(theta, pp.at, true);
        let (t, dt) = loop_transfer(&pp.p, &k, i, o);
        let x = self.scan_value(target, pp, t);
        let slope = scan_slope(target, x);
        let g = self
            .scan_gradient(target, pp, t, &dt)
            .into_iter()
            .map(|g| g * slope)
            .collect();
        (value_of_scan(target, x), g)
    }

    /// A frequency target's value at one plant point with its exact gradient and
    /// Hessian in the parameters: the chain rule through `K(theta)`'s second
    /// derivatives and the loop's linear-fractional dependence on `K` (see
    /// [`loop_hessian`]). `None` for the targets that are no value at a frequency.
    fn value_hessian(
        &self,
        target: Target,
        pp: &PlantPoint,
        theta: &[f64],
    ) -> Option<(f64, Vec<f64>, DMatrix<f64>)> {
        let (i, o) = target_io(target)?;
        let k = self.structure.eval_with(theta, pp.at, true);
        let second = self.structure.second_derivatives(theta, pp.at);
        let lc = LoopCurvature::new(&pp.p, &k, i, o);
        let x = self.scan_value(target, pp, lc.t);
        let gx = self.scan_gradient(target, pp, lc.t, &lc.dt);
        let slope = scan_slope(target, x);
        let g: Vec<f64> = gx.iter().map(|g| g * slope).collect();
        let h = match target {
            Target::Objective | Target::Gain(..) | Target::Dc(_) => {
                // |u| / scale with u = c t: its Hessian is
                // (Re(conj u u_jk) + Re(conj u_j u_k)) / |u| - |u|_j |u|_k / |u|, over scale.
                let (c, scale) = match target {
                    Target::Objective => (pp.we, self.objective_scale),
                    Target::Gain(_, bound) | Target::Dc(bound) => {
                        (Complex64::new(1.0, 0.0), bound * (1.0 - BOUND_MARGIN))
                    }
                    _ => unreachable!("a magnitude target"),
                };
                let u = c * lc.t;
                let a = u.norm();
                let p = theta.len();
                if a > 0.0 {
                    let mut h = lc.re_hessian(u.conj() * c / (a * scale), &second);
                    let v: Vec<Complex64> = lc.dt.iter().map(|d| c * d).collect();
                    for j in 0..p {
                        for l in j..p {
                            let e = (v[j].re * v[l].re + v[j].im * v[l].im) / (a * scale)
                                - gx[j] * gx[l] * scale / a;
                            h[(j, l)] += e;
                            if j != l {
                                h[(l, j)] += e;
                            }
                        }
                    }
                    h
                } else {
                    DMatrix::zeros(p, p)
                }
            }
            _ => {
                // x = Re(t / (j w)) / (r^2 unit) - const, v = asinh(x):
                // v'' = v'(x) x'' - x / (1 + x^2)^(3/2) x' x'.
                let unit = self.deficit_scale(target).1;
                let w = 1.0 / (Complex64::new(0.0, pp.w) * self.r2 * unit);
                let gx = DVector::from_column_slice(&gx);
                let curve = -x / (1.0 + x * x).powf(1.5);
                lc.re_hessian(w, &second) * slope + &gx * gx.transpose() * curve
            }
        };
        Some((value_of_scan(target, x), g, h))
    }

    /// `(limit, unit)` of a passivity target, N s/m: the deficit allowed (less the
    /// margin) and the deficit per unit of the target's value.
    fn deficit_scale(&self, target: Target) -> (f64, f64) {
        let limit = match target {
            Target::SampledPassivity(l) => l * (1.0 - BOUND_MARGIN),
            _ => 0.0,
        };
        (limit, limit.max(PASSIVITY_UNIT_N_S_PER_M))
    }

    /// [`Self::scan_value`] of a target at frequency `w` of its loop (`model`), for the
    /// peak refinement between grid points.
    fn scan_at(&self, target: Target, w: f64, model: Option<usize>, theta: &[f64]) -> f64 {
        let Some((i, o)) = target_io(target) else {
            return f64::NAN;
        };
        let pp = self.plant_point(w, model);
        let k = self.structure.k_at(theta, pp.at);
        self.scan_value(target, &pp, loop_value(&pp.p, &k, i, o))
    }

    /// A frequency target's scan value from its loop transfer `t` at `pp`, increasing
    /// in the target's value ([`value_of_scan`]): the value itself for the objective
    /// and the gains; for passivity the deficit `-Re Zbar / r^2` (with `Z = -t`,
    /// `Zbar = Z / (j w)`, N s/m) less the allowed limit and slack, per unit of the
    /// limit (or of [`PASSIVITY_UNIT_N_S_PER_M`] for strict passivity). The grid scans
    /// find their peaks on it, and map only the peaks.
    fn scan_value(&self, target: Target, pp: &PlantPoint, t: Complex64) -> f64 {
        match target {
            Target::Objective => (t * pp.we).norm() / self.objective_scale,
            Target::Gain(_, bound) | Target::Dc(bound) => {
                t.norm() / (bound * (1.0 - BOUND_MARGIN)) - 1.0
            }
            Target::Passivity | Target::SampledPassivity(_) => {
                let (limit, unit) = self.deficit_scale(target);
                let jw = Complex64::new(0.0, pp.w);
                ((t / jw).re / self.r2 - limit - PASSIVITY_SLACK_N_S_PER_M) / unit
            }
            Target::Stability | Target::CommandNoise(_) => f64::NAN,
        }
    }

    /// The gradient of [`Self::scan_value`] from `t`'s gradient `dt`. At `|t| = 0`
    /// (`e = 0` identically where `Zd = Ks`) a magnitude's gradient is taken as 0.
    fn scan_gradient(
        &self,
        target: Target,
        pp: &PlantPoint,
        t: Complex64,
        dt: &[Complex64],
    ) -> Vec<f64> {
        let mag = |u: Complex64, c: Complex64, scale: f64| -> Vec<f64> {
            let a = u.norm();
            if a > 0.0 {
                dt.iter()
                    .map(|d| (u.conj() * c * d).re / a / scale)
                    .collect()
            } else {
                vec![0.0; dt.len()]
            }
        };
        match target {
            Target::Objective => mag(t * pp.we, pp.we, self.objective_scale),
            Target::Gain(_, bound) | Target::Dc(bound) => {
                mag(t, Complex64::new(1.0, 0.0), bound * (1.0 - BOUND_MARGIN))
            }
            Target::Passivity | Target::SampledPassivity(_) => {
                let unit = self.deficit_scale(target).1;
                let jw = Complex64::new(0.0, pp.w);
                dt.iter().map(|d| (d / jw).re / self.r2 / unit).collect()
            }
            Target::Stability | Target::CommandNoise(_) => Vec::new(),
        }
    }

    /// Decay rate of the slowest closed-loop mode, rad/s: the largest real part of the
    /// continuous loop's poles and, when the sampled constraints are on, `ln |z| / dt`
    /// of each sampled model's largest pole; negative when stable. `None` when the
    /// parameters do not give a loop.
    pub fn slowest_decay(&self, theta: &[f64]) -> Option<f64> {
        self.slowest_part(theta).map(|(a, _)| a)
    }

    /// [`Self::slowest_decay`] and the loop it belongs to (`None`: the continuous one,
    /// else the sampled model's index). Exact where the slowest decay is above
    /// [`SAMPLED_DECAY_FLOOR_RAD_S`]; below it, some value below the floor (the
    /// sampled loops there are only tested, not located).
    fn slowest_part(&self, theta: &[f64]) -> Option<(f64, Option<usize>)> {
        let (k, dk) = self.loops_of(theta)?;
        let mut worst = (self.continuous_decay(&k)?, None);
        if let Some(dk) = &dk {
            for m in 0..self.models.len() {
                // A loop whose poles all decay faster than the slowest so far (or than
                // the floor) is not the slowest: its poles need not be located. The
                // test is made 1e-3 rad/s faster than that: near z = 1 the roots of a
                // polynomial are resolved to about 1e-6 rad/s, and a loop that close
                // is located.
                let bar = worst.0.max(SAMPLED_DECAY_FLOOR_RAD_S) - 1e-3;
                if self.sampled_poles_within(dk, m, bar) {
                    continue;
                }
                let a = self.sampled_decay(dk, m)?;
                if a > worst.0 {
                    worst = (a, Some(m));
                }
            }
        }
        worst.0.is_finite().then_some(worst)
    }

    /// The controller of `theta` and, when the sampled constraints are on, its Tustin
    /// discretization at their rate; `None` when the parameters give no controller.
    fn loops_of(&self, theta: &[f64]) -> Option<(Controller, Option<DiscreteController>)> {
        if theta.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let k = self
            .structure
            .try_controller(theta, "candidate", self.zd_ratio)
            .ok()?;
        let dk = match self.rate_hz {
            Some(rate) => Some(k.try_discrete_at(rate).ok()?),
            None => None,
        };
        Some((k, dk))
    }

    /// The exact slowest decay of one loop: the continuous one (`None`) or a sampled
    /// model's.
    fn decay_of(&self, theta: &[f64], model: Option<usize>) -> Option<f64> {
        let (k, dk) = self.loops_of(theta)?;
        match (model, &dk) {
            (Some(m), Some(dk)) => self.sampled_decay(dk, m),
            _ => self.continuous_decay(&k),
        }
    }

    /// The continuous loop's slowest decay, rad/s: the largest real part of its poles.
    fn continuous_decay(&self, k: &Controller) -> Option<f64> {
        let cl = ClosedLoop::with_zd(&self.plant, k, self.zd_ratio).ok()?;
        let a = cl
            .poles()
            .iter()
            .map(|p| p.re)
            .fold(f64::NEG_INFINITY, f64::max);
        a.is_finite().then_some(a)
    }

    /// True when every pole of sampled model `m`'s loop with `dk` decays faster than
    /// `decay_rad_s`: its characteristic polynomial `D1 D2 Dg - (N1 D2 - N2 D1) Ng`
    /// (`K_i = N_i / D_i`, the path `Ng / Dg`, the loop gain `(K1 - K2) g` of
    /// [`plant_matrix`]) has all its roots inside `|z| < e^{decay dt}`, by the
    /// Schur–Cohn test (`O(n^2)`; false where it cannot tell).
    fn sampled_poles_within(&self, dk: &DiscreteController, m: usize, decay_rad_s: f64) -> bool {
        let chi = self.characteristic_polynomial(dk, m);
        roots_within(&chi, (decay_rad_s * self.dt_s).exp())
    }

    /// The characteristic polynomial of sampled model `m`'s loop with `dk`, highest
    /// power first (see [`Self::sampled_poles_within`]).
    fn characteristic_polynomial(&self, dk: &DiscreteController, m: usize) -> Vec<f64> {
        let (ng, dg) = &self.models[m].path_tf;
        let (n1, d1, n2, d2) = (&dk.k1.num, &dk.k1.den, &dk.k2.num, &dk.k2.den);
        let neg = |p: Vec<f64>| -> Vec<f64> { p.into_iter().map(|c| -c).collect() };
        let gain = poly_add(&poly_mul(n1, d2), &neg(poly_mul(n2, d1)));
        poly_add(&poly_mul(&poly_mul(d1, d2), dg), &neg(poly_mul(&gain, ng)))
    }

    /// Sampled model `m`'s slowest decay with `dk`, `ln |z| / dt` of its largest pole
    /// (a Schur decomposition of the realized loop), rad/s.
    fn sampled_decay(&self, dk: &DiscreteController, m: usize) -> Option<f64> {
        let model = &self.models[m];
        let sl = SampledLoop::from_path(&model.path_ss, model.ks, dk, model.zd_ratio).ok()?;
        let a = sl.sys.spectral_abscissa().ln() / self.dt_s;
        a.is_finite().then_some(a)
    }

    /// Loop stability, continuous and (when on) sampled.
    pub fn is_stable(&self, theta: &[f64]) -> bool {
        self.slowest_decay(theta).is_some_and(|a| a < 0.0)
    }

    /// The stability target's value and its gradient. The gradient of the maximum is
    /// that of the loop attaining it: for a sampled loop, the sensitivity of its
    /// slowest pole `lambda` as a root of the characteristic polynomial,
    /// `d lambda = -(d chi / d theta) / chi'(lambda)` (one eigenvalue problem, and the
    /// controller's exact derivatives at `lambda`); for the continuous loop, or where
    /// that root is (nearly) multiple, forward differences of the located decay (`p`
    /// eigenvalue problems of order ~10).
    /// `decay` and `part` are [`Self::slowest_part`]'s at `theta`.
    fn stability_sample(&self, theta: &[f64], decay: f64, part: Option<usize>) -> Sample {
        let value = decay + STABILITY_MARGIN_RAD_S;
        let grad = part
            .and_then(|m| self.sampled_decay_gradient(theta, m))
            .unwrap_or_else(|| {
                (0..theta.len())
                    .map(|j| {
                        let h = 1e-7 * (1.0 + theta[j].abs());
                        let mut t = theta.to_vec();
                        t[j] += h;
                        let a = self.decay_of(&t, part).unwrap_or(decay + 1.0);
                        (a - decay) / h
                    })
                    .collect()
            });
        Sample {
            target: self.groups.len(),
            w: f64::NAN,
            value,
            grad,
        }
    }

    /// The gradient of sampled model `m`'s slowest decay `ln |lambda| / dt` from the
    /// root sensitivity of its characteristic polynomial (see [`Self::stability_sample`]);
    /// `None` where `chi'(lambda)` is too small to trust (a multiple root).
    fn sampled_decay_gradient(&self, theta: &[f64], m: usize) -> Option<Vec<f64>> {
        let (_, dk) = self.loops_of(theta)?;
        let dk = dk?;
        let model = &self.models[m];
        let sl = SampledLoop::from_path(&model.path_ss, model.ks, &dk, model.zd_ratio).ok()?;
        let lambda = sl
            .sys
            .try_poles()
            .ok()?
            .into_iter()
            .max_by(|a, b| a.norm().total_cmp(&b.norm()))?;
        let chi = self.characteristic_polynomial(&dk, m);
        let n = chi.len() - 1;
        let derivative: Vec<f64> = chi[..n]
            .iter()
            .enumerate()
            .map(|(i, c)| c * (n - i) as f64)
            .collect();
        let slope = polyval(&derivative, lambda);
        // The polynomial's scale: a slope below 1e-8 of it is a (nearly) double root.
        let scale = chi.iter().fold(0.0f64, |a, c| a.max(c.abs()));
        let size = slope.norm();
        if size.is_nan() || size <= 1e-8 * scale {
            return None;
        }
        // At the root, chi = D1 D2 Dg (1 - L) with L = (K1 - K2) Ng / Dg, so
        // d chi / d theta = -D1 D2 Ng d(K1 - K2)/d theta there: the structure's exact
        // parameter derivatives at the Tustin-mapped point of lambda.
        let (ng, _) = &model.path_tf;
        let front = polyval(&dk.k1.den, lambda) * polyval(&dk.k2.den, lambda) * polyval(ng, lambda);
        let k = self
            .structure
            .eval_with(theta, Point::sampled(lambda, self.dt_s), true);
        let grad: Vec<f64> =
            k.dk.iter()
                .map(|d| {
                    let dchi = -front * (d[0] - d[1]);
                    ((-dchi / slope) / lambda).re / self.dt_s
                })
                .collect();
        if grad.iter().any(|g| !g.is_finite()) {
            return None;
        }
        Some(grad)
    }

    /// Evaluates all targets: `None` when the loop is unstable. With `exact`, the grid's
    /// peaks are checked against the Hamiltonian peaks of the closed loop.
    pub fn evaluate(&self, theta: &[f64], exact: bool) -> Option<Evaluation> {
        self.evaluate_with(theta, exact, true)
    }

    /// [`Self::evaluate`] on the grid, without the gradients of the stability sample
    /// (`p` eigenvalue problems) and of the command noise (its whole grid again): for
    /// line-search trials, most of which are rejected. [`Self::accept`] completes an
    /// accepted one.
    pub fn trial(&self, theta: &[f64]) -> Option<Evaluation> {
        self.evaluate_with(theta, false, false)
    }

    /// Completes a [`Self::trial`] evaluation with the stability sample and the command
    /// noise's gradient.
    pub fn accept(&self, theta: &[f64], mut eval: Evaluation) -> Evaluation {
        for s in eval.samples.iter_mut().filter(|s| s.grad.is_empty()) {
            if let Target::CommandNoise(bound) = self.groups[s.target].target {
                s.grad = self
                    .noise_value(&self.groups[s.target], bound, theta, true)
                    .1;
            }
        }
        let decay = eval.per_target[self.groups.len()] - STABILITY_MARGIN_RAD_S;
        if !eval.samples.iter().any(|s| s.target == self.groups.len())
            && decay + STABILITY_MARGIN_RAD_S > -STABILITY_SAMPLE_WITHIN_RAD_S
        {
            eval.samples
                .push(self.stability_sample(theta, decay, eval.slowest_loop));
        }
        eval
    }

    fn evaluate_with(&self, theta: &[f64], exact: bool, stability: bool) -> Option<Evaluation> {
        let (decay, part) = self.slowest_part(theta)?;
        if decay >= 0.0 {
            return None;
        }
        let mut samples = Vec::new();
        let mut per_target = Vec::new();
        let kvals: Vec<[Complex64; 2]> = self
            .k_points
            .iter()
            .map(|&at| self.structure.k_at(theta, at))
            .collect();
        for (gi, g) in self.groups.iter().enumerate() {
            if let Target::CommandNoise(bound) = g.target {
                let (value, grad) = self.noise_value(g, bound, theta, stability);
                per_target.push(value);
                samples.push(Sample {
                    target: gi,
                    w: f64::NAN,
                    value,
                    grad,
                });
                continue;
            }
            // The grid's local maxima (edges included) in the scan value, refined by
            // Brent's method in ln w; only the peaks are mapped to values.
            let (i_in, o_out) = target_io(g.target).expect("a frequency target");
            let vals: Vec<f64> = g
                .grid
                .iter()
                .zip(&g.k_index)
                .map(|(pp, &k)| {
                    self.scan_value(g.target, pp, loop_value(&pp.p, &kvals[k], i_in, o_out))
                })
                .collect();
            let n = vals.len();
            let scan_at = |w: f64| self.scan_at(g.target, w, g.model, theta);
            // The objective's peaks below half its top are dropped below, and not
            // refined. Every constraint peak is: a grid value far below the bound can
            // belong to a sharp peak at it (refining only those within 0.1 of the top
            // or the bound let a 0.9 Ks design through with a family corner's b_def at
            // 1.013 N s/m).
            let grid_top = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let refine = |v: f64| g.target != Target::Objective || v >= 0.5 * grid_top;
            let mut peaks: Vec<(f64, f64)> = Vec::new();
            for i in 0..n {
                let left = i == 0 || vals[i] >= vals[i - 1];
                let right = i == n - 1 || vals[i] >= vals[i + 1];
                if left && right {
                    let (w, v) = if i == 0 || i == n - 1 || !refine(vals[i]) {
                        (g.grid[i].w, vals[i])
                    } else {
                        let at = |j: usize| (g.grid[j].w.ln(), vals[j]);
                        let (u, v) = crate::norms::brent_max(
                            &|u: f64| scan_at(u.exp()),
                            at(i - 1),
                            at(i),
                            at(i + 1),
                            PEAK_TOL_LN_W,
                            PEAK_MAX_EVALUATIONS,
                        );
                        (u.exp(), v)
                    };
                    let (w, v) = if v >= vals[i] {
                        (w, v)
                    } else {
                        (g.grid[i].w, vals[i])
                    };
                    peaks.push((w, v));
                }
            }
            // The exact peak, from the Hamiltonian, guards against one between grid points.
            if exact && let Some(w) = self.exact_peak_frequency(g.target, theta) {
                let v = scan_at(w);
                let best = peaks.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
                if v > best + 1e-7 * best.abs().max(1e-12) {
                    peaks.push((w, v));
                }
            }
            peaks.sort_by(|a, b| b.1.total_cmp(&a.1));
            let top = peaks.first().map(|p| p.1).unwrap_or(f64::NEG_INFINITY);
            per_target.push(value_of_scan(g.target, top));
            // Every local maximum of a constraint is kept: a lightly damped mode can make
            // one far below its bound cross it within a small step (seen for passivity
            // near a 0.15-damped closed-loop pair), and only a sample in the model stops
            // the step from doing so.
            let keep = |v: f64| match g.target {
                Target::Objective => v >= 0.5 * top,
                _ => true,
            };
            // The frequency-domain value is the one used: where the Hamiltonian located a
            // peak its own value can differ in the 5th digit at very low frequency, where
            // the closed-loop realization has nearly cancelling slow modes.
            for &(w, _) in peaks.iter().filter(|p| keep(p.1)).take(12) {
                let (value, grad) =
                    self.value(g.target, &self.plant_point(w, g.model), theta, true);
                samples.push(Sample {
                    target: gi,
                    w,
                    value,
                    grad,
                });
            }
        }
        per_target.push(decay + STABILITY_MARGIN_RAD_S);
        if stability && decay + STABILITY_MARGIN_RAD_S > -STABILITY_SAMPLE_WITHIN_RAD_S {
            samples.push(self.stability_sample(theta, decay, part));
        }
        let objective = per_target[0];
        let violation = per_target[1..]
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        Some(Evaluation {
            objective,
            violation,
            per_target,
            samples,
            slowest_loop: part,
        })
    }

    /// The given samples' targets and frequencies re-evaluated at `theta` (a stability
    /// sample's value only), with their gradients when `grad` (else empty). `at` is the
    /// evaluation at `theta` where there is one: the stability's and the noise's values
    /// (a spectral abscissa, an integral over a whole grid) are then taken from it.
    pub fn resample(
        &self,
        theta: &[f64],
        samples: &[Sample],
        grad: bool,
        at: Option<&Evaluation>,
    ) -> Vec<Sample> {
        samples
            .iter()
            .map(|s| {
                if s.target == self.groups.len() {
                    // The value anew, the gradient kept: a fresh one is the current
                    // evaluation's own stability sample.
                    let value = match at {
                        Some(e) => e.per_target[s.target],
                        None => self.slowest_decay(theta).unwrap_or(1.0) + STABILITY_MARGIN_RAD_S,
                    };
                    return Sample { value, ..s.clone() };
                }
                let g = &self.groups[s.target];
                let (value, grad) = match (g.target, at) {
                    (Target::CommandNoise(_), Some(e)) if !grad => {
                        (e.per_target[s.target], Vec::new())
                    }
                    (Target::CommandNoise(bound), _) => self.noise_value(g, bound, theta, grad),
                    (t, _) => self.value(t, &self.plant_point(s.w, g.model), theta, grad),
                };
                Sample {
                    target: s.target,
                    w: s.w,
                    value,
                    grad,
                }
            })
            .collect()
    }

    /// The Hessian of `sum_j lambda_j f_j` over the given samples (target, frequency,
    /// multiplier) at `theta`, for the SQP's curvature model: each sample's exact
    /// Hessian in the parameters ([`Self::value_hessian`]; differences of the gradient,
    /// `p` gradient evaluations a sample, were a seventh of the synthesis time), plus,
    /// at an interior peak,
    /// the term the peak's own motion adds to the Hessian of `max_w f(theta, w)`:
    /// `-(d grad f / dw)(d grad f / dw)' / f_ww`, positive semidefinite at a maximum
    /// (`f_ww < 0`). A model at fixed frequencies misses it and overestimates the
    /// decrease of a peak that moves. The stability sample is left out (its value is a
    /// spectral abscissa, whose curvature differences cannot resolve).
    ///
    /// `f_ww` and `d grad f / dw` are central differences in `ln w` of half-width
    /// `peak_stencil`: small (1e-4) for the Hessian itself, wider for a curvature that
    /// holds over a step (see [`crate::tune::sqp`]).
    pub fn lagrangian_hessian(
        &self,
        theta: &[f64],
        rows: &[(&Sample, f64)],
        peak_stencil: f64,
    ) -> DMatrix<f64> {
        let p = theta.len();
        let mut h = DMatrix::zeros(p, p);
        for &(s, lambda) in rows {
            // The noise integral's curvature is left out as the stability's is: its
            // model is its gradient alone.
            if lambda <= 1e-12
                || s.target >= self.groups.len()
                || matches!(self.groups[s.target].target, Target::CommandNoise(_))
            {
                continue;
            }
            let g = &self.groups[s.target];
            let pp = self.plant_point(s.w, g.model);
            let Some((v0, _, mut hj)) = self.value_hessian(g.target, &pp, theta) else {
                continue;
            };
            let (lo, hi) = (g.grid[0].w, g.grid[g.grid.len() - 1].w);
            if s.w > lo * 1.001 && s.w < hi / 1.001 {
                let eta = peak_stencil;
                let (vp, gp) = self.value(
                    g.target,
                    &self.plant_point(s.w * eta.exp(), g.model),
                    theta,
                    true,
                );
                let (vm, gm) = self.value(
                    g.target,
                    &self.plant_point(s.w * (-eta).exp(), g.model),
                    theta,
                    true,
                );
                let f_ww = (vp - 2.0 * v0 + vm) / (eta * eta);
                if f_ww < -1e-12 * (1.0 + v0.abs()) {
                    let dg = DVector::from_iterator(
                        p,
                        gp.iter().zip(&gm).map(|(a, b)| (a - b) / (2.0 * eta)),
                    );
                    hj -= &dg * dg.transpose() / f_ww;
                }
            }
            h += hj * lambda;
        }
        h
    }

    /// Where the Hamiltonian puts the peak of a target over its band, for proper loops:
    /// the gain targets' transfers, and for passivity the scattering `S`, whose peak above
    /// 1 is where `Re Zbar` is most negative relative to `|Zbar|`.
    fn exact_peak_frequency(&self, target: Target, theta: &[f64]) -> Option<f64> {
        let kind = match target {
            Target::Objective => SpecKind::E,
            Target::Gain(kind, _) => kind,
            Target::Passivity => SpecKind::Passivity,
            _ => return None,
        };
        let band = self.req.specs().into_iter().find(|s| s.kind == kind)?.band;
        let k = self.structure.controller(theta, "candidate", self.zd_ratio);
        let cl = ClosedLoop::with_zd(&self.plant, &k, self.zd_ratio).ok()?;
        let sys = spec_transfer(&cl, &self.req, kind).ok()?;
        if !sys.is_proper() {
            return None;
        }
        // Keep to the part of the band the grid covers.
        let band = Band {
            lo_rad_s: band.lo_rad_s.max(2.0 * PI * LOWEST_HZ),
            hi_rad_s: band.hi_rad_s,
        };
        let opts = PeakOptions {
            rel_tol: 1e-9,
            ..PeakOptions::default()
        };
        let p = band_peak(&sys.proper, band, &opts).ok()?;
        (p.w_rad_s.is_finite() && p.gain.is_finite()).then_some(p.w_rad_s)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A seeded start with small gains (stable for the open-loop stable plant).
    pub(crate) fn small_random_start(st: Structure) -> Vec<f64> {
        let mut r = crate::rng::SplitMix64::new(5);
        let poles: Vec<f64> = (0..st.start_poles()).map(|_| 0.2 + r.next_f64()).collect();
        let draws: Vec<f64> = (0..st.dim()).map(|_| r.next_f64() - 0.5).collect();
        st.start(&poles, &draws, 0.01)
    }

    #[test]
    fn asinh_agrees_with_the_standard_library() {
        for &x in &[
            0.0, 1e-300, -1e-12, 1e-4, 0.3, -1.0, 7.5, -1e4, 1e149, -1e151, 1e300,
        ] {
            let (ours, std) = (asinh(x), x.asinh());
            assert!(
                (ours - std).abs() <= 4.0 * f64::EPSILON * std.abs(),
                "{x}: {ours} vs {std}"
            );
        }
        assert!(asinh(f64::NAN).is_nan());
    }

    /// The rig profile's 0.6 Ks problem for `order:3`, with the family's vertices.
    fn rig_problem() -> (Structure, Problem) {
        let st = Structure::Order(3);
        let plant = SeaPlant::default();
        let req = Requirements::rig(0.6);
        let variants = req.family.as_ref().unwrap().vertices();
        (
            st,
            Problem::new(st, &plant, 0.6, &req, Some(1000.0), &variants),
        )
    }

    /// A random `st` controller drawn as the synthesis' starts are, with its gain
    /// log-uniform over `[10^lo, 10^(lo + span)]`.
    fn random_controller(
        st: Structure,
        r: &mut crate::rng::SplitMix64,
        lo: f64,
        span: f64,
    ) -> Vec<f64> {
        let poles: Vec<f64> = (0..st.start_poles())
            .map(|_| (4.0 * r.next_f64() - 2.0).exp())
            .collect();
        let draws: Vec<f64> = (0..st.dim()).map(|_| -r.next_f64()).collect();
        st.start(&poles, &draws, 10f64.powf(lo + span * r.next_f64()))
    }

    #[test]
    fn the_screened_slowest_decay_is_the_located_one() {
        // Against locating every loop's poles: the same slowest decay wherever it is
        // above the floor, on random controllers from fast to unstable.
        let (st, pr) = rig_problem();
        let mut r = crate::rng::SplitMix64::new(11);
        let mut above = 0;
        for case in 0..300 {
            let th = random_controller(st, &mut r, -3.0, 3.5);
            let Some((k, Some(dk))) = pr.loops_of(&th) else {
                continue;
            };
            let located = (0..pr.models.len())
                .filter_map(|m| pr.sampled_decay(&dk, m))
                .fold(pr.continuous_decay(&k).unwrap(), f64::max);
            let screened = pr.slowest_part(&th).unwrap().0;
            if located > SAMPLED_DECAY_FLOOR_RAD_S {
                above += 1;
                assert!(
                    (screened - located).abs() <= 1e-9 * (1.0 + located.abs()),
                    "case {case}: screened {screened} vs located {located}"
                );
            } else {
                assert!(
                    screened <= SAMPLED_DECAY_FLOOR_RAD_S,
                    "case {case}: {screened}"
                );
            }
        }
        // Both sides of the floor were exercised.
        assert!(above > 30 && above <= 295, "{above} of 300 above the floor");
    }

    #[test]
    fn the_slowest_pole_sensitivity_matches_differences_of_the_located_decay() {
        let (st, pr) = rig_problem();
        let mut r = crate::rng::SplitMix64::new(3);
        let mut checked = 0;
        for _ in 0..60 {
            let th = random_controller(st, &mut r, -2.0, 2.0);
            let m = (r.next_f64() * pr.models.len() as f64) as usize;
            let Some(decay) = pr.decay_of(&th, Some(m)) else {
                continue;
            };
            let Some(grad) = pr.sampled_decay_gradient(&th, m) else {
                continue;
            };
            // Central differences of the Schur-located decay, an independent route.
            let fd: Vec<f64> = (0..st.dim())
                .map(|j| {
                    let h = 1e-6 * (1.0 + th[j].abs());
                    let (mut tp, mut tm) = (th.clone(), th.clone());
                    tp[j] += h;
                    tm[j] -= h;
                    (pr.decay_of(&tp, Some(m)).unwrap() - pr.decay_of(&tm, Some(m)).unwrap())
                        / (2.0 * h)
                })
                .collect();
            let size = fd.iter().fold(1.0f64, |a, v| a.max(v.abs()));
            for j in 0..st.dim() {
                assert!(
                    (fd[j] - grad[j]).abs() <= 1e-2 * size,
                    "model {m}, decay {decay}, j={j}: differences {} vs sensitivity {}",
                    fd[j],
                    grad[j]
                );
            }
            checked += 1;
        }
        assert!(checked >= 30, "{checked} loops checked");
    }

    #[test]
    fn gradients_match_finite_differences_for_every_target() {
        let st = Structure::Order(2);
        let plant = SeaPlant::default();
        // The rig profile: every kind of target, the family's models among them.
        let req = Requirements::rig(0.6);
        let variants = req.family.as_ref().unwrap().vertices();
        let pr = Problem::new(st, &plant, 0.6, &req, Some(1000.0), &variants);
        assert_eq!(pr.variants().len(), 10);
        let th = small_random_start(st);
        assert!(pr.is_stable(&th));
        for g in &pr.groups {
            if let Target::CommandNoise(bound) = g.target {
                let (_, grad) = pr.noise_value(g, bound, &th, true);
                for j in 0..st.dim() {
                    let h = 1e-6;
                    let (mut tp, mut tm) = (th.clone(), th.clone());
                    tp[j] += h;
                    tm[j] -= h;
                    let fd = (pr.noise_value(g, bound, &tp, false).0
                        - pr.noise_value(g, bound, &tm, false).0)
                        / (2.0 * h);
                    assert!(
                        (fd - grad[j]).abs() <= 1e-5 * (1.0 + fd.abs()),
                        "noise j={j}: {fd} vs {}",
                        grad[j]
                    );
                }
                continue;
            }
            for w in [3.0, 60.0, 700.0] {
                let pp = pr.plant_point(w, g.model);
                let (_, grad) = pr.value(g.target, &pp, &th, true);
                for j in 0..st.dim() {
                    let h = 1e-6;
                    let (mut tp, mut tm) = (th.clone(), th.clone());
                    tp[j] += h;
                    tm[j] -= h;
                    let fd = (pr.value(g.target, &pp, &tp, false).0
                        - pr.value(g.target, &pp, &tm, false).0)
                        / (2.0 * h);
                    assert!(
                        (fd - grad[j]).abs() <= 1e-5 * (1.0 + fd.abs()),
                        "{} w={w} j={j}: {fd} vs {}",
                        g.target.name(),
                        grad[j]
                    );
                }
            }
        }
    }

    /// The exact Hessian of every frequency target against central differences of its
    /// exact gradient (itself checked against differences of the value above), on the
    /// rational structure and the filtered PID, whose filter is the PID's only curvature.
    #[test]
    fn sample_hessians_match_differences_of_the_gradient() {
        let plant = SeaPlant::default();
        let req = Requirements::rig(0.6);
        let variants = req.family.as_ref().unwrap().vertices();
        for st in [Structure::Order(2), Structure::Pidf] {
            let pr = Problem::new(st, &plant, 0.6, &req, Some(1000.0), &variants);
            let th = match st {
                // Rounded from controllers/tuned-pidf-0.6.toml (stable on the family)
                // in the structure's scaled parameters: kp / 1e3, ki / 1e2, kd / 10,
                // ln(tf / 0.01 s).
                Structure::Pidf => vec![-0.99, -1.0, -0.87, (3.8e-5f64 / 0.01).ln()],
                _ => small_random_start(st),
            };
            assert!(pr.is_stable(&th));
            let mut checked = 0;
            for g in &pr.groups {
                for w in [3.0, 60.0, 700.0] {
                    let pp = pr.plant_point(w, g.model);
                    let Some((v, grad, h)) = pr.value_hessian(g.target, &pp, &th) else {
                        assert!(matches!(g.target, Target::CommandNoise(_)));
                        continue;
                    };
                    let (v_ref, grad_ref) = pr.value(g.target, &pp, &th, true);
                    assert!((v - v_ref).abs() <= 1e-12 * (1.0 + v_ref.abs()));
                    assert_eq!(grad, grad_ref);
                    for j in 0..st.dim() {
                        let step = 1e-7 * (1.0 + th[j].abs());
                        let (mut tp, mut tm) = (th.clone(), th.clone());
                        tp[j] += step;
                        tm[j] -= step;
                        let (gp, gm) = (
                            pr.value(g.target, &pp, &tp, true).1,
                            pr.value(g.target, &pp, &tm, true).1,
                        );
                        let scale = h.iter().fold(1.0f64, |a, x| a.max(x.abs()));
                        for l in 0..st.dim() {
                            let fd = (gp[l] - gm[l]) / (2.0 * step);
                            assert!(
                                (fd - h[(j, l)]).abs() <= 1e-5 * scale,
                                "{st} {} w={w} ({j}, {l}): {fd} vs {}",
                                g.target.name(),
                                h[(j, l)]
                            );
                        }
                    }
                    checked += 1;
                }
            }
            assert!(checked >= 3 * 15, "{st}: {checked} samples checked");
        }
    }

    /// The tuner's command-noise integral (a mean over a frequency grid) against the
    /// analysis' exact discrete H2 norm from the Lyapunov equation, for the same
    /// controller: two computations that share only the plant model.
    #[test]
    fn noise_integral_matches_the_exact_h2_norm() {
        let st = Structure::Order(2);
        let plant = SeaPlant::default();
        let req = Requirements::rig(0.6);
        let pr = Problem::new(st, &plant, 0.6, &req, Some(1000.0), &[]);
        let th = small_random_start(st);
        let g = pr
            .groups
            .iter()
            .find(|g| matches!(g.target, Target::CommandNoise(_)))
            .unwrap();
        let Target::CommandNoise(bound) = g.target else {
            unreachable!()
        };
        let v = pr.noise_value(g, bound, &th, false).0;
        let grid = (v + 1.0) * bound * (1.0 - BOUND_MARGIN);
        let k = st.controller(&th, "t", 0.6).discrete_at(1000.0);
        let exact =
            crate::robust::command_noise(&plant, &k, 0.6, &req.command_noise.unwrap().sensors)
                .unwrap()
                .unwrap();
        assert!(
            (grid / exact.du_rms_rad_s - 1.0).abs() < 1e-3,
            "grid {grid} vs exact {}",
            exact.du_rms_rad_s
        );
    }

    #[test]
    fn lagrangian_hessian_is_the_hessian_of_the_moving_peak() {
        // Reference: second differences of the peak function F(theta) = max_w f(theta, w)
        // near an interior peak, each F located anew by golden section. The Hessian at
        // fixed frequency alone would miss the peak-motion term and fail this (it is 0
        // for H[1,1], against 0.024). The differences use steps of 1e-5: at 1e-4 the
        // peak has already moved out of its quadratic range (H[1,1] 0.005).
        let st = Structure::Order(2);
        let plant = SeaPlant::default();
        let req = Requirements::paper(0.6);
        let pr = Problem::new(st, &plant, 0.6, &req, None, &[]);
        let th = small_random_start(st);
        let ev = pr.evaluate(&th, false).expect("a stable start");
        let s = ev
            .samples
            .iter()
            .find(|s| {
                s.target < pr.groups.len() && {
                    let g = &pr.groups[s.target].grid;
                    s.w > g[0].w * 1.01 && s.w < g[g.len() - 1].w / 1.01
                }
            })
            .expect("an interior peak");
        let h = pr.lagrangian_hessian(&th, &[(s, 1.0)], 1e-4);
        let g = &pr.groups[s.target];
        let peak = |t: &[f64]| {
            let f = |w: f64| pr.value(g.target, &pr.plant_point(w, g.model), t, false).0;
            crate::norms::golden_max(&f, s.w / 1.02, s.w * 1.02, 80).1
        };
        let f0 = peak(&th);
        let top = h.amax();
        for (i, j) in [(0, 0), (1, 1), (3, 3), (0, 3), (2, 4)] {
            let hs = 1e-5;
            let (hi, hj) = (hs * th[i].abs().max(1.0), hs * th[j].abs().max(1.0));
            let at = |di: f64, dj: f64| {
                let mut t = th.clone();
                t[i] += di;
                t[j] += dj;
                peak(&t)
            };
            let fd = (at(hi, hj) - at(hi, 0.0) - at(0.0, hj) + f0) / (hi * hj);
            assert!(
                (fd - h[(i, j)]).abs() <= 2e-2 * top,
                "{} at {:.2} rad/s, H[{i},{j}]: {} vs differences {fd}",
                g.target.name(),
                s.w,
                h[(i, j)]
            );
        }
    }

    #[test]
    fn frequency_domain_values_agree_with_the_state_space_analysis() {
        // The paper's controller is not of a tunable structure's exact form, so check a
        // structure's own controller: grid peaks equal the analysis' Hamiltonian peaks.
        let st = Structure::Order(3);
        let plant = SeaPlant::default();
        let req = Requirements::paper(0.6);
        let pr = Problem::new(st, &plant, 0.6, &req, None, &[]);
        let th = st.start(
            &[0.5, 1.0, 2.0, 0.4, 1.5, 3.0],
            &[-0.3, 0.2, -0.1, 0.4],
            0.2,
        );
        let ev = pr.evaluate(&th, true).unwrap();
        let k = st.controller(&th, "t", 0.6);
        let a = crate::analysis::analyze(
            &plant,
            &k,
            0.6,
            &req,
            &crate::analysis::AnalysisOptions::default(),
        )
        .unwrap();
        for (t, v) in pr.targets().iter().zip(&ev.per_target) {
            if let Target::Gain(kind, bound) = t {
                let s = a.specs.iter().find(|s| s.name == *kind).unwrap();
                let peak = (v + 1.0) * bound * (1.0 - BOUND_MARGIN);
                assert!(
                    (peak - s.peak).abs() <= 1e-7 * s.peak,
                    "{}: {peak} vs {}",
                    kind.name(),
                    s.peak
                );
            }
        }
        let e = a.specs.iter().find(|s| s.name == SpecKind::E).unwrap();
        assert!((ev.objective * pr.objective_scale - e.peak).abs() <= 1e-7 * e.peak);
    }
    #[test]
    fn pinned_frequencies_join_the_sampled_deficit_grid() {
        // The paper's 0.6 Ks controller (order:3 holds it), its sampled loop's least
        // damping pinned where the analysis' 4000-point scan finds it.
        let (st, plant, req) = (
            Structure::Order(3),
            SeaPlant::default(),
            Requirements::paper(0.6),
        );
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../controllers/paper-hinf-0.6.toml"
        );
        let k = Controller::from_file(std::path::Path::new(path)).unwrap();
        let th = st.theta_of(&k).unwrap();
        let sm = crate::sampled::analyze_sampled(
            &plant,
            &k.discrete_at(1000.0),
            0.6,
            req.min_env_damping,
            crate::analysis::SAMPLED_GRID_POINTS,
        )
        .unwrap();
        let w0 = 2.0 * PI * sm.b_def_hz;
        let before = Problem::new(st, &plant, 0.6, &req, Some(1000.0), &[]);
        let mut pr = Problem::new(st, &plant, 0.6, &req, Some(1000.0), &[]);
        // A pin on a plant that is not constrained changes nothing.
        let other = PlantVariant {
            gain: 1.25,
            ..PlantVariant::NOMINAL
        };
        pr.pin_sampled_frequencies(&[(other, w0)]);
        assert_eq!(pr.k_points.len(), before.k_points.len());
        pr.pin_sampled_frequencies(&[(PlantVariant::NOMINAL, w0)]);
        let g = pr
            .groups
            .iter()
            .position(|g| matches!(g.target, Target::SampledPassivity(_)) && g.model == Some(0))
            .unwrap();
        let grid = &pr.groups[g].grid;
        assert_eq!(grid.len(), before.groups[g].grid.len() + PIN_CLUSTER);
        assert!(
            grid.windows(2).all(|p| p[0].w < p[1].w),
            "sorted, no duplicates"
        );
        let near = grid
            .iter()
            .filter(|p| (p.w / w0).ln().abs() < 3.0 * PIN_SPACING);
        assert!(near.count() >= PIN_CLUSTER);
        // Every grid point's controller point is its own, after the re-indexing.
        for g in &pr.groups {
            for (p, &i) in g.grid.iter().zip(&g.k_index) {
                assert_eq!(pr.k_points[i], p.at, "{} at {} rad/s", g.target.name(), p.w);
            }
        }
        // Only the pinned target's value may change, and only upward; it is at least
        // the value at the pinned frequency itself.
        let (e0, e1) = (
            before.evaluate(&th, true).unwrap(),
            pr.evaluate(&th, true).unwrap(),
        );
        for (j, (a, b)) in e0.per_target.iter().zip(&e1.per_target).enumerate() {
            if j == g {
                let at_w0 = pr
                    .value(
                        pr.groups[g].target,
                        &pr.plant_point(w0, Some(0)),
                        &th,
                        false,
                    )
                    .0;
                assert!(
                    *b >= a - 1e-12 && *b >= at_w0 - 1e-12,
                    "{a} -> {b}, {at_w0} at w0"
                );
            } else {
                assert_eq!(a, b, "{}", pr.groups[j].target.name());
            }
        }
    }
}
