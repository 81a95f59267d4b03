//! The seven frequency-domain requirements of the paper's Section 3, as data.

use std::f64::consts::PI;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::lti::{Domain, StateSpace, TransferFunction};
use crate::norms::Band;
use crate::robust::{PlantFamily, Sensors};
use crate::simulate::Chirp;
use crate::toml_file::{self, FileError};

/// Which requirement: the names used in files, JSON and tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SpecKind {
    /// Passivity, `|(Zbar - 1)/(Zbar + 1)| <= 1` for all `w` (eq. 6).
    Passivity,
    /// Weighted error, `|T_{phi_h e~}| <= gamma_1` on `|w| <= w_e` (eq. 7).
    E,
    /// Control effort, `|T_{phi_h u}| <= gamma_2` on `|w| <= w_u` (eq. 8).
    U,
    /// Disturbance attenuation, `|T_{d tau_h}| <= gamma_3` for all `w` (eq. 9).
    D,
    /// Disturbance to control, `|T_{d u}| <= gamma_4` for all `w` (eq. 10).
    Du,
    /// Noise rejection, `|T_{n tau_h}| <= gamma_5` on `|w| >= w_n` (eq. 11).
    N,
    /// Noise to control, `|T_{n u}| <= gamma_6` on `|w| >= w_n` (eq. 12).
    Nu,
}

impl SpecKind {
    /// All requirements in the paper's order.
    pub const ALL: [SpecKind; 7] = [
        SpecKind::Passivity,
        SpecKind::E,
        SpecKind::U,
        SpecKind::D,
        SpecKind::Du,
        SpecKind::N,
        SpecKind::Nu,
    ];

    /// Short name, as in JSON (`"passivity"`, `"e"`, ...).
    pub fn name(self) -> &'static str {
        match self {
            SpecKind::Passivity => "passivity",
            SpecKind::E => "e",
            SpecKind::U => "u",
            SpecKind::D => "d",
            SpecKind::Du => "du",
            SpecKind::N => "n",
            SpecKind::Nu => "nu",
        }
    }

    /// The transfer it bounds, for tables.
    pub fn transfer(self) -> &'static str {
        match self {
            SpecKind::Passivity => "(Zbar-1)/(Zbar+1)",
            SpecKind::E => "phi_h -> e~ (W_e e)",
            SpecKind::U => "phi_h -> u",
            SpecKind::D => "d -> tau_h",
            SpecKind::Du => "d -> u",
            SpecKind::N => "n -> tau_h",
            SpecKind::Nu => "n -> u",
        }
    }

    /// The paper's equation number.
    pub fn equation(self) -> u8 {
        match self {
            SpecKind::Passivity => 6,
            SpecKind::E => 7,
            SpecKind::U => 8,
            SpecKind::D => 9,
            SpecKind::Du => 10,
            SpecKind::N => 11,
            SpecKind::Nu => 12,
        }
    }
}

/// One requirement: a bound on a closed-loop gain over a band.
#[derive(Debug, Clone, PartialEq)]
pub struct Spec {
    /// Which transfer.
    pub kind: SpecKind,
    /// Where it applies.
    pub band: Band,
    /// The bound (`gamma_i`; 1 for passivity); `None` when the requirement is off.
    pub bound: Option<f64>,
}

/// The sensitivity-shaped weight on the error, `W_e(s) = (s/M + w_b) / (s + w_b A)`
/// (Zhou, Doyle & Glover, "Essentials of Robust Control", 1998, Sec. 6.2). Its gain is
/// `1/A` at DC, falls through about `w_b`, and levels at `1/M` at high frequency. The
/// paper does not print its `W_e`; the defaults (`M = 2`, `A = 0.1`, `w_b = 6 Hz`, the
/// edge of the interaction band) weight the error 10x at DC, ~1.1x at 6 Hz, and give
/// the paper's printed 0.6 Ks controller a weighted peak of 0.0080 <= gamma_1 = 0.016.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorWeight {
    /// High-frequency gain is `1/m`.
    pub m: f64,
    /// DC gain is `1/a`.
    pub a: f64,
    /// Corner frequency, Hz.
    pub wb_hz: f64,
}

