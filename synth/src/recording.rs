//! A recorded run read back for its figures: the time series of the paper's Figs. 6, 7
//! and 10 (`phi_h`, `tau_h` over `tau_d`, `e`, `omega_d`) from a CSV recording as
//! `sea-driver` writes it.
//!
//! The format is plain comma-separated values with one header line of column names;
//! columns are found by name, so their order and any other columns do not matter
//! (the driver's recorder writes `cycle,t_s,phi_h_rad,phi_m_rad,tau_h_nm,tau_d_nm,
//! e_nm,omega_d_rad_s,...`). sea-synth reads it without depending on the driver.

use std::path::{Path, PathBuf};

/// The columns a recording must have, in the order of [`Recording`]'s series.
pub const COLUMNS: [&str; 6] = [
    "t_s",
    "phi_h_rad",
    "tau_h_nm",
    "tau_d_nm",
    "e_nm",
    "omega_d_rad_s",
];

/// The column naming the stiffness loop's state in each record (optional).
pub const STATE_COLUMN: &str = "state";

/// The state of the loop while it renders the stiffness (the driver's `running`).
pub const RUNNING: &str = "running";

/// Which records of a recording to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Rows {
    /// The rendering: the records whose `state` is `running`, the ones the driver's
    /// Table 2 metrics count (not the bring-up, the stop ramp or a quick stop); every
    /// record when the recording has no `state` column.
    #[default]
    Running,
    /// Every record.
    All,
}

/// The time series of one run, one value per recorded cycle, all of one length.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Recording {
    /// What the run is called in a figure: the file stem, unless set otherwise.
    pub name: String,
    /// Time, s (column `t_s`).
    pub t_s: Vec<f64>,
    /// The hand's motion `phi_h`, rad (column `phi_h_rad`).
    pub phi_h: Vec<f64>,
    /// The interaction torque `tau_h`, Nm (column `tau_h_nm`).
    pub tau_h: Vec<f64>,
    /// The desired torque `tau_d`, Nm (column `tau_d_nm`).
    pub tau_d: Vec<f64>,
    /// The torque error `e = tau_d - tau_h`, Nm (column `e_nm`).
    pub e: Vec<f64>,
    /// The desired motor velocity `omega_d`, the controller's output, rad/s (column
    /// `omega_d_rad_s`).
    pub omega_d: Vec<f64>,
}

/// Why a recording cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The file cannot be read.
    #[error("{}: {cause}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause (in the message, so not also a `source`).
        cause: std::io::Error,
    },
    /// The file is longer than [`MAX_RECORDING_BYTES`] (or endless, as `/dev/zero`).
    #[error(
        "{}: longer than {} MiB: not a recording this tool draws (an hour at 1 kHz is \
         about 540 MiB; cut it, e.g. with `head -n`)",
        path.display(),
        MAX_RECORDING_BYTES >> 20
    )]
    TooLong {
        /// The file.
        path: PathBuf,
    },
    /// The file has no header line.
    #[error(
        "{}: empty, no header line: give a CSV recording as sea-driver writes it (header \
         `t_s,phi_h_rad,...`)",
        path.display()
    )]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// A required column is not in the header.
    #[error(
        "{}: no column `{column}` in the header: a recording needs the columns {}, \
         as sea-driver's recorder writes them",
        path.display(),
        COLUMNS.join(", ")
    )]
    MissingColumn {
        /// The file.
        path: PathBuf,
        /// The column missing.
        column: &'static str,
    },
    /// A line has fewer fields than the header names.
    #[error(
        "{}, line {line}: {got} fields, the header has {expected}: fix or remove the line",
        path.display()
    )]
    ShortLine {
        /// The file.
        path: PathBuf,
        /// Line number, from 1 (the header).
        line: usize,
        /// Fields in the header.
        expected: usize,
        /// Fields on the line.
        got: usize,
    },
    /// A field of a required column is not a number.
    #[error(
        "{}, line {line}, column `{column}`: `{value}` is not a number: fix or remove the line",
        path.display()
    )]
    BadValue {
        /// The file.
        path: PathBuf,
        /// Line number, from 1 (the header).
        line: usize,
        /// The column.
        column: &'static str,
        /// The field as written.
        value: String,
    },
    /// The header is there but no record follows.
    #[error("{}: no records after the header: record a run first", path.display())]
    NoRecords {
        /// The file.
        path: PathBuf,
    },
    /// Records, but none with the loop running.
    #[error(
        "{}: no record in state `running` (the loop never rendered): read every record \
         instead (sea-synth plot --all-states)",
        path.display()
    )]
    NotRunning {
        /// The file.
        path: PathBuf,
    },
}

