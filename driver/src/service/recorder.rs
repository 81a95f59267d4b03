//! The recording: every cycle's sample as a CSV line, written off the loop by its own
//! thread. Nothing is dropped silently: a full queue is counted, flushes are periodic
//! (and fsync'd) so a killed driver leaves a file readable up to the last flush, and a
//! clean close writes the counts to a sidecar JSON file beside the CSV
//! ([`sidecar_path`]), so the CSV itself stays plain data that pandas or polars read
//! without options. No sidecar: the recording did not end cleanly.
//!
//! A recording never overwrites another: [`Recorder::create`] opens with `create_new`,
//! a later recording of the same run goes to [`numbered_path`] (`run.csv`, `run-2.csv`,
//! ...) and one without a file name to [`timestamped_path`].

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::time::{Duration, Instant};

use crate::telemetry::Sample;

/// The CSV header: names with units.
pub const HEADER: &str = "cycle,t_s,phi_h_rad,phi_m_rad,tau_h_nm,tau_d_nm,e_nm,omega_d_rad_s,phi_m_rate_rad_s,statusword,state,controller,flags,late_us,cycle_us,compute_us";

/// The end-of-recording file beside `csv`: `run.csv` -> `run.end.json`.
pub fn sidecar_path(csv: &Path) -> PathBuf {
    csv.with_extension("end.json")
}

/// Why a `--record` file cannot be used as given.
#[derive(Debug, thiserror::Error)]
pub enum RecordFileError {
    /// The file exists and `--overwrite` was not given.
    #[error(
        "--record {}: the file exists; a recording never overwrites one: choose another name, move it away, or add --overwrite to replace it",
        .0.display()
    )]
    Exists(PathBuf),
    /// With `--overwrite`: the old file or its sidecar cannot be removed.
    #[error("--record --overwrite: cannot remove {}", path.display())]
    Remove {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// Refuses an existing `--record` file (a recording never truncates one); checked at
/// start-up, before anything runs, by `sea-driver` and `sea-tui --demo`.
pub fn refuse_existing_record(p: &Path) -> Result<(), RecordFileError> {
    if std::fs::symlink_metadata(p).is_ok() {
        return Err(RecordFileError::Exists(p.to_path_buf()));
    }
    Ok(())
}

/// With `--overwrite`: removes the old recording and its sidecar (the recorder never
/// truncates, it creates the file anew). Called once the run has started, so a run
/// that cannot start leaves the old recording in place.
pub fn remove_old_record(p: &Path) -> Result<(), RecordFileError> {
    for f in [p.to_path_buf(), sidecar_path(p)] {
        match std::fs::remove_file(&f) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                return Err(RecordFileError::Remove { path: f, source: e });
            }
            _ => {}
        }
    }
    Ok(())
}

/// The `n`th recording to `base` in one run: `run.csv` for 1, `run-2.csv` for 2, ...
pub fn numbered_path(base: &Path, n: u32) -> PathBuf {
    if n <= 1 {
        return base.to_path_buf();
    }
    let stem = base
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let name = match base.extension() {
        Some(ext) => format!("{stem}-{n}.{}", ext.to_string_lossy()),
        None => format!("{stem}-{n}"),
    };
    base.with_file_name(name)
}

/// A recording without a file name, in the working directory: the full UTC time to the
/// millisecond and a counter, `sea-recording-20261216T203015.123Z-1.csv`.
pub fn timestamped_path(t: std::time::SystemTime, n: u32) -> PathBuf {
    let d = t.duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    let secs = d.as_secs();
    let (y, m, day) = civil_from_days((secs / 86_400) as i64);
    let s = secs % 86_400;
    PathBuf::from(format!(
        "sea-recording-{y:04}{m:02}{day:02}T{:02}{:02}{:02}.{:03}Z-{n}.csv",
        s / 3600,
        s / 60 % 60,
        s % 60,
        d.subsec_millis()
    ))
}

/// Year, month, day of a day count since 1970-01-01 (Howard Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

/// Names tried for one recording before giving up (every one taken).
const NAME_ATTEMPTS: u32 = 10_000;

/// What the sidecar says of a recording that ended cleanly.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RecordingEnd {
    /// Records (CSV lines after the header) written.
    pub records: u64,
    /// Records lost (queue full or a write error).
    pub lost: u64,
}

/// Batches the writer may fall behind by before batches count as lost.
const QUEUE_BATCHES: usize = 4096;

