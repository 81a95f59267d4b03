//! The scenario file.
//!
//! ```toml
//! description = "the paper's 0.6 Ks controller on the chirp"
//! controller = "controllers/paper-hinf-0.6.toml"  # relative to the workspace root
//! zd_ratio = 0.6              # optional: override the file's (the PID's gains do not depend on Zd)
//! motion = "chirp:0:6:1.0"    # vcan-sim's --motion syntax (with [arm]: its reference)
//! duration_s = 10.0           # rendering time
//! rate_hz = 1000.0            # optional, default the rig's
//! allow_nonpassive = false
//! allow_nonrobust = false     # true: run a controller that fails on the plant family
//! [sim]                       # optional simulator options; a sensor key left out is
//! noise_um = 0.5              #   the rig file's ([encoder] noise_um: 0.5 um RMS,
//! quantization_um = 1.0       #   [encoder] resolution_um: 1 um,
//! backlash_rad = 0.001        #   [sim] backlash_rad: 1 mrad)
//! disturbance = "sine:3:0.5"  # off unless given
//! drop_rate = 0.02            # each TPDO lost with this probability once the hand moves
//! seed = 1
//! [arm]                       # optional: the hand is a passive arm, not a motion source
//! mass_kg = 1.0               #   m x'' = -b x' - k (x - x_ref) + F, x_ref = r phi(t) of
//! damping_n_s_per_m = 1.0     #   `motion`, F = tau_h / r the cable's force on the hand
//! stiffness_n_per_m = 200.0
//! [expect]                    # every key optional
//! max_abs_e_nm = 0.0076       # upper bounds on the Table 2 metrics
//! sse_nm2 = 0.5
//! max_abs_omega_d_rad_s = 17.5
//! snr_omega_d_db_min = 10.0   # a lower bound
//! max_du_rms_rad_s = 0.5      # RMS change of omega_d per cycle
//! max_abs_e_vs_analysis = 0.05  # |max|e| / sea-synth's continuous-time chirp simulation - 1|
//! max_abs_e_vs_sampled = 0.05   # the same against sea-synth's sampled-loop model
//! e_floor_nm = 1e-4           # the absolute part of both: |max|e| - model| <= floor + tol x model
//! better_than = "pid-0.6"     # another scenario (file stem): its max |e| and SSE must be larger
//! sse_below = "pid-0"         # ... or only its SSE
//! end_drive_state = "switch on disabled"
//! faults = 0
//! max_hand_energy_j = 0.02    # with [arm]: upper bound on E(t) = int F x' dt, J
//! hand_growth_max = 1.5       # with [arm]: bounds on the RMS handle velocity of the
//! hand_growth_min = 3.0       #   run's last second over its first
//! min_hand_energy_last_s_j = 0.01  # with [arm]: energy into the hand in the last second
//! ```
//!
//! With an `[arm]` the runner also reports (without a bound) the energy the actuator
//! delivered to the hand (`E` at the end and its largest value, J; positive: the
//! actuator did work on the hand) and the RMS handle velocity of the first and the
//! last second of the run (the last second ends at `duration_s`, or is the last whole
//! second simulated when a fault ended the run sooner).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use sea_synth::toml_file::{self, FileError};

/// One acceptance scenario.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// What it shows.
    pub description: String,
    /// Controller file, relative to the workspace root.
    pub controller: PathBuf,
    /// Override of the controller's `Zd / Ks`.
    pub zd_ratio: Option<f64>,
    /// The hand's motion (`vcan-sim --motion` syntax).
    pub motion: String,
    /// Rendering time, s.
    pub duration_s: f64,
    /// Loop rate, Hz.
    pub rate_hz: Option<f64>,
    /// Run although not passive within the rig's margin.
    #[serde(default)]
    pub allow_nonpassive: bool,
    /// Run although unstable or not passive on a plant of the rig profile's family
    /// (the paper's printed controllers, as studies).
    #[serde(default)]
    pub allow_nonrobust: bool,
    /// Simulator options.
    #[serde(default)]
    pub sim: SimOptions,
    /// The hand as a passive arm (`vcan-sim --arm`); `None`: a motion source.
    pub arm: Option<ArmTable>,
    /// Expected bounds.
    #[serde(default)]
    pub expect: Expect,
    /// The file's stem (set when read).
    #[serde(skip)]
    pub name: String,
}

