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
//! A missing `[k1]` or `[k2]` is zero. `sea-synth tune` adds a `[design]` table (how the
//! controller was made and what it achieved) and a `[discrete]` table (the controller
//! the driver runs, coefficients in descending powers of `z`). Unknown keys are errors.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::DMatrix;
use num_complex::Complex64;
use serde::{Deserialize, Serialize};

use crate::lti::{
    Domain, ImproperStateSpace, InterconnectError, StateSpace, TransferFunction,
    TransferFunctionError,
};
use crate::requirements::Requirements;
use crate::toml_file::{self, FileError};

/// One channel of the controller, `K1` (on the measured torque) or `K2` (on the error).
#[derive(Debug, Clone, PartialEq)]
pub enum Channel {
    /// No feedback from this signal.
    Zero,
    /// A proper rational transfer function in `s`.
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

fn tf_c(num: &[f64], den: &[f64]) -> Result<TransferFunction, TransferFunctionError> {
    TransferFunction::new(num, den, Domain::Continuous)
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

    /// A realization `proper + s E` (SISO). An error for an improper rational channel or
    /// a non-finite coefficient or gain (the file loader refuses both; a channel built in
    /// code may have them).
    pub fn realize(&self) -> Result<ImproperStateSpace, InterconnectError> {
        let gain = |k: f64| StateSpace::gain(DMatrix::from_element(1, 1, k), Domain::Continuous);
        Ok(match self {
            Channel::Zero => gain(0.0).into(),
            Channel::Rational(t) => t.to_state_space()?.into(),
            Channel::Pid { kp, ki, kd, tf_s } => {
                if let Some(&bad) = [kp, ki, kd, tf_s].into_iter().find(|v| !v.is_finite()) {
                    return Err(TransferFunctionError::NonFinite(bad).into());
                }
                let mut sys = gain(*kp);
                if *ki != 0.0 {
                    sys = sys.parallel(&tf_c(&[*ki], &[1.0, 0.0])?.to_state_space()?)?;
                }
                let mut e = 0.0;
                if *tf_s > 0.0 {
                    sys = sys.parallel(&tf_c(&[*kd, 0.0], &[*tf_s, 1.0])?.to_state_space()?)?;
                } else {
                    e = *kd;
                }
                ImproperStateSpace {
                    proper: sys,
                    e: DMatrix::from_element(1, 1, e),
                }
            }
        })
    }

    /// The discrete channel the loop runs at period `dt_s`: Tustin's map of the rational
    /// part, and for an ideal derivative the backward difference `kd (1 - 1/z)/dt`
    /// (Tustin would put a pole at `z = -1` that rings at Nyquist).
    ///
    /// An error where a coefficient of the result is not finite: a non-finite gain, a
    /// period that overflows `(2/dt)^n`, or a pole at Tustin's singular point `s = 2/dt`.
    pub fn discretize(&self, dt_s: f64) -> Result<TransferFunction, TransferFunctionError> {
        let d = Domain::Discrete { dt_s };
        Ok(match self {
            Channel::Zero => TransferFunction::zero(d),
            Channel::Rational(t) => t.tustin(dt_s)?,
            Channel::Pid { kp, ki, kd, tf_s } => {
                let mut k = TransferFunction::new(&[*kp], &[1.0], d)?;
                if *ki != 0.0 {
                    k = k.add(&tf_c(&[*ki], &[1.0, 0.0])?.tustin(dt_s)?)?;
                }
                if *tf_s > 0.0 {
                    k = k.add(&tf_c(&[*kd, 0.0], &[*tf_s, 1.0])?.tustin(dt_s)?)?;
                } else if *kd != 0.0 {
                    let bd = TransferFunction::new(&[kd / dt_s, -kd / dt_s], &[1.0, 0.0], d)?;
                    k = k.add(&bd)?;
                }
                k
            }
        })
    }
}

/// The discrete controller the driver runs (the `[discrete]` table). Built only by the
/// file loader, [`Controller::discrete_at`] and the checked [`DiscreteController::new`]
/// (`#[non_exhaustive]`: no other crate can fill in the fields unchecked).
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct DiscreteController {
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// The command delay the design assumed, in samples (1: applied at the next SYNC).
    pub delay_samples: u32,
    /// `K1(z)`.
    pub k1: TransferFunction,
    /// `K2(z)`.
    pub k2: TransferFunction,
}

/// Why [`DiscreteController::new`] refuses a controller.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DiscreteError {
    /// The rate is not a positive number.
    #[error("`rate_hz` must be a positive number, got {0}")]
    Rate(f64),
    /// The delay is beyond [`MAX_DELAY_SAMPLES`].
    #[error(
        "delay_samples = {0} is beyond the limit of {MAX_DELAY_SAMPLES} samples \
         (the loop applies a command one or two samples late)"
    )]
    Delay(u32),
    /// A channel is not a discrete transfer function at the controller's period.
    #[error(
        "{channel}: not a discrete transfer function at {rate_hz} Hz (period {dt_s} s); build it with Domain::Discrete {{ dt_s: 1.0 / rate_hz }}"
    )]
    Domain {
        /// `k1` or `k2`.
        channel: &'static str,
        /// The controller's rate.
        rate_hz: f64,
        /// The period it needs.
        dt_s: f64,
    },
    /// A channel fails [`check_channel`].
    #[error("{}", problem.message(channel))]
    Channel {
        /// `k1` or `k2`.
        channel: &'static str,
        /// What is wrong.
        problem: ChannelProblem,
    },
}