/// One CSV line of a sample.
pub fn csv_line(s: &Sample, out: &mut impl std::fmt::Write) -> std::fmt::Result {
    let state = serde_json::to_value(s.state)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default();
    writeln!(
        out,
        "{},{:.6},{:.9},{:.9},{:.9},{:.9},{:.9},{:.6},{:.6},{},{},{},{},{:.1},{:.1},{:.2}",
        s.cycle,
        s.t_s,
        s.phi_h,
        s.phi_m,
        s.tau_h,
        s.tau_d,
        s.e,
        s.omega_d,
        s.phi_m_rate,
        s.statusword,
        state,
        s.controller,
        s.flags,
        s.late_us,
        s.cycle_us,
        s.compute_us
    )
}

/// Counters of a recording.
#[derive(Debug, Default)]
pub struct RecordCounters {
    /// Records written.
    pub written: AtomicU64,
    /// Records lost (queue full or a write error).
    pub lost: AtomicU64,
}

/// The handle the service keeps: send batches, close at the end.
#[derive(Debug)]
pub struct Recorder {
    tx: Option<SyncSender<Vec<Sample>>>,
    thread: Option<std::thread::JoinHandle<std::io::Result<()>>>,
    /// The file.
    pub path: PathBuf,
    /// Shared counters.
    pub counters: Arc<RecordCounters>,
}

impl Recorder {
    /// Creates `path`, which must not exist (`create_new`: an existing file is never
    /// truncated, the error is `AlreadyExists`), writes the header and starts the writer
    /// thread. A sidecar left beside a `path` that no longer exists is removed first.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let file = OpenOptions::new().write(true).create_new(true).open(path)?;
        match std::fs::remove_file(sidecar_path(path)) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e),
            _ => {}
        }
        let mut file = BufWriter::with_capacity(1 << 16, file);
        writeln!(file, "{HEADER}")?;
        let (tx, rx) = sync_channel(QUEUE_BATCHES);
        let counters = Arc::new(RecordCounters::default());
        let c = counters.clone();
        let thread = std::thread::Builder::new()
            .name("sea-recorder".into())
            .spawn(move || write_loop(file, rx, &c))?;
        Ok(Self {
            tx: Some(tx),
            thread: Some(thread),
            path: path.to_path_buf(),
            counters,
        })
    }

    /// Creates the first free one of `name(n)`, `name(n + 1)`, ...; `n` is left at the
    /// one created.
    pub fn create_next(n: &mut u32, name: impl Fn(u32) -> PathBuf) -> std::io::Result<Self> {
        for _ in 0..NAME_ATTEMPTS {
            let path = name(*n);
            match Self::create(&path) {
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => *n += 1,
                Err(e) => {
                    return Err(std::io::Error::new(
                        e.kind(),
                        format!("{}: {e}", path.display()),
                    ));
                }
                ok => return ok,
            }
        }
        Err(std::io::Error::new(
            std::io::ErrorKind::AlreadyExists,
            format!(
                "{} and the next {NAME_ATTEMPTS} numbered names all exist: move old recordings away",
                name(*n).display()
            ),
        ))
    }

    /// Queues a batch; counted as lost if the writer is this far behind.
    pub fn push(&self, batch: Vec<Sample>) {
        let n = batch.len() as u64;
        if let Some(tx) = &self.tx {
            match tx.try_send(batch) {
                Ok(()) => {}
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                    self.counters.lost.fetch_add(n, Ordering::Relaxed);
                }
            }
        }
    }

    /// Flushes, fsyncs and closes, then writes the sidecar. Returns (written, lost).
    pub fn close(mut self) -> std::io::Result<(u64, u64)> {
        drop(self.tx.take());
        if let Some(t) = self.thread.take() {
            t.join()
                .map_err(|_| std::io::Error::other("recorder thread panicked"))??;
        }
        let end = RecordingEnd {
            records: self.counters.written.load(Ordering::Relaxed),
            lost: self.counters.lost.load(Ordering::Relaxed),
        };
        let json = serde_json::to_string(&end).map_err(std::io::Error::other)?;
        let sidecar = sidecar_path(&self.path);
        std::fs::write(&sidecar, json + "\n")?;
        File::open(&sidecar)?.sync_all()?;
        Ok((end.records, end.lost))
    }
}