/// The `[arm]` table: the passive arm at the handle (`vcan_sim::Arm`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmTable {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Damping, N s/m.
    pub damping_n_s_per_m: f64,
    /// Stiffness to the reference, N/m.
    pub stiffness_n_per_m: f64,
}

impl ArmTable {
    /// The simulator's arm.
    pub fn arm(&self) -> vcan_sim::Arm {
        vcan_sim::Arm {
            mass_kg: self.mass_kg,
            damping_n_s_per_m: self.damping_n_s_per_m,
            stiffness_n_per_m: self.stiffness_n_per_m,
        }
    }
}

/// Simulator options of a scenario (`vcan-sim`'s flags). A sensor left out is the rig
/// file's (`sea_rig::Sensors`).
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimOptions {
    /// Handle-encoder noise, um (default: the rig's `[encoder] noise_um`).
    pub noise_um: Option<f64>,
    /// Handle-encoder resolution, um (default: the rig's `[encoder] resolution_um`).
    pub quantization_um: Option<f64>,
    /// Backlash, rad (default: the rig's `[sim] backlash_rad`).
    pub backlash_rad: Option<f64>,
    /// Input disturbance (`sine:HZ:RAD_S`, `step:T_S:RAD_S`).
    pub disturbance: Option<String>,
    /// Probability that each TPDO is lost, from the first period in Operation enabled
    /// (`vcan-sim --fault drop:RATE@t:0`): inputs missing from their cycle at random,
    /// as when a node or the bus is too slow for the cycle.
    pub drop_rate: Option<f64>,
    /// Noise seed.
    pub seed: Option<u64>,
}

/// What the run must show.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Expect {
    /// Upper bound on `max |e|`, Nm.
    pub max_abs_e_nm: Option<f64>,
    /// Upper bound on the SSE, (Nm)^2.
    pub sse_nm2: Option<f64>,
    /// Upper bound on `max |omega_d|`, rad/s.
    pub max_abs_omega_d_rad_s: Option<f64>,
    /// Lower bound on the SNR of `omega_d`, dB.
    pub snr_omega_d_db_min: Option<f64>,
    /// Upper bound on the RMS change of `omega_d` per cycle, rad/s.
    pub max_du_rms_rad_s: Option<f64>,
    /// Relative tolerance of `max |e|` against sea-synth's simulation of the same loop.
    pub max_abs_e_vs_analysis: Option<f64>,
    /// Relative tolerance of `max |e|` against sea-synth's sampled-loop model (ZOH
    /// plant, discrete controller, one-sample delay) of the same run.
    pub max_abs_e_vs_sampled: Option<f64>,
    /// The absolute part of the two tolerances above, Nm: the sensors' floor, which the
    /// linear models have not (quantization, noise, backlash); the run passes when
    /// `|max|e| - model| <= e_floor_nm + tolerance x model`. Default 0.
    pub e_floor_nm: Option<f64>,
    /// A scenario whose max |e| and SSE must both be larger than this one's.
    pub better_than: Option<String>,
    /// A scenario whose SSE (only) must be larger than this one's: where a design is
    /// known not to beat the other on max |e| (say why in the description).
    pub sse_below: Option<String>,
    /// The drive's CiA 402 state at the end (as `sea-driver` prints it).
    pub end_drive_state: Option<String>,
    /// Number of faults.
    pub faults: Option<usize>,
    /// With an arm: upper bound on the largest energy delivered to the hand, J.
    pub max_hand_energy_j: Option<f64>,
    /// With an arm: upper bound on the growth, the RMS handle velocity of the last
    /// second over the first's.
    pub hand_growth_max: Option<f64>,
    /// With an arm: lower bound on the same growth (a fragile controller's run).
    pub hand_growth_min: Option<f64>,
    /// With an arm: lower bound on the energy delivered to the hand in the last second,
    /// J.
    pub min_hand_energy_last_s_j: Option<f64>,
}