/// The `[discrete]` rate and delay checks, shared by the loader and
/// [`DiscreteController::new`].
fn check_rate_and_delay(rate_hz: f64, delay_samples: u32) -> Result<(), DiscreteError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(DiscreteError::Rate(rate_hz));
    }
    if delay_samples > MAX_DELAY_SAMPLES {
        return Err(DiscreteError::Delay(delay_samples));
    }
    Ok(())
}

impl DiscreteController {
    /// A discrete controller from its channels (in `z`, at period `1/rate_hz`), with the
    /// checks a controller file's `[discrete]` table passes: a positive rate, at most
    /// [`MAX_DELAY_SAMPLES`] of delay, and each channel's [`check_channel`].
    pub fn new(
        rate_hz: f64,
        delay_samples: u32,
        k1: TransferFunction,
        k2: TransferFunction,
    ) -> Result<Self, DiscreteError> {
        check_rate_and_delay(rate_hz, delay_samples)?;
        let dt_s = 1.0 / rate_hz;
        for (channel, k) in [("k1", &k1), ("k2", &k2)] {
            if k.domain != (Domain::Discrete { dt_s }) {
                return Err(DiscreteError::Domain {
                    channel,
                    rate_hz,
                    dt_s,
                });
            }
            check_channel(k).map_err(|problem| DiscreteError::Channel { channel, problem })?;
        }
        Ok(Self {
            rate_hz,
            delay_samples,
            k1,
            k2,
        })
    }

    /// Period, s.
    pub fn dt_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// `K = [K1, K2]` as one discrete 1x2 system with inputs `[y, e]` (an error for an
    /// improper channel, which the file loader refuses).
    pub fn realize(&self) -> Result<StateSpace, InterconnectError> {
        self.k1
            .to_state_space()?
            .stack_inputs(&self.k2.to_state_space()?)
    }
}

/// How a tuned controller was made and what it achieved (the `[design]` table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Design {
    /// The tunable structure, as given to `--structure`.
    pub structure: String,
    /// Seed of the random starts.
    pub seed: u64,
    /// Number of starts.
    pub starts: u32,
    /// All hard requirements met.
    pub feasible: bool,
    /// Designed in continuous time only (`--continuous`).
    pub continuous: bool,
    /// Rate of the sampled-data constraints, Hz.
    pub rate_hz: f64,
    /// The requirements used.
    pub requirements: Requirements,
    /// Achieved peaks by requirement name (and `b_def_n_s_per_m`, `error_unweighted`).
    pub peaks: BTreeMap<String, f64>,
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
    /// How it was designed, for tuned controllers.
    pub design: Option<Design>,
    /// The discrete form the driver runs, for tuned controllers.
    pub discrete: Option<DiscreteController>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ControllerFile {
    name: String,
    zd_ratio: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    k1: Option<ChannelTable>,
    #[serde(skip_serializing_if = "Option::is_none")]
    k2: Option<ChannelTable>,
    #[serde(skip_serializing_if = "Option::is_none")]
    design: Option<Design>,
    #[serde(skip_serializing_if = "Option::is_none")]
    discrete: Option<DiscreteTable>,
}

