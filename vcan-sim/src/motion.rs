//! The hand: a motion source `phi_h(t)` (rad, winch side: `phi_h = x / r`), and the
//! optional input disturbance `d(t)` added to the velocity command (README,
//! Conventions: `tau_h = -Ks phi_h + G1 (u + d)`).
//!
//! Time `t` is the motion time of [`crate::simulator`]: zero at the first SYNC the drive
//! spends in Operation enabled, counted in periods of the rig's rate.
//!
//! A motion file (`file:PATH`, [`Motion::from_csv`]) is CSV with a header line that
//! names its columns; the motion is read from the columns `t_s` (time, s, strictly
//! increasing) and `phi_h_rad` (handle angle, rad), in any position, and every other
//! column is ignored. Lines starting with `#` and empty lines are skipped, and every
//! other line has as many columns as the header. So both of these are motions:
//!
//! - the two columns `t_s,phi_h_rad` under that header (the form written by hand);
//! - a recording of `sea-driver --record` (`cycle,t_s,phi_h_rad,phi_m_rad,...`, with its
//!   `# end: ...` footer): the driver's handle angle replayed as the hand.
//!
//! A file without a header naming both columns is refused with the missing column.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;

use sea_synth::simulate::Chirp;

/// Why a motion or disturbance specification was refused.
#[derive(Debug, thiserror::Error)]
pub enum MotionError {
    /// The text does not have one of the accepted forms.
    #[error("bad {what} `{text}`: {reason}; expected {expected}")]
    Syntax {
        /// `motion` or `disturbance`.
        what: &'static str,
        /// The text given.
        text: String,
        /// What is wrong with it.
        reason: String,
        /// The accepted forms.
        expected: &'static str,
    },
    /// The motion file could not be read.
    #[error("cannot read the motion file `{path}`")]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A line of the motion file cannot be read.
    #[error(
        "{path}:{line}: {reason} (a motion file is CSV with a header line naming the columns t_s and phi_h_rad, in any order, and strictly increasing times)"
    )]
    File {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// The header of the motion file does not name a column the motion needs.
    #[error(
        "{path}: no column `{column}` in the header `{header}` (a motion file is CSV with a header line naming the columns t_s and phi_h_rad, in any order)"
    )]
    MissingColumn {
        /// The file.
        path: PathBuf,
        /// The column missing: `t_s` or `phi_h_rad`.
        column: &'static str,
        /// The header line found.
        header: String,
    },
}

/// The column of a motion file with the time, s.
const TIME_COLUMN: &str = "t_s";
/// The column of a motion file with the handle angle, rad.
const ANGLE_COLUMN: &str = "phi_h_rad";

const MOTION_FORMS: &str = "chirp:F0_HZ:F1_HZ:AMP_RAD[:DURATION_S], chirp-repeat:F0_HZ:F1_HZ:AMP_RAD[:DURATION_S], sine:HZ:AMP_RAD or file:PATH.csv";
const DISTURBANCE_FORMS: &str = "sine:HZ:AMP_RAD_S or step:T_S:RAD_S";

/// A recorded handle motion: samples `(t_s, phi_h_rad)`, linearly interpolated, held at
/// the first value before the first time and at the last after the last.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    /// Where it was read from (for messages).
    pub path: PathBuf,
    /// Strictly increasing times, s.
    pub t_s: Vec<f64>,
    /// Handle angles, rad.
    pub phi_h_rad: Vec<f64>,
}

/// The hand's motion `phi_h(t)`.
#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    /// A linear chirp (the paper's Fig. 6 motion, `sea_synth::simulate::Chirp`); after
    /// its duration it holds its final value, so a run longer than the chirp ends at
    /// rest (use `sine` for an endless motion).
    Chirp(Chirp),
    /// The same chirp started again at the end of each duration, endlessly (the paper's
    /// chirp ends at rest at 0, where it starts: the motion stays continuous).
    ChirpRepeat(Chirp),
    /// `phi_h = A sin(2 pi f t)`.
    Sine {
        /// Frequency, Hz.
        hz: f64,
        /// Amplitude, rad.
        amplitude_rad: f64,
    },
    /// A recorded motion (`file:PATH`); shared, since runs clone their configuration.
    File(Arc<Recorded>),
}

impl Default for Motion {
    /// `chirp:0:6:1.0` over 10 s.
    fn default() -> Self {
        Self::Chirp(Chirp::default())
    }
}

