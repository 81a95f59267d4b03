//! Loading a controller file for the loop, and the sampled-data check that decides
//! whether it may run (the synthesis issue's check: ZOH plant, the discrete controller,
//! the command delay; see `sea_synth::sampled`).
//!
//! The delay checked is the rig's, not the file's claim: the drive applies the RPDO1
//! received before a SYNC at that SYNC, so a command is always at least
//! [`RIG_DELAY_SAMPLES`] late. A file's `[discrete] delay_samples` may only make the
//! check stricter (a larger delay is checked as stated); a smaller one is raised to the
//! rig's.
//!
//! A file's `[discrete]` table holds at its own `rate_hz` only: a controller whose table
//! is for another rate than the loop's is refused ([`ControllerRefused::OtherRate`]),
//! not re-discretized from its continuous channels behind the user's back (which ran
//! another controller than the file's, and checked it with a one-sample delay whatever
//! the file's `delay_samples`). A file without a `[discrete]` table is discretized at
//! the loop's rate (Tustin, one-sample delay), as it always was.

use std::path::{Path, PathBuf};

use sea_synth::controller::Controller;
use sea_synth::robust::{FamilyReport, PlantFamily, check_family};
use sea_synth::sampled::{SampledReport, analyze_sampled};

use crate::control_law::ControlLaw;
use sea_rig::Rig;

/// Grid points of the passivity scan up to Nyquist (the same density `sea-synth
/// analyze --rate` uses).
const GRID_POINTS: usize = 4000;

/// Grid points of each sampled-loop scan of the plant family (`sea-synth analyze`'s
/// `family_grid_points`).
const FAMILY_GRID_POINTS: usize = 1500;

