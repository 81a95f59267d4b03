//! Analysis of a controller against the requirements: the numbers of the paper's
//! Section 4.2, as a typed result. Its table is in [`crate::report`]; its figures are in
//! the `plot` module (cargo feature `plot`).

use std::f64::consts::PI;

use num_complex::Complex64;
use serde::Serialize;

use crate::closed_loop::{ClosedLoop, Input, Output};
use crate::controller::Controller;
use crate::lti::{DiscretizeError, FrequencyResponse, ImproperStateSpace, InterconnectError};
use crate::norms::{Band, Peak, PeakOptions, band_peak_improper, golden_min, log_grid_rad_s};
use crate::plant::SeaPlant;
use crate::requirements::{Requirements, Spec, SpecKind};
use crate::robust::{CommandNoise, FamilyReport, Sensors, check_family, command_noise};
use crate::sampled::{SampledReport, analyze_sampled};
use crate::simulate::{Chirp, simulate_chirp};

/// Grid points of the nominal sampled loop's passivity scan up to Nyquist (0.3 % apart
/// at 1 kHz), refined at its least damping.
pub const SAMPLED_GRID_POINTS: usize = 4000;

/// Options of [`analyze`].
#[derive(Debug, Clone, PartialEq)]
pub struct AnalysisOptions {
    /// The handle motion of the time simulation.
    pub chirp: Chirp,
    /// Step of the time simulation, s.
    pub sim_dt_s: f64,
    /// Peak-gain computation.
    pub peak: PeakOptions,
    /// Points of the logarithmic grid for the phase and real-part scan of `Zbar`.
    pub passivity_grid_points: usize,
    /// Check the sampled loop at this rate (Hz) too; `None` checks it at the rate of the
    /// controller's `[discrete]` table, if it has one.
    pub rate_hz: Option<f64>,
    /// Grid points of each sampled-loop scan of the plant family.
    pub family_grid_points: usize,
}

impl Default for AnalysisOptions {
    fn default() -> Self {
        Self {
            chirp: Chirp::default(),
            sim_dt_s: 1e-4,
            peak: PeakOptions::default(),
            passivity_grid_points: 4000,
            rate_hz: None,
            family_grid_points: 1500,
        }
    }
}

/// Errors of the analysis.
#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    /// The loop could not be formed.
    #[error("cannot close the loop: {0}")]
    Interconnect(#[from] InterconnectError),
    /// The time simulation could not be set up.
    #[error("cannot simulate: {0}")]
    Simulate(#[from] DiscretizeError),
    /// A requirement could not be evaluated.
    #[error("cannot evaluate requirement `{0}`: {1}")]
    Norm(&'static str, crate::norms::NormError),
}

/// A pole of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Pole {
    /// Real part, 1/s.
    pub re: f64,
    /// Imaginary part, rad/s.
    pub im: f64,
    /// Natural frequency, Hz.
    pub wn_hz: f64,
    /// Damping ratio.
    pub zeta: f64,
}

impl From<Complex64> for Pole {
    fn from(p: Complex64) -> Self {
        let wn = p.norm();
        Self {
            re: p.re,
            im: p.im,
            wn_hz: wn / (2.0 * PI),
            zeta: if wn > 0.0 { -p.re / wn } else { 1.0 },
        }
    }
}

/// One requirement evaluated.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpecResult {
    /// Which requirement.
    pub name: SpecKind,
    /// The transfer it bounds.
    pub transfer: &'static str,
    /// Band `[lo, hi]` in Hz (`hi` null for infinity).
    pub band_hz: [Option<f64>; 2],
    /// The bound; null when the requirement is off.
    pub bound: Option<f64>,
    /// The achieved peak over the band.
    pub peak: f64,
    /// Where the peak is, Hz (null for infinity).
    pub peak_hz: Option<f64>,
    /// Met (or not required).
    pub ok: bool,
}

impl SpecResult {
    /// `peak / bound`, the normalized value the synthesis minimizes.
    pub fn ratio(&self) -> Option<f64> {
        self.bound.map(|b| self.peak / b)
    }
}