impl Scenario {
    /// What the controller check lets through for this scenario.
    pub fn allow(&self) -> sea_driver::controller_check::Allow {
        sea_driver::controller_check::Allow {
            nonpassive: self.allow_nonpassive,
            nonrobust: self.allow_nonrobust,
        }
    }

    /// Reads a scenario file. `duration_s` must be positive, `rate_hz` within
    /// [`sea_rig::check_rate`]'s range and `zd_ratio` finite and >= 0; a bad value is
    /// refused with its key's line.
    pub fn from_file(path: &Path) -> Result<Self, FileError> {
        let (mut s, text): (Self, _) = toml_file::read(path)?;
        s.name = path
            .file_stem()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if !(s.duration_s.is_finite() && s.duration_s > 0.0) {
            return Err(FileError::at_key(
                path,
                &text,
                "duration_s",
                format!(
                    "`duration_s` must be a positive number of seconds, got {}",
                    s.duration_s
                ),
            ));
        }
        if let Some(r) = s.rate_hz {
            sea_rig::check_rate(r).map_err(|m| {
                FileError::at_key(path, &text, "rate_hz", format!("`rate_hz`: {m}"))
            })?;
        }
        if let Some(z) = s.zd_ratio
            && !(z.is_finite() && z >= 0.0)
        {
            return Err(FileError::at_key(
                path,
                &text,
                "zd_ratio",
                format!("`zd_ratio` must be a finite number >= 0 (Zd / Ks), got {z}"),
            ));
        }
        for (table, key, v) in [
            ("sim", "noise_um", s.sim.noise_um),
            ("sim", "quantization_um", s.sim.quantization_um),
            ("sim", "backlash_rad", s.sim.backlash_rad),
            ("expect", "e_floor_nm", s.expect.e_floor_nm),
        ] {
            if let Some(v) = v
                && !(v.is_finite() && v >= 0.0)
            {
                return Err(FileError::at_key(
                    path,
                    &text,
                    key,
                    format!("`[{table}] {key}` must be a number >= 0, got {v}"),
                ));
            }
        }
        if let Some(r) = s.sim.drop_rate
            && !(0.0..1.0).contains(&r)
        {
            return Err(FileError::at_key(
                path,
                &text,
                "drop_rate",
                format!("`[sim] drop_rate` must be a probability in [0, 1), got {r}"),
            ));
        }
        if let Some(a) = &s.arm {
            for (key, v, min, unit) in [
                ("mass_kg", a.mass_kg, None, "kg"),
                ("damping_n_s_per_m", a.damping_n_s_per_m, Some(0.0), "N s/m"),
                ("stiffness_n_per_m", a.stiffness_n_per_m, Some(0.0), "N/m"),
            ] {
                let ok = v.is_finite() && min.map_or(v > 0.0, |m| v >= m);
                if !ok {
                    let want = if min.is_some() { ">= 0" } else { "> 0" };
                    return Err(FileError::at_key(
                        path,
                        &text,
                        key,
                        format!("`[arm] {key}` must be a number {want} {unit}, got {v}"),
                    ));
                }
            }
        }
        Ok(s)
    }

    /// All `*.toml` scenarios in `dir`, sorted by name.
    pub fn all_in(dir: &Path) -> Result<Vec<Self>, FileError> {
        let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| FileError::new(dir, format!("cannot list scenarios: {e}")))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        paths.sort();
        paths.iter().map(|p| Self::from_file(p)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_scenarios_parse_and_refer_to_each_other_consistently() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
        for dir in [dir.clone(), dir.join("table2")] {
            check_set(&dir);
        }
    }

    /// Every scenario of `dir` names an existing controller and scenarios of the set.
    fn check_set(dir: &Path) {
        let all = Scenario::all_in(dir).unwrap();
        assert!(all.len() >= 2);
        for s in &all {
            let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
            assert!(
                root.join(&s.controller).exists(),
                "{}: {:?}",
                s.name,
                s.controller
            );
            for b in [&s.expect.better_than, &s.expect.sse_below]
                .into_iter()
                .flatten()
            {
                assert!(all.iter().any(|o| &o.name == b), "{}: unknown {b}", s.name);
            }
        }
    }