impl Default for ErrorWeight {
    fn default() -> Self {
        Self {
            m: 2.0,
            a: 0.1,
            wb_hz: 6.0,
        }
    }
}

impl ErrorWeight {
    /// `W_e` as a transfer function.
    pub fn transfer_function(&self) -> TransferFunction {
        let wb = 2.0 * PI * self.wb_hz;
        TransferFunction::new(&[1.0 / self.m, wb], &[1.0, wb * self.a], Domain::Continuous)
            .expect("weight coefficients are checked when loaded")
    }

    /// `W_e` as a state-space system.
    pub fn state_space(&self) -> StateSpace {
        self.transfer_function()
            .to_state_space()
            .expect("W_e is proper")
    }
}

/// The paper's error bounds gamma_1 by stiffness (Section 4.3): 0.054, 0.029, 0.016,
/// 0.004 at Zd = 0, 0.3, 0.6, 0.9 Ks.
pub const PAPER_GAMMA_1: [(f64, f64); 4] = [(0.0, 0.054), (0.3, 0.029), (0.6, 0.016), (0.9, 0.004)];

/// gamma_1 for a stiffness ratio: the paper's values, linearly interpolated between
/// them and held at the ends.
pub fn paper_gamma_1(zd_ratio: f64) -> f64 {
    let t = &PAPER_GAMMA_1;
    if zd_ratio <= t[0].0 {
        return t[0].1;
    }
    for w in t.windows(2) {
        let ((z0, g0), (z1, g1)) = (w[0], w[1]);
        if zd_ratio <= z1 {
            return g0 + (g1 - g0) * (zd_ratio - z0) / (z1 - z0);
        }
    }
    t[t.len() - 1].1
}

/// All requirements with their bounds and bands. Frequencies in Hz as the paper gives
/// them (`w_e = w_u = 12 pi rad/s = 6 Hz`, `w_n = 40 pi rad/s = 20 Hz`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Requirements {
    /// Bound on the weighted error over `[0, w_e]` (depends on the stiffness).
    pub gamma_1: f64,
    /// Bound on the control effort over `[0, w_u]`, rad/s per rad (44: the motor limit).
    pub gamma_2: f64,
    /// Bound on `d -> tau_h` over all frequencies (0.03, about -30 dB).
    pub gamma_3: f64,
    /// Bound on `d -> u` over all frequencies; off when `None`.
    pub gamma_4: Option<f64>,
    /// Bound on `n -> tau_h` above `w_n` (0.3, about -10 dB).
    pub gamma_5: f64,
    /// Bound on `n -> u` above `w_n`; off when `None`.
    pub gamma_6: Option<f64>,
    /// Interaction band edge for the error, Hz.
    pub w_e_hz: f64,
    /// Band edge for the control effort, Hz.
    pub w_u_hz: f64,
    /// Start of the noise band, Hz.
    pub w_n_hz: f64,
    /// Slack on the passivity bound: `|S| <= 1 + passivity_tol`. The default 1e-6 absorbs
    /// the rounding of printed coefficients (four digits) on a loop that renders a pure
    /// spring, which is lossless and so sits on the bound at low frequency.
    pub passivity_tol: f64,
    /// Least damping, N s/m at the handle, that the environment (the hand) must add for
    /// the sampled loop to stay dissipative: the bound on its passivity deficit `b_def`.
    /// 0 asks for strict passivity of the sampled loop. Default 1.0, below the damping
    /// measured for a human finger or hand.
    pub min_env_damping: f64,
    /// The error weight.
    pub weight_e: ErrorWeight,
    /// Eq. (12) as the rig feels it: the command noise the sensors cause through the
    /// sampled loop; off when `None` (the paper's set).
    #[serde(default)]
    pub command_noise: Option<CommandNoiseBound>,
    /// The plants the sampled loop must be stable and dissipative on (within
    /// `min_env_damping`); only the nominal plant when `None` (the paper's set).
    #[serde(default)]
    pub family: Option<PlantFamily>,
    /// The DC stiffness rendered: `|Z(0)/Ks - Zd/Ks| <= dc_stiffness_tol` (a fraction
    /// of `Ks`, eq. 3 at `s = 0`); off when `None` (the paper's set, which bounds the
    /// error only through the weighted `gamma_1`, so that `W_e(0) = 1/a = 10` leaves a
    /// DC error of `gamma_1 / 10`). The rig profile's default is
    /// [`rig_dc_stiffness_tol`]: `max(1 % of Zd, 0.005 Ks)`.
    #[serde(default)]
    pub dc_stiffness_tol: Option<f64>,
    /// The controller to beat ([`crate::baseline`]): its own analysis at this
    /// stiffness caps `gamma_2` and the command-noise bound; off when `None` (the
    /// paper's set). The rig profile's default is the paper's PID (eq. 13).
    #[serde(default)]
    pub baseline: Option<BaselineSpec>,
}