#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ChannelTable {
    #[serde(skip_serializing_if = "Option::is_none")]
    num: Option<Vec<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    den: Option<Vec<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    kp: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    ki: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    kd: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    tf: Option<f64>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct DiscreteTable {
    rate_hz: f64,
    delay_samples: u32,
    #[serde(skip_serializing_if = "Option::is_none")]
    k1: Option<TfTable>,
    #[serde(skip_serializing_if = "Option::is_none")]
    k2: Option<TfTable>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TfTable {
    num: Vec<f64>,
    den: Vec<f64>,
}

/// The largest magnitude a controller coefficient may have, after dividing a `num`/`den`
/// pair by the leading coefficient of `den` (the monic form the realization uses); PID
/// gains `kp`, `ki`, `kd`, and `kd/tf` and `1/tf`, are held to it as they are.
///
/// The shipped controllers need at most 9.2e13 (the constant terms of third-order
/// channels scale as the cube of their corner frequencies); the tuner's structures go to
/// order 6, whose constant terms at corners of 1e4 rad/s reach 1e24. Beyond it the
/// products the analysis forms (interconnections, Hamiltonians, squared norms) approach
/// the range of `f64` and overflow to infinity.
pub const MAX_COEFFICIENT: f64 = 1e24;

/// The highest order a controller channel may have (the degree of its `den`). The
/// paper's controller is third order and the tuner's structures go to sixth; twice that
/// leaves room for hand-made controllers while keeping the analysis (dense
/// eigenvalue and Hamiltonian computations on the closed loop) to a fraction of a second.
pub const MAX_ORDER: usize = 12;

/// The highest loop rate the command line analyses or tunes at, Hz (100 times the rig's
/// 10 kHz limit): the Tustin coefficients of a controller within [`MAX_COEFFICIENT`] and
/// [`MAX_ORDER`] stay finite there.
pub const MAX_RATE_HZ: f64 = 1e6;

/// The lowest loop rate the command line analyses or tunes at, Hz (a tenth of the rig's
/// 10 Hz): a period of at most 1 s keeps the zero-order hold of a plant within
/// [`MAX_COEFFICIENT`] inside [`crate::lti::EXP_NORM_MAX`].
pub const MIN_RATE_HZ: f64 = 1.0;

/// Checks a loop rate for the command line: [`MIN_RATE_HZ`] to [`MAX_RATE_HZ`].
pub fn check_rate(rate_hz: f64) -> Result<f64, String> {
    if rate_hz.is_finite() && (MIN_RATE_HZ..=MAX_RATE_HZ).contains(&rate_hz) {
        Ok(rate_hz)
    } else {
        Err(format!(
            "give a positive number, from {MIN_RATE_HZ} to {MAX_RATE_HZ:e} Hz (got {rate_hz})"
        ))
    }
}

/// The largest `[discrete] delay_samples`. The loop applies a command at the next SYNC
/// (one sample), two with a late TPDO; each delay sample is one more state in the
/// analysed loop, so the limit also bounds its size.
pub const MAX_DELAY_SAMPLES: u32 = 10;

/// Why a channel's transfer function cannot be run or analysed (checked by the file
/// loader and by [`DiscreteController::new`] alike).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ChannelProblem {
    /// More zeros than poles.
    #[error("improper: numerator degree {num_degree} exceeds denominator degree {order}")]
    Improper {
        /// Degree of the numerator.
        num_degree: usize,
        /// Degree of the denominator.
        order: usize,
    },
    /// The denominator's degree is beyond [`MAX_ORDER`].
    #[error("den: order {0} is beyond the limit of {MAX_ORDER} per channel; reduce the controller")]
    Order(usize),
    /// A coefficient (divided by the leading `den` coefficient) beyond [`MAX_COEFFICIENT`].
    #[error(
        "{key}[{index}] = {value:e} is beyond the coefficient limit |c| <= {MAX_COEFFICIENT:e} \
         (after dividing by the leading `den` coefficient); rescale the controller"
    )]
    Magnitude {
        /// `num` or `den`.
        key: &'static str,
        /// Its index, highest power first.
        index: usize,
        /// The coefficient divided by the leading `den` coefficient.
        value: f64,
    },
    /// The state-space realization has a non-finite entry.
    #[error("its state-space realization overflows (a non-finite entry); rescale the coefficients")]
    Overflow,
}

impl ChannelProblem {
    /// The message for a channel in table `[table]`, as the file loader words it.
    pub fn message(&self, table: &str) -> String {
        match self {
            Self::Improper { .. } => {
                format!("[{table}]: {self}; write a PID table for an ideal derivative")
            }
            Self::Overflow => format!("[{table}]: {self}"),
            Self::Order(_) | Self::Magnitude { .. } => format!("[{table}] {self}"),
        }
    }

    /// The key in the table the problem is at (`num`, `den`), if one.
    fn key(&self) -> Option<&'static str> {
        match self {
            Self::Order(_) => Some("den"),
            Self::Magnitude { key, .. } => Some(key),
            Self::Improper { .. } | Self::Overflow => None,
        }
    }
}