fn write_loop(
    mut file: BufWriter<File>,
    rx: Receiver<Vec<Sample>>,
    c: &RecordCounters,
) -> std::io::Result<()> {
    let mut last_flush = Instant::now();
    let mut last_sync = Instant::now();
    // Each line goes to the file in one write, so a flush (or a kill after one) never
    // leaves half a line.
    let mut line = String::with_capacity(256);
    loop {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(batch) => {
                for s in &batch {
                    line.clear();
                    let ok =
                        csv_line(s, &mut line).is_ok() && file.write_all(line.as_bytes()).is_ok();
                    if ok {
                        c.written.fetch_add(1, Ordering::Relaxed);
                    } else {
                        c.lost.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if last_flush.elapsed() >= Duration::from_millis(100) {
            file.flush()?;
            last_flush = Instant::now();
        }
        if last_sync.elapsed() >= Duration::from_secs(1) {
            file.get_ref().sync_data()?;
            last_sync = Instant::now();
        }
    }
    file.flush()?;
    file.get_ref().sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::telemetry::LoopState;

    fn sample(cycle: u64) -> Sample {
        Sample {
            cycle,
            t_s: cycle as f64 * 1e-3,
            phi_h: 0.5,
            phi_m: 0.25,
            tau_h: -0.0121,
            tau_d: -0.01452,
            e: -0.00242,
            omega_d: 3.0,
            phi_m_rate: -2.9,
            statusword: 0x0237,
            state: LoopState::Running,
            controller: 0,
            flags: 0,
            late_us: 12.5,
            cycle_us: 40.0,
            compute_us: 1.5,
        }
    }

    #[test]
    fn writes_every_record_after_a_header_and_the_counts_beside() {
        let path = std::env::temp_dir().join(format!("sea-rec-{}.csv", std::process::id()));
        let rec = Recorder::create(&path).unwrap();
        rec.push((1..=3).map(sample).collect());
        rec.push(vec![sample(4)]);
        assert_eq!(rec.close().unwrap(), (4, 0));
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], HEADER);
        assert_eq!(lines.len(), 5, "header and four records, nothing else");
        assert!(lines[1].starts_with("1,0.001000,0.500000000,0.250000000,-0.012100000"));
        assert!(
            lines[1].contains(",567,running,0,0,12.5,40.0,1.50"),
            "{}",
            lines[1]
        );
        assert_eq!(lines[1].split(',').count(), HEADER.split(',').count());
        let end: RecordingEnd =
            serde_json::from_str(&std::fs::read_to_string(sidecar_path(&path)).unwrap()).unwrap();
        assert_eq!(
            end,
            RecordingEnd {
                records: 4,
                lost: 0
            }
        );
        let _ = std::fs::remove_file(sidecar_path(&path));
        let _ = std::fs::remove_file(&path);
    }

    /// An existing file is refused, not truncated; its sidecar stays.
    #[test]
    fn an_existing_file_is_not_truncated() {
        let path = std::env::temp_dir().join(format!("sea-rec-keep-{}.csv", std::process::id()));
        let rec = Recorder::create(&path).unwrap();
        rec.push((1..=3).map(sample).collect());
        assert_eq!(rec.close().unwrap(), (3, 0));
        let before = std::fs::read_to_string(&path).unwrap();
        let e = Recorder::create(&path).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::AlreadyExists, "{e}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), before);
        assert!(sidecar_path(&path).exists());
        // The next free numbered name is taken instead.
        let mut n = 1;
        let rec = Recorder::create_next(&mut n, |n| numbered_path(&path, n)).unwrap();
        assert_eq!(n, 2);
        assert_eq!(rec.path, numbered_path(&path, 2));
        rec.close().unwrap();
        for p in [path.clone(), numbered_path(&path, 2)] {
            let _ = std::fs::remove_file(sidecar_path(&p));
            let _ = std::fs::remove_file(&p);
        }
    }

    #[test]
    fn names_of_later_recordings() {
        assert_eq!(
            numbered_path(Path::new("/d/run.csv"), 1),
            Path::new("/d/run.csv")
        );
        assert_eq!(
            numbered_path(Path::new("/d/run.csv"), 2),
            Path::new("/d/run-2.csv")
        );
        assert_eq!(numbered_path(Path::new("run"), 3), Path::new("run-3"));
        let t = std::time::UNIX_EPOCH + Duration::from_millis(1_797_453_015_123);
        assert_eq!(
            timestamped_path(t, 1),
            Path::new("sea-recording-20261216T203015.123Z-1.csv")
        );
    }
}