/// Design against a baseline controller: the command peak over the chirp band at most
/// `command_peak_share` of the baseline's `|T_phi_u|` peak over `[0, w_u]`, and the
/// per-cycle command noise through the sampled loop at most `noise_share` of the
/// baseline's; the figures are computed from the baseline's own analysis
/// ([`crate::baseline::apply`]) and recorded here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BaselineSpec {
    /// The baseline's controller file; `None`: the paper's PID (eq. 13), built in
    /// (`controllers/paper-pid.toml`).
    pub file: Option<std::path::PathBuf>,
    /// Share of the baseline's command peak `max |T_phi_u|` on `[0, w_u]` allowed.
    pub command_peak_share: f64,
    /// Share of the baseline's per-cycle command noise (RMS) allowed.
    pub noise_share: f64,
    /// The baseline's name, once applied.
    pub name: Option<String>,
    /// The baseline's `max |T_phi_u|` on `[0, w_u]`, rad/s per rad, once applied.
    pub command_peak: Option<f64>,
    /// The baseline's per-cycle command noise, rad/s RMS, once applied.
    pub du_rms_rad_s: Option<f64>,
    /// The baseline's unweighted error peak on `[0, w_e]`, Nm/rad, once applied.
    pub error_peak: Option<f64>,
}

/// The rig profile's share of the baseline's command peak. Measured on the simulated
/// rig (the chirp with the rig file's sensors, lockstep, noise seed 1): the run's
/// `max |omega_d|` exceeds the loop's `|T_phi_u|` peak on `[0, 6 Hz]` by 3.5 % (0.6
/// Ks) to 9.3 % (0.9 Ks) for the paper's PID and by 7.1 % (0.6 Ks) to 11.6 % (0.9 Ks)
/// for designs tuned against it at 0.97 (the chirp's transient and the noise's peaks,
/// a larger share of a small command at 0.9 Ks); at 0.97 a 0.6 Ks design used 12.29
/// rad/s on the rig against the PID's 12.23. 7 % below the baseline's peak covers the
/// difference of those excesses.
pub const BASELINE_COMMAND_PEAK_SHARE: f64 = 0.93;

/// The rig profile's share of the baseline's per-cycle command noise: at 0.8 the
/// command's noise above 20 Hz (over 95 % of it above 150 Hz, where the per-cycle
/// change and the RMS are nearly proportional) stays below the baseline's by a margin
/// the SNR of Table 2 shows.
pub const BASELINE_NOISE_SHARE: f64 = 0.8;

impl Default for BaselineSpec {
    fn default() -> Self {
        Self {
            file: None,
            command_peak_share: BASELINE_COMMAND_PEAK_SHARE,
            noise_share: BASELINE_NOISE_SHARE,
            name: None,
            command_peak: None,
            du_rms_rad_s: None,
            error_peak: None,
        }
    }
}

/// The rig profile's DC-stiffness tolerance at `zd_ratio`, a fraction of `Ks`:
/// `max(0.01 Zd/Ks, 0.005)`. An operator who dials 0.3 Ks feels at most 0.303 Ks; one
/// who dials 0 (transparent) at most a 0.005 Ks spring.
pub fn rig_dc_stiffness_tol(zd_ratio: f64) -> f64 {
    (0.01 * zd_ratio.abs()).max(0.005)
}