/// The largest recording [`Recording::from_file`] reads, bytes: two hours at 1 kHz with
/// every column sea-driver writes (about 150 bytes a record); an endless file such as
/// `/dev/zero` is refused at this size instead of taking all memory.
pub const MAX_RECORDING_BYTES: u64 = 1 << 30;

impl Recording {
    /// Reads the `rows` of the recording at `path`, named by the file stem.
    pub fn from_file(path: &Path, rows: Rows) -> Result<Self, RecordingError> {
        use std::io::Read;
        let io = |cause| RecordingError::Io {
            path: path.to_path_buf(),
            cause,
        };
        let mut text = String::new();
        std::fs::File::open(path)
            .map_err(io)?
            .take(MAX_RECORDING_BYTES + 1)
            .read_to_string(&mut text)
            .map_err(io)?;
        if text.len() as u64 > MAX_RECORDING_BYTES {
            return Err(RecordingError::TooLong {
                path: path.to_path_buf(),
            });
        }
        let name = path
            .file_stem()
            .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
        Self::from_csv(&text, name, path, rows)
    }

    /// Parses the `rows` of CSV `text` (one header line, then one record per line) as
    /// the recording called `name`; `path` only names the source in errors.
    ///
    /// Blank lines are skipped. An incomplete last line without its newline (a
    /// recorder killed mid-write) is dropped; any other line that cannot be read is an
    /// error naming the line and the column.
    pub fn from_csv(
        text: &str,
        name: String,
        path: &Path,
        rows: Rows,
    ) -> Result<Self, RecordingError> {
        let mut lines = text.lines().enumerate();
        let header = lines
            .by_ref()
            .find(|(_, l)| !l.trim().is_empty())
            .map(|(_, l)| l)
            .ok_or_else(|| RecordingError::Empty {
                path: path.to_path_buf(),
            })?;
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let mut index = [0usize; COLUMNS.len()];
        for (i, column) in index.iter_mut().zip(COLUMNS) {
            *i = names.iter().position(|n| *n == column).ok_or_else(|| {
                RecordingError::MissingColumn {
                    path: path.to_path_buf(),
                    column,
                }
            })?;
        }
        let state = match rows {
            Rows::Running => names.iter().position(|n| *n == STATE_COLUMN),
            Rows::All => None,
        };
        let needed = index.iter().chain(&state).max().map_or(0, |m| m + 1);
        let mut skipped = 0usize;
        let complete = text.ends_with('\n');
        let count = text.lines().count();
        let mut series: [Vec<f64>; COLUMNS.len()] = Default::default();
        for (n, line) in lines {
            if line.trim().is_empty() {
                continue;
            }
            let last_partial = !complete && n + 1 == count;
            let fields: Vec<&str> = line.split(',').collect();
            if fields.len() < needed {
                if last_partial {
                    break;
                }
                return Err(RecordingError::ShortLine {
                    path: path.to_path_buf(),
                    line: n + 1,
                    expected: names.len(),
                    got: fields.len(),
                });
            }
            if state.is_some_and(|i| fields[i].trim() != RUNNING) {
                skipped += 1;
                continue;
            }
            let mut row = [0.0; COLUMNS.len()];
            let mut bad = None;
            for ((v, &i), column) in row.iter_mut().zip(&index).zip(COLUMNS) {
                match fields[i].trim().parse::<f64>() {
                    Ok(x) => *v = x,
                    Err(_) => {
                        bad = Some((column, fields[i]));
                        break;
                    }
                }
            }
            if let Some((column, value)) = bad {
                if last_partial {
                    break;
                }
                return Err(RecordingError::BadValue {
                    path: path.to_path_buf(),
                    line: n + 1,
                    column,
                    value: value.to_string(),
                });
            }
            for (s, v) in series.iter_mut().zip(row) {
                s.push(v);
            }
        }
        let [t_s, phi_h, tau_h, tau_d, e, omega_d] = series;
        if t_s.is_empty() {
            let path = path.to_path_buf();
            return Err(if skipped > 0 {
                RecordingError::NotRunning { path }
            } else {
                RecordingError::NoRecords { path }
            });
        }
        Ok(Self {
            name,
            t_s,
            phi_h,
            tau_h,
            tau_d,
            e,
            omega_d,
        })
    }

