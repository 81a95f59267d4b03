//! `sea-synth sweep`: the smallest achievable error across desired stiffnesses.
//!
//! The stiffnesses are split into chains of neighbours, one per core ([`chains`]). The
//! first stiffness of a chain is tuned with the usual seeded starts; each next one with
//! a warm start from the previous result, [`WARM_RANDOM_STARTS`] random starts and
//! [`WARM_HOPS`] hops, so each chain follows a family of controllers.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::plant::SeaPlant;
use crate::requirements::Requirements;
use crate::tune::{TuneError, TuneOptions, tune, worker_threads};

/// Random starts per stiffness once the previous stiffness gives a warm start.
pub const WARM_RANDOM_STARTS: usize = 2;

/// Basin hops per stiffness once the previous stiffness gives a warm start.
pub const WARM_HOPS: usize = 2;

/// One stiffness of a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepRow {
    /// `Zd / Ks`.
    pub zd_ratio: f64,
    /// Every hard requirement met.
    pub feasible: bool,
    /// The weighted error peak reached (the smallest achievable gamma_1 found).
    pub gamma_e: f64,
    /// `max |T_{phi_h e}|` over `[0, w_e]`, Nm/rad.
    pub error_unweighted: f64,
    /// Sampled-loop passivity deficit, N s/m.
    pub b_def_n_s_per_m: f64,
    /// The controller file written.
    pub file: PathBuf,
    /// Wall time of this stiffness, s.
    pub seconds: f64,
}

/// Errors of a sweep.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// A stiffness could not be tuned at all.
    #[error("at Zd = {0} Ks: {1}")]
    Tune(f64, TuneError),
    /// An output could not be written.
    #[error("writing {0}: {1}")]
    Io(PathBuf, std::io::Error),
}

/// Most stiffnesses a sweep takes.
pub const MAX_POINTS: usize = 1000;

/// What [`parse_range`] accepts, for its messages.
const ACCEPTED: &str = "give START:END:STEP with 0 <= START < END and 0 < STEP <= END - START, \
     e.g. 0:1:0.05, or one stiffness as Z or Z:Z:STEP";

/// Parses `START:END:STEP` into the stiffness ratios `START, START + STEP, ...` up to
/// END (inclusive within rounding), or a single `Z` into `[Z]`.
///
/// Refused, with a message saying what is accepted: a value that is not a finite
/// number, `START < 0`, `END < START`, `STEP <= 0`, and a STEP larger than a non-empty
/// range (`0:0.05:1`, END and STEP swapped), which would silently give one stiffness:
/// one stiffness comes only from `START == END`. More than [`MAX_POINTS`] is refused.
pub fn parse_range(s: &str) -> Result<Vec<f64>, String> {
    let num = |what: &str, t: &str| match t.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("{what} `{t}` is not finite; {ACCEPTED}")),
        Err(_) => Err(format!("{what} `{t}` is not a number; {ACCEPTED}")),
    };
    let parts: Vec<&str> = s.split(':').collect();
    let (a, b, step) = match parts.as_slice() {
        [z] => {
            let z = num("Z", z)?;
            (z, z, 1.0)
        }
        [a, b, st] => (num("START", a)?, num("END", b)?, num("STEP", st)?),
        _ => {
            return Err(format!(
                "expected three values separated by `:`; {ACCEPTED}"
            ));
        }
    };
    if a < 0.0 {
        return Err(format!("START {a} is negative; {ACCEPTED}"));
    }
    if b < a {
        return Err(format!("END {b} is below START {a}; {ACCEPTED}"));
    }
    if step <= 0.0 {
        return Err(format!("STEP {step} is not positive; {ACCEPTED}"));
    }
    if b > a && step > b - a {
        return Err(format!(
            "STEP {step} is larger than the range {a}..{b}, which would give one stiffness \
             (END and STEP swapped? {a}:{step}:{b}); {ACCEPTED}"
        ));
    }
    let n = ((b - a) / step + 1e-9).floor();
    if n >= MAX_POINTS as f64 {
        return Err(format!(
            "{} stiffnesses is too many (at most {MAX_POINTS}); {ACCEPTED}",
            n + 1.0
        ));
    }
    Ok((0..=n as usize)
        .map(|i| ((a + i as f64 * step) * 1e9).round() / 1e9)
        .collect())
}