/// The checks every controller channel passes: proper, order at most [`MAX_ORDER`],
/// coefficients within [`MAX_COEFFICIENT`] in monic form, a finite realization.
pub fn check_channel(tf: &TransferFunction) -> Result<(), ChannelProblem> {
    if !tf.is_proper() {
        return Err(ChannelProblem::Improper {
            num_degree: tf.num.len() - 1,
            order: tf.order(),
        });
    }
    if tf.order() > MAX_ORDER {
        return Err(ChannelProblem::Order(tf.order()));
    }
    // `TransferFunction::new` keeps a nonzero leading `den` coefficient.
    let lead = tf.den[0];
    for (key, values) in [("num", &tf.num), ("den", &tf.den)] {
        for (index, v) in values.iter().enumerate() {
            let value = v / lead;
            if !(value.is_finite() && value.abs() <= MAX_COEFFICIENT) {
                return Err(ChannelProblem::Magnitude { key, index, value });
            }
        }
    }
    match tf.to_state_space() {
        Ok(sys) if sys.is_finite() => Ok(()),
        _ => Err(ChannelProblem::Overflow),
    }
}

/// Refuses a non-finite coefficient or one beyond [`MAX_COEFFICIENT`], naming
/// `[table] key` (a PID gain; `num`/`den` go through [`check_channel`]).
fn check_magnitude(
    path: &Path,
    text: &str,
    table: &str,
    key: &str,
    value: f64,
) -> Result<(), FileError> {
    if value.is_finite() && value.abs() <= MAX_COEFFICIENT {
        return Ok(());
    }
    Err(FileError::at_table_key(
        path,
        text,
        table,
        key,
        format!(
            "[{table}] {key} = {value:e} is beyond the coefficient limit |c| <= {MAX_COEFFICIENT:e} \
             (after dividing by the leading `den` coefficient); rescale the controller"
        ),
    ))
}

/// Refuses a realization with a non-finite entry, naming the table.
fn check_realized(path: &Path, text: &str, table: &str, sys: &StateSpace) -> Result<(), FileError> {
    if sys.is_finite() {
        return Ok(());
    }
    Err(FileError::at_key(
        path,
        text,
        table,
        ChannelProblem::Overflow.message(table),
    ))
}

/// Checks one `num`/`den` pair and builds the transfer function.
fn rational(
    path: &Path,
    text: &str,
    table: &str,
    num: &[f64],
    den: &[f64],
    domain: Domain,
) -> Result<TransferFunction, FileError> {
    toml_file::check_finite_in(path, text, table, "num", num)?;
    toml_file::check_finite_in(path, text, table, "den", den)?;
    let tf = TransferFunction::new(num, den, domain)
        .map_err(|e| FileError::at_key(path, text, table, format!("[{table}]: {e}")))?;
    check_channel(&tf).map_err(|p| match p.key() {
        Some(key) => FileError::at_table_key(path, text, table, key, p.message(table)),
        None => FileError::at_key(path, text, table, p.message(table)),
    })?;
    Ok(tf)
}

impl ChannelTable {
    fn into_channel(self, path: &Path, text: &str, table: &str) -> Result<Channel, FileError> {
        let err = |m: &str| FileError::at_key(path, text, table, format!("[{table}]: {m}"));
        let pid = self.kp.is_some() || self.ki.is_some() || self.kd.is_some() || self.tf.is_some();
        let has_tf = self.num.is_some() || self.den.is_some();
        match (has_tf, pid) {
            (true, true) => Err(err("give either num and den, or kp/ki/kd/tf, not both")),
            (false, false) => Err(err(
                "empty: give num and den, or kp/ki/kd (or drop the table for a zero channel)",
            )),
            (true, false) => {
                let (Some(num), Some(den)) = (self.num, self.den) else {
                    return Err(err("a transfer function needs both `num` and `den`"));
                };
                Ok(Channel::Rational(rational(
                    path,
                    text,
                    table,
                    &num,
                    &den,
                    Domain::Continuous,
                )?))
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
                        return Err(FileError::at_table_key(
                            path,
                            text,
                            table,
                            k,
                            format!("[{table}] `{k}` = {v} is not a finite number"),
                        ));
                    }
                }
                if tf_s < 0.0 {
                    return Err(err(&format!(
                        "`tf` = {tf_s} s must be >= 0 (0: ideal derivative)"
                    )));
                }
                let mag = |k: &str, v: f64| check_magnitude(path, text, table, k, v);
                mag("kp", kp)?;
                mag("ki", ki)?;
                mag("kd", kd)?;
                if tf_s > 0.0 {
                    // The filter's pole `1/tf` and its high-frequency gain `kd/tf`.
                    mag("tf", 1.0 / tf_s)?;
                    mag("tf", kd / tf_s)?;
                }
                let channel = Channel::Pid { kp, ki, kd, tf_s };
                let realized = channel
                    .realize()
                    .map_err(|e| err(&format!("cannot realize: {e}")))?;
                check_realized(path, text, table, &realized.proper)?;
                Ok(channel)
            }
        }
    }

    fn from_channel(c: &Channel) -> Option<Self> {
        match c {
            Channel::Zero => None,
            Channel::Rational(t) => Some(Self {
                num: Some(t.num.clone()),
                den: Some(t.den.clone()),
                ..Self::default()
            }),
            Channel::Pid { kp, ki, kd, tf_s } => Some(Self {
                kp: Some(*kp),
                ki: Some(*ki),
                kd: Some(*kd),
                tf: Some(*tf_s),
                ..Self::default()
            }),
        }
    }
}

