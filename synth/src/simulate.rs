//! Time simulation of the closed loop under a handle motion (the paper's Fig. 6).

use nalgebra::DVector;
use serde::Serialize;

use crate::closed_loop::{ClosedLoop, Input, Output};
use crate::lti::{DiscretizeError, FohStepper};

/// A linear chirp `phi_h(t) = A sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T)))`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Chirp {
    /// Start frequency, Hz.
    pub f0_hz: f64,
    /// End frequency, Hz.
    pub f1_hz: f64,
    /// Amplitude, rad.
    pub amplitude_rad: f64,
    /// Duration, s.
    pub duration_s: f64,
}

impl Default for Chirp {
    /// The paper's Fig. 6: 0 to 6 Hz, 1 rad, here over 10 s.
    fn default() -> Self {
        Self {
            f0_hz: 0.0,
            f1_hz: 6.0,
            amplitude_rad: 1.0,
            duration_s: 10.0,
        }
    }
}

impl Chirp {
    /// `phi_h(t)`, rad.
    pub fn value(&self, t_s: f64) -> f64 {
        self.amplitude_rad * self.phase(t_s).sin()
    }

    /// `d phi_h / dt`, rad/s.
    pub fn rate(&self, t_s: f64) -> f64 {
        let f = self.f0_hz + (self.f1_hz - self.f0_hz) * t_s / self.duration_s;
        self.amplitude_rad * self.phase(t_s).cos() * 2.0 * std::f64::consts::PI * f
    }

    fn phase(&self, t_s: f64) -> f64 {
        2.0 * std::f64::consts::PI
            * (self.f0_hz * t_s + (self.f1_hz - self.f0_hz) * t_s * t_s / (2.0 * self.duration_s))
    }
}

/// Samples of a simulated run.
#[derive(Debug, Clone, PartialEq)]
pub struct ChirpResponse {
    /// Time, s.
    pub t_s: Vec<f64>,
    /// Handle angle, rad.
    pub phi_h: Vec<f64>,
    /// Torque error `e = tau_d - tau_h`, Nm.
    pub e: Vec<f64>,
    /// Commanded velocity `omega_d`, rad/s.
    pub omega_d: Vec<f64>,
}

impl ChirpResponse {
    /// Largest `|e|`, Nm.
    pub fn max_abs_e(&self) -> f64 {
        self.e.iter().fold(0.0, |m, v| m.max(v.abs()))
    }

    /// Largest `|omega_d|`, rad/s.
    pub fn max_abs_omega_d(&self) -> f64 {
        self.omega_d.iter().fold(0.0, |m, v| m.max(v.abs()))
    }
}

/// Most samples [`simulate_chirp`] takes (1000 s at the analysis' 0.1 ms; each sample
/// holds about 100 bytes).
pub const MAX_SIMULATION_STEPS: f64 = 1e7;

/// Simulates the continuous loop from rest under `chirp`, sampled every `dt_s`.
/// The motion is held first-order (exact for a piecewise-linear `phi_h`); an ideal
/// derivative in the controller acts on the exact chirp rate. A duration that is not a
/// finite number >= 0, or one of more than [`MAX_SIMULATION_STEPS`] samples, is refused
/// before allocating.
pub fn simulate_chirp(
    cl: &ClosedLoop,
    chirp: &Chirp,
    dt_s: f64,
) -> Result<ChirpResponse, DiscretizeError> {
    let samples = chirp.duration_s / dt_s;
    if !(chirp.duration_s.is_finite()
        && chirp.duration_s >= 0.0
        && samples.is_finite()
        && samples <= MAX_SIMULATION_STEPS)
    {
        return Err(DiscretizeError::BadPeriod(format!(
            "a chirp of {} s at {dt_s} s steps is beyond {MAX_SIMULATION_STEPS:e} samples \
             (or not a finite duration >= 0); shorten it",
            chirp.duration_s
        )));
    }
    let sys = cl.sys.subsystem(
        &[Output::E as usize, Output::U as usize],
        &[Input::PhiH as usize],
    );
    let stepper = FohStepper::new(&sys.proper, dt_s)?;
    let steps = (chirp.duration_s / dt_s).round() as usize + 1;
    let t_s: Vec<f64> = (0..steps).map(|k| k as f64 * dt_s).collect();
    let phi_h: Vec<f64> = t_s.iter().map(|&t| chirp.value(t)).collect();
    let inputs: Vec<DVector<f64>> = phi_h.iter().map(|&p| DVector::from_element(1, p)).collect();
    let out = stepper.simulate(&inputs);
    let (mut e, mut omega_d) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
    for (y, &t) in out.iter().zip(&t_s) {
        let rate = chirp.rate(t);
        e.push(y[0] + sys.e[(0, 0)] * rate);
        omega_d.push(y[1] + sys.e[(1, 0)] * rate);
    }
    Ok(ChirpResponse {
        t_s,
        phi_h,
        e,
        omega_d,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chirp_rate_is_the_derivative() {
        let c = Chirp::default();
        let h = 1e-6;
        for t in [0.1, 3.3, 9.9] {
            let fd = (c.value(t + h) - c.value(t - h)) / (2.0 * h);
            assert!((fd - c.rate(t)).abs() < 1e-5 * (1.0 + c.rate(t).abs()));
        }
        assert_eq!(c.value(0.0), 0.0);
    }

    #[test]
    fn a_chirp_beyond_the_sample_limit_is_refused_before_allocating() {
        // 1e300 s: the sample count overflowed (capacity overflow, or an abort
        // allocating).
        let cl = ClosedLoop::with_zd(
            &crate::plant::SeaPlant::default(),
            &crate::controller::Controller::new(
                "p",
                0.6,
                crate::controller::Channel::Zero,
                crate::controller::Channel::Pid {
                    kp: -1.0,
                    ki: 0.0,
                    kd: 0.0,
                    tf_s: 0.0,
                },
            ),
            0.6,
        )
        .unwrap();
        for d in [1e300, f64::NAN, -1.0, f64::INFINITY] {
            let chirp = Chirp {
                duration_s: d,
                ..Chirp::default()
            };
            assert!(
                matches!(
                    simulate_chirp(&cl, &chirp, 1e-4),
                    Err(DiscretizeError::BadPeriod(_))
                ),
                "{d}"
            );
        }
    }
}