/// Tunes each `(zd, requirements)`, writing `zd-X.XX.toml` into `out_dir` (created if
/// missing), then `sweep.csv` and `sweep.md` (rows in the order of `cases`). `report`
/// is called after each stiffness, from the thread that tuned it. The figure is drawn
/// by the `plot` module (`plot::sweep::write_sweep`).
///
/// The cases run as [`chains`] of neighbours, each continuing from its own previous
/// result: one chain per worker thread (`base.threads`, 0 for one per core), each
/// chain's synthesis on the threads left to it. Within a synthesis the rounds after
/// the starts have fewer jobs than cores, so independent chains keep every core busy
/// where one chain left them idle (132 % CPU on two cores).
pub fn sweep(
    plant: &SeaPlant,
    cases: &[(f64, Requirements)],
    base: &TuneOptions,
    out_dir: &Path,
    report: &(dyn Fn(&SweepRow) + Sync),
) -> Result<Vec<SweepRow>, SweepError> {
    let io = |p: &Path, e: std::io::Error| SweepError::Io(p.to_path_buf(), e);
    std::fs::create_dir_all(out_dir).map_err(|e| io(out_dir, e))?;
    let threads = worker_threads(base.threads);
    let plan = chains(cases.len(), threads);
    let inner = TuneOptions {
        threads: (threads / plan.len().max(1)).max(1),
        ..base.clone()
    };
    let results: Vec<Result<Vec<(usize, SweepRow)>, SweepError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = plan
            .iter()
            .map(|chain| {
                let inner = &inner;
                scope.spawn(move || run_chain(plant, cases, chain, inner, out_dir, report))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    });
    let mut indexed = Vec::with_capacity(cases.len());
    for r in results {
        indexed.extend(r?);
    }
    indexed.sort_by_key(|(i, _)| *i);
    let rows: Vec<SweepRow> = indexed.into_iter().map(|(_, row)| row).collect();
    let csv = out_dir.join("sweep.csv");
    std::fs::write(&csv, table_csv(&rows)).map_err(|e| io(&csv, e))?;
    let md = out_dir.join("sweep.md");
    std::fs::write(&md, table_markdown(&rows)).map_err(|e| io(&md, e))?;
    Ok(rows)
}

/// The order in which `n` cases are tuned by `threads` workers: one chain of
/// neighbouring indices per worker (at most one per two cases, so that each chain has
/// a neighbour to continue from), each ascending from its block's low end. Ascending:
/// the stiff end `Zd = Ks` is degenerate (`e = 0` identically), and a chain run down
/// from it held worse basins (0.9 Ks: 0.00099 Nm/rad against 0.00010 from below).
pub fn chains(n: usize, threads: usize) -> Vec<Vec<usize>> {
    let k = threads.clamp(1, (n / 2).max(1));
    (0..k)
        .map(|c| ((c * n / k)..((c + 1) * n / k)).collect::<Vec<_>>())
        .filter(|c| !c.is_empty())
        .collect()
}

/// Tunes the cases of one chain in its order, each from the previous feasible result.
fn run_chain(
    plant: &SeaPlant,
    cases: &[(f64, Requirements)],
    chain: &[usize],
    base: &TuneOptions,
    out_dir: &Path,
    report: &(dyn Fn(&SweepRow) + Sync),
) -> Result<Vec<(usize, SweepRow)>, SweepError> {
    let mut rows = Vec::with_capacity(chain.len());
    let mut warm: Option<Vec<f64>> = None;
    for &i in chain {
        let (zd, req) = &cases[i];
        // With a neighbour to start from, a few random starts and hops besides it
        // suffice, one result is polished, and the filtered-PID continuation is not
        // needed.
        let opts = match &warm {
            Some(theta) => TuneOptions {
                zd_ratio: *zd,
                warm_starts: vec![theta.clone()],
                starts: base.starts.min(WARM_RANDOM_STARTS),
                hops: base.hops.min(WARM_HOPS),
                polish: base.polish.min(1),
                pidf_warm_start: false,
                ..base.clone()
            },
            None => TuneOptions {
                zd_ratio: *zd,
                ..base.clone()
            },
        };
        let r = tune(plant, req, &opts, &|_| {}).map_err(|e| SweepError::Tune(*zd, e))?;
        let file = out_dir.join(format!("zd-{zd:.2}.toml"));
        std::fs::write(&file, r.controller.to_toml())
            .map_err(|e| SweepError::Io(file.clone(), e))?;
        if r.feasible {
            warm = Some(r.theta.clone());
        }
        let row = SweepRow {
            zd_ratio: *zd,
            feasible: r.feasible,
            gamma_e: r.gamma_e,
            error_unweighted: r.analysis.error_peak_unweighted,
            b_def_n_s_per_m: r
                .analysis
                .sampled
                .as_ref()
                .map_or(f64::NAN, |s| s.b_def_n_s_per_m),
            file,
            seconds: r.elapsed.as_secs_f64(),
        };
        report(&row);
        rows.push((i, row));
    }
    Ok(rows)
}