impl Motion {
    /// `phi_h(t)`, rad, for `t_s >= 0`.
    pub fn phi_h(&self, t_s: f64) -> f64 {
        match self {
            Self::Chirp(c) => c.value(t_s.min(c.duration_s)),
            Self::ChirpRepeat(c) => c.value(t_s.rem_euclid(c.duration_s)),
            Self::Sine { hz, amplitude_rad } => {
                amplitude_rad * (std::f64::consts::TAU * hz * t_s).sin()
            }
            Self::File(r) => interpolate(&r.t_s, &r.phi_h_rad, t_s),
        }
    }

    /// Reads a motion file: CSV with a header naming the columns `t_s` and
    /// `phi_h_rad` (see the module docs).
    pub fn from_csv(path: &Path) -> Result<Self, MotionError> {
        let read = || -> std::io::Result<String> {
            use std::io::Read;
            let mut text = String::new();
            std::fs::File::open(path)?
                .take(MAX_MOTION_FILE_BYTES + 1)
                .read_to_string(&mut text)?;
            if text.len() as u64 > MAX_MOTION_FILE_BYTES {
                return Err(std::io::Error::other(format!(
                    "longer than {MAX_MOTION_FILE_BYTES} bytes"
                )));
            }
            Ok(text)
        };
        let text = read().map_err(|source| MotionError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let err = |line: usize, reason: String| MotionError::File {
            path: path.to_path_buf(),
            line,
            reason,
        };
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
        let Some((header_line, header)) = lines.next() else {
            return Err(err(1, "no header line".into()));
        };
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let column = |name: &'static str| {
            names
                .iter()
                .position(|&n| n == name)
                .ok_or_else(|| MotionError::MissingColumn {
                    path: path.to_path_buf(),
                    column: name,
                    header: header.to_string(),
                })
        };
        let (t_col, phi_col) = (column(TIME_COLUMN)?, column(ANGLE_COLUMN)?);
        let (mut t_s, mut phi) = (Vec::new(), Vec::new());
        for (n, line) in lines {
            let cols: Vec<&str> = line.split(',').map(str::trim).collect();
            if cols.len() != names.len() {
                return Err(err(
                    n,
                    format!(
                        "`{line}` has {} columns, the header {}",
                        cols.len(),
                        names.len()
                    ),
                ));
            }
            let num = |s: &str| -> Result<f64, MotionError> {
                s.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| err(n, format!("`{s}` is not a finite number")))
            };
            let (t, p) = (num(cols[t_col])?, num(cols[phi_col])?);
            if let Some(&last) = t_s.last()
                && t <= last
            {
                return Err(err(n, format!("time {t} s does not follow {last} s")));
            }
            t_s.push(t);
            phi.push(p);
        }
        if t_s.is_empty() {
            return Err(err(header_line, "no samples after the header".into()));
        }
        Ok(Self::File(Arc::new(Recorded {
            path: path.to_path_buf(),
            t_s,
            phi_h_rad: phi,
        })))
    }
}

/// Linear interpolation in strictly increasing `xs`, holding the end values outside.
fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    let i = xs.partition_point(|&v| v <= x);
    if i == 0 {
        return ys[0];
    }
    if i == xs.len() {
        return ys[xs.len() - 1];
    }
    let w = (x - xs[i - 1]) / (xs[i] - xs[i - 1]);
    ys[i - 1] + w * (ys[i] - ys[i - 1])
}

