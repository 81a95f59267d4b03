//! The stiffness controller `u = K1 y + K2 e` (`K = [K1, K2]`) and its TOML file.
//!
//! ```toml
//! name = "paper H-infinity, 3rd order, Zd = 0.6 Ks"
//! zd_ratio = 0.6          # desired stiffness Zd / Ks
//! [k1]                    # coefficients in descending powers of s
//! num = [4953.0, 2.925e7, 4.346e10, -8.294e9]
//! den = [1.0, 3208.0, 8.408e6, 8.026e9]
//! [k2]                    # or a PID: kp + ki/s + kd s/(tf s + 1), tf = 0: ideal
//! kp = -1000.0
//! ki = -10.0
//! kd = -20.0
//! ```
//! A missing `[k1]` or `[k2]` is zero; unknown keys are an error.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::DMatrix;
use num_complex::Complex64;
use serde::Deserialize;

use crate::lti::{Domain, ImproperStateSpace, InterconnectError, StateSpace, TransferFunction};
use crate::toml_file::{self, FileError};

/// One channel of the controller, `K1` (on the measured torque) or `K2` (on the error).
#[derive(Debug, Clone, PartialEq)]
pub enum Channel {
    /// No feedback from this signal.
    Zero,
    /// A proper rational transfer function.
    Rational(TransferFunction),
    /// `kp + ki/s + kd s/(tf_s s + 1)`; `tf_s = 0` is the ideal derivative of the
    /// paper's eq. (13).
    Pid {
        /// Proportional gain.
        kp: f64,
        /// Integral gain, 1/s.
        ki: f64,
        /// Derivative gain, s.
        kd: f64,
        /// Derivative filter time constant, s (0: ideal derivative).
        tf_s: f64,
    },
}

impl Channel {
    /// Value at a point `s` of the complex plane.
    pub fn eval(&self, s: Complex64) -> Complex64 {
        match self {
            Channel::Zero => Complex64::new(0.0, 0.0),
            Channel::Rational(tf) => tf.eval(s),
            Channel::Pid { kp, ki, kd, tf_s } => *kp + *ki / s + *kd * s / (*tf_s * s + 1.0),
        }
    }

    /// A realization `proper + s E` (SISO).
    pub fn realize(&self) -> ImproperStateSpace {
        let c = Domain::Continuous;
        let gain = |k: f64| StateSpace::gain(DMatrix::from_element(1, 1, k), c);
        let tf = |num: &[f64], den: &[f64]| {
            TransferFunction::new(num, den, c)
                .and_then(|t| t.to_state_space())
                .expect("PID terms are proper")
        };
        match self {
            Channel::Zero => gain(0.0).into(),
            Channel::Rational(t) => t
                .to_state_space()
                .expect("controller channels are checked proper when built")
                .into(),
            Channel::Pid { kp, ki, kd, tf_s } => {
                let mut sys = gain(*kp);
                let join = |a: StateSpace, b: StateSpace| a.parallel(&b).expect("SISO blocks");
                if *ki != 0.0 {
                    sys = join(sys, tf(&[*ki], &[1.0, 0.0]));
                }
                let mut e = 0.0;
                if *tf_s > 0.0 {
                    sys = join(sys, tf(&[*kd, 0.0], &[*tf_s, 1.0]));
                } else {
                    e = *kd;
                }
                ImproperStateSpace {
                    proper: sys,
                    e: DMatrix::from_element(1, 1, e),
                }
            }
        }
    }

    fn to_toml(&self, table: &str, out: &mut String) {
        match self {
            Channel::Zero => {}
            Channel::Rational(tf) => {
                let _ = writeln!(
                    out,
                    "\n[{table}]\nnum = {}\nden = {}",
                    fmt_list(&tf.num),
                    fmt_list(&tf.den)
                );
            }
            Channel::Pid { kp, ki, kd, tf_s } => {
                let _ = writeln!(
                    out,
                    "\n[{table}]\nkp = {}\nki = {}\nkd = {}\ntf = {}",
                    fmt_num(*kp),
                    fmt_num(*ki),
                    fmt_num(*kd),
                    fmt_num(*tf_s)
                );
            }
        }
    }
}