impl DiscreteTable {
    fn into_controller(self, path: &Path, text: &str) -> Result<DiscreteController, FileError> {
        match check_rate_and_delay(self.rate_hz, self.delay_samples) {
            Err(e @ DiscreteError::Rate(_)) => {
                return Err(FileError::at_table_key(
                    path,
                    text,
                    "discrete",
                    "rate_hz",
                    format!("[discrete]: {e}"),
                ));
            }
            Err(e) => {
                return Err(FileError::at_table_key(
                    path,
                    text,
                    "discrete",
                    "delay_samples",
                    format!("[discrete] {e}"),
                ));
            }
            Ok(()) => {}
        }
        let domain = Domain::Discrete {
            dt_s: 1.0 / self.rate_hz,
        };
        let channel = |t: Option<TfTable>, name: &str| match t {
            Some(t) => rational(path, text, name, &t.num, &t.den, domain),
            None => Ok(TransferFunction::zero(domain)),
        };
        Ok(DiscreteController {
            rate_hz: self.rate_hz,
            delay_samples: self.delay_samples,
            k1: channel(self.k1, "discrete.k1")?,
            k2: channel(self.k2, "discrete.k2")?,
        })
    }
}

impl Controller {
    /// A continuous controller without design or discrete tables.
    pub fn new(name: impl Into<String>, zd_ratio: f64, k1: Channel, k2: Channel) -> Self {
        Self {
            name: name.into(),
            zd_ratio,
            k1,
            k2,
            design: None,
            discrete: None,
        }
    }

    /// Reads a controller file.
    pub fn from_file(path: &Path) -> Result<Self, FileError> {
        Self::from_text(path, &toml_file::read_text(path)?)
    }

    /// Parses a controller file's text; `path` names it in errors.
    pub fn from_text(path: &Path, text: &str) -> Result<Self, FileError> {
        let file: ControllerFile = toml_file::parse(path, text)?;
        let text = text.to_owned();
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
        let channel = |t: Option<ChannelTable>, name: &str| match t {
            Some(t) => t.into_channel(path, &text, name),
            None => Ok(Channel::Zero),
        };
        let k1 = channel(file.k1, "k1")?;
        let k2 = channel(file.k2, "k2")?;
        if k1 == Channel::Zero && k2 == Channel::Zero {
            return Err(FileError::new(
                path,
                "neither [k1] nor [k2] is given: no controller",
            ));
        }
        let discrete = file
            .discrete
            .map(|d| d.into_controller(path, &text))
            .transpose()?;
        Ok(Self {
            name: file.name,
            zd_ratio: file.zd_ratio,
            k1,
            k2,
            design: file.design,
            discrete,
        })
    }

    /// The file text for this controller (reads back to the same values: floats are
    /// written in their shortest round-trip form).
    pub fn to_toml(&self) -> String {
        let file = ControllerFile {
            name: self.name.clone(),
            zd_ratio: self.zd_ratio,
            k1: ChannelTable::from_channel(&self.k1),
            k2: ChannelTable::from_channel(&self.k2),
            design: self.design.clone(),
            discrete: self.discrete.as_ref().map(|d| DiscreteTable {
                rate_hz: d.rate_hz,
                delay_samples: d.delay_samples,
                k1: Some(TfTable {
                    num: d.k1.num.clone(),
                    den: d.k1.den.clone(),
                }),
                k2: Some(TfTable {
                    num: d.k2.num.clone(),
                    den: d.k2.den.clone(),
                }),
            }),
        };
        toml::to_string(&file).expect("a controller always serializes")
    }

    /// `K = [K1, K2]` as one 1x2 system with inputs `[y, e]`.
    pub fn realize(&self) -> Result<ImproperStateSpace, InterconnectError> {
        let (k1, k2) = (self.k1.realize()?, self.k2.realize()?);
        Ok(ImproperStateSpace {
            proper: k1.proper.stack_inputs(&k2.proper)?,
            e: DMatrix::from_row_slice(1, 2, &[k1.e[(0, 0)], k2.e[(0, 0)]]),
        })
    }