/// Splits `kind:a:b...` and parses the numbers, each checked finite.
fn numbers<'a>(
    what: &'static str,
    expected: &'static str,
    text: &'a str,
) -> Result<(&'a str, Vec<f64>), MotionError> {
    let syntax = |reason: String| MotionError::Syntax {
        what,
        text: text.to_string(),
        reason,
        expected,
    };
    let mut parts = text.split(':');
    let kind = parts.next().unwrap_or_default();
    let vals = parts
        .map(|p| {
            p.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| syntax(format!("`{p}` is not a finite number")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((kind, vals))
}

/// The longest motion file read, 256 MiB (a recording of 10 min at 1 kHz is about
/// 100 MB; an endless file such as `/dev/zero` would otherwise take all memory).
pub const MAX_MOTION_FILE_BYTES: u64 = 1 << 28;

impl FromStr for Motion {
    type Err = MotionError;

    /// `chirp:F0:F1:AMP[:DURATION_S]` (default duration 10 s), `chirp-repeat:...` (the
    /// same, started again at each end), `sine:HZ:RAD` or
    /// `file:PATH` (CSV with a header naming the columns `t_s` and `phi_h_rad`; see the
    /// module docs).
    fn from_str(s: &str) -> Result<Self, MotionError> {
        if let Some(path) = s.strip_prefix("file:") {
            return Self::from_csv(Path::new(path));
        }
        let syntax = |reason: &str| MotionError::Syntax {
            what: "motion",
            text: s.to_string(),
            reason: reason.to_string(),
            expected: MOTION_FORMS,
        };
        let (kind, v) = numbers("motion", MOTION_FORMS, s)?;
        match (kind, v.as_slice()) {
            (kind @ ("chirp" | "chirp-repeat"), [f0, f1, a] | [f0, f1, a, _]) => {
                let duration_s = v.get(3).copied().unwrap_or(Chirp::default().duration_s);
                if *f0 < 0.0 || *f1 < 0.0 {
                    return Err(syntax("frequencies must be >= 0 Hz"));
                }
                if duration_s <= 0.0 {
                    return Err(syntax("the duration must be > 0 s"));
                }
                let c = Chirp {
                    f0_hz: *f0,
                    f1_hz: *f1,
                    amplitude_rad: *a,
                    duration_s,
                };
                Ok(if kind == "chirp" {
                    Self::Chirp(c)
                } else {
                    Self::ChirpRepeat(c)
                })
            }
            ("chirp" | "chirp-repeat", _) => Err(syntax("a chirp takes 3 or 4 numbers")),
            ("sine", [hz, a]) if *hz >= 0.0 => Ok(Self::Sine {
                hz: *hz,
                amplitude_rad: *a,
            }),
            ("sine", [_, _]) => Err(syntax("the frequency must be >= 0 Hz")),
            ("sine", _) => Err(syntax("a sine takes 2 numbers")),
            _ => Err(syntax(&format!("unknown motion kind `{kind}`"))),
        }
    }
}

impl fmt::Display for Motion {
    /// The form [`Motion::from_str`] reads.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Chirp(c) => write!(
                f,
                "chirp:{}:{}:{}:{}",
                c.f0_hz, c.f1_hz, c.amplitude_rad, c.duration_s
            ),
            Self::ChirpRepeat(c) => write!(
                f,
                "chirp-repeat:{}:{}:{}:{}",
                c.f0_hz, c.f1_hz, c.amplitude_rad, c.duration_s
            ),
            Self::Sine { hz, amplitude_rad } => write!(f, "sine:{hz}:{amplitude_rad}"),
            Self::File(r) => write!(f, "file:{}", r.path.display()),
        }
    }
}

/// An input disturbance `d(t)` (rad/s) added to the drive's velocity command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Disturbance {
    /// `d = A sin(2 pi f t)`.
    Sine {
        /// Frequency, Hz.
        hz: f64,
        /// Amplitude, rad/s.
        amplitude_rad_s: f64,
    },
    /// `d = 0` before `at_s`, `value_rad_s` from then on.
    Step {
        /// Time of the step, s.
        at_s: f64,
        /// Height, rad/s.
        value_rad_s: f64,
    },
}

impl Disturbance {
    /// `d(t)`, rad/s.
    pub fn value(&self, t_s: f64) -> f64 {
        match *self {
            Self::Sine {
                hz,
                amplitude_rad_s,
            } => amplitude_rad_s * (std::f64::consts::TAU * hz * t_s).sin(),
            Self::Step { at_s, value_rad_s } => {
                if t_s >= at_s {
                    value_rad_s
                } else {
                    0.0
                }
            }
        }
    }
}

impl FromStr for Disturbance {
    type Err = MotionError;