/// The rows as CSV with a header naming units.
pub fn table_csv(rows: &[SweepRow]) -> String {
    let mut s = String::from(
        "zd_ratio,feasible,gamma_e,error_unweighted_nm_per_rad,b_def_n_s_per_m,seconds\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{},{},{:.6e},{:.6e},{:.4},{:.3}",
            r.zd_ratio, r.feasible, r.gamma_e, r.error_unweighted, r.b_def_n_s_per_m, r.seconds
        );
    }
    s
}

/// The rows as a Markdown table.
pub fn table_markdown(rows: &[SweepRow]) -> String {
    let mut s = String::from(
        "| Zd/Ks | feasible | gamma_1 reached | unweighted error peak (Nm/rad) | b_def (N s/m) | time (s) |\n|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "| {:.2} | {} | {:.5} | {:.5} | {:.3} | {:.2} |",
            r.zd_ratio,
            if r.feasible { "yes" } else { "**no**" },
            r.gamma_e,
            r.error_unweighted,
            r.b_def_n_s_per_m,
            r.seconds
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chains_cover_every_case_once_in_neighbour_order() {
        assert_eq!(
            chains(21, 2),
            vec![(0..10).collect::<Vec<_>>(), (10..21).collect()]
        );
        assert_eq!(chains(21, 1), vec![(0..21).collect::<Vec<_>>()]);
        // No chain without a neighbour to continue from; one case, one chain.
        assert_eq!(chains(3, 8), vec![vec![0, 1, 2]]);
        assert_eq!(chains(1, 2), vec![vec![0]]);
        for (n, t) in [(21, 2), (21, 3), (40, 8), (5, 2)] {
            let mut all: Vec<usize> = chains(n, t).concat();
            all.sort_unstable();
            assert_eq!(all, (0..n).collect::<Vec<_>>(), "{n} cases, {t} threads");
        }
    }

    #[test]
    fn ranges() {
        let r = parse_range("0:1:0.05").unwrap();
        assert_eq!(r.len(), 21);
        assert_eq!(r[0], 0.0);
        assert_eq!(r[1], 0.05);
        assert_eq!(r[20], 1.0);
        assert_eq!(
            parse_range("0.2:0.5:0.1").unwrap(),
            vec![0.2, 0.3, 0.4, 0.5]
        );
        // END need not be on the grid: the last point is the last one below it.
        assert_eq!(parse_range("0:1:0.3").unwrap(), vec![0.0, 0.3, 0.6, 0.9]);
        // A step equal to the range gives both ends.
        assert_eq!(parse_range("0:1:1").unwrap(), vec![0.0, 1.0]);
    }

    #[test]
    fn one_stiffness_only_from_start_equal_to_end() {
        assert_eq!(parse_range("0.6").unwrap(), vec![0.6]);
        assert_eq!(parse_range("0.6:0.6:0.1").unwrap(), vec![0.6]);
        assert_eq!(parse_range(" 0 : 0 : 5 ").unwrap(), vec![0.0]);
        // END and STEP swapped: one stiffness where 21 were meant.
        let e = parse_range("0:0.05:1").unwrap_err();
        assert!(e.contains("STEP 1 is larger than the range 0..0.05"), "{e}");
        assert!(e.contains("0:1:0.05"), "{e}");
        assert!(
            parse_range("0:1:2")
                .unwrap_err()
                .contains("STEP 2 is larger")
        );
    }

    #[test]
    fn refusals_name_the_value_and_what_is_accepted() {
        for (s, want) in [
            ("1:0:0.1", "END 0 is below START 1"),
            ("0:1:0", "STEP 0 is not positive"),
            ("0:1:-0.1", "STEP -0.1 is not positive"),
            ("-0.5:1:0.1", "START -0.5 is negative"),
            ("-1", "-1 is negative"),
            ("0:inf:0.1", "END `inf` is not finite"),
            ("nan:1:0.1", "START `nan` is not finite"),
            ("0:1:NaN", "STEP `NaN` is not finite"),
            ("0:1:x", "STEP `x` is not a number"),
            ("", "Z `` is not a number"),
            ("0:1", "expected three values"),
            ("0:1:0.1:2", "expected three values"),
            ("0:1:0.0001", "10001 stiffnesses is too many"),
        ] {
            let e = parse_range(s).unwrap_err();
            assert!(e.contains(want), "{s}: {e}");
            assert!(e.contains(ACCEPTED), "{s}: {e}");
        }
        // The largest sweep accepted.
        assert_eq!(parse_range("0:999:1").unwrap().len(), MAX_POINTS);
    }
}