/// Passivity of the rendered impedance (Colgate & Hogan 1988; paper Section 3.1).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PassivityReport {
    /// `Zbar` positive real: loop stable, `Z(0) >= 0`, and `|S| <= 1 + tol` everywhere.
    pub passive: bool,
    /// `max |S(j w)|`, `S = (Zbar - 1)/(Zbar + 1)`.
    pub scattering_peak: f64,
    /// Where, Hz.
    pub scattering_peak_hz: Option<f64>,
    /// `min Re Zbar / |Zbar|` (the cosine of the phase farthest from 0).
    pub min_re_over_abs: f64,
    /// Where, Hz.
    pub min_re_over_abs_hz: f64,
    /// Phase range of `Zbar(j w)`, degrees.
    pub phase_min_deg: f64,
    /// Phase range of `Zbar(j w)`, degrees.
    pub phase_max_deg: f64,
    /// `min Re Zbar`, Nm s/rad: the most negative damping rendered (0 when passive).
    pub min_re_zbar: f64,
}

/// Result of the chirp simulation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChirpReport {
    /// The motion.
    pub motion: Chirp,
    /// `max |e|`, Nm.
    pub max_abs_e: f64,
    /// `max |omega_d|`, rad/s.
    pub max_abs_u: f64,
}

/// The command noise of [`crate::robust::command_noise`] against its bound.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CommandNoiseCheck {
    /// The figures; `None` when the sampled loop is unstable.
    pub noise: Option<CommandNoise>,
    /// The sensors assumed.
    pub sensors: Sensors,
    /// The bound on the RMS change per cycle, rad/s; `None` when not required.
    pub max_du_rms_rad_s: Option<f64>,
    /// Within the bound (or not required).
    pub ok: bool,
}

/// Everything `sea-synth analyze` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Analysis {
    /// Controller name.
    pub controller: String,
    /// Desired stiffness ratio analysed.
    pub zd_ratio: f64,
    /// All requirements met, loop stable and passive.
    pub ok: bool,
    /// Closed-loop stability.
    pub stable: bool,
    /// The pole with the largest real part.
    pub slowest_pole: Option<Pole>,
    /// All closed-loop poles.
    pub poles: Vec<Pole>,
    /// Passivity.
    pub passive: bool,
    /// Passivity details.
    pub passivity: PassivityReport,
    /// `Z(0) / Ks`: the rendered DC stiffness (should equal `zd_ratio`).
    pub dc_stiffness_ratio: Option<f64>,
    /// The DC-stiffness requirement `|Z(0)/Ks - Zd/Ks| <= tol` (the requirements'
    /// `dc_stiffness_tol`, a fraction of `Ks`): met, or not required (`None`).
    pub dc_stiffness_ok: bool,
    /// `max |T_{phi_h e}|` over `[0, w_e]`, Nm/rad: the unweighted error.
    pub error_peak_unweighted: f64,
    /// Where, Hz.
    pub error_peak_hz: Option<f64>,
    /// The requirements.
    pub specs: Vec<SpecResult>,
    /// The time simulation (absent for an unstable loop).
    pub chirp: Option<ChirpReport>,
    /// The sampled loop at the rate it runs at, with its one-sample delay.
    pub sampled: Option<SampledReport>,
    /// What the sensors do to the command (sampled loop, nominal plant): against the
    /// requirements' bound when they have one, else with the rig's default sensors and
    /// reported only.
    pub command_noise: Option<CommandNoiseCheck>,
    /// The sampled loop on every plant of the family (the requirements', else the
    /// default family, reported only).
    pub family: Option<FamilyReport>,
    /// The requirements used.
    pub requirements: Requirements,
}

fn hz(w: f64) -> Option<f64> {
    w.is_finite().then_some(w / (2.0 * PI))
}

/// The closed-loop transfer a requirement bounds.
pub fn spec_transfer(
    cl: &ClosedLoop,
    req: &Requirements,
    kind: SpecKind,
) -> Result<ImproperStateSpace, InterconnectError> {
    Ok(match kind {
        SpecKind::Passivity => cl.scattering()?.into(),
        SpecKind::E => cl.weighted_error(&req.weight_e)?,
        SpecKind::U => cl.transfer(Input::PhiH, Output::U),
        SpecKind::D => cl.transfer(Input::D, Output::TauH),
        SpecKind::Du => cl.transfer(Input::D, Output::U),
        SpecKind::N => cl.transfer(Input::N, Output::TauH),
        SpecKind::Nu => cl.transfer(Input::N, Output::U),
    })
}