/// Shortest representation that reads back to the same `f64`, always with a decimal
/// point or exponent so TOML keeps it a float.
fn fmt_num(v: f64) -> String {
    let s = format!("{v:?}");
    if s.contains(['.', 'e', 'E']) || !v.is_finite() {
        s
    } else {
        format!("{s}.0")
    }
}

fn fmt_list(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|x| fmt_num(*x)).collect();
    format!("[{}]", items.join(", "))
}

/// A stiffness controller for a desired stiffness `Zd = zd_ratio * Ks`.
#[derive(Debug, Clone, PartialEq)]
pub struct Controller {
    /// Human-readable name.
    pub name: String,
    /// Desired stiffness as a fraction of the spring's, `Zd / Ks`.
    pub zd_ratio: f64,
    /// Channel on the measured torque `y = tau_h + n`.
    pub k1: Channel,
    /// Channel on the measured error `e = tau_d - y`.
    pub k2: Channel,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ControllerFile {
    name: String,
    zd_ratio: f64,
    k1: Option<ChannelTable>,
    k2: Option<ChannelTable>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ChannelTable {
    num: Option<Vec<f64>>,
    den: Option<Vec<f64>>,
    kp: Option<f64>,
    ki: Option<f64>,
    kd: Option<f64>,
    tf: Option<f64>,
}

impl ChannelTable {
    fn into_channel(self, path: &Path, text: &str, table: &str) -> Result<Channel, FileError> {
        let err = |m: String| FileError::at_key(path, text, table, format!("[{table}]: {m}"));
        let pid = self.kp.is_some() || self.ki.is_some() || self.kd.is_some() || self.tf.is_some();
        let rational = self.num.is_some() || self.den.is_some();
        match (rational, pid) {
            (true, true) => Err(err(
                "give either num and den, or kp/ki/kd/tf, not both".into()
            )),
            (false, false) => Err(err(
                "empty: give num and den, or kp/ki/kd (or drop the table for a zero channel)"
                    .into(),
            )),
            (true, false) => {
                let (Some(num), Some(den)) = (self.num, self.den) else {
                    return Err(err("a transfer function needs both `num` and `den`".into()));
                };
                toml_file::check_finite(path, text, "num", &num)?;
                toml_file::check_finite(path, text, "den", &den)?;
                let tf = TransferFunction::new(&num, &den, Domain::Continuous)
                    .map_err(|e| err(e.to_string()))?;
                if !tf.is_proper() {
                    return Err(err(format!(
                        "improper: numerator degree {} exceeds denominator degree {}; \
                         write a PID table for an ideal derivative",
                        tf.num.len() - 1,
                        tf.order()
                    )));
                }
                Ok(Channel::Rational(tf))
            }
            (false, true) => {
                let (kp, ki, kd, tf_s) = (
                    self.kp.unwrap_or(0.0),
                    self.ki.unwrap_or(0.0),
                    self.kd.unwrap_or(0.0),
                    self.tf.unwrap_or(0.0),
                );
                for (k, v) in [("kp", kp), ("ki", ki), ("kd", kd), ("tf", tf_s)] {
                    if !v.is_finite() {
                        return Err(err(format!("`{k}` = {v} is not a finite number")));
                    }
                }
                if tf_s < 0.0 {
                    return Err(err(format!(
                        "`tf` = {tf_s} s must be >= 0 (0: ideal derivative)"
                    )));
                }
                Ok(Channel::Pid { kp, ki, kd, tf_s })
            }
        }
    }
}

impl Controller {
    /// Reads a controller file.
    pub fn from_file(path: &Path) -> Result<Self, FileError> {
        let (file, text): (ControllerFile, _) = toml_file::read(path)?;
        if !(file.zd_ratio.is_finite() && file.zd_ratio >= 0.0) {
            return Err(FileError::at_key(
                path,
                &text,
                "zd_ratio",
                format!(
                    "`zd_ratio` must be a finite number >= 0, got {}",
                    file.zd_ratio
                ),
            ));
        }
        let k1 = match file.k1 {
            Some(t) => t.into_channel(path, &text, "k1")?,
            None => Channel::Zero,
        };
        let k2 = match file.k2 {
            Some(t) => t.into_channel(path, &text, "k2")?,
            None => Channel::Zero,
        };
        if k1 == Channel::Zero && k2 == Channel::Zero {
            return Err(FileError::new(
                path,
                "neither [k1] nor [k2] is given: no controller",
            ));
        }
        Ok(Self {
            name: file.name,
            zd_ratio: file.zd_ratio,
            k1,
            k2,
        })
    }

    /// The file text for this controller (reads back to the same values).
    pub fn to_toml(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(out, "name = {:?}", self.name);
        let _ = writeln!(out, "zd_ratio = {}", fmt_num(self.zd_ratio));
        self.k1.to_toml("k1", &mut out);
        self.k2.to_toml("k2", &mut out);
        out
    }

    /// `K = [K1, K2]` as one 1x2 system with inputs `[y, e]`.
    pub fn realize(&self) -> Result<ImproperStateSpace, InterconnectError> {
        let (k1, k2) = (self.k1.realize(), self.k2.realize());
        Ok(ImproperStateSpace {
            proper: k1.proper.stack_inputs(&k2.proper)?,
            e: DMatrix::from_row_slice(1, 2, &[k1.e[(0, 0)], k2.e[(0, 0)]]),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lti::FrequencyResponse;

    fn write(name: &str, text: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("sea-ctrl-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn pid_realization_matches_formula() {
        for tf_s in [0.0, 0.125] {
            let ch = Channel::Pid {
                kp: -1333.0,
                ki: -0.0002,
                kd: -50.4,
                tf_s,
            };
            let fr = FrequencyResponse::improper(&ch.realize());
            for w in [0.1, 5.0, 100.0] {
                let s = Complex64::new(0.0, w);
                let want = ch.eval(s);
                assert!(
                    (fr.siso(w) - want).norm() < 1e-10 * want.norm(),
                    "tf={tf_s} w={w}"
                );
            }
        }
    }

    #[test]
    fn round_trip_through_toml() {
        let c = Controller {
            name: "test \"quoted\"".into(),
            zd_ratio: 0.3,
            k1: Channel::Rational(
                TransferFunction::new(&[1.5, 2.0], &[1.0, 3.0, 1e9], Domain::Continuous).unwrap(),
            ),
            k2: Channel::Pid {
                kp: -1000.0,
                ki: -10.0,
                kd: -20.0,
                tf_s: 0.0,
            },
        };
        let p = write("rt.toml", &c.to_toml());
        assert_eq!(Controller::from_file(&p).unwrap(), c);
    }

    #[test]
    fn bad_files_name_file_line_and_key() {
        let cases = [
            (
                "unknown.toml",
                "name = \"x\"\nzd_ratio = 0.6\n[k2]\nkp = 1.0\nkq = 2.0\n",
                "kq",
            ),
            ("missing.toml", "zd_ratio = 0.6\n[k2]\nkp = 1.0\n", "name"),
            (
                "both.toml",
                "name = \"x\"\nzd_ratio = 0.6\n[k2]\nkp = 1.0\nnum = [1.0]\n",
                "not both",
            ),
            (
                "improper.toml",
                "name = \"x\"\nzd_ratio = 0.6\n[k1]\nnum = [1.0, 0.0]\nden = [1.0]\n",
                "improper",
            ),
            (
                "nan.toml",
                "name = \"x\"\nzd_ratio = 0.6\n[k1]\nnum = [nan]\nden = [1.0]\n",
                "num",
            ),
            (
                "neg.toml",
                "name = \"x\"\nzd_ratio = -0.6\n[k2]\nkp = 1.0\n",
                "zd_ratio",
            ),
            ("empty.toml", "name = \"x\"\nzd_ratio = 0.6\n", "neither"),
            (
                "syntax.toml",
                "name = \"x\nzd_ratio = 0.6\n",
                "syntax.toml:1",
            ),
        ];
        for (file, text, needle) in cases {
            let p = write(file, text);
            let msg = Controller::from_file(&p).unwrap_err().to_string();
            assert!(msg.contains(file) && msg.contains(needle), "{file}: {msg}");
            assert!(!msg.contains('\n'), "one line: {msg}");
        }
        let msg = Controller::from_file(Path::new("/nonexistent/k.toml"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("/nonexistent/k.toml") && msg.contains("cannot read"));
    }
}