    /// `sine:HZ:RAD_S` or `step:T_S:RAD_S`.
    fn from_str(s: &str) -> Result<Self, MotionError> {
        let (kind, v) = numbers("disturbance", DISTURBANCE_FORMS, s)?;
        match (kind, v.as_slice()) {
            ("sine", [hz, a]) if *hz >= 0.0 => Ok(Self::Sine {
                hz: *hz,
                amplitude_rad_s: *a,
            }),
            ("step", [t, d]) if *t >= 0.0 => Ok(Self::Step {
                at_s: *t,
                value_rad_s: *d,
            }),
            _ => Err(MotionError::Syntax {
                what: "disturbance",
                text: s.to_string(),
                reason: format!(
                    "not a `sine` or `step` with 2 numbers (the first >= 0), got kind `{kind}` with {} number(s)",
                    v.len()
                ),
                expected: DISTURBANCE_FORMS,
            }),
        }
    }
}

impl fmt::Display for Disturbance {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Sine {
                hz,
                amplitude_rad_s,
            } => write!(f, "sine:{hz}:{amplitude_rad_s}"),
            Self::Step { at_s, value_rad_s } => write!(f, "step:{at_s}:{value_rad_s}"),
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn an_endless_motion_file_is_refused() {
        let e = "file:/dev/zero".parse::<Motion>().unwrap_err();
        let why = std::error::Error::source(&e).map(ToString::to_string);
        assert!(e.to_string().contains("/dev/zero"), "{e}");
        assert!(
            why.as_deref().is_some_and(|w| w.contains("longer than")),
            "{why:?}"
        );
    }

    use super::*;

    #[test]
    fn parses_chirp_sine_and_defaults() {
        let m: Motion = "chirp:0:6:1.0".parse().unwrap();
        assert_eq!(m, Motion::default());
        let Motion::Chirp(c) = "chirp:0.5:3:0.2:4".parse().unwrap() else {
            panic!("not a chirp")
        };
        assert_eq!(
            (c.f0_hz, c.f1_hz, c.amplitude_rad, c.duration_s),
            (0.5, 3.0, 0.2, 4.0)
        );
        let m: Motion = "sine:1:0.5".parse().unwrap();
        assert!((m.phi_h(0.25) - 0.5).abs() < 1e-12);
        assert_eq!(m.to_string(), "sine:1:0.5");
        assert_eq!(m.to_string().parse::<Motion>().unwrap(), m);
    }

    #[test]
    fn the_chirp_holds_its_end_value() {
        let m: Motion = "chirp:0:2:1:1.3".parse().unwrap();
        let end = m.phi_h(1.3);
        assert!(end.abs() > 0.1, "pick a chirp that does not end at 0");
        assert_eq!(m.phi_h(5.0), end);
        // The paper's chirp ends at a whole number of turns of its phase: at rest at 0.
        assert!(Motion::default().phi_h(11.0).abs() < 1e-9);
    }

    #[test]
    fn the_repeated_chirp_starts_again() {
        let m: Motion = "chirp-repeat:0:6:1.0".parse().unwrap();
        assert_eq!(m.to_string(), "chirp-repeat:0:6:1:10");
        assert_eq!(m.to_string().parse::<Motion>().unwrap(), m);
        let once = Motion::default();
        for t in [0.3, 2.5, 7.77] {
            assert!((m.phi_h(t + 10.0) - once.phi_h(t)).abs() < 1e-9, "t = {t}");
            assert!((m.phi_h(t + 30.0) - once.phi_h(t)).abs() < 1e-9, "t = {t}");
        }
    }

    #[test]
    fn refuses_bad_motions_with_the_accepted_forms() {
        for (text, needle) in [
            ("chirp:0:6", "3 or 4 numbers"),
            ("chirp:0:x:1", "`x` is not a finite number"),
            ("chirp:0:6:1:0", "duration must be > 0"),
            ("sine:-1:1", "frequency must be >= 0"),
            ("walk:1", "unknown motion kind `walk`"),
            ("file:/nonexistent/m.csv", "cannot read the motion file"),
        ] {
            let e = text.parse::<Motion>().unwrap_err().to_string();
            assert!(e.contains(needle), "{text}: {e}");
        }
        let e = "chirp:0:6".parse::<Motion>().unwrap_err().to_string();
        assert!(e.contains("sine:HZ:AMP_RAD"), "{e}");
    }