/// The bound on the command noise: the RMS change of `omega_d` from one cycle to the
/// next that the rig's [`Sensors`] cause through the sampled loop (a discrete H2 norm,
/// [`crate::robust::command_noise`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CommandNoiseBound {
    /// The bound, rad/s RMS per cycle.
    pub max_du_rms_rad_s: f64,
    /// The sensors.
    pub sensors: Sensors,
}

impl Default for CommandNoiseBound {
    fn default() -> Self {
        Self {
            max_du_rms_rad_s: rig_du_noise_budget(0.6),
            sensors: Sensors::default(),
        }
    }
}

/// The RMS change per cycle of the command allowed on the paper's chirp, rad/s: a drive
/// fed more shakes the handle (issue 13's figure).
pub const MAX_DU_RMS_RAD_S: f64 = 0.5;

/// Loop rate at which the rig profile's noise budget is set, Hz (the driver's default).
pub const RIG_RATE_HZ: f64 = 1000.0;

/// The share of [`MAX_DU_RMS_RAD_S`] left to sensor noise at `zd_ratio`, rad/s: the
/// chirp itself needs part of it. Rendering `Zd` takes the winch along at
/// `phi_m = (1 - zd_ratio) phi_h`, so the command follows `(1 - zd_ratio) dphi_h/dt`;
/// its RMS change per cycle at [`RIG_RATE_HZ`] on the paper's chirp (0-6 Hz, 1 rad) is
/// `c` (0.45 rad/s at 0 Ks, 0.18 at 0.6 Ks), and noise independent of it may add
/// `sqrt(0.5^2 - c^2)`, of which [`RIG_DU_NOISE_SHARE`] is allowed.
pub fn rig_du_noise_budget(zd_ratio: f64) -> f64 {
    let chirp = Chirp::default();
    let dt = 1.0 / RIG_RATE_HZ;
    let n = (chirp.duration_s / dt) as usize;
    let gain = (1.0 - zd_ratio).abs();
    let mut sum = 0.0;
    for i in 1..n {
        let du = gain * (chirp.rate(i as f64 * dt) - chirp.rate((i - 1) as f64 * dt));
        sum += du * du;
    }
    let c2 = sum / (n - 1) as f64;
    RIG_DU_NOISE_SHARE * (MAX_DU_RMS_RAD_S.powi(2) - c2).max(0.0).sqrt()
}

/// The share of the noise allowance `sqrt(0.5^2 - c^2)` the rig profile gives the
/// sampled loop's linear noise figure; the rest is for what that figure leaves out
/// (the backlash, the encoders' quantization as it really falls, the tuner's
/// tolerances). Chosen on the simulated rig (README, "Requirement profiles"): with 95 %
/// the tuned controllers' command changes by at most 0.497 rad/s RMS a cycle on the
/// chirp with the rig's sensors over noise seeds 1-8 (the linear figure falls up to
/// 3.9 % short of the run, at 0.6 Ks with seed 2); with 90 % the 0 Ks design's max |e|
/// is 1.2 % above the paper's PID on the same run.
pub const RIG_DU_NOISE_SHARE: f64 = 0.95;

/// The paper's rig saturates `omega_d` at 44 rad/s; the rig profile bounds the
/// chirp's command to this share of it, leaving 20 % (8.8 rad/s at the paper's 1 rad
/// chirp) for the sensor noise (a few times its RMS) and for model error.
pub const RIG_GAMMA_2_SHARE: f64 = 0.8;

