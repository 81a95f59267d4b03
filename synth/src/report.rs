//! The human-readable table of an [`Analysis`].

use std::fmt::{self, Display, Write as _};

use crate::analysis::{Analysis, SpecResult};

fn fmt_band(s: &SpecResult) -> String {
    match s.band_hz {
        [Some(0.0), None] => "all w".to_string(),
        [Some(lo), None] => format!(">= {lo} Hz"),
        [Some(0.0), Some(hi)] => format!("<= {hi} Hz"),
        [Some(lo), Some(hi)] => format!("{lo}..{hi} Hz"),
        _ => "?".to_string(),
    }
}

fn fmt_hz(f: Option<f64>) -> String {
    match f {
        Some(f) => format!("{f:.3} Hz"),
        None => "inf".to_string(),
    }
}

fn fmt_val(v: f64) -> String {
    if v.is_infinite() {
        "inf".to_string()
    } else {
        format!("{v:.6}")
    }
}

impl Display for Analysis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "controller: {}  (Zd = {} Ks)",
            self.controller, self.zd_ratio
        );
        let _ = writeln!(
            out,
            "{:<10} {:<20} {:<11} {:>10} {:>12} {:>12}  result",
            "spec", "transfer", "band", "bound", "peak", "at"
        );
        for s in &self.specs {
            let bound = s.bound.map_or("off".to_string(), |b| format!("{b}"));
            let result = match (s.bound, s.ok) {
                (None, _) => "(not required)".to_string(),
                (Some(_), true) => {
                    format!("ok    ({:.1}% of bound)", 100.0 * s.ratio().unwrap_or(0.0))
                }
                (Some(b), false) => format!(
                    "FAIL  exceeds by {} ({:+.2} dB)",
                    fmt_val(s.peak - b),
                    20.0 * (s.peak / b).log10()
                ),
            };
            let _ = writeln!(
                out,
                "{:<10} {:<20} {:<11} {:>10} {:>12} {:>12}  {result}",
                s.name.name(),
                s.transfer,
                fmt_band(s),
                bound,
                fmt_val(s.peak),
                fmt_hz(s.peak_hz)
            );
        }
        let _ = writeln!(out);
        let stab = if self.stable { "stable" } else { "UNSTABLE" };
        match self.slowest_pole {
            Some(p) => {
                let _ = writeln!(
                    out,
                    "closed loop: {stab}, {} poles; slowest {:.4} {:+.4}j (zeta {:.3}, {:.2} Hz)",
                    self.poles.len(),
                    p.re,
                    p.im.abs(),
                    p.zeta,
                    p.wn_hz
                );
            }
            None => {
                let _ = writeln!(out, "closed loop: {stab}, no states");
            }
        }
        let pa = &self.passivity;
        let _ = writeln!(
            out,
            "passivity: {}; min Re Zbar/|Zbar| = {:.3e} at {:.2} Hz; phase of Zbar in [{:.3}, {:.3}] deg",
            if pa.passive { "passive" } else { "NOT passive" },
            pa.min_re_over_abs,
            pa.min_re_over_abs_hz,
            pa.phase_min_deg,
            pa.phase_max_deg
        );
        if pa.min_re_zbar < 0.0 {
            let _ = writeln!(
                out,
                "           most negative damping Re Zbar = {:.3e} Nm s/rad",
                pa.min_re_zbar
            );
        }
        let dc = self
            .dc_stiffness_ratio
            .map_or("undefined".to_string(), |z| format!("{z:.4}"));
        let dc_check = match self.requirements.dc_stiffness_tol {
            Some(tol) => format!(
                "; bound |Z(0)/Ks - Zd/Ks| <= {tol:.4}: {}",
                if self.dc_stiffness_ok { "ok" } else { "FAIL" }
            ),
            None => "; not required by these requirements".to_string(),
        };
        let _ = writeln!(
            out,
            "DC stiffness Z(0)/Ks = {dc} (desired {}){dc_check}",
            self.zd_ratio
        );
        let _ = writeln!(
            out,
            "unweighted error peak max |T_phi_h->e| on [0, {} Hz] = {:.6} Nm/rad at {}",
            self.requirements.w_e_hz,
            self.error_peak_unweighted,
            fmt_hz(self.error_peak_hz)
        );
        match &self.chirp {
            Some(c) => {
                let _ = writeln!(
                    out,
                    "chirp {}-{} Hz, {} rad over {} s: max |e| = {:.4} Nm, max |omega_d| = {:.2} rad/s",
                    c.motion.f0_hz,
                    c.motion.f1_hz,
                    c.motion.amplitude_rad,
                    c.motion.duration_s,
                    c.max_abs_e,
                    c.max_abs_u
                );
            }
            None => {
                let _ = writeln!(out, "chirp: not simulated (loop unstable)");
            }
        }
        if let Some(sm) = &self.sampled {
            let _ = writeln!(
                out,
                "sampled at {} Hz, {}-sample delay: {}, spectral radius {:.6}; DC stiffness {}; \
                 passivity deficit b_def = {:.3} N s/m at {:.2} Hz (bound min_env_damping = {} N s/m): {}",
                sm.rate_hz,
                sm.delay_samples,
                if sm.stable { "stable" } else { "UNSTABLE" },
                sm.spectral_radius,
                sm.dc_stiffness_ratio
                    .map_or("undefined".to_string(), |z| format!("{z:.4}")),
                sm.b_def_n_s_per_m,
                sm.b_def_hz,
                sm.min_env_damping,
                if sm.ok { "ok" } else { "FAIL" }
            );
        }
        let verdict = |required: bool, ok: bool| match (required, ok) {
            (false, _) => "reported, not required by these requirements",
            (true, true) => "ok",
            (true, false) => "FAIL",
        };
        if let Some(c) = &self.command_noise {
            let s = &c.sensors;
            let figures = c.noise.map_or("loop unstable".to_string(), |n| {
                format!(
                    "omega_d {:.4} rad/s RMS, its change per cycle {:.4} rad/s RMS ({:.4} from the handle encoder)",
                    n.u_rms_rad_s, n.du_rms_rad_s, n.du_rms_handle_rad_s
                )
            });
            let _ = writeln!(
                out,
                "command noise (handle encoder {} um, {} um RMS noise; motor {} increments/rev): {figures}; bound {}: {}",
                s.handle_resolution_um,
                s.handle_noise_um,
                s.motor_increments_per_rev,
                c.max_du_rms_rad_s
                    .map_or("none".to_string(), |b| format!("{b:.3} rad/s")),
                verdict(c.max_du_rms_rad_s.is_some(), c.ok)
            );
        }
        if let Some(fam) = &self.family {
            let w = &fam.worst_report;
            let _ = writeln!(
                out,
                "plant family: {} of {} plants fail; worst {}: {}, spectral radius {:.6}, b_def = {:.3} N s/m at {:.2} Hz: {}",
                fam.failing,
                fam.plants,
                fam.worst,
                if w.stable { "stable" } else { "UNSTABLE" },
                w.spectral_radius,
                w.b_def_n_s_per_m,
                w.b_def_hz,
                verdict(self.requirements.family.is_some(), fam.ok)
            );
        }
        let _ = write!(
            out,
            "verdict: {}",
            if self.ok {
                "all requirements met"
            } else {
                "FAILS"
            }
        );
        f.write_str(&out)
    }
}
