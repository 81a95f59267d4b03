//! What the file loaders' property tests share (sea-synth, sea-rig, sea-driver and
//! sea-acceptance include this file with `#[path]`): the case count, the hang detector,
//! and the generators of bad files, as arbitrary bytes and as structured mutations of a
//! valid file (a value replaced by an extreme one, keys and tables dropped or
//! duplicated), so that the cases get past the TOML syntax into the validation.
//!
//! The count is `PROPTEST_CASES` when set (`.ci/run` sets a larger one), else
//! [`DEFAULT_CASES`], which keeps `cargo test --workspace` quick.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::test_runner::{Config, FileFailurePersistence};

/// Cases per property without `PROPTEST_CASES`.
pub const DEFAULT_CASES: u32 = 96;

/// A load that has not returned by then hangs: a hang detector, not a speed check.
pub const HANG_LIMIT: Duration = Duration::from_secs(10);

/// The proptest configuration: `PROPTEST_CASES` or `default_cases`, failures kept in
/// the crate's `proptest-regressions/` (committed; replayed first on every run).
pub fn config(default_cases: u32) -> Config {
    config_scaled(default_cases, 1)
}

/// [`config`] for a property whose cases are slow: `PROPTEST_CASES / divisor` cases
/// when it is set (at least one), else `default_cases`.
pub fn config_scaled(default_cases: u32, divisor: u32) -> Config {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse::<u32>().ok())
        .map_or(default_cases, |n| (n / divisor.max(1)).max(1));
    Config {
        cases,
        // A mutated file is rejected often on purpose; never give up on a strategy.
        max_global_rejects: 100_000,
        // Beside the test file: `tests/NAME.proptest-regressions`.
        failure_persistence: Some(Box::new(FileFailurePersistence::WithSource(
            "proptest-regressions",
        ))),
        ..Config::default()
    }
}

/// Runs `f` on its own thread and waits at most [`HANG_LIMIT`]: `Err` says that it
/// panicked (with the message) or hung.
pub fn bounded<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> Result<T, String> {
    let (tx, rx) = mpsc::channel();
    let start = Instant::now();
    let worker = std::thread::spawn(move || {
        // The receiver may be gone after a timeout; nothing to do then.
        let _ = tx.send(f());
    });
    match rx.recv_timeout(HANG_LIMIT) {
        Ok(v) => {
            let _ = worker.join();
            Ok(v)
        }
        Err(mpsc::RecvTimeoutError::Timeout) => Err(format!(
            "hang: not returned after {:.1} s",
            start.elapsed().as_secs_f64()
        )),
        Err(mpsc::RecvTimeoutError::Disconnected) => match worker.join() {
            Err(p) => Err(format!(
                "panic: {}",
                p.downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default()
            )),
            Ok(()) => Err("the worker ended without an answer".into()),
        },
    }
}

/// A fresh directory for one property's cases (removed and made again).
pub fn case_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sea-props-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// Writes one case's file (the name numbered so that cases never share a file).
pub fn write_case(dir: &Path, stem: &str, bytes: &[u8]) -> PathBuf {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let path = dir.join(format!("{stem}-{}.toml", N.fetch_add(1, Ordering::Relaxed)));
    std::fs::write(&path, bytes).expect("write case");
    path
}

/// Values that break loaders: non-finite and extreme numbers, signed zero, integers
/// past every width, other types, special files.
const EXTREMES: &[&str] = &[
    "nan",
    "+nan",
    "-nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1.7976931348623157e308",
    "5e-324",
    "1e-300",
    "-0.0",
    "0.0",
    "0",
    "-0",
    "1",
    "-1",
    "2",
    "100",
    "1e24",
    "1e25",
    "-800.0",
    "255",
    "256",
    "65535",
    "65536",
    "0x181",
    "0x80",
    "0x7FF",
    "0x800",
    "0xFFFFFFFF",
    "4000000000",
    "4294967296",
    "2147483648",
    "-2147483649",
    "9223372036854775807",
    "-9223372036854775808",
    "\"\"",
    "\"x\"",
    "\"nan\"",
    "\"/dev/zero\"",
    "\"/\"",
    "\".\"",
    "\"chirp:0:6:1e308\"",
    "\"chirp:0:1e308:1:1e308\"",
    "\"file:/dev/zero\"",
    "\"file:/\"",
    "\"sine:nan:1\"",
    "true",
    "false",
    "[]",
    "[[]]",
    "[nan]",
    "[0.0]",
    "[1.0, 0.0]",
    "[0.0, 0.0, 0.0]",
    "[1e308, 1e308, 1e308]",
    "[1.0, \"x\"]",
    "{}",
    "{ a = 1 }",
    "1979-05-27T07:32:00Z",
];

/// A TOML value: an extreme, any float in TOML spelling, any integer, an array of many
/// numbers (high orders), or a short string.
pub fn value() -> BoxedStrategy<String> {
    prop_oneof![
        4 => proptest::sample::select(EXTREMES).prop_map(str::to_string),
        2 => any::<f64>().prop_map(toml_float),
        1 => any::<i64>().prop_map(|i| i.to_string()),
        1 => any::<u64>().prop_map(|i| i.to_string()),
        1 => (0usize..300, proptest::sample::select(&["1.0", "1e-3", "-2.5", "1e20", "0.0"][..]))
            .prop_map(|(n, x)| format!("[{}]", vec![x; n].join(", "))),
        1 => "[a-z0-9:._/ -]{0,20}".prop_map(|s| format!("{s:?}")),
    ]
    .boxed()
}

