//! Design against a baseline: the controller being replaced (by default the paper's
//! passivity-based PID, eq. 13) sets, from its own analysis at the same stiffness, the
//! command the new design may use.
//!
//! The paper's Table 2 claims the H-infinity design has "smaller maximal error, SSE,
//! maximal desired velocity and larger SNR" than the PID (Sec. 4.3). The error is the
//! synthesis' objective (the weighted error, eq. 7); the command is not, and a design
//! free to spend the rig profile's `gamma_2` and noise budget does (the shipped 0.6 Ks
//! design used 15.9 rad/s against the PID's 12.2 on the simulated rig). So the
//! baseline's figures become bounds: `gamma_2` (eq. 9's band `[0, w_u]`) at most
//! `command_peak_share` of the baseline's `max |T_phi_u|` there, and the command
//! noise's RMS change per cycle (eq. 12 through the sampled loop,
//! [`crate::robust::command_noise`]) at most `noise_share` of the baseline's.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::analysis::{AnalysisError, AnalysisOptions, analyze};
use crate::closed_loop::ClosedLoop;
use crate::controller::Controller;
use crate::plant::SeaPlant;
use crate::requirements::{CommandNoiseBound, Requirements, SpecKind};
use crate::robust::command_noise;
use crate::simulate::{Chirp, simulate_chirp};
use crate::toml_file::FileError;

/// The paper's PID (eq. 13), the rig profile's default baseline.
pub const PAPER_PID_TOML: &str = include_str!("../../controllers/paper-pid.toml");

/// The least command-peak cap, as a share of the profile's `gamma_2` (1.76 rad/s per rad
/// under the rig profile): a baseline that commands (nearly) nothing, the PID at
/// `Zd = Ks` (its `|T_phi_u|` is 0 there: the motor holds still), does not forbid the
/// command the noise and the model error need. Below the caps at the paper's
/// stiffnesses (2.75 at 0.9 Ks).
pub const MIN_COMMAND_CAP_SHARE: f64 = 0.05;

/// Why a baseline cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    /// Its file.
    #[error(transparent)]
    File(#[from] FileError),
    /// Its analysis.
    #[error("analysing the baseline {0}: {1}")]
    Analysis(String, AnalysisError),
    /// An unstable baseline has no figures to beat.
    #[error("the baseline {0} does not give a stable loop at Zd = {1} Ks")]
    Unstable(String, f64),
}

/// The figures of the paper's Table 2 a controller is predicted to reach on the paper's
/// chirp (0-6 Hz, 1 rad, 10 s) at the loop rate: the continuous loop's response for
/// the error and the command, the sampled loop's sensor noise for the SNR.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Table2Prediction {
    /// `max |e|`, Nm.
    pub max_abs_e: f64,
    /// `sum e[k]^2` over the samples at the loop rate, (Nm)^2 (noise-free).
    pub sse: f64,
    /// `max |omega_d|`, rad/s (noise-free).
    pub max_abs_omega_d: f64,
    /// `10 log10(mean omega_d^2 / noise^2)`: the chirp's command against the RMS of the
    /// command noise the sensors cause (nearly all of it above the metric's 20 Hz).
    pub snr_db: f64,
    /// The command noise's RMS, rad/s.
    pub noise_rms_rad_s: f64,
    /// Its RMS change per cycle, rad/s.
    pub du_rms_rad_s: f64,
}

/// Predicts [`Table2Prediction`] for `k` at `zd_ratio`, sampled at `rate_hz`, with the
/// sensors of `req` (the rig's default sensors when it bounds no noise).
pub fn predict_table2(
    plant: &SeaPlant,
    k: &Controller,
    zd_ratio: f64,
    req: &Requirements,
    rate_hz: f64,
) -> Result<Option<Table2Prediction>, AnalysisError> {
    let cl = ClosedLoop::with_zd(plant, k, zd_ratio)?;
    if !cl.poles().iter().all(|p| p.re < 0.0) {
        return Ok(None);
    }
    let r = simulate_chirp(&cl, &Chirp::default(), 1.0 / rate_hz)?;
    let sensors = req.command_noise.map(|c| c.sensors).unwrap_or_default();
    let Some(noise) = command_noise(plant, &k.discrete_at(rate_hz), zd_ratio, &sensors)? else {
        return Ok(None);
    };
    let n = r.omega_d.len().max(1) as f64;
    let signal = r.omega_d.iter().map(|u| u * u).sum::<f64>() / n;
    Ok(Some(Table2Prediction {
        max_abs_e: r.max_abs_e(),
        sse: r.e.iter().map(|e| e * e).sum(),
        max_abs_omega_d: r.max_abs_omega_d(),
        snr_db: 10.0 * (signal / noise.u_rms_rad_s.powi(2)).log10(),
        noise_rms_rad_s: noise.u_rms_rad_s,
        du_rms_rad_s: noise.du_rms_rad_s,
    }))
}

/// The baseline's controller: its file, or the built-in paper's PID.
pub fn load(file: Option<&Path>) -> Result<Controller, BaselineError> {
    Ok(match file {
        Some(f) => Controller::from_file(f)?,
        None => {
            Controller::from_text(&PathBuf::from("controllers/paper-pid.toml"), PAPER_PID_TOML)?
        }
    })
}

