//! The loop as it runs on the rig: sampled at the loop rate, with the command applied
//! one sample late (the drive takes the RPDO received before a SYNC at that SYNC).
//!
//! Model: `G1` under a zero-order hold, `delay_samples` unit delays on the command, the
//! discrete controller of [`DiscreteController`], and the spring term `-Ks phi_h`
//! acting directly on the sampled hand angle. The hand moves in continuous time, so the
//! impedance it feels at `w` is `Z(e^{j w dt})` against its velocity `j w phi_h`:
//! `Zbar(w) = Z(e^{j w dt}) / (j w)`, whose real part is the damping the loop renders.
//! Where it is negative the loop feeds energy back; a hand adding at least
//! `b_def = max(-Re Zbar) / r^2` (N s/m at the handle) of damping keeps the coupled
//! system dissipative (Colgate & Schenkel, 1997, treat the same trade-off for haptic
//! displays).

use std::f64::consts::PI;

use nalgebra::DMatrix;
use num_complex::Complex64;
use serde::Serialize;

use crate::closed_loop::{Input, Output, generalized_plant_with};
use crate::controller::DiscreteController;
use crate::lti::{Discretization, Domain, FrequencyResponse, InterconnectError, StateSpace};
use crate::norms::{golden_min, log_grid_rad_s};
use crate::plant::SeaPlant;

/// A passivity deficit below this counts as none, N s/m: 1 mN s/m, a thousandth of the
/// default margin, is numerical (the rendered spring is lossless, so `Re Zbar` sits at
/// zero over wide bands), not a physical energy source.
pub const DAMPING_TOL_N_S_PER_M: f64 = 1e-3;

/// A chain of `n` unit delays, `z^-n`, at period `dt_s`.
pub fn delay(n: u32, dt_s: f64) -> StateSpace {
    let n = n as usize;
    let domain = Domain::Discrete { dt_s };
    if n == 0 {
        return StateSpace::gain(DMatrix::from_element(1, 1, 1.0), domain);
    }
    let mut a = DMatrix::zeros(n, n);
    for i in 1..n {
        a[(i, i - 1)] = 1.0;
    }
    let mut b = DMatrix::zeros(n, 1);
    b[(0, 0)] = 1.0;
    let mut c = DMatrix::zeros(1, n);
    c[(0, n - 1)] = 1.0;
    StateSpace {
        a,
        b,
        c,
        d: DMatrix::zeros(1, 1),
        domain,
    }
}

/// The sampled path from command to torque: `delay_samples` unit delays, then `G1`
/// under a zero-order hold at period `dt_s`.
pub fn sampled_path(
    plant: &SeaPlant,
    dt_s: f64,
    delay_samples: u32,
) -> Result<StateSpace, InterconnectError> {
    let g1 = plant
        .g1_state_space()
        .discretize(dt_s, Discretization::Zoh)
        .map_err(|e| InterconnectError::Size(e.to_string()))?;
    delay(delay_samples, dt_s).series(&g1)
}

/// The sampled closed loop `[phi_h, d, n] -> [tau_h, e, u]`.
#[derive(Debug, Clone)]
pub struct SampledLoop {
    /// The discrete loop.
    pub sys: StateSpace,
    /// Period, s.
    pub dt_s: f64,
    /// `Ks`, Nm/rad.
    pub ks_nm_per_rad: f64,
}

impl SampledLoop {
    /// Closes the sampled plant with `k` for a desired stiffness `zd_ratio`.
    pub fn new(
        plant: &SeaPlant,
        k: &DiscreteController,
        zd_ratio: f64,
    ) -> Result<Self, InterconnectError> {
        let path = sampled_path(plant, k.dt_s(), k.delay_samples)?;
        Self::from_path(&path, plant.ks_nm_per_rad, k, zd_ratio)
    }

    /// Closes a sampled path of [`sampled_path`] (of a plant with spring `ks`) with `k`.
    pub fn from_path(
        path: &StateSpace,
        ks_nm_per_rad: f64,
        k: &DiscreteController,
        zd_ratio: f64,
    ) -> Result<Self, InterconnectError> {
        let p = generalized_plant_with(path, ks_nm_per_rad, zd_ratio);
        let sys = p.lft_lower(&k.realize()?, 2, 1)?;
        Ok(Self {
            sys,
            dt_s: k.dt_s(),
            ks_nm_per_rad,
        })
    }

    /// `Z(e^{j w dt})`, prepared for evaluation at many frequencies.
    pub fn impedance(&self) -> FrequencyResponse {
        FrequencyResponse::new(
            &self
                .sys
                .subsystem(&[Output::TauH as usize], &[Input::PhiH as usize])
                .negate(),
        )
    }
}