/// An array element or a run of them (`1.0, 1.0, ...` lengthens the array).
fn element() -> BoxedStrategy<String> {
    prop_oneof![
        3 => value(),
        1 => (1usize..200).prop_map(|n| vec!["1.0"; n].join(", ")),
    ]
    .boxed()
}

/// `f` as TOML writes it (`nan`, `inf`, `-inf`, or an exponent form that stays a float).
pub fn toml_float(f: f64) -> String {
    if f.is_nan() {
        "nan".into()
    } else if f.is_infinite() {
        if f > 0.0 { "inf".into() } else { "-inf".into() }
    } else {
        format!("{f:e}")
    }
}

/// One edit of a file's lines. Indices are taken modulo what they index, so any index
/// is valid for any file.
#[derive(Debug, Clone)]
pub enum Mutation {
    /// The value of the n-th `key = value` line.
    Value(usize, String),
    /// The m-th element of the n-th array value.
    Element(usize, usize, String),
    /// Drop the n-th line.
    DropLine(usize),
    /// Write the n-th line twice.
    DuplicateLine(usize),
    /// Drop the n-th table (its header and keys).
    DropTable(usize),
    /// Write the n-th table (header and keys) again at the end.
    DuplicateTable(usize),
    /// Move the n-th `key = value` line to the end of the file (into another table).
    MoveKey(usize),
}

/// Any [`Mutation`].
pub fn mutation() -> BoxedStrategy<Mutation> {
    prop_oneof![
        6 => (any::<usize>(), value()).prop_map(|(n, v)| Mutation::Value(n, v)),
        4 => (any::<usize>(), any::<usize>(), element())
            .prop_map(|(n, m, v)| Mutation::Element(n, m, v)),
        1 => any::<usize>().prop_map(Mutation::DropLine),
        1 => any::<usize>().prop_map(Mutation::DuplicateLine),
        1 => any::<usize>().prop_map(Mutation::DropTable),
        1 => any::<usize>().prop_map(Mutation::DuplicateTable),
        1 => any::<usize>().prop_map(Mutation::MoveKey),
    ]
    .boxed()
}

fn is_assignment(line: &str) -> bool {
    let t = line.trim_start();
    !t.starts_with('#') && !t.starts_with('[') && t.contains('=')
}

fn is_header(line: &str) -> bool {
    line.trim_start().starts_with('[')
}

/// `text` with `mutations` applied in order.
pub fn mutate(text: &str, mutations: &[Mutation]) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    for m in mutations {
        let pick = |lines: &[String], n: usize, f: &dyn Fn(&str) -> bool| {
            let idx: Vec<usize> = (0..lines.len()).filter(|&i| f(&lines[i])).collect();
            (!idx.is_empty()).then(|| idx[n % idx.len()])
        };
        match m {
            Mutation::Value(n, v) => {
                if let Some(i) = pick(&lines, *n, &is_assignment) {
                    let eq = lines[i].find('=').unwrap_or(0);
                    lines[i] = format!("{}= {v}", &lines[i][..eq]);
                }
            }
            Mutation::Element(n, k, v) => {
                let array = |l: &str| is_assignment(l) && l.contains('[') && l.contains(']');
                if let Some(i) = pick(&lines, *n, &array) {
                    let l = &lines[i];
                    let (open, close) = (l.find('[').unwrap_or(0), l.rfind(']').unwrap_or(0));
                    if open < close {
                        let mut items: Vec<String> =
                            l[open + 1..close].split(',').map(str::to_string).collect();
                        let j = k % items.len();
                        items[j] = format!(" {v}");
                        lines[i] =
                            format!("{}[{}]{}", &l[..open], items.join(","), &l[close + 1..]);
                    }
                }
            }
            Mutation::DropLine(n) => {
                if !lines.is_empty() {
                    lines.remove(n % lines.len());
                }
            }
            Mutation::DuplicateLine(n) => {
                if !lines.is_empty() {
                    let i = n % lines.len();
                    lines.insert(i, lines[i].clone());
                }
            }
            Mutation::DropTable(n) | Mutation::DuplicateTable(n) => {
                if let Some(h) = pick(&lines, *n, &is_header) {
                    let end = (h + 1..lines.len())
                        .find(|&i| is_header(&lines[i]))
                        .unwrap_or(lines.len());
                    if matches!(m, Mutation::DropTable(_)) {
                        lines.drain(h..end);
                    } else {
                        let table: Vec<String> = lines[h..end].to_vec();
                        lines.extend(table);
                    }
                }
            }
            Mutation::MoveKey(n) => {
                if let Some(i) = pick(&lines, *n, &is_assignment) {
                    let l = lines.remove(i);
                    lines.push(l);
                }
            }
        }
    }
    let mut out = lines.join("\n");
    out.push('\n');
    out
}

/// Text that looks a little like TOML: keys, brackets, numbers, quotes and newlines.
pub fn tomlish() -> BoxedStrategy<String> {
    "([a-z_]{1,12}( = |=)(nan|inf|-?[0-9.e+]{1,8}|\"[a-z]{0,4}\"|\\[[0-9., ]{0,12}\\]|true)?\n|\\[{1,2}[a-z_.]{0,10}\\]{0,2}\n|#[ -~]{0,10}\n){0,16}"
        .boxed()
}

/// The checks every loader's result must pass: `Ok`, or an error whose message names
/// one of `files` (`path` of the case, or a file it names).
pub fn assert_names_file(message: &str, files: &[&Path]) -> Result<(), TestCaseError> {
    prop_assert!(
        files
            .iter()
            .any(|f| message.contains(&f.display().to_string())),
        "the error does not name the file ({files:?}): {message}"
    );
    prop_assert!(
        !message.contains('\n'),
        "the error is not one line: {message}"
    );
    Ok(())
}