/// What a baseline sets, from its own analysis at the stiffness.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BaselineFigures {
    /// Its name.
    pub name: String,
    /// `max |T_phi_u|` on `[0, w_u]`, rad/s per rad.
    pub command_peak: f64,
    /// The per-cycle command noise through the sampled loop, rad/s RMS.
    pub du_rms_rad_s: f64,
    /// The unweighted error peak on `[0, w_e]`, Nm/rad.
    pub error_peak: f64,
    /// The weighted error peak (its gamma_1).
    pub weighted_error_peak: f64,
    /// Its predicted Table 2 figures.
    pub table2: Option<Table2Prediction>,
    /// `gamma_2` before and after the cap.
    pub gamma_2: [f64; 2],
    /// The noise bound before (`None`: unbounded) and after the cap, rad/s.
    pub max_du_rms_rad_s: [Option<f64>; 2],
}

/// Applies `req.baseline` (nothing when `None`): analyses the baseline at `zd_ratio`
/// and `rate_hz` under `req` without its baseline, caps `req.gamma_2` and the command
/// noise bound by its shares of the baseline's figures, and records the figures in
/// `req.baseline`.
pub fn apply(
    plant: &SeaPlant,
    req: &mut Requirements,
    zd_ratio: f64,
    rate_hz: f64,
) -> Result<Option<BaselineFigures>, BaselineError> {
    let Some(mut spec) = req.baseline.clone() else {
        return Ok(None);
    };
    let k = load(spec.file.as_deref())?;
    let mut own = req.clone();
    own.baseline = None;
    let opts = AnalysisOptions {
        rate_hz: Some(rate_hz),
        ..AnalysisOptions::default()
    };
    let a = analyze(plant, &k, zd_ratio, &own, &opts)
        .map_err(|e| BaselineError::Analysis(k.name.clone(), e))?;
    let du = a
        .command_noise
        .as_ref()
        .and_then(|c| c.noise)
        .map(|n| n.du_rms_rad_s);
    let (Some(du), true) = (du, a.stable) else {
        return Err(BaselineError::Unstable(k.name.clone(), zd_ratio));
    };
    let peak = |kind: SpecKind| {
        a.specs
            .iter()
            .find(|s| s.name == kind)
            .map_or(f64::NAN, |s| s.peak)
    };
    let command_peak = peak(SpecKind::U);
    let u_cap = (spec.command_peak_share * command_peak).max(MIN_COMMAND_CAP_SHARE * req.gamma_2);
    let gamma_2 = [req.gamma_2, req.gamma_2.min(u_cap)];
    req.gamma_2 = gamma_2[1];
    let before = req.command_noise.map(|c| c.max_du_rms_rad_s);
    let cap = spec.noise_share * du;
    let mut c = req.command_noise.unwrap_or(CommandNoiseBound {
        max_du_rms_rad_s: cap,
        ..CommandNoiseBound::default()
    });
    c.max_du_rms_rad_s = c.max_du_rms_rad_s.min(cap);
    req.command_noise = Some(c);
    spec.name = Some(k.name.clone());
    spec.command_peak = Some(command_peak);
    spec.du_rms_rad_s = Some(du);
    spec.error_peak = Some(a.error_peak_unweighted);
    req.baseline = Some(spec);
    let table2 = predict_table2(plant, &k, zd_ratio, &own, rate_hz)
        .map_err(|e| BaselineError::Analysis(k.name.clone(), e))?;
    Ok(Some(BaselineFigures {
        name: k.name,
        command_peak,
        du_rms_rad_s: du,
        error_peak: a.error_peak_unweighted,
        weighted_error_peak: peak(SpecKind::E),
        table2,
        gamma_2,
        max_du_rms_rad_s: [before, Some(c.max_du_rms_rad_s)],
    }))
}

/// The two controllers' predicted Table 2 figures side by side, as `tune` prints them,
/// with the ordering of each (the paper's claim: smaller max |e|, SSE, max |omega_d|,
/// larger SNR).
pub fn side_by_side(ours: &Table2Prediction, base: &Table2Prediction, base_name: &str) -> String {
    let row = |name: &str, a: f64, b: f64, better: bool, digits: usize| {
        format!(
            "  {name:<24} {a:>10.digits$} {b:>10.digits$}  {}\n",
            if better { "better" } else { "NOT better" }
        )
    };
    let mut s = format!(
        "predicted Table 2 (0-6 Hz chirp of 1 rad, 10 s; noise-free loop, SNR from the sensors' noise)\n  {:<24} {:>10} {:>10}\n",
        "", "this", "baseline"
    );
    s += &row(
        "max |e| (Nm)",
        ours.max_abs_e,
        base.max_abs_e,
        ours.max_abs_e < base.max_abs_e,
        4,
    );
    s += &row("SSE ((Nm)^2)", ours.sse, base.sse, ours.sse < base.sse, 4);
    s += &row(
        "max |omega_d| (rad/s)",
        ours.max_abs_omega_d,
        base.max_abs_omega_d,
        ours.max_abs_omega_d < base.max_abs_omega_d,
        2,
    );
    s += &row(
        "SNR of omega_d (dB)",
        ours.snr_db,
        base.snr_db,
        ours.snr_db > base.snr_db,
        1,
    );
    s += &row(
        "noise du per cycle (rad/s)",
        ours.du_rms_rad_s,
        base.du_rms_rad_s,
        ours.du_rms_rad_s < base.du_rms_rad_s,
        3,
    );
    s += &format!("  (baseline: {base_name})\n");
    s
}
