//! The recording: every cycle's sample as a CSV line, written off the loop by its own
//! thread. Nothing is dropped silently: a full queue is counted, flushes are periodic
//! (and fsync'd) so a killed driver leaves a file readable up to the last flush, and a
//! clean close writes the counts to a sidecar JSON file beside the CSV
//! ([`sidecar_path`]), so the CSV itself stays plain data that pandas or polars read
//! without options. No sidecar: the recording did not end cleanly.
//!
//! A write error (a full disk, EIO, a file system turned read-only) stops the recording
//! at the last whole record: the file is cut back to it, the writer thread ends and
//! says why ([`RecordCounters::failure`]), and the service closes the recording, tells
//! every client and carries the cause in its status and run report. The control loop
//! is not touched: a recording is not a safety function.
//!
//! A recording never overwrites another: [`Recorder::create`] opens with `create_new`,
//! a later recording of the same run goes to [`numbered_path`] (`run.csv`, `run-2.csv`,
//! ...) and one without a file name to [`timestamped_path`].

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, OnceLock};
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
    /// The path cannot take a recording.
    #[error("--record {}: {}", .0.display(), .1)]
    Unusable(PathBuf, String),
    /// With `--overwrite`: the old file or its sidecar cannot be removed.
    #[error("--record --overwrite: cannot remove {}", path.display())]
    Remove {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// Checks a `--record` path before anything runs (`sea-driver` and `sea-tui --demo`,
/// exit 2 on `Err`): its directory exists and this process may write there; the file
/// is absent, or exists and `overwrite` is given and it is a regular file (a recording
/// never truncates one without `--overwrite`, and never replaces a device, a FIFO, a
/// directory or a socket).
pub fn check_record_path(p: &Path, overwrite: bool) -> Result<(), RecordFileError> {
    let dir = match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let bad = |why: String| RecordFileError::Unusable(p.to_path_buf(), why);
    match std::fs::metadata(dir) {
        Ok(m) if m.is_dir() => {}
        Ok(_) => return Err(bad(format!("{} is not a directory", dir.display()))),
        Err(e) => return Err(bad(format!("its directory {}: {e}", dir.display()))),
    }
    if !writable(dir) {
        return Err(bad(format!(
            "this user may not create files in {}",
            dir.display()
        )));
    }
    match std::fs::symlink_metadata(p) {
        Err(_) => Ok(()),
        Ok(m) if !m.file_type().is_file() => Err(bad(format!(
            "it exists and is not a regular file ({}): a recording replaces only a regular file",
            kind_of(&m.file_type())
        ))),
        Ok(_) if !overwrite => Err(RecordFileError::Exists(p.to_path_buf())),
        Ok(_) => Ok(()),
    }
}

/// What kind of file `t` is, for a message.
fn kind_of(t: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_dir() {
        "a directory"
    } else if t.is_symlink() {
        "a symbolic link"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

/// access(2) W_OK|X_OK: this process may create files in `dir` (root included, and a
/// read-only mount refused).
fn writable(dir: &Path) -> bool {
    use nix::unistd::AccessFlags;
    nix::unistd::access(dir, AccessFlags::W_OK | AccessFlags::X_OK).is_ok()
}

/// With `--overwrite`: removes the old recording and its sidecar (the recorder never
/// truncates, it creates the file anew), each only if it is a regular file. Called
/// once the run has started, so a run that cannot start leaves the old recording in
/// place.
pub fn remove_old_record(p: &Path) -> Result<(), RecordFileError> {
    for f in [p.to_path_buf(), sidecar_path(p)] {
        match std::fs::symlink_metadata(&f) {
            Err(_) => continue,
            Ok(m) if !m.file_type().is_file() => {
                return Err(RecordFileError::Unusable(
                    f,
                    format!(
                        "it is {}, not a recording: not removed",
                        kind_of(&m.file_type())
                    ),
                ));
            }
            Ok(_) => {}
        }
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

/// What the sidecar says of a recording: its counts, how it ended, and the run it
/// belongs to, so that the CSV can be told apart from any other a year later.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RecordingEnd {
    /// Records (CSV lines after the header) written.
    pub records: u64,
    /// Records lost (queue full or a write error).
    pub lost: u64,
    /// Why the recording stopped by itself (a write error), `null` when it was closed.
    pub stopped_by: Option<String>,
    /// When the recording started, UTC (RFC 3339, ms).
    pub started_utc: String,
    /// When it ended, UTC (RFC 3339, ms).
    pub ended_utc: String,
    /// The run it belongs to.
    pub run: RunInfo,
}

/// The run a recording belongs to: what was running, on what, and by which driver.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunInfo {
    /// The driver's version (`sea-driver` crate version).
    pub driver_version: String,
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// Lockstep (simulation) timing.
    pub lockstep: bool,
    /// The loaded controllers, by the index the CSV's `controller` column holds.
    pub controllers: Vec<ControllerFile>,
    /// The rig file, if one was given (else the built-in defaults).
    pub rig_file: Option<FileDigest>,
}

/// A loaded controller as a recording names it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ControllerFile {
    /// Its name.
    pub name: String,
    /// `Zd / Ks`.
    pub zd_ratio: f64,
    /// Its file and the file's SHA-256.
    pub file: FileDigest,
    /// Run under `--allow-nonpassive` or `--allow-nonrobust` (a study).
    pub study: bool,
}

/// A file and its SHA-256 (hex), or why it could not be read.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FileDigest {
    /// The path as given.
    pub path: String,
    /// SHA-256 of its bytes, lower-case hex (`null`: unreadable now).
    pub sha256: Option<String>,
}

impl FileDigest {
    /// `path` and the digest of what it holds now.
    pub fn of(path: &Path) -> Self {
        use sha2::{Digest, Sha256};
        let sha256 = std::fs::read(path).ok().map(|bytes| {
            Sha256::digest(&bytes)
                .iter()
                .map(|b| format!("{b:02x}"))
                .collect()
        });
        Self {
            path: path.display().to_string(),
            sha256,
        }
    }
}

/// `t` as RFC 3339 UTC to the millisecond: `2026-12-16T20:30:15.123Z`.
pub fn rfc3339(t: std::time::SystemTime) -> String {
    let d = t.duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    let secs = d.as_secs();
    let (y, m, day) = civil_from_days((secs / 86_400) as i64);
    let s = secs % 86_400;
    format!(
        "{y:04}-{m:02}-{day:02}T{:02}:{:02}:{:02}.{:03}Z",
        s / 3600,
        s / 60 % 60,
        s % 60,
        d.subsec_millis()
    )
}

/// Batches the writer may fall behind by before batches count as lost.
const QUEUE_BATCHES: usize = 4096;

/// Free space a recording needs to start, bytes: about a minute at 1 kHz (a line is
/// about 130 bytes), so that one does not start on a disk that is about to be full.
pub const MIN_FREE_BYTES: u64 = 8 << 20;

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
    /// Records in the file (written by the OS; after a failure, what the file keeps).
    pub written: AtomicU64,
    /// Records lost (queue full or a write error).
    pub lost: AtomicU64,
    /// Why the writer stopped, once it has by itself: set once, read without a lock.
    pub failure: OnceLock<String>,
}