    #[test]
    fn unknown_keys_are_refused_with_the_line() {
        let p = std::env::temp_dir().join(format!("sea-scn-{}.toml", std::process::id()));
        std::fs::write(
            &p,
            "description = \"x\"\ncontroller = \"k.toml\"\nmotion = \"sine:1:1\"\nduration_s = 1.0\n[expect]\nmax_e = 1.0\n",
        )
        .unwrap();
        let e = Scenario::from_file(&p).unwrap_err().to_string();
        assert!(
            e.contains(":6") && e.contains("unknown field `max_e`"),
            "{e}"
        );
    }

    #[test]
    fn the_arm_and_sensor_keys_are_read_and_checked_with_the_line() {
        let head = "description = \"x\"\ncontroller = \"k.toml\"\nmotion = \"sine:1:1\"\nduration_s = 1.0\n";
        let p = std::env::temp_dir().join(format!("sea-scn-arm-{}.toml", std::process::id()));
        std::fs::write(
            &p,
            format!("{head}[sim]\nnoise_um = 0.0\n[arm]\nmass_kg = 1.0\ndamping_n_s_per_m = 1.0\nstiffness_n_per_m = 200.0\n"),
        )
        .unwrap();
        let s = Scenario::from_file(&p).unwrap();
        assert_eq!((s.sim.noise_um, s.sim.backlash_rad), (Some(0.0), None));
        assert_eq!(s.arm.unwrap().arm().to_string(), "1:1:200");
        for (extra, want) in [
            (
                "[arm]\nmass_kg = 0.0\ndamping_n_s_per_m = 1.0\nstiffness_n_per_m = 1.0\n",
                ":6: `[arm] mass_kg` must be a number > 0 kg",
            ),
            (
                "[arm]\nmass_kg = 1.0\ndamping_n_s_per_m = -1.0\nstiffness_n_per_m = 1.0\n",
                ":7: `[arm] damping_n_s_per_m` must be a number >= 0 N s/m",
            ),
            (
                "[arm]\nmass_kg = 1.0\nstiffness_n_per_m = 1.0\n",
                "missing field `damping_n_s_per_m`",
            ),
            (
                "[sim]\nbacklash_rad = -0.1\n",
                ":6: `[sim] backlash_rad` must be",
            ),
            (
                "[expect]\nfaults = 0\ne_floor_nm = -1e-4\n",
                ":7: `[expect] e_floor_nm` must be",
            ),
            (
                "[sim]\ndrop_rate = 1.0\n",
                ":6: `[sim] drop_rate` must be a probability in [0, 1), got 1",
            ),
        ] {
            std::fs::write(&p, format!("{head}{extra}")).unwrap();
            let e = Scenario::from_file(&p).unwrap_err().to_string();
            assert!(e.contains(want), "{extra}: {e}");
        }
        let _ = std::fs::remove_file(&p);
    }

    /// `rate_hz = nan` used to run (and fault on the first cycle while the scenario
    /// reported all passed); `0` and `1e9` and `zd_ratio = nan` were not refused either.
    #[test]
    fn bad_rates_and_zd_ratios_are_refused_with_the_line() {
        let head = "description = \"x\"\ncontroller = \"k.toml\"\nmotion = \"sine:1:1\"\nduration_s = 1.0\n";
        for (i, (extra, key)) in [
            ("rate_hz = nan\n", "rate_hz"),
            ("rate_hz = 0.0\n", "rate_hz"),
            ("rate_hz = 1e9\n", "rate_hz"),
            ("zd_ratio = nan\n", "zd_ratio"),
            ("zd_ratio = -0.5\n", "zd_ratio"),
        ]
        .into_iter()
        .enumerate()
        {
            let p =
                std::env::temp_dir().join(format!("sea-scn-bad{i}-{}.toml", std::process::id()));
            std::fs::write(&p, format!("{head}{extra}")).unwrap();
            let e = Scenario::from_file(&p).unwrap_err().to_string();
            assert!(e.contains(":5") && e.contains(key), "{extra}: {e}");
            if key == "rate_hz" {
                assert!(e.contains("10..=10000 Hz"), "{e}");
            }
            let _ = std::fs::remove_file(&p);
        }
    }
}