fn passivity_scan(
    cl: &ClosedLoop,
    points: usize,
) -> Result<(f64, f64, f64, f64, f64), InterconnectError> {
    let fr = FrequencyResponse::new(&cl.zbar()?);
    let grid = log_grid_rad_s(1e-3, 1e5, points);
    let ratio = |w: f64| {
        let z = fr.siso(w);
        z.re / z.norm()
    };
    let (mut rmin, mut w_rmin) = (f64::INFINITY, grid[0]);
    let (mut pmin, mut pmax) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut re_min = f64::INFINITY;
    for &w in &grid {
        let z = fr.siso(w);
        let r = z.re / z.norm();
        if r < rmin {
            rmin = r;
            w_rmin = w;
        }
        let ph = z.arg().to_degrees();
        pmin = pmin.min(ph);
        pmax = pmax.max(ph);
        re_min = re_min.min(z.re);
    }
    // Refine the minimum between its grid neighbours by golden section.
    let i = grid.iter().position(|&w| w == w_rmin).unwrap_or(0);
    let (a, b) = (grid[i.saturating_sub(1)], grid[(i + 1).min(grid.len() - 1)]);
    let (w_ref, r_ref) = golden_min(&ratio, a, b, 80);
    if r_ref < rmin {
        rmin = r_ref;
        w_rmin = w_ref;
    }
    Ok((rmin, w_rmin, pmin, pmax, re_min.min(0.0)))
}

/// The peak of one requirement's transfer over its band, as [`analyze`] finds it:
/// what the synthesis needs of a result before it sets the error bound to report.
pub fn spec_peak(
    plant: &SeaPlant,
    controller: &Controller,
    zd_ratio: f64,
    req: &Requirements,
    kind: SpecKind,
    opts: &AnalysisOptions,
) -> Result<Option<f64>, AnalysisError> {
    let cl = ClosedLoop::with_zd(plant, controller, zd_ratio)?;
    req.specs()
        .into_iter()
        .find(|s| s.kind == kind)
        .map(|spec| band_peak_of(&cl, req, &spec, opts).map(|p| p.gain))
        .transpose()
}

fn band_peak_of(
    cl: &ClosedLoop,
    req: &Requirements,
    spec: &Spec,
    opts: &AnalysisOptions,
) -> Result<Peak, AnalysisError> {
    let sys = spec_transfer(cl, req, spec.kind)?;
    band_peak_improper(&sys, spec.band, &opts.peak)
        .map_err(|e| AnalysisError::Norm(spec.kind.name(), e))
}