    /// The discrete controller at `rate_hz`: the file's `[discrete]` table when it is at
    /// that rate, otherwise the discretization of the continuous channels
    /// ([`Channel::discretize`]) with a one-sample delay; an error where that fails
    /// (see there) or the rate is not a positive number.
    pub fn try_discrete_at(
        &self,
        rate_hz: f64,
    ) -> Result<DiscreteController, TransferFunctionError> {
        if let Some(d) = &self.discrete
            && d.rate_hz == rate_hz
        {
            return Ok(d.clone());
        }
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(TransferFunctionError::NonFinite(rate_hz));
        }
        let dt = 1.0 / rate_hz;
        Ok(DiscreteController {
            rate_hz,
            delay_samples: 1,
            k1: self.k1.discretize(dt)?,
            k2: self.k2.discretize(dt)?,
        })
    }

    /// [`Self::try_discrete_at`] for a controller and rate known to discretize: a loaded
    /// controller (finite coefficients within [`MAX_COEFFICIENT`], order at most
    /// [`MAX_ORDER`]) at a checked rate (the rig's 10 Hz..10 kHz, the command line's
    /// [`Self::check_rate`]) has finite Tustin coefficients: `(2 rate)^12` times the
    /// coefficient limit stays far inside `f64`. (A pole at Tustin's singular point
    /// `s = 2 rate` drops the degree of the result's denominator: that channel is
    /// improper and [`DiscreteController::realize`] refuses it.) Callers with unchecked
    /// input call [`Self::try_discrete_at`].
    pub fn discrete_at(&self, rate_hz: f64) -> DiscreteController {
        self.try_discrete_at(rate_hz).expect(
            "a loaded controller discretizes at a checked rate (finite coefficients <= \
             MAX_COEFFICIENT, order <= MAX_ORDER, rate checked by check_rate)",
        )
    }

    /// Checks that the controller discretizes at `rate_hz` (a rate from [`MIN_RATE_HZ`]
    /// to [`MAX_RATE_HZ`], finite Tustin coefficients), with a message for the command
    /// line.
    pub fn check_rate(&self, rate_hz: f64) -> Result<(), String> {
        check_rate(rate_hz)?;
        self.try_discrete_at(rate_hz).map(|_| ()).map_err(|e| {
            format!(
                "controller `{}` cannot be discretized at {rate_hz} Hz: {e} \
                 (a pole at s = 2 rate, or coefficients out of range)",
                self.name
            )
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
            let fr = FrequencyResponse::improper(&ch.realize().unwrap());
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
    fn discrete_pid_uses_tustin_and_backward_difference() {
        let dt = 1e-3;
        let ch = Channel::Pid {
            kp: -1000.0,
            ki: -10.0,
            kd: -20.0,
            tf_s: 0.0,
        };
        let d = ch.discretize(dt).unwrap();
        let z = Complex64::from_polar(1.0, 0.3);
        let want = -1000.0 - 10.0 * dt / 2.0 * (z + 1.0) / (z - 1.0) - 20.0 * (1.0 - 1.0 / z) / dt;
        assert!((d.eval(z) - want).norm() < 1e-9 * want.norm());
    }

    #[test]
    fn round_trip_through_toml() {
        let mut c = Controller::new(
            "test \"quoted\"",
            0.3,
            Channel::Rational(tf_c(&[1.5, 2.0], &[1.0, 3.0, 1e9]).unwrap()),
            Channel::Pid {
                kp: -1000.0,
                ki: -10.0,
                kd: -20.0,
                tf_s: 0.0,
            },
        );
        let p = write("rt.toml", &c.to_toml());
        assert_eq!(Controller::from_file(&p).unwrap(), c);
        c.discrete = Some(c.discrete_at(1000.0));
        c.design = Some(Design {
            structure: "pid".into(),
            seed: 7,
            starts: 4,
            feasible: true,
            continuous: false,
            rate_hz: 1000.0,
            requirements: Requirements::paper(0.3),
            peaks: BTreeMap::from([("e".to_string(), 0.01)]),
        });
        let p = write("rt2.toml", &c.to_toml());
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
            (
                "rate.toml",
                "name = \"x\"\nzd_ratio = 0.6\n[k2]\nkp = 1.0\n[discrete]\nrate_hz = 0.0\ndelay_samples = 1\n",
                "rate_hz",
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

    #[test]
    fn coefficients_beyond_the_limit_are_refused_naming_the_key() {
        let disc = "[discrete]\nrate_hz = 1000.0\ndelay_samples = 1\n";
        let cases = [
            ("kp.toml", "[k2]\nkp = 1e308\n".to_string(), "[k2] kp"),
            (
                "kd.toml",
                "[k2]\nkp = -1.0\nkd = 1e200\n".to_string(),
                "[k2] kd",
            ),
            ("ki.toml", "[k1]\nki = -1e25\n".to_string(), "[k1] ki"),
            (
                "num.toml",
                "[k1]\nnum = [1.0, 2.0, 1e300]\nden = [1.0, 3.0, 2.0]\n".to_string(),
                "[k1] num[2]",
            ),
            (
                // Small leading coefficient: the monic form the realization uses is huge.
                "den.toml",
                "[k2]\nnum = [1.0]\nden = [1e-300, 1.0]\n".to_string(),
                "[k2] num[0]",
            ),
            (
                "disc.toml",
                format!("[k2]\nkp = 1.0\n{disc}[discrete.k2]\nnum = [1.0]\nden = [1.0, 1e300]\n"),
                "[discrete.k2] den[1]",
            ),
        ];
        for (file, body, needle) in cases {
            let p = write(file, &format!("name = \"x\"\nzd_ratio = 0.6\n{body}"));
            let msg = Controller::from_file(&p).unwrap_err().to_string();
            assert!(msg.contains(needle), "{file}: {msg}");
            assert!(msg.contains("1e24"), "{file}: the limit is named: {msg}");
        }
        // The shipped controllers are all within the limit.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../controllers");
        for f in std::fs::read_dir(dir).unwrap() {
            let p = f.unwrap().path();
            Controller::from_file(&p).unwrap_or_else(|e| panic!("{e}"));
        }
    }

    /// The in-memory constructor refuses what the loader refuses.
    #[test]
    fn the_checked_constructor_refuses_what_a_file_may_not_hold() {
        let d = Domain::Discrete { dt_s: 1e-3 };
        let tf = |num: &[f64], den: &[f64]| TransferFunction::new(num, den, d).unwrap();
        let ok = || tf(&[2.0, -1.5], &[1.0, -0.9]);
        let k = DiscreteController::new(1000.0, 1, tf(&[0.5], &[1.0]), ok()).unwrap();
        assert_eq!((k.rate_hz, k.delay_samples), (1000.0, 1));
        let new = |rate: f64, delay: u32, k2: TransferFunction| {
            DiscreteController::new(rate, delay, tf(&[0.0], &[1.0]), k2).unwrap_err()
        };
        assert!(new(f64::NAN, 1, ok()).to_string().contains("rate_hz"));
        assert_eq!(new(0.0, 1, ok()), DiscreteError::Rate(0.0));
        assert_eq!(
            new(1000.0, MAX_DELAY_SAMPLES + 1, ok()),
            DiscreteError::Delay(11)
        );
        // A channel at another period, or continuous.
        assert!(matches!(
            new(2000.0, 1, ok()),
            DiscreteError::Domain { channel: "k1", .. }
        ));
        let e = new(1000.0, 1, tf(&[1e300], &[1.0, -1e10])).to_string();
        assert!(
            e.starts_with("[k2] num[0] = 1e300") && e.contains("limit"),
            "{e}"
        );
        let e = new(1000.0, 1, tf(&[1.0, 0.0, 0.0], &[1.0, 0.5])).to_string();
        assert!(e.contains("improper"), "{e}");
        let e = new(1000.0, 1, tf(&[1.0], &[0.5; MAX_ORDER + 2])).to_string();
        assert!(e.contains("[k2] den: order 13"), "{e}");
    }

    #[test]
    fn orders_and_delays_beyond_the_limits_are_refused_naming_the_key() {
        let poly = |n: usize| {
            let v: Vec<String> = (0..=n)
                .map(|i| if i == 0 { "1.0" } else { "0.5" }.into())
                .collect();
            format!("[{}]", v.join(", "))
        };
        let disc = |delay: &str| format!("[discrete]\nrate_hz = 1000.0\ndelay_samples = {delay}\n");
        let cases = [
            (
                "order100.toml",
                format!("[k1]\nnum = [1.0]\nden = {}\n", poly(100)),
                "[k1] den",
            ),
            (
                "order2000.toml",
                format!("[k2]\nnum = {}\nden = {}\n", poly(1999), poly(2000)),
                "[k2] den",
            ),
            (
                "order13.toml",
                format!(
                    "[k2]\nkp = 1.0\n{}[discrete.k1]\nnum = [1.0]\nden = {}\n",
                    disc("1"),
                    poly(13)
                ),
                "[discrete.k1] den",
            ),
            (
                "delay4e9.toml",
                format!("[k2]\nkp = 1.0\n{}", disc("4000000000")),
                "[discrete] delay_samples",
            ),
            (
                "delay1e5.toml",
                format!("[k2]\nkp = 1.0\n{}", disc("100000")),
                "[discrete] delay_samples",
            ),
            (
                "delay11.toml",
                format!("[k2]\nkp = 1.0\n{}", disc("11")),
                "[discrete] delay_samples",
            ),
        ];
        for (file, body, needle) in cases {
            let p = write(file, &format!("name = \"x\"\nzd_ratio = 0.6\n{body}"));
            let msg = Controller::from_file(&p).unwrap_err().to_string();
            assert!(msg.contains(needle), "{file}: {msg}");
            assert!(msg.contains("limit"), "{file}: the limit is named: {msg}");
        }
        // At the limits: accepted.
        let ok = format!(
            "[k1]\nnum = [1.0]\nden = {}\n{}",
            poly(MAX_ORDER),
            disc("10")
        );
        let p = write(
            "at-limit.toml",
            &format!("name = \"x\"\nzd_ratio = 0.6\n{ok}"),
        );
        Controller::from_file(&p).unwrap_or_else(|e| panic!("{e}"));
    }

    #[test]
    fn the_error_line_is_the_wrong_tables_key() {
        let text = "name = \"x\"\nzd_ratio = 0.6\n\
                    [k1]\nkp = 1.0\n\
                    [k2]\nkp = 1e308\n";
        let p = write("line-kp.toml", text);
        let e = Controller::from_file(&p).unwrap_err();
        assert_eq!(e.line, Some(6), "{e}");
        let text = "name = \"x\"\nzd_ratio = 0.6\n\
                    [k1]\nnum = [1.0]\nden = [1.0, 1.0]\n\
                    [k2]\nnum = [1.0]\nden = [1.0, 1e300]\n";
        let p = write("line-den.toml", text);
        let e = Controller::from_file(&p).unwrap_err();
        assert_eq!(e.line, Some(8), "{e}");
        // `rate_hz` is also a key of `[design]`, written before `[discrete]`.
        let shipped = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../controllers/tuned-order3-0.3.toml"),
        )
        .unwrap();
        let text = shipped.replace("[discrete]\nrate_hz = 1000.0", "[discrete]\nrate_hz = 0.0");
        assert_ne!(text, shipped);
        let want = text.lines().position(|l| l == "rate_hz = 0.0").unwrap() + 1;
        let p = write("line-rate.toml", &text);
        let e = Controller::from_file(&p).unwrap_err();
        assert!(e.message.contains("rate_hz"), "{e}");
        assert_eq!(e.line, Some(want), "{e}");
    }

    #[test]
    fn channels_that_cannot_be_realized_are_typed_errors() {
        // These panicked ("finite coefficients", "checked proper when built").
        let nan = Channel::Pid {
            kp: 1.0,
            ki: f64::NAN,
            kd: 0.0,
            tf_s: 0.0,
        };
        assert!(matches!(
            nan.realize(),
            Err(InterconnectError::Realization(
                TransferFunctionError::NonFinite(_)
            ))
        ));
        assert!(matches!(
            nan.discretize(1e-3),
            Err(TransferFunctionError::NonFinite(_))
        ));
        let improper = Channel::Rational(
            TransferFunction::new(&[1.0, 0.0, 0.0], &[1.0, 1.0], Domain::Continuous).unwrap(),
        );
        assert!(matches!(
            improper.realize(),
            Err(InterconnectError::Realization(
                TransferFunctionError::Improper { .. }
            ))
        ));
        // A pole at Tustin's singular point s = 2/dt: the discrete channel is improper.
        let k = Controller::new(
            "pole at 2/dt",
            0.6,
            Channel::Rational(
                TransferFunction::new(&[1.0], &[1.0, -2000.0], Domain::Continuous).unwrap(),
            ),
            Channel::Zero,
        );
        let d = k.try_discrete_at(1000.0).unwrap();
        assert!(matches!(
            d.realize(),
            Err(InterconnectError::Realization(
                TransferFunctionError::Improper { .. }
            ))
        ));
        // Rates the command line refuses, and one that overflows Tustin's powers.
        assert!(k.check_rate(1e300).is_err());
        assert!(k.check_rate(1e-300).is_err());
        assert!(k.check_rate(1000.0).is_ok());
        let second = Channel::Rational(
            TransferFunction::new(&[1.0], &[1.0, 1.0, 1.0], Domain::Continuous).unwrap(),
        );
        assert!(matches!(
            second.discretize(1e-300),
            Err(TransferFunctionError::NonFinite(_))
        ));
    }
}