/// A named requirement set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// The paper's Section 3 exactly: nominal plant, `gamma_6` off.
    Paper,
    /// What a real rig needs (the default): the paper's set, plus the command-noise
    /// bound, a plant family with one or two samples of delay, and headroom on
    /// `gamma_2`.
    #[default]
    Rig,
    /// The rig profile with the least relaxation found for a design that beats the
    /// paper's PID at 0 Ks (`--profile rig-relaxed`, [`RELAXED_GAMMA_5`]): `gamma_5`
    /// (`n -> tau_h` above 20 Hz) 0.3 -> 0.35. At `Zd = 0`, `Z/Ks` is the
    /// loop's sensitivity and `T_{n tau_h}` its complement, so the Bode sensitivity
    /// integral trades the error below 6 Hz against `gamma_5` above 20 Hz: under the
    /// rig profile the best 0 Ks designs found either miss the command cap (27.505
    /// against 27.490 rad/s per rad) or have 0.0260 Nm/rad of error peak against the
    /// PID's 0.0236, with `gamma_5` binding (0.2997 of 0.3); with 0.35 it reaches
    /// 0.0223 within the cap. The PID itself has `gamma_5` = 0.645.
    #[serde(rename = "rig-relaxed")]
    RigRelaxed,
}

/// `gamma_5` of [`Profile::RigRelaxed`].
pub const RELAXED_GAMMA_5: f64 = 0.35;

impl std::str::FromStr for Profile {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "paper" => Ok(Self::Paper),
            "rig" => Ok(Self::Rig),
            "rig-relaxed" => Ok(Self::RigRelaxed),
            _ => Err(format!(
                "unknown requirement profile `{s}`: give `rig` (the default), `rig-relaxed` \
                 or `paper`"
            )),
        }
    }
}

impl std::fmt::Display for Profile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Paper => "paper",
            Self::Rig => "rig",
            Self::RigRelaxed => "rig-relaxed",
        })
    }
}

impl Requirements {
    /// The paper's requirements for a desired stiffness `zd_ratio` x Ks.
    pub fn paper(zd_ratio: f64) -> Self {
        Self {
            gamma_1: paper_gamma_1(zd_ratio),
            gamma_2: 44.0,
            gamma_3: 0.03,
            gamma_4: None,
            gamma_5: 0.3,
            gamma_6: None,
            w_e_hz: 6.0,
            w_u_hz: 6.0,
            w_n_hz: 20.0,
            passivity_tol: 1e-6,
            min_env_damping: 1.0,
            weight_e: ErrorWeight::default(),
            command_noise: None,
            family: None,
            dc_stiffness_tol: None,
            baseline: None,
        }
    }

    /// The rig profile for `zd_ratio` x Ks (see [`Profile::Rig`]).
    pub fn rig(zd_ratio: f64) -> Self {
        Self {
            gamma_2: RIG_GAMMA_2_SHARE * 44.0,
            command_noise: Some(CommandNoiseBound {
                max_du_rms_rad_s: rig_du_noise_budget(zd_ratio),
                sensors: Sensors::default(),
            }),
            family: Some(PlantFamily::default()),
            dc_stiffness_tol: Some(rig_dc_stiffness_tol(zd_ratio)),
            baseline: Some(BaselineSpec::default()),
            ..Self::paper(zd_ratio)
        }
    }

    /// The relaxed rig profile for `zd_ratio` x Ks (see [`Profile::RigRelaxed`]).
    pub fn rig_relaxed(zd_ratio: f64) -> Self {
        let mut r = Self::rig(zd_ratio);
        r.gamma_5 = RELAXED_GAMMA_5;
        r
    }

    /// The requirements of a profile.
    pub fn of(profile: Profile, zd_ratio: f64) -> Self {
        match profile {
            Profile::Paper => Self::paper(zd_ratio),
            Profile::Rig => Self::rig(zd_ratio),
            Profile::RigRelaxed => Self::rig_relaxed(zd_ratio),
        }
    }

    /// The requirements as a list, in the paper's order.
    pub fn specs(&self) -> Vec<Spec> {
        let hz = |f: f64| 2.0 * PI * f;
        SpecKind::ALL
            .iter()
            .map(|&kind| {
                let (band, bound) = match kind {
                    SpecKind::Passivity => (Band::ALL, Some(1.0)),
                    SpecKind::E => (Band::up_to(hz(self.w_e_hz)), Some(self.gamma_1)),
                    SpecKind::U => (Band::up_to(hz(self.w_u_hz)), Some(self.gamma_2)),
                    SpecKind::D => (Band::ALL, Some(self.gamma_3)),
                    SpecKind::Du => (Band::ALL, self.gamma_4),
                    SpecKind::N => (Band::from(hz(self.w_n_hz)), Some(self.gamma_5)),
                    SpecKind::Nu => (Band::from(hz(self.w_n_hz)), self.gamma_6),
                };
                Spec { kind, band, bound }
            })
            .collect()
    }