/// Analyses `controller` on `plant` against `req` at stiffness `zd_ratio`.
pub fn analyze(
    plant: &SeaPlant,
    controller: &Controller,
    zd_ratio: f64,
    req: &Requirements,
    opts: &AnalysisOptions,
) -> Result<Analysis, AnalysisError> {
    let cl = ClosedLoop::with_zd(plant, controller, zd_ratio)?;
    let mut poles: Vec<Pole> = cl.poles().into_iter().map(Pole::from).collect();
    poles.sort_by(|a, b| b.re.total_cmp(&a.re).then(a.im.total_cmp(&b.im)));
    let stable = poles.iter().all(|p| p.re < 0.0);
    let slowest_pole = poles.first().copied();
    let dc_stiffness_ratio = cl.dc_stiffness_ratio();

    let mut specs = Vec::new();
    for spec in req.specs() {
        let peak = band_peak_of(&cl, req, &spec, opts)?;
        let slack = if spec.kind == SpecKind::Passivity {
            req.passivity_tol
        } else {
            0.0
        };
        let ok = spec.bound.is_none_or(|b| peak.gain <= b + slack);
        specs.push(SpecResult {
            name: spec.kind,
            transfer: spec.kind.transfer(),
            band_hz: [hz(spec.band.lo_rad_s), hz(spec.band.hi_rad_s)],
            bound: spec.bound,
            peak: peak.gain,
            peak_hz: hz(peak.w_rad_s),
            ok,
        });
    }

    let (min_re_over_abs, w_min, phase_min_deg, phase_max_deg, min_re_zbar) =
        passivity_scan(&cl, opts.passivity_grid_points)?;
    let scattering = &specs[0];
    let passive = stable && dc_stiffness_ratio.is_some_and(|z| z >= -1e-9) && scattering.ok;
    let passivity = PassivityReport {
        passive,
        scattering_peak: scattering.peak,
        scattering_peak_hz: scattering.peak_hz,
        min_re_over_abs,
        min_re_over_abs_hz: w_min / (2.0 * PI),
        phase_min_deg,
        phase_max_deg,
        min_re_zbar,
    };
    specs[0].ok = passive;

    let e_band = Band::up_to(2.0 * PI * req.w_e_hz);
    let e_peak = band_peak_improper(&cl.transfer(Input::PhiH, Output::E), e_band, &opts.peak)
        .map_err(|e| AnalysisError::Norm("e (unweighted)", e))?;

    let chirp = if stable {
        let r = simulate_chirp(&cl, &opts.chirp, opts.sim_dt_s)?;
        Some(ChirpReport {
            motion: opts.chirp,
            max_abs_e: r.max_abs_e(),
            max_abs_u: r.max_abs_omega_d(),
        })
    } else {
        None
    };

    let rate = opts
        .rate_hz
        .or(controller.discrete.as_ref().map(|d| d.rate_hz));
    let sampled = rate
        .map(|r| {
            analyze_sampled(
                plant,
                &controller.discrete_at(r),
                zd_ratio,
                req.min_env_damping,
                SAMPLED_GRID_POINTS,
            )
        })
        .transpose()?;

    let (command_noise, family) = match rate {
        Some(r) => {
            let k = controller.discrete_at(r);
            let bound = req.command_noise;
            let sensors = bound.map(|b| b.sensors).unwrap_or_default();
            let noise = command_noise(plant, &k, zd_ratio, &sensors)?;
            let max_du_rms_rad_s = bound.map(|b| b.max_du_rms_rad_s);
            let noise_ok = match (max_du_rms_rad_s, noise) {
                (None, _) => true,
                (Some(b), Some(n)) => n.du_rms_rad_s <= b,
                (Some(_), None) => false,
            };
            let fam = req.family.clone().unwrap_or_default();
            let mut report = check_family(
                plant,
                &k,
                zd_ratio,
                &fam.dense(),
                req.min_env_damping,
                opts.family_grid_points,
            )?;
            // Reported, not required, under a profile without a family.
            report.ok |= req.family.is_none();
            (
                Some(CommandNoiseCheck {
                    noise,
                    sensors,
                    max_du_rms_rad_s,
                    ok: noise_ok,
                }),
                Some(report),
            )
        }
        None => (None, None),
    };

    let dc_stiffness_ok = req.dc_stiffness_tol.is_none_or(|tol| {
        dc_stiffness_ratio.is_some_and(|z| (z - zd_ratio).abs() <= tol * (1.0 + 1e-9))
    });
    let ok = stable
        && passive
        && dc_stiffness_ok
        && specs.iter().all(|s| s.ok)
        && sampled.as_ref().is_none_or(|s| s.ok)
        && command_noise.as_ref().is_none_or(|c| c.ok)
        && family.as_ref().is_none_or(|f| f.ok);
    Ok(Analysis {
        controller: controller.name.clone(),
        zd_ratio,
        ok,
        stable,
        slowest_pole,
        poles,
        passive,
        passivity,
        dc_stiffness_ratio,
        dc_stiffness_ok,
        error_peak_unweighted: e_peak.gain,
        error_peak_hz: hz(e_peak.w_rad_s),
        specs,
        chirp,
        sampled,
        command_noise,
        family,
        requirements: req.clone(),
    })
}

/// The frequency responses of the paper's Fig. 5 (a)-(f), for plotting.
#[derive(Debug, Clone, PartialEq)]
pub struct Fig5Curves {
    /// Frequencies, Hz.
    pub f_hz: Vec<f64>,
    /// (a) `|T_{phi_h e~}|`.
    pub weighted_error: Vec<f64>,
    /// (b) `|T_{phi_h u}|`.
    pub control: Vec<f64>,
    /// (c) `|T_{d tau_h}|`.
    pub disturbance: Vec<f64>,
    /// (d) `|T_{n tau_h}|`.
    pub noise: Vec<f64>,
    /// (e) `|(Zbar - 1)/(Zbar + 1)|`.
    pub scattering: Vec<f64>,
    /// (f) `|Zbar|`, Nm s/rad.
    pub zbar_mag: Vec<f64>,
    /// (f) phase of `Zbar`, degrees.
    pub zbar_phase_deg: Vec<f64>,
    /// (f) `|Zbar_d| = Zd / w`, the desired impedance.
    pub zbar_d_mag: Vec<f64>,
}

