//! The cable-driven SEA of the paper: Table 1 parameters and the identified `G1(s)`.

use std::path::Path;

use serde::Deserialize;

use crate::lti::{Domain, StateSpace, TransferFunction};
use crate::toml_file::{self, FileError};

/// The rig's physical parameters and its identified open-loop model (paper, Table 1 and
/// eq. 15). Angles and torques are on the motor (winch) side: the handle's linear motion
/// `x` maps to `phi_h = x / winch_radius_m`.
#[derive(Debug, Clone, PartialEq)]
pub struct SeaPlant {
    /// Equivalent rotational stiffness `Ks` of the spring pair, Nm/rad (0.0484).
    pub ks_nm_per_rad: f64,
    /// Linear stiffness of the two springs together, N/m (920).
    pub spring_n_per_m: f64,
    /// Radius of the cable winch, m (7.25 mm).
    pub winch_radius_m: f64,
    /// Gear head ratio, motor turns per winch turn (14).
    pub gear_ratio: f64,
    /// Saturation of the commanded winch velocity `omega_d`, rad/s (44).
    pub omega_max_rad_s: f64,
    /// `G1(s) = tau_h(s) / omega_d(s)`, Nm per rad/s (paper eq. 15).
    pub g1: TransferFunction,
}

impl Default for SeaPlant {
    /// The paper's rig: `G1(s) = -(0.1064 s + 279.4) / (s^3 + 81.64 s^2 + 5821 s + 1389)`.
    fn default() -> Self {
        Self {
            ks_nm_per_rad: 0.0484,
            spring_n_per_m: 920.0,
            winch_radius_m: 0.00725,
            gear_ratio: 14.0,
            omega_max_rad_s: 44.0,
            g1: TransferFunction::new(
                &[-0.1064, -279.4],
                &[1.0, 81.64, 5821.0, 1389.0],
                Domain::Continuous,
            )
            .expect("the paper's G1 is a valid transfer function"),
        }
    }
}

/// A plant file: any subset of the parameters, the rest from the paper.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlantFile {
    ks_nm_per_rad: Option<f64>,
    spring_n_per_m: Option<f64>,
    winch_radius_m: Option<f64>,
    gear_ratio: Option<f64>,
    omega_max_rad_s: Option<f64>,
    g1: Option<TfTable>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TfTable {
    num: Vec<f64>,
    den: Vec<f64>,
}

/// Refuses a `G1` of order beyond [`crate::controller::MAX_ORDER`] or with a coefficient
/// beyond [`crate::controller::MAX_COEFFICIENT`] after dividing by the leading `den`
/// coefficient, as a controller's: beyond them the analysis' products overflow (and the
/// zero-order hold's matrix exponential would be refused), naming the key.
fn check_g1_range(path: &Path, text: &str, tf: &TransferFunction) -> Result<(), FileError> {
    use crate::controller::{MAX_COEFFICIENT, MAX_ORDER};
    if tf.order() > MAX_ORDER {
        return Err(FileError::at_table_key(
            path,
            text,
            "g1",
            "den",
            format!(
                "[g1] den: order {} is beyond the limit of {MAX_ORDER}; reduce the model",
                tf.order()
            ),
        ));
    }
    // `TransferFunction::new` found a nonzero leading `den` coefficient.
    let lead = tf.den[0];
    for (key, values) in [("num", &tf.num), ("den", &tf.den)] {
        if let Some((i, v)) = values
            .iter()
            .map(|v| v / lead)
            .enumerate()
            .find(|(_, v)| !(v.is_finite() && v.abs() <= MAX_COEFFICIENT))
        {
            return Err(FileError::at_table_key(
                path,
                text,
                "g1",
                key,
                format!(
                    "[g1] {key}[{i}] = {v:e} (after dividing by the leading `den` coefficient) \
                     is beyond the coefficient limit |c| <= {MAX_COEFFICIENT:e}; rescale the model"
                ),
            ));
        }
    }
    Ok(())
}

