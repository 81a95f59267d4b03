//! Loading a controller file for the loop, and the sampled-data check that decides
//! whether it may run (the synthesis issue's check: ZOH plant, the discrete controller,
//! the command delay; see `sea_synth::sampled`).
//!
//! The delay checked is the rig's, not the file's claim: the drive applies the RPDO1
//! received before a SYNC at that SYNC, so a command is always at least
//! [`RIG_DELAY_SAMPLES`] late. A file's `[discrete] delay_samples` may only make the
//! check stricter (a larger delay is checked as stated); a smaller one is raised to the
//! rig's.

use std::path::{Path, PathBuf};

use sea_synth::controller::Controller;
use sea_synth::sampled::{SampledReport, analyze_sampled};

use crate::control_law::ControlLaw;
use sea_rig::Rig;

/// Grid points of the passivity scan up to Nyquist (the same density `sea-synth
/// analyze --rate` uses).
const GRID_POINTS: usize = 4000;

/// The command delay of the rig, samples: the drive applies each RPDO1 at the next SYNC.
pub const RIG_DELAY_SAMPLES: u32 = 1;

/// The delay a controller is checked at: the rig's, or the file's `delay_samples` when
/// that is larger.
pub fn checked_delay_samples(file_delay_samples: u32) -> u32 {
    file_delay_samples.max(RIG_DELAY_SAMPLES)
}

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
        "{path}: the loop with this controller is unstable at {rate_hz} Hz with a command delay of {delay_samples} sample(s) (spectral radius {radius:.4} >= 1): refused (the rig applies each command at the next SYNC, so at least 1 sample is checked whatever the file's delay_samples says; use a controller tuned for this rate and delay)",
        path = path.display()
    )]
    Unstable {
        /// The file.
        path: PathBuf,
        /// Loop rate.
        rate_hz: f64,
        /// The command delay checked, samples.
        delay_samples: u32,
        /// Largest closed-loop pole modulus.
        radius: f64,
    },
    /// Not passive enough for the rig's margin.
    #[error(
        "{path}: checked at {rate_hz} Hz with a command delay of {delay_samples} sample(s) (the rig applies each command at the next SYNC: at least 1, or the file's delay_samples if larger), the loop needs {b_def:.3} N s/m of damping from the hand to stay passive (least damping near {hz:.1} Hz), more than the rig's min_env_damping = {margin} N s/m: refused (use a faster --rate, a controller tuned for this rate, or --allow-nonpassive for simulation studies)",
        path = path.display()
    )]
    NotPassive {
        /// The file.
        path: PathBuf,
        /// Loop rate.
        rate_hz: f64,
        /// The command delay checked, samples.
        delay_samples: u32,
        /// The deficit, N s/m.
        b_def: f64,
        /// Where, Hz.
        hz: f64,
        /// The margin, N s/m.
        margin: f64,
    },
}

/// Loads `path` and checks it at the rig's rate and delay ([`checked_delay_samples`])
/// against the rig's damping margin.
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
    let mut discrete = controller.discrete_at(rig.rate_hz);
    discrete.delay_samples = checked_delay_samples(discrete.delay_samples);
    let delay_samples = discrete.delay_samples;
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
            delay_samples,
            radius: sampled.spectral_radius,
        });
    }
    if !sampled.ok && !allow_nonpassive {
        return Err(ControllerRefused::NotPassive {
            path: path.to_path_buf(),
            rate_hz: rig.rate_hz,
            delay_samples,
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

    /// A generated PID controller `[k2] kp = kp` with a `[discrete]` table at 1 kHz
    /// claiming `delay_samples`.
    fn pid_fixture(name: &str, kp: f64, delay_samples: u32) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("sea-check-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(
            &p,
            format!(
                "name = \"p\"\nzd_ratio = 0.6\n[k2]\nkp = {kp:?}\n[discrete]\nrate_hz = 1000.0\ndelay_samples = {delay_samples}\n[discrete.k2]\nnum = [{kp:?}]\nden = [1.0]\n"
            ),
        )
        .unwrap();
        p
    }

    /// `kp = -800` needs 0.843 N s/m without a delay but 1.105 N s/m with the rig's
    /// one-sample delay: a file claiming `delay_samples = 0` is checked at 1 and refused
    /// under the default 1.0 N s/m, as the same controller claiming 1 is.
    #[test]
    fn a_file_claiming_no_delay_is_checked_at_the_rigs_delay() {
        let rig = Rig::default();
        assert_eq!(rig.rate_hz, 1000.0);
        assert_eq!(rig.min_env_damping, 1.0);
        for d in [0, 1] {
            let p = pid_fixture(&format!("kp-800-d{d}.toml"), -800.0, d);
            let e = load_checked(&p, &rig, false).unwrap_err();
            let ControllerRefused::NotPassive {
                delay_samples,
                b_def,
                ..
            } = &e
            else {
                panic!("delay_samples = {d}: {e}");
            };
            assert_eq!(*delay_samples, 1, "{e}");
            assert!((b_def - 1.105).abs() < 0.01, "{e}");
            let text = e.to_string();
            assert!(
                text.contains("1000 Hz")
                    && text.contains("command delay of 1 sample")
                    && text.contains("1.105 N s/m")
                    && text.contains("min_env_damping = 1 N s/m"),
                "{text}"
            );
        }
    }

    /// A file's larger delay is checked as stated.
    #[test]
    fn a_larger_file_delay_is_checked_as_stated() {
        let p = pid_fixture("kp-100-d3.toml", -100.0, 3);
        let strict = Rig {
            min_env_damping: 1e-6,
            ..Rig::default()
        };
        match load_checked(&p, &strict, false) {
            Err(ControllerRefused::NotPassive { delay_samples, .. })
            | Err(ControllerRefused::Unstable { delay_samples, .. }) => {
                assert_eq!(delay_samples, 3)
            }
            Err(e) => panic!("{e}"),
            Ok(c) => assert_eq!(c.sampled.delay_samples, 3),
        }
        let c = load_checked(&p, &strict, true);
        if let Ok(c) = c {
            assert_eq!(c.sampled.delay_samples, 3);
        }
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
