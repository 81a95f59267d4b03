//! The paper's Table 2 reproduced from scenario runs: per stiffness and method, the four
//! metrics of [`sea_driver::metrics`] beside the paper's experimental values, and each
//! ordering the paper reports stated as reproduced or not.
//!
//! A scenario takes part when its file stem is `table2-METHOD-ZD` (e.g.
//! `table2-order3-0.6`): METHOD `pid` (the paper's passivity-based PID, eq. 13),
//! `pidf` (the H-infinity synthesis-based filtered PID), `order3` (the H-infinity
//! 3rd-order controller) or `printed` (the paper's own H-infinity controller, a row of
//! its own without paper values: the paper's H-infinity column is what it measured),
//! ZD the stiffness ratio as one of 0, 0.3, 0.6, 0.9.

use std::fmt::Write as _;

use crate::runner::Outcome;
use sea_driver::metrics::Table2;

/// A column of the paper's Table 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Method {
    /// H-infinity synthesis with a 3rd-order controller.
    Hinf,
    /// H-infinity synthesis-based (filtered) PID.
    HinfPid,
    /// The passivity-based PID of eq. (13).
    Pid,
    /// The paper's printed H-infinity controller (0.6 Ks), beside ours.
    Printed,
}

impl Method {
    fn from_stem(s: &str) -> Option<Self> {
        match s {
            "order3" => Some(Self::Hinf),
            "pidf" => Some(Self::HinfPid),
            "pid" => Some(Self::Pid),
            "printed" => Some(Self::Printed),
            _ => None,
        }
    }

    /// The paper's column name.
    pub fn label(self) -> &'static str {
        match self {
            Self::Hinf => "H-inf",
            Self::HinfPid => "H-inf-PID",
            Self::Pid => "PID",
            Self::Printed => "H-inf (paper's printed K)",
        }
    }
}

/// One cell group of the paper's Table 2: `(zd_ratio, method, max |e| Nm, SSE (Nm)^2,
/// max |omega_d| rad/s, SNR dB)`, copied from the paper (Yu, Zou, Sun 2019, Table 2,
/// experiments on the rig; the H-inf-PID was run at 0.6 Ks only).
pub const PAPER: [(f64, Method, f64, f64, f64, f64); 9] = [
    (0.0, Method::Hinf, 0.0149, 1.4238, 19.5, 18.3),
    (0.0, Method::Pid, 0.0221, 3.1702, 24.6, 16.2),
    (0.3, Method::Hinf, 0.0116, 0.8262, 15.6, 15.8),
    (0.3, Method::Pid, 0.0143, 1.5970, 19.4, 13.2),
    (0.6, Method::Hinf, 0.0055, 0.0561, 11.2, 13.9),
    (0.6, Method::HinfPid, 0.0065, 0.1677, 11.3, 12.1),
    (0.6, Method::Pid, 0.0095, 0.5241, 14.9, 10.2),
    (0.9, Method::Hinf, 0.0028, 0.0341, 5.8, 12.3),
    (0.9, Method::Pid, 0.0057, 0.0411, 12.9, -4.5),
];

/// The stiffnesses of the table.
pub const STIFFNESSES: [f64; 4] = [0.0, 0.3, 0.6, 0.9];

/// Which scenario of the table an outcome is: `(zd_ratio, method)`.
pub fn cell_of(scenario: &str) -> Option<(f64, Method)> {
    let rest = scenario.strip_prefix("table2-")?;
    let (method, zd) = rest.rsplit_once('-')?;
    let zd: f64 = zd.parse().ok()?;
    let zd = STIFFNESSES.into_iter().find(|s| (s - zd).abs() < 1e-9)?;
    Some((zd, Method::from_stem(method)?))
}

fn metrics(t: &Table2) -> [f64; 4] {
    [
        t.max_abs_e_nm,
        t.sse_nm2,
        t.max_abs_omega_d_rad_s,
        t.snr_omega_d_db,
    ]
}

const METRICS: [(&str, bool); 4] = [
    ("max |e| (Nm)", true),
    ("SSE ((Nm)^2)", true),
    ("max |omega_d| (rad/s)", true),
    ("SNR of omega_d (dB)", false),
];