/// Evaluates the curves of Fig. 5 on a logarithmic grid from `lo_hz` to `hi_hz`.
pub fn fig5_curves(
    plant: &SeaPlant,
    controller: &Controller,
    zd_ratio: f64,
    req: &Requirements,
    lo_hz: f64,
    hi_hz: f64,
    points: usize,
) -> Result<Fig5Curves, InterconnectError> {
    let cl = ClosedLoop::with_zd(plant, controller, zd_ratio)?;
    let grid = log_grid_rad_s(lo_hz, hi_hz, points);
    let mag = |sys: ImproperStateSpace| {
        let fr = FrequencyResponse::improper(&sys);
        grid.iter().map(|&w| fr.siso(w).norm()).collect::<Vec<_>>()
    };
    let zbar = FrequencyResponse::new(&cl.zbar()?);
    let zvals: Vec<Complex64> = grid.iter().map(|&w| zbar.siso(w)).collect();
    let zd = zd_ratio * plant.ks_nm_per_rad;
    Ok(Fig5Curves {
        f_hz: grid.iter().map(|w| w / (2.0 * PI)).collect(),
        weighted_error: mag(spec_transfer(&cl, req, SpecKind::E)?),
        control: mag(spec_transfer(&cl, req, SpecKind::U)?),
        disturbance: mag(spec_transfer(&cl, req, SpecKind::D)?),
        noise: mag(spec_transfer(&cl, req, SpecKind::N)?),
        scattering: mag(spec_transfer(&cl, req, SpecKind::Passivity)?),
        zbar_mag: zvals.iter().map(|z| z.norm()).collect(),
        zbar_phase_deg: zvals.iter().map(|z| z.arg().to_degrees()).collect(),
        zbar_d_mag: grid.iter().map(|w| zd / w).collect(),
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::controller::Channel;
    use crate::lti::{Domain, TransferFunction};

    #[test]
    fn a_flat_interior_peak_just_above_the_band_edge_is_found() {
        // A 0 Ks controller of the SLSQP peer (bench/tune_peer_slsqp.py, rig profile),
        // whose weighted error peaks at 2.147 Hz only 1.6e-4 above its value at the 6 Hz
        // band edge; the Hamiltonian's two crossings around that flat peak are nearly
        // double, and the peak search once reported the band edge.
        let tf = |num: &[f64], den: &[f64]| {
            Channel::Rational(TransferFunction::new(num, den, Domain::Continuous).unwrap())
        };
        let k = Controller::new(
            "flat peak",
            0.0,
            tf(
                &[
                    26263.58572216321,
                    66546047.28015158,
                    15785292594.889853,
                    -7652162654384.706,
                ],
                &[
                    1.0,
                    2800.5400123718186,
                    4948386.104788968,
                    433433260.74710006,
                ],
            ),
            tf(
                &[
                    7175.031023148722,
                    -30761116.373504337,
                    -14521959278.149525,
                    -18604977887136.99,
                ],
                &[1.0, 28936.744607765035, 12514431.7274509, 988002987.2664977],
            ),
        );
        let plant = SeaPlant::default();
        let req = Requirements::paper(0.0);
        let opts = AnalysisOptions::default();
        let peak = spec_peak(&plant, &k, 0.0, &req, SpecKind::E, &opts)
            .unwrap()
            .unwrap();
        // Independent of the peak search: the largest of 20,000 log-spaced points.
        let cl = ClosedLoop::with_zd(&plant, &k, 0.0).unwrap();
        let fr = FrequencyResponse::improper(&spec_transfer(&cl, &req, SpecKind::E).unwrap());
        let grid_max = log_grid_rad_s(1e-5, req.w_e_hz, 20_000)
            .iter()
            .map(|&w| fr.sigma_max(w))
            .fold(0.0, f64::max);
        assert!(grid_max > 0.02955, "the interior peak: {grid_max}");
        assert!(
            peak >= grid_max * (1.0 - 1e-9),
            "peak {peak} below the grid's {grid_max}"
        );
    }
}