    /// Number of records.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// No records.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// `max |e|`, Nm, over the finite values (0 for none).
    pub fn max_abs_e(&self) -> f64 {
        max_abs(&self.e)
    }

    /// `max |omega_d|`, rad/s, over the finite values (0 for none).
    pub fn max_abs_omega_d(&self) -> f64 {
        max_abs(&self.omega_d)
    }
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter()
        .filter(|x| x.is_finite())
        .fold(0.0, |m, x| m.max(x.abs()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "cycle,t_s,phi_h_rad,phi_m_rad,tau_h_nm,tau_d_nm,e_nm,omega_d_rad_s,phi_m_rate_rad_s,statusword,state,controller,flags,late_us,cycle_us,compute_us";

    fn line(i: usize) -> String {
        let t = i as f64 * 1e-3;
        format!(
            "{i},{t:.6},{:.9},0.1,{:.9},{:.9},{:.9},{:.6},0.0,567,running,0,0,0.0,1000.0,2.00",
            0.5 * t,
            1.0 + t,
            1.5 + t,
            0.5,
            -2.0 * t
        )
    }

    fn parse(text: &str) -> Result<Recording, RecordingError> {
        Recording::from_csv(text, "run".into(), Path::new("run.csv"), Rows::Running)
    }

    #[test]
    fn reads_the_driver_header_by_name() {
        let text = format!("{HEADER}\n{}\n{}\n{}\n", line(0), line(1), line(2));
        let r = parse(&text).unwrap();
        assert_eq!(r.name, "run");
        assert_eq!(r.len(), 3);
        assert_eq!(r.t_s, [0.0, 0.001, 0.002]);
        assert_eq!(r.phi_h[2], 0.001);
        assert_eq!(r.tau_h[1], 1.001);
        assert_eq!(r.tau_d[1], 1.501);
        assert_eq!(r.e, [0.5; 3]);
        assert_eq!(r.omega_d[2], -0.004);
        assert_eq!(r.max_abs_e(), 0.5);
        assert_eq!(r.max_abs_omega_d(), 0.004);
    }

    #[test]
    fn column_order_and_other_columns_do_not_matter() {
        let text = "omega_d_rad_s,extra,e_nm,tau_d_nm,tau_h_nm,phi_h_rad,t_s\n\
                    3,x,2,1.5,-0.5,0.25,0.0\n\n4,y,5,6,7,8,0.5\n";
        let r = parse(text).unwrap();
        assert_eq!(r.t_s, [0.0, 0.5]);
        assert_eq!(r.phi_h, [0.25, 8.0]);
        assert_eq!(r.tau_h, [-0.5, 7.0]);
        assert_eq!(r.tau_d, [1.5, 6.0]);
        assert_eq!(r.e, [2.0, 5.0]);
        assert_eq!(r.omega_d, [3.0, 4.0]);
    }

    #[test]
    fn a_missing_column_is_named() {
        let text = "t_s,phi_h_rad,tau_h_nm,tau_d_nm,omega_d_rad_s\n0,0,0,0,0\n";
        let err = parse(text).unwrap_err();
        assert!(
            matches!(err, RecordingError::MissingColumn { column: "e_nm", .. }),
            "{err:?}"
        );
        let msg = err.to_string();
        assert!(msg.starts_with("run.csv: no column `e_nm`"), "{msg}");
    }

    #[test]
    fn bad_lines_are_errors_with_line_and_column_but_a_cut_last_line_is_dropped() {
        let good = format!("{HEADER}\n{}\n{}\n", line(0), line(1));
        // A recorder killed mid-line leaves a partial last line without its newline.
        let cut = format!("{good}{}", &line(2)[..12]);
        assert_eq!(parse(&cut).unwrap().len(), 2);
        // The same line completed with a newline is an error.
        let short = format!("{good}{}\n", &line(2)[..12]);
        let err = parse(&short).unwrap_err();
        assert!(
            matches!(
                err,
                RecordingError::ShortLine {
                    line: 4,
                    expected: 16,
                    ..
                }
            ),
            "{err:?}"
        );
        let nan_text = good.replacen("0.500000000", "half", 1);
        let err = parse(&nan_text).unwrap_err();
        assert!(
            matches!(
                &err,
                RecordingError::BadValue { line: 2, column: "e_nm", value, .. } if value == "half"
            ),
            "{err:?}"
        );
        assert!(err.to_string().contains("line 2, column `e_nm`: `half`"));
    }

    #[test]
    fn only_the_running_records_unless_all_are_asked_for() {
        let text = format!(
            "{HEADER}\n{}\n{}\n{}\n{}\n",
            line(0).replace(",running,", ",enabling,"),
            line(1),
            line(2),
            line(3).replace(",running,", ",quick_stop,")
        );
        let path = Path::new("run.csv");
        let running = Recording::from_csv(&text, "r".into(), path, Rows::Running).unwrap();
        assert_eq!(running.t_s, [0.001, 0.002]);
        let all = Recording::from_csv(&text, "r".into(), path, Rows::All).unwrap();
        assert_eq!(all.len(), 4);
        // Without a state column every record is the run's.
        let text = "t_s,phi_h_rad,tau_h_nm,tau_d_nm,e_nm,omega_d_rad_s\n0,0,0,0,0,0\n1,0,0,0,0,0\n";
        assert_eq!(parse(text).unwrap().len(), 2);
        // Never running: said so, with what to do.
        let text = format!("{HEADER}\n{}\n", line(0).replace(",running,", ",enabling,"));
        let err = parse(&text).unwrap_err();
        assert!(matches!(err, RecordingError::NotRunning { .. }), "{err:?}");
        assert!(err.to_string().contains("--all-states"));
        assert!(Recording::from_csv(&text, "r".into(), path, Rows::All).is_ok());
    }

    #[test]
    fn empty_and_header_only_files_are_errors() {
        assert!(matches!(parse(""), Err(RecordingError::Empty { .. })));
        assert!(matches!(parse("\n\n"), Err(RecordingError::Empty { .. })));
        let err = parse(&format!("{HEADER}\n")).unwrap_err();
        assert!(matches!(err, RecordingError::NoRecords { .. }), "{err:?}");
    }

    #[test]
    fn from_file_names_the_recording_by_its_stem_and_reports_io_errors() {
        let dir = std::env::temp_dir().join(format!("sea-recording-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("pid-0.6.csv");
        std::fs::write(&p, format!("{HEADER}\n{}\n", line(0))).unwrap();
        let r = Recording::from_file(&p, Rows::Running).unwrap();
        assert_eq!(r.name, "pid-0.6");
        assert_eq!(r.len(), 1);
        let missing = dir.join("none.csv");
        let err = Recording::from_file(&missing, Rows::All).unwrap_err();
        assert!(matches!(err, RecordingError::Io { .. }));
        assert!(err.to_string().contains("none.csv"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