/// What a check lets through, for simulation studies only: each logged as a warning,
/// carried to the dashboard and the recording's sidecar.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Allow {
    /// Run although the nominal loop needs more hand damping than the rig's
    /// `min_env_damping` (`--allow-nonpassive`).
    pub nonpassive: bool,
    /// Run although the loop is unstable or not passive enough on a plant of the
    /// family (`--allow-nonrobust`).
    pub nonrobust: bool,
}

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
    /// The same check on every plant of the rig profile's family.
    pub family: FamilyReport,
    /// Runs although its passivity deficit exceeds the rig's margin
    /// (`--allow-nonpassive`).
    pub nonpassive_allowed: bool,
    /// Runs although it fails on a plant of the family (`--allow-nonrobust`).
    pub nonrobust_allowed: bool,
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
    /// Its `[discrete]` table is for another rate than the loop's.
    #[error(
        "{path}: its `[discrete]` table is for {file_rate_hz} Hz (`rate_hz` = {file_rate_hz}, `delay_samples` = {delay_samples}), the loop runs at {loop_rate_hz} Hz: refused (the discrete controller and its delay hold at {file_rate_hz} Hz only; the loop would run another controller than the file's); {remedy}",
        path = path.display()
    )]
    OtherRate {
        /// The file.
        path: PathBuf,
        /// The rate of the file's `[discrete]` table.
        file_rate_hz: f64,
        /// The loop's rate.
        loop_rate_hz: f64,
        /// The file's `[discrete] delay_samples`.
        delay_samples: u32,
        /// What to run instead: a `sea-synth` command that makes a controller for the
        /// loop's rate, or the loop at the file's rate.
        remedy: String,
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
    /// Unstable, or not passive enough, on a plant of the family.
    #[error(
        "{path}: on {failing} of {plants} plants of the rig profile's family (drive gain and speed x[0.8, 1.25], spring up to x1.25, 1-2 samples of command delay) the loop is unstable or needs more hand damping than min_env_damping = {margin} N s/m; worst: {worst}: {verdict}: refused (`sea-synth analyze {path} --rate {rate_hz}` says the same; use a controller tuned under the rig profile, or --allow-nonrobust for simulation studies)",
        path = path.display()
    )]
    NotRobust {
        /// The file.
        path: PathBuf,
        /// Loop rate.
        rate_hz: f64,
        /// Plants checked.
        plants: usize,
        /// Plants that fail.
        failing: usize,
        /// The worst plant.
        worst: sea_synth::robust::PlantVariant,
        /// What it does on the worst plant.
        verdict: String,
        /// The margin, N s/m.
        margin: f64,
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

/// Loads `path` and checks it as `sea-synth analyze --rate` does under the rig profile:
/// at the rig's rate and delay ([`checked_delay_samples`]) against the rig's damping
/// margin, then on every plant of the profile's family ([`PlantFamily::default`],
/// `analyze`'s dense grid). One verdict, in the synthesis tool and in the driver.
pub fn load_checked(
    path: &Path,
    rig: &Rig,
    allow: Allow,
) -> Result<CheckedController, ControllerRefused> {
    check(Controller::from_file(path)?, path, rig, allow)
}

/// Checks an already loaded `controller` (from `path`) as [`load_checked`] does.
pub fn check(
    controller: Controller,
    path: &Path,
    rig: &Rig,
    allow: Allow,
) -> Result<CheckedController, ControllerRefused> {
    let realize = |e: &dyn std::fmt::Display| ControllerRefused::Realize {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    if let Some(d) = &controller.discrete
        && d.rate_hz != rig.rate_hz
    {
        return Err(ControllerRefused::OtherRate {
            path: path.to_path_buf(),
            file_rate_hz: d.rate_hz,
            loop_rate_hz: rig.rate_hz,
            delay_samples: d.delay_samples,
            remedy: remedy(&controller, path, d.rate_hz, rig.rate_hz),
        });
    }
    // The file's own table at this rate, its `delay_samples` as stated (at least the
    // rig's), or without a table the continuous channels discretized at this rate.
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
    if !sampled.ok && !allow.nonpassive {
        return Err(ControllerRefused::NotPassive {
            path: path.to_path_buf(),
            rate_hz: rig.rate_hz,
            delay_samples,
            b_def: sampled.b_def_n_s_per_m,
            hz: sampled.b_def_hz,
            margin: rig.min_env_damping,
        });
    }
    let family = check_family(
        &rig.plant,
        &discrete,
        controller.zd_ratio,
        &PlantFamily::default().dense(),
        rig.min_env_damping,
        FAMILY_GRID_POINTS,
    )
    .map_err(|e| realize(&e))?;
    if !family.ok && !allow.nonrobust {
        let w = &family.worst_report;
        return Err(ControllerRefused::NotRobust {
            path: path.to_path_buf(),
            rate_hz: rig.rate_hz,
            plants: family.plants,
            failing: family.failing,
            worst: family.worst,
            verdict: if w.stable {
                format!(
                    "stable, needs {:.3} N s/m of hand damping (near {:.1} Hz)",
                    w.b_def_n_s_per_m, w.b_def_hz
                )
            } else {
                format!("UNSTABLE (spectral radius {:.4})", w.spectral_radius)
            },
            margin: rig.min_env_damping,
        });
    }
    let law = ControlLaw::new(&discrete).map_err(|e| realize(&e))?;
    Ok(CheckedController {
        path: path.to_path_buf(),
        nonpassive_allowed: !sampled.ok,
        nonrobust_allowed: !family.ok,
        controller,
        law,
        sampled,
        family,
    })
}

/// What to do about `controller` (from `path`), whose `[discrete]` table is for
/// `file_rate_hz`, on a loop at `loop_rate_hz`: make one for the loop's rate with
/// `sea-synth` (a tuned controller is tuned again at that rate, started from this one; a
/// hand-made one is analysed there and run without its table), or run the loop at the
/// file's rate.
fn remedy(controller: &Controller, path: &Path, file_rate_hz: f64, loop_rate_hz: f64) -> String {
    let stem = path
        .file_stem()
        .map_or_else(|| "controller".into(), |s| s.to_string_lossy().into_owned());
    let out = path.with_file_name(format!("{stem}-{loop_rate_hz}hz.toml"));
    let make = match &controller.design {
        Some(d) => format!(
            "tune one for {loop_rate_hz} Hz, started from this one: `sea-synth tune --zd {} --structure {}{} --rate {loop_rate_hz} --start {} -o {}`",
            controller.zd_ratio,
            d.structure,
            if d.continuous { " --continuous" } else { "" },
            path.display(),
            out.display()
        ),
        None => format!(
            "check its continuous channels at {loop_rate_hz} Hz with `sea-synth analyze {} --rate {loop_rate_hz}` and remove its `[discrete]` tables to run them discretized at the loop's rate (Tustin, one-sample delay)",
            path.display()
        ),
    };
    format!(
        "{make}; or run the loop at {file_rate_hz} Hz (`--rate {file_rate_hz}` or the rig file's `rate_hz`)"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's printed controllers fail on plants of the family: run as studies.
    const STUDY: Allow = Allow {
        nonpassive: false,
        nonrobust: true,
    };
    const STUDY_PASSIVE: Allow = STUDY;
    const ALL: Allow = Allow {
        nonpassive: true,
        nonrobust: true,
    };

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
        let c = load_checked(&shipped("paper-hinf-0.6.toml"), &rig, STUDY).unwrap();
        assert!((c.sampled.b_def_n_s_per_m - 0.574).abs() < 0.01);
        assert!(!c.nonpassive_allowed);
        let strict = Rig {
            min_env_damping: 0.1,
            ..Rig::default()
        };
        let e = load_checked(&shipped("paper-hinf-0.6.toml"), &strict, STUDY_PASSIVE).unwrap_err();
        assert!(matches!(e, ControllerRefused::NotPassive { .. }), "{e}");
        assert!(e.to_string().contains("min_env_damping = 0.1"), "{e}");
        let c = load_checked(&shipped("paper-hinf-0.6.toml"), &strict, ALL).unwrap();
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
            let e = load_checked(&p, &rig, Allow::default()).unwrap_err();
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
        match load_checked(&p, &strict, Allow::default()) {
            Err(ControllerRefused::NotPassive { delay_samples, .. })
            | Err(ControllerRefused::Unstable { delay_samples, .. }) => {
                assert_eq!(delay_samples, 3)
            }
            Err(e) => panic!("{e}"),
            Ok(c) => assert_eq!(c.sampled.delay_samples, 3),
        }
        let c = load_checked(&p, &strict, ALL);
        if let Ok(c) = c {
            assert_eq!(c.sampled.delay_samples, 3);
        }
    }

    /// A `[discrete]` table at 1 kHz on a 500 Hz loop used to be re-discretized from
    /// the continuous channels and checked with one sample of delay instead of the
    /// file's three: refused now, naming both rates and what to run.
    #[test]
    fn a_discrete_table_for_another_rate_is_refused_naming_both_rates() {
        let p = pid_fixture("kp-10-d3.toml", -10.0, 3);
        let at_500 = Rig {
            rate_hz: 500.0,
            ..Rig::default()
        };
        let e = load_checked(&p, &at_500, ALL).unwrap_err();
        let ControllerRefused::OtherRate {
            file_rate_hz,
            loop_rate_hz,
            delay_samples,
            ..
        } = &e
        else {
            panic!("{e}");
        };
        assert_eq!(
            (*file_rate_hz, *loop_rate_hz, *delay_samples),
            (1000.0, 500.0, 3)
        );
        let text = e.to_string();
        assert!(
            text.starts_with(&format!(
                "{}: its `[discrete]` table is for 1000 Hz (`rate_hz` = 1000, `delay_samples` = 3), the loop runs at 500 Hz: refused",
                p.display()
            )) && text.contains(&format!("`sea-synth analyze {} --rate 500`", p.display()))
                && text.ends_with("or run the loop at 1000 Hz (`--rate 1000` or the rig file's `rate_hz`)"),
            "{text}"
        );
    }

    /// One verdict: the paper's printed 0.6 Ks controller, which `sea-synth analyze
    /// --rate 1000` finds failing on 58 of the 98 plants of the rig profile's family
    /// (unstable with two samples of delay at drive gain x1.25), is refused by default,
    /// naming the plant; it runs with `--allow-nonrobust`. A shipped tuned design passes.
    #[test]
    fn a_controller_failing_on_the_plant_family_is_refused_unless_allowed() {
        let rig = Rig::default();
        let e = load_checked(&shipped("paper-hinf-0.6.toml"), &rig, Allow::default()).unwrap_err();
        let ControllerRefused::NotRobust {
            plants, failing, ..
        } = &e
        else {
            panic!("{e}");
        };
        assert_eq!((*plants, *failing), (98, 58), "as sea-synth analyze finds");
        let text = e.to_string();
        assert!(
            text.contains("UNSTABLE") && text.contains("--allow-nonrobust"),
            "{text}"
        );
        let c = load_checked(&shipped("paper-hinf-0.6.toml"), &rig, STUDY).unwrap();
        assert!(c.nonrobust_allowed && !c.family.ok);
        let c = load_checked(&shipped("tuned-order3-0.6.toml"), &rig, Allow::default()).unwrap();
        assert!(c.family.ok && !c.nonrobust_allowed);
        assert_eq!(c.family.failing, 0);
    }

    /// A tuned controller is told the `sea-synth tune` command that makes one for the
    /// loop's rate, with its own stiffness and structure.
    #[test]
    fn a_tuned_controller_for_another_rate_is_told_how_to_tune_one() {
        let p = shipped("tuned-pidf-0.6.toml");
        let at_2k = Rig {
            rate_hz: 2000.0,
            ..Rig::default()
        };
        let e = load_checked(&p, &at_2k, Allow::default())
            .unwrap_err()
            .to_string();
        let out = p.with_file_name("tuned-pidf-0.6-2000hz.toml");
        assert!(
            e.contains(&format!(
                "tune one for 2000 Hz, started from this one: `sea-synth tune --zd 0.6 --structure pidf --rate 2000 --start {} -o {}`",
                p.display(),
                out.display()
            )),
            "{e}"
        );
        // At its own rate it runs; a controller without a table runs at any rate.
        assert!(load_checked(&p, &Rig::default(), Allow::default()).is_ok());
        assert!(load_checked(&shipped("paper-hinf-0.6.toml"), &at_2k, STUDY).is_ok());
    }

    /// At the table's own rate the delay checked is the file's `delay_samples`.
    #[test]
    fn the_file_s_delay_is_what_is_checked_at_its_rate() {
        let p = pid_fixture("kp-10-d3-ok.toml", -10.0, 3);
        let c = load_checked(&p, &Rig::default(), ALL).unwrap();
        assert_eq!(c.sampled.delay_samples, 3);
    }

    #[test]
    fn a_missing_file_names_itself() {
        let e = load_checked(
            Path::new("/nonexistent/k.toml"),
            &Rig::default(),
            Allow::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("/nonexistent/k.toml") && e.contains("cannot read"),
            "{e}"
        );
    }
}