impl SeaPlant {
    /// Reads a plant file (TOML); keys left out keep the paper's values.
    pub fn from_file(path: &Path) -> Result<Self, FileError> {
        let (file, text): (PlantFile, _) = toml_file::read(path)?;
        let mut p = Self::default();
        let positive = |key: &str, v: Option<f64>, slot: &mut f64| -> Result<(), FileError> {
            if let Some(v) = v {
                if !(v.is_finite() && v > 0.0) {
                    return Err(FileError::at_key(
                        path,
                        &text,
                        key,
                        format!("`{key}` must be a positive number, got {v}"),
                    ));
                }
                *slot = v;
            }
            Ok(())
        };
        positive("ks_nm_per_rad", file.ks_nm_per_rad, &mut p.ks_nm_per_rad)?;
        positive("spring_n_per_m", file.spring_n_per_m, &mut p.spring_n_per_m)?;
        positive("winch_radius_m", file.winch_radius_m, &mut p.winch_radius_m)?;
        positive("gear_ratio", file.gear_ratio, &mut p.gear_ratio)?;
        positive(
            "omega_max_rad_s",
            file.omega_max_rad_s,
            &mut p.omega_max_rad_s,
        )?;
        if let Some(g1) = file.g1 {
            toml_file::check_finite_in(path, &text, "g1", "num", &g1.num)?;
            toml_file::check_finite_in(path, &text, "g1", "den", &g1.den)?;
            let tf = TransferFunction::new(&g1.num, &g1.den, Domain::Continuous)
                .map_err(|e| FileError::at_key(path, &text, "g1", format!("[g1]: {e}")))?;
            if tf.num.len() >= tf.den.len() {
                return Err(FileError::at_key(
                    path,
                    &text,
                    "g1",
                    "[g1] must be strictly proper (the motor cannot respond instantly)",
                ));
            }
            check_g1_range(path, &text, &tf)?;
            p.g1 = tf;
        }
        Ok(p)
    }

    /// `Ks` as implied by the linear springs and the winch, `k r^2` (0.04836 Nm/rad for
    /// the paper's rig, printed as 0.0484).
    pub fn ks_from_springs(&self) -> f64 {
        self.spring_n_per_m * self.winch_radius_m * self.winch_radius_m
    }

    /// Converts a rotational damping (Nm s/rad at the winch) to linear damping at the
    /// handle (N s/m): divide by `r^2`.
    pub fn damping_at_handle(&self, b_nms_per_rad: f64) -> f64 {
        b_nms_per_rad / (self.winch_radius_m * self.winch_radius_m)
    }

    /// The rig with another drive (see [`crate::robust`]): `G1'(s) = gain G1(s / speed)`,
    /// the spring and everything else unchanged.
    pub fn drive_variant(&self, gain: f64, speed: f64) -> Self {
        // G1(s/a) with numerator and denominator multiplied by a^n (n = den degree):
        // the coefficient of s^k gets a^(n-k), so a monic denominator stays monic.
        let n = self.g1.den.len() - 1;
        let scale = |c: &[f64], extra: f64| -> Vec<f64> {
            let deg = c.len() - 1;
            c.iter()
                .enumerate()
                .map(|(i, v)| v * extra * speed.powi((n - (deg - i)) as i32))
                .collect()
        };
        let num = scale(&self.g1.num, gain);
        let den = scale(&self.g1.den, 1.0);
        Self {
            g1: TransferFunction::new(&num, &den, Domain::Continuous)
                .expect("scaling a valid G1 by positive factors keeps it valid"),
            ..self.clone()
        }
    }

    /// State-space realization of `G1`.
    pub fn g1_state_space(&self) -> StateSpace {
        self.g1
            .to_state_space()
            .expect("G1 is checked strictly proper when loaded")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use num_complex::Complex64;

    #[test]
    fn paper_values_are_consistent() {
        let p = SeaPlant::default();
        // Table 1: 920 N/m on a 7.25 mm winch is 0.04836 Nm/rad, printed 0.0484.
        assert!((p.ks_from_springs() - p.ks_nm_per_rad).abs() < 1e-4);
        // Paper, Section 4.1: |G1(0)| = 279.4 / 1389 ~ 0.20.
        let g0 = p.g1.eval(Complex64::new(0.0, 0.0)).norm();
        assert!((g0 - 0.2012).abs() < 1e-4);
        // Second factorization of eq. 15: -(2.200 s + 5778)/(s^2 + 81.44 s + 5802)
        // x 1/(s + 0.2394) x 0.0484 agrees to the printed digits.
        let s = Complex64::new(0.0, 30.0);
        let f = -(2.2 * s + 5778.0) / (s * s + 81.44 * s + 5802.0) / (s + 0.2394) * 0.0484;
        assert!((p.g1.eval(s) - f).norm() < 2e-3 * f.norm());
    }

    #[test]
    fn a_g1_beyond_the_coefficient_or_order_limit_is_refused_naming_the_key() {
        let dir = std::env::temp_dir().join(format!("sea-plant-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("big.toml");
        // A monic constant term of 1e300: its zero-order hold was a matrix exponential
        // that never returned.
        std::fs::write(&p, "[g1]\nnum = [1.0]\nden = [1.0, 2.0, 1e300]\n").unwrap();
        let e = SeaPlant::from_file(&p).unwrap_err().to_string();
        assert!(
            e.contains("big.toml:3:") && e.contains("[g1] den[2]"),
            "{e}"
        );
        let q = dir.join("order.toml");
        std::fs::write(
            &q,
            format!("[g1]\nnum = [1.0]\nden = {:?}\n", vec![1.0; 14]),
        )
        .unwrap();
        let e = SeaPlant::from_file(&q).unwrap_err().to_string();
        assert!(e.contains("order 13"), "{e}");
    }
}