    #[test]
    fn reads_and_interpolates_a_motion_file() {
        let dir = std::env::temp_dir().join(format!("vcan-sim-motion-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("m.csv");
        std::fs::write(&p, "t_s,phi_h_rad\n0,0\n1,1\n2, -1\n").unwrap();
        let m: Motion = format!("file:{}", p.display()).parse().unwrap();
        assert_eq!(
            [m.phi_h(0.0), m.phi_h(0.5), m.phi_h(1.5), m.phi_h(9.0)],
            [0.0, 0.5, 0.0, -1.0]
        );
        let bad = dir.join("bad.csv");
        std::fs::write(&bad, "t_s,phi_h_rad\n0,0\n0,1\n").unwrap();
        let e = Motion::from_csv(&bad).unwrap_err().to_string();
        assert!(
            e.contains("bad.csv:3") && e.contains("does not follow"),
            "{e}"
        );
        std::fs::write(&bad, "t_s,phi_h_rad\n0;0\n").unwrap();
        let e = Motion::from_csv(&bad).unwrap_err().to_string();
        assert!(
            e.contains("bad.csv:2") && e.contains("has 1 columns, the header 2"),
            "{e}"
        );
    }

    /// Writes `text` to a file of its own in a directory of this test process.
    fn motion_file(name: &str, text: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("vcan-sim-motion-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn replays_a_driver_recording() {
        // The header of `sea-driver --record` (driver/src/service/recorder.rs, HEADER),
        // rows as its `csv_line` writes them, and its footer.
        let header = "cycle,t_s,phi_h_rad,phi_m_rad,tau_h_nm,tau_d_nm,e_nm,omega_d_rad_s,phi_m_rate_rad_s,statusword,state,controller,flags,late_us,cycle_us,compute_us";
        let mut text = format!("# recorded on the rig\n{header}\n");
        for (k, phi) in [(1, 0.1), (2, 0.3), (3, -0.2)] {
            text += &format!(
                "{k},{:.6},{phi:.9},0.250000000,-0.012100000,0.0,0.0,1.5,0.0,0x0237,running,0,0,12.5,40.0,1.50\n",
                f64::from(k) * 1e-3
            );
        }
        text += "# end: 3 records, 0 lost\n";
        let p = motion_file("recording.csv", &text);
        let Motion::File(r) = Motion::from_csv(&p).unwrap() else {
            panic!("not a recorded motion")
        };
        assert_eq!(r.t_s, [0.001, 0.002, 0.003]);
        assert_eq!(r.phi_h_rad, [0.1, 0.3, -0.2]);
    }

    #[test]
    fn picks_the_columns_by_name_in_any_order() {
        let p = motion_file(
            "reordered.csv",
            "phi_h_rad, note ,t_s\n# a comment\n\n0.5,start,0\n1.5,end,2\n",
        );
        let m = Motion::from_csv(&p).unwrap();
        assert_eq!([m.phi_h(0.0), m.phi_h(1.0), m.phi_h(3.0)], [0.5, 1.0, 1.5]);
    }

    #[test]
    fn a_file_without_the_columns_names_the_file_and_the_column() {
        for (name, text, missing) in [
            (
                "no-angle.csv",
                "cycle,t_s,phi_m_rad\n1,0.001,0.2\n",
                "`phi_h_rad`",
            ),
            ("no-header.csv", "0,0\n1,1\n", "`t_s`"),
        ] {
            let p = motion_file(name, text);
            let e = Motion::from_csv(&p).unwrap_err().to_string();
            assert!(e.contains(name) && e.contains(missing), "{e}");
            assert!(matches!(
                Motion::from_csv(&p),
                Err(MotionError::MissingColumn { .. })
            ));
        }
        let p = motion_file("empty.csv", "# nothing\n\n");
        let e = Motion::from_csv(&p).unwrap_err().to_string();
        assert!(e.contains("empty.csv:1: no header line"), "{e}");
        let p = motion_file("header-only.csv", "t_s,phi_h_rad\n");
        let e = Motion::from_csv(&p).unwrap_err().to_string();
        assert!(e.contains("no samples after the header"), "{e}");
    }

    #[test]
    fn parses_disturbances() {
        let d: Disturbance = "step:0.5:2".parse().unwrap();
        assert_eq!((d.value(0.4), d.value(0.5)), (0.0, 2.0));
        let d: Disturbance = "sine:2:0.1".parse().unwrap();
        assert!((d.value(0.125) - 0.1).abs() < 1e-12);
        assert_eq!(d.to_string(), "sine:2:0.1");
        let e = "ramp:1:2".parse::<Disturbance>().unwrap_err().to_string();
        assert!(e.contains("step:T_S:RAD_S"), "{e}");
    }
}