/// The table, and below it each ordering of the paper with the verdict on ours.
/// Outcomes that are not table cells are left out.
pub fn markdown(outcomes: &[Outcome]) -> String {
    let ours: Vec<(f64, Method, [f64; 4])> = outcomes
        .iter()
        .filter_map(|o| cell_of(&o.scenario).map(|(z, m)| (z, m, metrics(&o.report.table2))))
        .collect();
    let mut s = String::from(
        "| Zd | method | max abs e (Nm) | paper | SSE ((Nm)^2) | paper | max abs omega_d (rad/s) | paper | SNR of omega_d (dB) | paper |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let fmt =
        |v: Option<f64>, digits: usize| v.map_or("-".to_string(), |v| format!("{v:.digits$}"));
    for zd in STIFFNESSES {
        for m in [Method::Hinf, Method::Printed, Method::HinfPid, Method::Pid] {
            let mine = ours
                .iter()
                .find(|(z, mm, _)| *z == zd && *mm == m)
                .map(|c| c.2);
            let paper = PAPER
                .iter()
                .find(|p| p.0 == zd && p.1 == m)
                .map(|p| [p.2, p.3, p.4, p.5]);
            if mine.is_none() && paper.is_none() {
                continue;
            }
            let _ = write!(s, "| {zd} Ks | {} ", m.label());
            for (i, digits) in [4, 4, 1, 1].into_iter().enumerate() {
                let _ = write!(
                    s,
                    "| {} | {} ",
                    fmt(mine.map(|v| v[i]), digits),
                    fmt(paper.map(|v| v[i]), digits)
                );
            }
            s.push_str("|\n");
        }
    }
    s.push_str("\nOrderings (the paper's, and whether these runs show them):\n\n");
    for zd in STIFFNESSES {
        let present: Vec<Method> = [Method::Hinf, Method::HinfPid, Method::Pid]
            .into_iter()
            .filter(|m| PAPER.iter().any(|p| p.0 == zd && p.1 == *m))
            .collect();
        for (i, (name, lower_better)) in METRICS.iter().enumerate() {
            let paper_of = |m: Method| {
                PAPER
                    .iter()
                    .find(|p| p.0 == zd && p.1 == m)
                    .map(|p| [p.2, p.3, p.4, p.5][i])
            };
            let ours_of = |m: Method| {
                ours.iter()
                    .find(|(z, mm, _)| *z == zd && *mm == m)
                    .map(|c| c.2[i])
            };
            let order = |f: &dyn Fn(Method) -> Option<f64>| -> Option<Vec<Method>> {
                let mut v: Vec<(Method, f64)> = present
                    .iter()
                    .map(|&m| f(m).map(|x| (m, x)))
                    .collect::<Option<_>>()?;
                v.sort_by(|a, b| {
                    let c = a.1.total_cmp(&b.1);
                    if *lower_better { c } else { c.reverse() }
                });
                Some(v.into_iter().map(|p| p.0).collect())
            };
            let Some(paper_order) = order(&paper_of) else {
                continue;
            };
            let digits = [4, 4, 1, 1][i];
            let join = |o: &[Method], f: &dyn Fn(Method) -> Option<f64>| {
                o.iter()
                    .map(|m| format!("{} {}", m.label(), fmt(f(*m), digits)))
                    .collect::<Vec<_>>()
                    .join(if *lower_better { " < " } else { " > " })
            };
            let verdict = match order(&ours_of) {
                Some(o) if o == paper_order => format!("reproduced ({})", join(&o, &ours_of)),
                Some(o) => format!("NOT reproduced: ours {}", join(&o, &ours_of)),
                None => "not run".to_string(),
            };
            let _ = writeln!(
                s,
                "- {zd} Ks, {name}: paper {}; {verdict}",
                join(&paper_order, &paper_of)
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_are_read_from_the_stem() {
        assert_eq!(cell_of("table2-order3-0.6"), Some((0.6, Method::Hinf)));
        assert_eq!(cell_of("table2-pid-0"), Some((0.0, Method::Pid)));
        assert_eq!(cell_of("table2-pidf-0.30"), Some((0.3, Method::HinfPid)));
        assert_eq!(
            cell_of("table2-pid-0.5"),
            None,
            "not a stiffness of the table"
        );
        assert_eq!(cell_of("pid-0.6"), None);
        assert_eq!(cell_of("table2-lqr-0.6"), None);
    }
}