    /// Applies a requirements file (TOML) over these values. Every key is optional;
    /// unknown keys are an error.
    pub fn apply_file(&mut self, path: &Path) -> Result<(), FileError> {
        let (f, text): (RequirementsFile, _) = toml_file::read(path)?;
        let check = |key: &str, v: f64| -> Result<f64, FileError> {
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(FileError::at_key(
                    path,
                    &text,
                    key,
                    format!("`{key}` must be a positive number, got {v}"),
                ))
            }
        };
        macro_rules! set {
            ($($key:ident),*) => {$(
                if let Some(v) = f.$key { self.$key = check(stringify!($key), v)?; }
            )*};
        }
        set!(gamma_1, gamma_2, gamma_3, gamma_5, w_e_hz, w_u_hz, w_n_hz);
        if let Some(v) = f.dc_stiffness_tol {
            self.dc_stiffness_tol = Some(check("dc_stiffness_tol", v)?);
        }
        if let Some(v) = f.gamma_4 {
            self.gamma_4 = Some(check("gamma_4", v)?);
        }
        if let Some(v) = f.gamma_6 {
            self.gamma_6 = Some(check("gamma_6", v)?);
        }
        if let Some(v) = f.passivity_tol {
            if !(v.is_finite() && v >= 0.0) {
                return Err(FileError::at_key(
                    path,
                    &text,
                    "passivity_tol",
                    format!("`passivity_tol` must be >= 0, got {v}"),
                ));
            }
            self.passivity_tol = v;
        }
        if let Some(v) = f.min_env_damping {
            if !(v.is_finite() && v >= 0.0) {
                return Err(FileError::at_key(
                    path,
                    &text,
                    "min_env_damping",
                    format!("`min_env_damping` must be >= 0 N s/m, got {v}"),
                ));
            }
            self.min_env_damping = v;
        }
        if let Some(w) = f.weight_e {
            check("m", w.m)?;
            check("a", w.a)?;
            check("wb_hz", w.wb_hz)?;
            self.weight_e = w;
        }
        if let Some(c) = f.command_noise {
            // Keys left out keep the profile's: the rig profile's bound follows the
            // stiffness, and a file that only describes its sensors must not reset it.
            let profile = self.command_noise;
            let Some(max) = c.max_du_rms_rad_s.or(profile.map(|p| p.max_du_rms_rad_s)) else {
                // The table's line: its own header, or its sensors' when it has none.
                let table = if text.contains("[command_noise]") {
                    "command_noise"
                } else {
                    "command_noise.sensors"
                };
                return Err(FileError::at_key(
                    path,
                    &text,
                    table,
                    "`[command_noise]` needs `max_du_rms_rad_s` (rad/s RMS per cycle) here: \
                     this profile has no noise bound to keep (`--profile rig` has one that \
                     follows the stiffness)",
                ));
            };
            let c = CommandNoiseBound {
                max_du_rms_rad_s: check("max_du_rms_rad_s", max)?,
                sensors: c.sensors.or(profile.map(|p| p.sensors)).unwrap_or_default(),
            };
            if let Some(msg) = c.sensors.problem() {
                let key = msg
                    .split_whitespace()
                    .nth(1)
                    .unwrap_or("sensors")
                    .to_owned();
                return Err(FileError::at_table_key(
                    path,
                    &text,
                    "command_noise.sensors",
                    &key,
                    msg,
                ));
            }
            self.command_noise = Some(c);
        }
        if let Some(b) = f.baseline {
            let mut spec = self.baseline.clone().unwrap_or_default();
            if let Some(file) = b.file {
                if file == "none" {
                    self.baseline = None;
                    return self.apply_rest(path, &text, f.family);
                }
                // Relative to the requirements file's folder.
                let dir = path.parent().unwrap_or(Path::new("."));
                spec.file = Some(dir.join(file));
            }
            for (key, v, slot) in [
                (
                    "command_peak_share",
                    b.command_peak_share,
                    &mut spec.command_peak_share,
                ),
                ("noise_share", b.noise_share, &mut spec.noise_share),
            ] {
                if let Some(v) = v {
                    *slot = check(key, v)?;
                }
            }
            self.baseline = Some(spec);
        }
        self.apply_rest(path, &text, f.family)
    }

    fn apply_rest(
        &mut self,
        path: &Path,
        text: &str,
        family: Option<PlantFamily>,
    ) -> Result<(), FileError> {
        if let Some(fam) = family {
            if let Some(msg) = fam.problem() {
                let key = msg.split_whitespace().nth(1).unwrap_or("family").to_owned();
                return Err(FileError::at_table_key(path, text, "family", &key, msg));
            }
            self.family = Some(fam);
        }
        Ok(())
    }

    /// Switches the baseline to the controller in `file` (`none`: no baseline), keeping
    /// the shares (the profile's defaults when it had none): `tune --baseline FILE`.
    pub fn set_baseline(&mut self, file: &Path) {
        if file == Path::new("none") {
            self.baseline = None;
        } else {
            let mut spec = self.baseline.clone().unwrap_or_default();
            spec.file = Some(file.to_path_buf());
            self.baseline = Some(spec);
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RequirementsFile {
    gamma_1: Option<f64>,
    gamma_2: Option<f64>,
    gamma_3: Option<f64>,
    gamma_4: Option<f64>,
    gamma_5: Option<f64>,
    gamma_6: Option<f64>,
    w_e_hz: Option<f64>,
    w_u_hz: Option<f64>,
    w_n_hz: Option<f64>,
    passivity_tol: Option<f64>,
    min_env_damping: Option<f64>,
    weight_e: Option<ErrorWeight>,
    command_noise: Option<CommandNoiseFile>,
    family: Option<PlantFamily>,
    dc_stiffness_tol: Option<f64>,
    baseline: Option<BaselineFile>,
}

/// A requirements file's `[baseline]`: each key optional, over the profile's.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BaselineFile {
    file: Option<String>,
    command_peak_share: Option<f64>,
    noise_share: Option<f64>,
}

/// A requirements file's `[command_noise]`: each key optional, over the profile's.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CommandNoiseFile {
    max_du_rms_rad_s: Option<f64>,
    sensors: Option<Sensors>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_gamma_1_interpolates_the_table() {
        assert_eq!(paper_gamma_1(0.6), 0.016);
        assert_eq!(paper_gamma_1(0.0), 0.054);
        assert!((paper_gamma_1(0.45) - 0.0225).abs() < 1e-12);
        assert_eq!(paper_gamma_1(1.0), 0.004);
    }

    #[test]
    fn defaults_are_the_papers() {
        let r = Requirements::paper(0.6);
        let specs = r.specs();
        assert_eq!(specs.len(), 7);
        let e = &specs[1];
        assert_eq!(e.kind, SpecKind::E);
        assert!((e.band.hi_rad_s - 12.0 * PI).abs() < 1e-12);
        let n = &specs[5];
        assert!((n.band.lo_rad_s - 40.0 * PI).abs() < 1e-12);
        assert!(specs[4].bound.is_none() && specs[6].bound.is_none());
    }

    #[test]
    fn file_overrides_and_errors() {
        let dir = std::env::temp_dir().join(format!("sea-req-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ok = dir.join("ok.toml");
        std::fs::write(
            &ok,
            "gamma_4 = 0.5\nw_n_hz = 25.0\n[weight_e]\nm = 3.0\na = 0.05\nwb_hz = 4.0\n",
        )
        .unwrap();
        let mut r = Requirements::paper(0.6);
        r.apply_file(&ok).unwrap();
        assert_eq!(r.gamma_4, Some(0.5));
        assert_eq!(r.w_n_hz, 25.0);
        assert_eq!(r.weight_e.m, 3.0);

        let bad = dir.join("bad.toml");
        std::fs::write(&bad, "gamma_1 = 0.01\ngamma_7 = 1.0\n").unwrap();
        let err = r.apply_file(&bad).unwrap_err().to_string();
        assert!(
            err.contains("bad.toml:2") && err.contains("gamma_7"),
            "{err}"
        );

        let neg = dir.join("neg.toml");
        std::fs::write(&neg, "\ngamma_3 = -0.03\n").unwrap();
        let err = r.apply_file(&neg).unwrap_err().to_string();
        assert!(
            err.contains("neg.toml:2") && err.contains("gamma_3"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn rig_profile_tables_and_their_errors() {
        let r = Requirements::rig(0.6);
        assert_eq!(r.gamma_2, 35.2);
        let budget = r.command_noise.unwrap().max_du_rms_rad_s;
        // 0.95 sqrt(0.5^2 - c^2) with c = 0.4 x 0.449 rad/s, the RMS change per ms of
        // the chirp's rate (differenced apart, in python, from the chirp's formula).
        assert!((budget - 0.443).abs() < 0.005, "{budget}");
        assert!(rig_du_noise_budget(0.0) < rig_du_noise_budget(0.9));
        assert_eq!("paper".parse::<Profile>().unwrap(), Profile::Paper);
        assert!("Rig".parse::<Profile>().unwrap_err().contains("`rig`"));

        let dir = std::env::temp_dir().join(format!("sea-req-rig-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ok = dir.join("ok.toml");
        std::fs::write(
            &ok,
            "[command_noise]\nmax_du_rms_rad_s = 0.3\n[command_noise.sensors]\nhandle_noise_um = 2.0\n[family]\ndelays_samples = [1]\n",
        )
        .unwrap();
        let mut p = Requirements::paper(0.6);
        p.apply_file(&ok).unwrap();
        let cn = p.command_noise.unwrap();
        assert_eq!(cn.max_du_rms_rad_s, 0.3);
        assert_eq!(cn.sensors.handle_noise_um, 2.0);
        assert_eq!(
            cn.sensors.handle_resolution_um, 1.0,
            "left-out keys keep defaults"
        );
        assert_eq!(p.family.unwrap().delays_samples, vec![1]);

        // Only the sensors: the rig profile's bound at this stiffness stays; the paper
        // profile has none to keep and says what to give.
        let sensors_only = dir.join("sensors.toml");
        std::fs::write(
            &sensors_only,
            "[command_noise.sensors]\nhandle_noise_um = 0.5\n",
        )
        .unwrap();
        let mut rig0 = Requirements::rig(0.0);
        rig0.apply_file(&sensors_only).unwrap();
        assert_eq!(
            rig0.command_noise.unwrap().max_du_rms_rad_s,
            rig_du_noise_budget(0.0)
        );
        let err = Requirements::paper(0.0)
            .apply_file(&sensors_only)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("sensors.toml:1") && err.contains("max_du_rms_rad_s"),
            "{err}"
        );

        let bad = dir.join("bad.toml");
        std::fs::write(&bad, "gamma_1 = 0.01\n[family]\ngain = [1.25, 0.8]\n").unwrap();
        let err = r.clone().apply_file(&bad).unwrap_err().to_string();
        assert!(err.contains("bad.toml:3") && err.contains("gain"), "{err}");
        std::fs::write(&bad, "[family]\ndelays_samples = [0, 1]\n").unwrap();
        let err = r.clone().apply_file(&bad).unwrap_err().to_string();
        assert!(
            err.contains("bad.toml:2") && err.contains("next SYNC"),
            "{err}"
        );
        std::fs::write(
            &bad,
            "[command_noise.sensors]\nhandle_resolution_um = 1.0\nhandle_noise_um = nan\n",
        )
        .unwrap();
        let err = r.clone().apply_file(&bad).unwrap_err().to_string();
        assert!(
            err.contains("bad.toml:3") && err.contains("handle_noise_um"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