/// The handle the service keeps: send batches, close at the end.
#[derive(Debug)]
pub struct Recorder {
    tx: Option<SyncSender<Vec<Sample>>>,
    thread: Option<std::thread::JoinHandle<()>>,
    /// The file.
    pub path: PathBuf,
    /// Shared counters.
    pub counters: Arc<RecordCounters>,
    run: Arc<RunInfo>,
    started: std::time::SystemTime,
}

impl Recorder {
    /// Creates `path`, which must not exist (`create_new`: an existing file is never
    /// truncated, the error is `AlreadyExists`), writes the header through to the disk
    /// and starts the writer thread. Refused when the file system has less than
    /// [`MIN_FREE_BYTES`] free, or cannot take the header: a recording that cannot be
    /// kept does not start. A sidecar left beside a `path` that no longer exists is
    /// removed first.
    pub fn create(path: &Path, run: Arc<RunInfo>) -> std::io::Result<Self> {
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        let free = free_bytes(dir)?;
        if free < MIN_FREE_BYTES {
            return Err(std::io::Error::new(
                std::io::ErrorKind::StorageFull,
                format!(
                    "{} has {} KiB free, a recording needs {} KiB to start: free some space",
                    dir.display(),
                    free >> 10,
                    MIN_FREE_BYTES >> 10
                ),
            ));
        }
        let mut file = OpenOptions::new().write(true).create_new(true).open(path)?;
        let started = (|| {
            match std::fs::remove_file(sidecar_path(path)) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e),
                _ => {}
            }
            file.write_all(format!("{HEADER}\n").as_bytes())?;
            file.sync_data()
        })();
        if let Err(e) = started {
            drop(file);
            let _ = std::fs::remove_file(path);
            return Err(e);
        }
        let header_len = HEADER.len() as u64 + 1;
        let (tx, rx) = sync_channel(QUEUE_BATCHES);
        let counters = Arc::new(RecordCounters::default());
        let c = counters.clone();
        let thread = std::thread::Builder::new()
            .name("sea-recorder".into())
            .spawn(move || Writer::new(file, header_len).run(rx, &c))?;
        Ok(Self {
            tx: Some(tx),
            thread: Some(thread),
            path: path.to_path_buf(),
            counters,
            run,
            started: std::time::SystemTime::now(),
        })
    }

    /// Creates the first free one of `name(n)`, `name(n + 1)`, ...; `n` is left at the
    /// one created.
    pub fn create_next(
        n: &mut u32,
        name: impl Fn(u32) -> PathBuf,
        run: &Arc<RunInfo>,
    ) -> std::io::Result<Self> {
        for _ in 0..NAME_ATTEMPTS {
            let path = name(*n);
            match Self::create(&path, run.clone()) {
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

    /// Queues a batch; counted as lost if the writer is this far behind or has
    /// stopped.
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

    /// Why the writer stopped by itself, once it has.
    pub fn failure(&self) -> Option<&str> {
        self.counters.failure.get().map(String::as_str)
    }

    /// Ends the writer (its last records flushed and fsynced), then writes the
    /// sidecar. Never fails as a whole: what went wrong is in the returned end, so that
    /// the run's report is written whatever happened to its recording.
    pub fn close(mut self) -> RecordingClosed {
        drop(self.tx.take());
        let panicked = self.thread.take().is_some_and(|t| t.join().is_err());
        if panicked {
            let _ = self
                .counters
                .failure
                .set("the recorder thread panicked".into());
        }
        let end = RecordingEnd {
            records: self.counters.written.load(Ordering::Relaxed),
            lost: self.counters.lost.load(Ordering::Relaxed),
            stopped_by: self.counters.failure.get().cloned(),
            started_utc: rfc3339(self.started),
            ended_utc: rfc3339(std::time::SystemTime::now()),
            run: (*self.run).clone(),
        };
        let sidecar = write_sidecar(&self.path, &end)
            .err()
            .map(|e| format!("cannot write {}: {e}", sidecar_path(&self.path).display()));
        RecordingClosed {
            path: self.path.clone(),
            end,
            sidecar_error: sidecar,
        }
    }
}

/// A recording once closed.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingClosed {
    /// The file.
    pub path: PathBuf,
    /// What its sidecar says.
    pub end: RecordingEnd,
    /// The sidecar could not be written (the disk that stopped the recording is full).
    pub sidecar_error: Option<String>,
}

impl RecordingClosed {
    /// The line for the log and the run's report when something went wrong.
    pub fn problem(&self) -> Option<String> {
        let stopped = self.end.stopped_by.as_ref().map(|c| {
            format!(
                "the recording {} stopped at {} whole records ({} lost): {c}",
                self.path.display(),
                self.end.records,
                self.end.lost
            )
        });
        match (stopped, &self.sidecar_error) {
            (Some(a), Some(b)) => Some(format!("{a}; {b}")),
            (Some(a), None) => Some(a),
            (None, b) => b.clone(),
        }
    }
}

fn write_sidecar(csv: &Path, end: &RecordingEnd) -> std::io::Result<()> {
    let json = serde_json::to_string(end).map_err(std::io::Error::other)?;
    let sidecar = sidecar_path(csv);
    std::fs::write(&sidecar, json + "\n")?;
    File::open(&sidecar)?.sync_all()
}

/// Free bytes for an unprivileged writer on the file system of `dir` (statvfs).
pub fn free_bytes(dir: &Path) -> std::io::Result<u64> {
    let st = nix::sys::statvfs::statvfs(dir).map_err(std::io::Error::from)?;
    Ok(st.blocks_available().saturating_mul(st.fragment_size()))
}

/// Writes whole lines only: the lines of a flush go to the file in one `write_all`,
/// and after a failed write or fsync the file is cut back to the last whole record the
/// disk is known to hold.
struct Writer {
    file: File,
    /// Lines not yet written, and how many records they are.
    buf: Vec<u8>,
    buf_records: u64,
    /// Bytes and records written to the file.
    written: (u64, u64),
    /// Bytes and records the last successful fsync made durable.
    synced: (u64, u64),
}

impl Writer {
    fn new(file: File, header_len: u64) -> Self {
        Self {
            file,
            buf: Vec::with_capacity(1 << 17),
            buf_records: 0,
            written: (header_len, 0),
            synced: (header_len, 0),
        }
    }

    fn run(mut self, rx: Receiver<Vec<Sample>>, c: &RecordCounters) {
        let mut last_flush = Instant::now();
        let mut last_sync = Instant::now();
        let mut line = String::with_capacity(256);
        let result = loop {
            let open = match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(batch) => {
                    for s in &batch {
                        line.clear();
                        if csv_line(s, &mut line).is_ok() {
                            self.buf.extend_from_slice(line.as_bytes());
                            self.buf_records += 1;
                        } else {
                            c.lost.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    true
                }
                Err(RecvTimeoutError::Timeout) => true,
                Err(RecvTimeoutError::Disconnected) => false,
            };
            let flush = !open
                || self.buf.len() >= 1 << 16
                || last_flush.elapsed() >= Duration::from_millis(100);
            if flush {
                if let Err(e) = self.flush(c) {
                    break Err(e);
                }
                last_flush = Instant::now();
            }
            if !open || last_sync.elapsed() >= Duration::from_secs(1) {
                if let Err(e) = self.sync(c) {
                    break Err(e);
                }
                last_sync = Instant::now();
            }
            if !open {
                break Ok(());
            }
        };
        if let Err(e) = result {
            let _ = c.failure.set(e.to_string());
            // The batches still queued are lost too; counted as the service pushes
            // into the closed queue from now on.
            drop(rx);
        }
    }

    fn flush(&mut self, c: &RecordCounters) -> std::io::Result<()> {
        if self.buf.is_empty() {
            return Ok(());
        }
        if let Err(e) = self.file.write_all(&self.buf) {
            c.lost.fetch_add(self.buf_records, Ordering::Relaxed);
            // A part of the batch may have gone in: cut back to whole records.
            let _ = self.file.set_len(self.written.0);
            return Err(e);
        }
        self.written.0 += self.buf.len() as u64;
        self.written.1 += self.buf_records;
        c.written.store(self.written.1, Ordering::Relaxed);
        self.buf.clear();
        self.buf_records = 0;
        Ok(())
    }

    fn sync(&mut self, c: &RecordCounters) -> std::io::Result<()> {
        if let Err(e) = self.file.sync_data() {
            // What was written since the last fsync may not be on the disk (a delayed
            // allocation that failed): cut back to what is known to be.
            let unsure = self.written.1 - self.synced.1;
            c.lost.fetch_add(unsure, Ordering::Relaxed);
            let _ = self.file.set_len(self.synced.0);
            self.written = self.synced;
            c.written.store(self.written.1, Ordering::Relaxed);
            return Err(e);
        }
        self.synced = self.written;
        Ok(())
    }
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
        let rec = Recorder::create(&path, Arc::default()).unwrap();
        rec.push((1..=3).map(sample).collect());
        rec.push(vec![sample(4)]);
        let closed = rec.close();
        assert_eq!((closed.end.records, closed.end.lost), (4, 0));
        assert_eq!(closed.problem(), None);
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
        assert_eq!((end.records, end.lost, end.stopped_by), (4, 0, None));
        assert!(end.started_utc <= end.ended_utc && end.started_utc.ends_with('Z'));
        let _ = std::fs::remove_file(sidecar_path(&path));
        let _ = std::fs::remove_file(&path);
    }

    /// An existing file is refused, not truncated; its sidecar stays.
    #[test]
    fn an_existing_file_is_not_truncated() {
        let path = std::env::temp_dir().join(format!("sea-rec-keep-{}.csv", std::process::id()));
        let rec = Recorder::create(&path, Arc::default()).unwrap();
        rec.push((1..=3).map(sample).collect());
        assert_eq!(rec.close().end.records, 3);
        let before = std::fs::read_to_string(&path).unwrap();
        let e = Recorder::create(&path, Arc::default()).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::AlreadyExists, "{e}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), before);
        assert!(sidecar_path(&path).exists());
        // The next free numbered name is taken instead.
        let mut n = 1;
        let rec =
            Recorder::create_next(&mut n, |n| numbered_path(&path, n), &Arc::default()).unwrap();
        assert_eq!(n, 2);
        assert_eq!(rec.path, numbered_path(&path, 2));
        rec.close();
        for p in [path.clone(), numbered_path(&path, 2)] {
            let _ = std::fs::remove_file(sidecar_path(&p));
            let _ = std::fs::remove_file(&p);
        }
    }

    /// A write that fails (here /dev/full: ENOSPC on every write) stops the writer:
    /// its cause is kept, the records of the failed write and every later batch are
    /// counted lost, none written.
    #[test]
    fn a_failed_write_stops_the_writer_and_counts_what_is_lost() {
        let file = OpenOptions::new().write(true).open("/dev/full").unwrap();
        let c = Arc::new(RecordCounters::default());
        let (tx, rx) = sync_channel(4);
        let counters = c.clone();
        let t = std::thread::spawn(move || Writer::new(file, 0).run(rx, &counters));
        tx.send((1..=5).map(sample).collect()).unwrap();
        t.join().unwrap();
        let cause = c.failure.get().expect("a cause");
        assert!(cause.contains("No space left"), "{cause}");
        assert_eq!(c.written.load(Ordering::Relaxed), 0);
        assert_eq!(c.lost.load(Ordering::Relaxed), 5);
        assert!(tx.send(vec![sample(6)]).is_err(), "the writer has gone");
    }

    #[test]
    fn a_record_path_is_checked_before_anything_runs() {
        let dir = std::env::temp_dir().join(format!("sea-rec-path-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let msg = |p: &Path, overwrite| check_record_path(p, overwrite).unwrap_err().to_string();
        assert!(check_record_path(&dir.join("new.csv"), false).is_ok());
        let e = msg(&dir.join("no-dir/run.csv"), false);
        assert!(
            e.contains("its directory") && e.contains("No such file"),
            "{e}"
        );
        let e = msg(Path::new("/dev/null"), true);
        assert!(e.contains("a character device"), "{e}");
        let fifo = dir.join("fifo.csv");
        nix::unistd::mkfifo(&fifo, nix::sys::stat::Mode::from_bits_truncate(0o600)).unwrap();
        assert!(msg(&fifo, true).contains("a FIFO"));
        let old = dir.join("old.csv");
        std::fs::write(&old, "x\n").unwrap();
        assert!(msg(&old, false).contains("--overwrite"));
        assert!(check_record_path(&old, true).is_ok());
        // --overwrite never removes what is not a recording.
        let e = remove_old_record(&fifo).unwrap_err().to_string();
        assert!(e.contains("not removed"), "{e}");
        assert!(fifo.exists());
        remove_old_record(&old).unwrap();
        assert!(!old.exists());
        std::fs::remove_dir_all(&dir).unwrap();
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
        assert_eq!(rfc3339(t), "2026-12-16T20:30:15.123Z");
    }

    /// The SHA-256 of a file, against the digest of "abc" (FIPS 180-2, appendix B.1).
    #[test]
    fn a_file_digest_is_its_sha256() {
        let p = std::env::temp_dir().join(format!("sea-digest-{}", std::process::id()));
        std::fs::write(&p, "abc").unwrap();
        assert_eq!(
            FileDigest::of(&p).sha256.as_deref(),
            Some("ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad")
        );
        std::fs::remove_file(&p).unwrap();
        assert_eq!(FileDigest::of(&p).sha256, None);
    }
}