/// The sampled-data check of a controller at its loop rate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SampledReport {
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// Command delay, samples.
    pub delay_samples: u32,
    /// All poles inside the unit circle.
    pub stable: bool,
    /// Largest pole modulus.
    pub spectral_radius: f64,
    /// `Z(z = 1) / Ks`.
    pub dc_stiffness_ratio: Option<f64>,
    /// Passivity deficit `max(0, -min Re Zbar) / r^2`, N s/m at the handle.
    pub b_def_n_s_per_m: f64,
    /// Where `Re Zbar` is least, Hz.
    pub b_def_hz: f64,
    /// `min Re Zbar / |Zbar|` up to Nyquist.
    pub min_re_over_abs: f64,
    /// The bound on `b_def` it was checked against, N s/m.
    pub min_env_damping: f64,
    /// Stable and `b_def <= min_env_damping`.
    pub ok: bool,
}

/// `Re Zbar` and `|Zbar|` of a sampled impedance response at `w`.
fn zbar(z: &FrequencyResponse, w: f64) -> Complex64 {
    z.siso(w) / Complex64::new(0.0, w)
}

/// Checks `k` on `plant` at `zd_ratio` against a damping margin `min_env_damping` (N s/m).
pub fn analyze_sampled(
    plant: &SeaPlant,
    k: &DiscreteController,
    zd_ratio: f64,
    min_env_damping: f64,
    grid_points: usize,
) -> Result<SampledReport, InterconnectError> {
    let sl = SampledLoop::new(plant, k, zd_ratio)?;
    let spectral_radius = sl.sys.spectral_abscissa();
    let stable = spectral_radius < 1.0;
    let dc_stiffness_ratio = sl
        .sys
        .subsystem(&[Output::TauH as usize], &[Input::PhiH as usize])
        .dc_gain()
        .map(|g| -g[(0, 0)] / plant.ks_nm_per_rad);
    let z = sl.impedance();
    let nyquist_hz = k.rate_hz / 2.0;
    let grid = log_grid_rad_s(1e-3, nyquist_hz * 0.9999, grid_points);
    let (mut re_min, mut w_min, mut ratio_min) = (f64::INFINITY, grid[0], f64::INFINITY);
    for &w in &grid {
        let zb = zbar(&z, w);
        if zb.re < re_min {
            re_min = zb.re;
            w_min = w;
        }
        ratio_min = ratio_min.min(zb.re / zb.norm());
    }
    // Refine the least damping between its grid neighbours.
    let i = grid.iter().position(|&w| w == w_min).unwrap_or(0);
    let (a, b) = (grid[i.saturating_sub(1)], grid[(i + 1).min(grid.len() - 1)]);
    let (w_ref, re_ref) = golden_min(&|w| zbar(&z, w).re, a, b, 80);
    if re_ref < re_min {
        re_min = re_ref;
        w_min = w_ref;
    }
    let b_def = plant.damping_at_handle((-re_min).max(0.0));
    Ok(SampledReport {
        rate_hz: k.rate_hz,
        delay_samples: k.delay_samples,
        stable,
        spectral_radius,
        dc_stiffness_ratio,
        b_def_n_s_per_m: b_def,
        b_def_hz: w_min / (2.0 * PI),
        min_re_over_abs: ratio_min,
        min_env_damping,
        ok: stable && b_def <= min_env_damping + DAMPING_TOL_N_S_PER_M,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::Controller;

    /// Independent reference: python-control 0.10.2, `c2d(G1, T, 'zoh')`,
    /// `c2d(K, T, 'tustin')`, one-sample delay, `Zbar = Z(e^{jwT})/(jw)` scanned on
    /// 200,000 points up to Nyquist: b_def = 0.5741, 0.1823 and 0.0512 N s/m at 1, 2 and
    /// 5 kHz, min Re Zbar/|Zbar| = -0.0429 at 1 kHz, near 15.15 Hz.
    #[test]
    fn paper_controller_deficit_matches_independent_scan() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../controllers/paper-hinf-0.6.toml"
        );
        let k = Controller::from_file(std::path::Path::new(path)).unwrap();
        let plant = SeaPlant::default();
        for (rate, want) in [(1000.0, 0.5741), (2000.0, 0.1823), (5000.0, 0.0512)] {
            let r = analyze_sampled(&plant, &k.discrete_at(rate), 0.6, 1.0, 4000).unwrap();
            assert!(r.stable);
            assert!(
                (r.b_def_n_s_per_m - want).abs() < 1e-3,
                "{rate} Hz: {}",
                r.b_def_n_s_per_m
            );
            assert!(r.ok);
            if rate == 1000.0 {
                assert!((r.min_re_over_abs - -0.0429).abs() < 5e-4);
                assert!((r.b_def_hz - 15.15).abs() < 0.2);
                assert!((r.dc_stiffness_ratio.unwrap() - 0.6016).abs() < 1e-3);
            }
        }
        // Strict passivity (no margin) refuses it.
        let r = analyze_sampled(&plant, &k.discrete_at(1000.0), 0.6, 0.0, 4000).unwrap();
        assert!(!r.ok);
    }

    #[test]
    fn delay_chain_is_z_to_the_minus_n() {
        let fr = FrequencyResponse::new(&delay(3, 0.001));
        let w = 700.0;
        let want = Complex64::from_polar(1.0, -3.0 * w * 0.001);
        assert!((fr.siso(w) - want).norm() < 1e-12);
    }
}
