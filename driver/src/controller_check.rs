//! Loading a controller file for the loop, and the sampled-data check that decides
//! whether it may run (the synthesis issue's check: ZOH plant, the discrete controller,
//! the one-sample delay; see `sea_synth::sampled`).

use std::path::{Path, PathBuf};

use sea_synth::controller::Controller;
use sea_synth::sampled::{SampledReport, analyze_sampled};

use crate::control_law::ControlLaw;
use sea_rig::Rig;

/// Grid points of the passivity scan up to Nyquist (the same density `sea-synth
/// analyze --rate` uses).
const GRID_POINTS: usize = 4000;

/// A controller accepted for the loop.
#[derive(Debug, Clone)]
pub struct CheckedController {
    /// Where it came from.
    pub path: PathBuf,
    /// The controller.
    pub controller: Controller,
    /// Its law at the loop rate.
    pub law: ControlLaw,
    /// The sampled-data check at the loop rate.
    pub sampled: SampledReport,
    /// Runs although its passivity deficit exceeds the rig's margin
    /// (`--allow-nonpassive`).
    pub nonpassive_allowed: bool,
}

/// Why a controller may not run.
#[derive(Debug, thiserror::Error)]
pub enum ControllerRefused {
    /// The file is wrong.
    #[error(transparent)]
    File(#[from] sea_synth::toml_file::FileError),
    /// It cannot be realized.
    #[error("{path}: cannot realize the controller: {message}", path = path.display())]
    Realize {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// Unstable in the loop as it runs.
    #[error(
        "{path}: the loop with this controller is unstable at {rate_hz} Hz with the one-sample delay (spectral radius {radius:.4} >= 1): refused",
        path = path.display()
    )]
    Unstable {
        /// The file.
        path: PathBuf,
        /// Loop rate.
        rate_hz: f64,
        /// Largest closed-loop pole modulus.
        radius: f64,
    },
    /// Not passive enough for the rig's margin.
    #[error(
        "{path}: at {rate_hz} Hz the loop needs {b_def:.3} N s/m of damping from the hand to stay passive (least damping near {hz:.1} Hz), more than the rig's min_env_damping = {margin} N s/m: refused (use a faster --rate, a controller tuned for this rate, or --allow-nonpassive for simulation studies)",
        path = path.display()
    )]
    NotPassive {
        /// The file.
        path: PathBuf,
        /// Loop rate.
        rate_hz: f64,
        /// The deficit, N s/m.
        b_def: f64,
        /// Where, Hz.
        hz: f64,
        /// The margin, N s/m.
        margin: f64,
    },
}

/// Loads `path` and checks it at the rig's rate against the rig's damping margin.
pub fn load_checked(
    path: &Path,
    rig: &Rig,
    allow_nonpassive: bool,
) -> Result<CheckedController, ControllerRefused> {
    check(Controller::from_file(path)?, path, rig, allow_nonpassive)
}

/// Checks an already loaded `controller` (from `path`) as [`load_checked`] does.
pub fn check(
    controller: Controller,
    path: &Path,
    rig: &Rig,
    allow_nonpassive: bool,
) -> Result<CheckedController, ControllerRefused> {
    let realize = |e: &dyn std::fmt::Display| ControllerRefused::Realize {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let discrete = controller.discrete_at(rig.rate_hz);
    let sampled = analyze_sampled(
        &rig.plant,
        &discrete,
        controller.zd_ratio,
        rig.min_env_damping,
        GRID_POINTS,
    )
    .map_err(|e| realize(&e))?;
    if !sampled.stable {
        return Err(ControllerRefused::Unstable {
            path: path.to_path_buf(),
            rate_hz: rig.rate_hz,
            radius: sampled.spectral_radius,
        });
    }
    if !sampled.ok && !allow_nonpassive {
        return Err(ControllerRefused::NotPassive {
            path: path.to_path_buf(),
            rate_hz: rig.rate_hz,
            b_def: sampled.b_def_n_s_per_m,
            hz: sampled.b_def_hz,
            margin: rig.min_env_damping,
        });
    }
    let law = ControlLaw::new(&discrete).map_err(|e| realize(&e))?;
    Ok(CheckedController {
        path: path.to_path_buf(),
        nonpassive_allowed: !sampled.ok,
        controller,
        law,
        sampled,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../controllers")
            .join(name)
    }

    /// The paper's 0.6 Ks controller needs 0.574 N s/m at 1 kHz (sea-synth's own
    /// reference, checked there against python-control): inside the default 1.0 N s/m,
    /// refused under a stricter margin unless allowed.
    #[test]
    fn the_paper_controller_runs_at_1_khz_within_the_default_margin() {
        let rig = Rig::default();
        let c = load_checked(&shipped("paper-hinf-0.6.toml"), &rig, false).unwrap();
        assert!((c.sampled.b_def_n_s_per_m - 0.574).abs() < 0.01);
        assert!(!c.nonpassive_allowed);
        let strict = Rig {
            min_env_damping: 0.1,
            ..Rig::default()
        };
        let e = load_checked(&shipped("paper-hinf-0.6.toml"), &strict, false).unwrap_err();
        assert!(matches!(e, ControllerRefused::NotPassive { .. }), "{e}");
        assert!(e.to_string().contains("min_env_damping = 0.1"), "{e}");
        let c = load_checked(&shipped("paper-hinf-0.6.toml"), &strict, true).unwrap();
        assert!(c.nonpassive_allowed);
    }

    #[test]
    fn a_missing_file_names_itself() {
        let e = load_checked(Path::new("/nonexistent/k.toml"), &Rig::default(), false)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("/nonexistent/k.toml") && e.contains("cannot read"),
            "{e}"
        );
    }
}
