//! Reading the project's TOML files with errors that name the file, the line and the key.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// A file that could not be read or understood. Displays as one line:
/// `FILE:LINE: problem` (the problem names the key where there is one). A check that
/// finds several problems at once ([`FileError::collect`]) keeps the first in file order
/// here and the others in [`FileError::also`]; they display on the same line, each as
/// `; also FILE:LINE: problem`, so that the first words still name the first key.
#[derive(Debug)]
pub struct FileError {
    /// The file.
    pub path: PathBuf,
    /// 1-based line of the problem, where known.
    pub line: Option<usize>,
    /// What is wrong, naming the key.
    pub message: String,
    /// Further problems found by the same check, in file order (none for most errors).
    pub also: Vec<FileError>,
}

impl fmt::Display for FileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.fmt_one(f)?;
        for e in &self.also {
            f.write_str("; also ")?;
            e.fmt_one(f)?;
        }
        Ok(())
    }
}

impl std::error::Error for FileError {}

impl FileError {
    /// An error about a whole file or a key whose line is unknown.
    pub fn new(path: &Path, message: impl Into<String>) -> Self {
        Self::at_line(path, None, message)
    }

    /// An error at a known (1-based) line, or none.
    pub fn at_line(path: &Path, line: Option<usize>, message: impl Into<String>) -> Self {
        Self {
            path: path.to_path_buf(),
            line,
            message: message.into(),
            also: Vec::new(),
        }
    }

    /// An error at the line where `key = ` is first written in `text`, if it is.
    pub fn at_key(path: &Path, text: &str, key: &str, message: impl Into<String>) -> Self {
        let line = text.lines().position(|l| {
            let t = l.trim_start();
            t.strip_prefix(key)
                .is_some_and(|rest| rest.trim_start().starts_with('=') || rest.starts_with(']'))
                || t.starts_with(&format!("[{key}]"))
        });
        Self::at_line(path, line.map(|l| l + 1), message)
    }

    /// The problems `errors` found in checking the file `path` as one error: the first
    /// in file order with the others in [`FileError::also`]. Problems in other files
    /// (one that `path` names, such as a rig file's plant file) come first, then those
    /// in `path` by line, a problem whose line is unknown (a key left at its default)
    /// last; the order of `errors` breaks ties. `Ok` when there are none.
    pub fn collect(path: &Path, errors: impl IntoIterator<Item = FileError>) -> Result<(), Self> {
        let mut all: Vec<FileError> = Vec::new();
        for mut e in errors {
            let also = std::mem::take(&mut e.also);
            all.push(e);
            all.extend(also);
        }
        all.sort_by_key(|e| (e.path == path, e.line.is_none(), e.line));
        let mut all = all.into_iter();
        let Some(mut first) = all.next() else {
            return Ok(());
        };
        first.also = all.collect();
        Err(first)
    }

    /// This problem and the others found with it ([`FileError::also`]), in file order.
    pub fn problems(&self) -> impl Iterator<Item = &FileError> {
        std::iter::once(self).chain(&self.also)
    }

    fn fmt_one(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some(l) = self.line {
            write!(f, ":{l}")?;
        }
        write!(f, ": {}", self.message)
    }
}

impl FileError {
    /// An error at the line where `key = ` is written inside the table `[table]` (a
    /// dotted name such as `discrete.k2`), not at the first `key` of that name in the
    /// file; at the table's header if the key is not written there, and at the first
    /// `key` anywhere if the table has no header line.
    pub fn at_table_key(
        path: &Path,
        text: &str,
        table: &str,
        key: &str,
        message: impl Into<String>,
    ) -> Self {
        Self::at_entry_key(path, text, table, 0, key, message)
    }

    /// [`FileError::at_table_key`] in the `entry`th (0-based) table of an array of
    /// tables `[[table]]`.
    pub fn at_entry_key(
        path: &Path,
        text: &str,
        table: &str,
        entry: usize,
        key: &str,
        message: impl Into<String>,
    ) -> Self {
        let Some(header) = header_line(text, table, entry) else {
            return Self::at_key(path, text, key, message);
        };
        let line = entry_key_line(text, table, entry, key).unwrap_or(header + 1);
        Self::at_line(path, Some(line), message)
    }
}

/// The 0-based line of the `entry`th header of `[table]` (or `[[table]]`) in `text`.
fn header_line(text: &str, table: &str, entry: usize) -> Option<usize> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| header_name(l) == Some(table))
        .nth(entry)
        .map(|(i, _)| i)
}

/// The 1-based line where `key = ` is written in the table `[table]` of `text` (`""`:
/// the top level, before the first header), or `None` where it is not written there,
/// as when the file leaves the key at its default.
pub fn key_line(text: &str, table: &str, key: &str) -> Option<usize> {
    entry_key_line(text, table, 0, key)
}

/// [`key_line`] in the `entry`th (0-based) table of an array of tables `[[table]]`.
pub fn entry_key_line(text: &str, table: &str, entry: usize, key: &str) -> Option<usize> {
    let lines: Vec<&str> = text.lines().collect();
    let start = if table.is_empty() {
        0
    } else {
        header_line(text, table, entry)? + 1
    };
    lines[start..]
        .iter()
        .take_while(|l| header_name(l).is_none())
        .position(|l| writes_key(l, key))
        .map(|i| start + i + 1)
}

/// The name of the table a line opens (`[name]` or `[[name]]`, then at most a comment).
fn header_name(line: &str) -> Option<&str> {
    let t = line.trim();
    let inner = t.strip_prefix("[[").or_else(|| t.strip_prefix('['))?;
    let end = inner.find(']')?;
    let rest = inner[end..].trim_start_matches(']').trim_start();
    let name = inner[..end].trim();
    let plain = name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'));
    (plain && !name.is_empty() && (rest.is_empty() || rest.starts_with('#'))).then_some(name)
}

/// The bare key that `line` assigns (`key = ...`), if it does.
fn assigned_key(line: &str) -> Option<&str> {
    let (key, _) = line.split_once('=')?;
    let key = key.trim();
    (!key.is_empty()
        && key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.')))
    .then_some(key)
}

/// True when `line` assigns `key` (`key = ...`).
fn writes_key(line: &str, key: &str) -> bool {
    line.trim_start()
        .strip_prefix(key)
        .is_some_and(|rest| rest.trim_start().starts_with('='))
}

/// Parses `text` (the contents of `path`) as `T`.
pub fn parse<T: DeserializeOwned>(path: &Path, text: &str) -> Result<T, FileError> {
    toml::from_str(text).map_err(|e| {
        let line = e
            .span()
            .map(|span| text[..span.start.min(text.len())].matches('\n').count() + 1);
        let message = e.message().replace('\n', " ");
        // serde's type errors ("invalid type: string \"0.6\", expected f64") do not say
        // which key: the key written on the line does.
        let key = line
            .and_then(|l| text.lines().nth(l - 1))
            .and_then(assigned_key)
            .filter(|k| !message.contains(&format!("`{k}`")));
        FileError::at_line(
            path,
            line,
            match key {
                Some(k) => format!("`{k}`: {message}"),
                None => message,
            },
        )
    })
}

/// The largest file [`read_text`] reads: the project's files are a few kB; a larger one
/// (or an endless one such as `/dev/zero`, which would take all memory) is refused.
pub const MAX_FILE_BYTES: u64 = 1 << 20;

/// Reads the text of `path`, at most [`MAX_FILE_BYTES`]. Only a regular file (or a
/// symbolic link to one) is read: a FIFO, a device, a socket or a directory is refused
/// before it is opened, since opening a FIFO blocks until a writer comes and reading a
/// device such as `/dev/zero` or a terminal may never end.
pub fn read_text(path: &Path) -> Result<String, FileError> {
    use std::io::Read;
    let cannot = |e: std::io::Error| FileError::new(path, format!("cannot read file: {e}"));
    // `metadata` follows symbolic links: a link to a regular file is read.
    let kind = std::fs::metadata(path).map_err(cannot)?.file_type();
    if !kind.is_file() {
        return Err(FileError::new(path, not_regular(kind)));
    }
    let file = std::fs::File::open(path).map_err(cannot)?;
    let mut bytes = Vec::new();
    file.take(MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(cannot)?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(FileError::new(
            path,
            format!("the file is longer than {MAX_FILE_BYTES} bytes: not one of these files"),
        ));
    }
    String::from_utf8(bytes).map_err(|e| {
        let line = 1 + e.as_bytes()[..e.utf8_error().valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count();
        FileError::at_line(path, Some(line), "cannot read file: not UTF-8 text")
    })
}

/// Why [`read_text`] refuses a file of type `kind`, which is not a regular file.
fn not_regular(kind: std::fs::FileType) -> String {
    let (what, why) = kind_of(kind);
    format!(
        "not a regular file ({what}){why}: give the path of a TOML file (a controller, rig, plant, requirements or scenario file)"
    )
}

/// What a file of type `kind` is, and why it is not read, if there is more to say.
#[cfg(unix)]
fn kind_of(kind: std::fs::FileType) -> (&'static str, String) {
    use std::os::unix::fs::FileTypeExt;
    let device = format!(
        ": a device can be endless, longer than the {MAX_FILE_BYTES} bytes read at most, or wait for input forever"
    );
    if kind.is_dir() {
        ("a directory", String::new())
    } else if kind.is_fifo() {
        (
            "a FIFO",
            ": opening one waits for a writer, and reading it may never end".into(),
        )
    } else if kind.is_char_device() {
        ("a character device", device)
    } else if kind.is_block_device() {
        ("a block device", device)
    } else if kind.is_socket() {
        ("a socket", String::new())
    } else {
        ("neither a file nor a directory", String::new())
    }
}

/// What a file of type `kind` is.
#[cfg(not(unix))]
fn kind_of(kind: std::fs::FileType) -> (&'static str, String) {
    if kind.is_dir() {
        ("a directory", String::new())
    } else {
        ("neither a file nor a directory", String::new())
    }
}

/// Reads ([`read_text`]) and parses `path` as `T`.
pub fn read<T: DeserializeOwned>(path: &Path) -> Result<(T, String), FileError> {
    let text = read_text(path)?;
    Ok((parse(path, &text)?, text))
}

/// Checks that every number in `values` (the key `key` of the table `[table]`) is finite,
/// naming `[table] key` and pointing at its line otherwise.
pub fn check_finite_in(
    path: &Path,
    text: &str,
    table: &str,
    key: &str,
    values: &[f64],
) -> Result<(), FileError> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(v) => Err(FileError::at_table_key(
            path,
            text,
            table,
            key,
            format!("[{table}] `{key}` holds {v}, which is not a finite number"),
        )),
        None => Ok(()),
    }
}

/// Checks that every number in `values` is finite, naming `key` otherwise.
pub fn check_finite(path: &Path, text: &str, key: &str, values: &[f64]) -> Result<(), FileError> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(v) => Err(FileError::at_key(
            path,
            text,
            key,
            format!("`{key}` holds {v}, which is not a finite number"),
        )),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_value_of_the_wrong_type_names_its_key() {
        let e = parse::<std::collections::BTreeMap<String, f64>>(
            Path::new("k.toml"),
            "a = 1.0\nzd_ratio = \"0.6\"\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.starts_with("k.toml:2: `zd_ratio`: invalid type"), "{e}");
    }

    #[test]
    fn an_endless_device_is_refused_not_read_into_all_memory() {
        let e = read_text(Path::new("/dev/zero")).unwrap_err().to_string();
        assert!(
            e.starts_with("/dev/zero: not a regular file (a character device)")
                && e.contains("longer than"),
            "{e}"
        );
    }

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("sea-toml-kinds-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join(name);
        let _ = std::fs::remove_file(&p);
        p
    }

    /// A FIFO used to hang every tool that reads a TOML file (opening it waits for a
    /// writer): it is refused from its metadata, without being opened.
    #[cfg(unix)]
    #[test]
    fn a_fifo_is_refused_at_once_without_opening_it() {
        let p = scratch("k.toml");
        let made = std::process::Command::new("mkfifo")
            .arg(&p)
            .status()
            .unwrap();
        assert!(made.success(), "mkfifo {}", p.display());
        let (tx, rx) = std::sync::mpsc::channel();
        let q = p.clone();
        std::thread::spawn(move || tx.send(read_text(&q).map_err(|e| e.to_string())));
        let got = rx
            .recv_timeout(std::time::Duration::from_secs(10))
            .expect("read_text returns at once on a FIFO, it does not wait for a writer");
        let e = got.unwrap_err();
        assert_eq!(
            e,
            format!(
                "{}: not a regular file (a FIFO): opening one waits for a writer, and reading it may never end: give the path of a TOML file (a controller, rig, plant, requirements or scenario file)",
                p.display()
            )
        );
        std::fs::remove_file(&p).unwrap();
    }

    #[test]
    fn a_directory_is_refused_and_a_link_to_a_file_is_read() {
        let d = scratch("dir.toml");
        let _ = std::fs::remove_dir(&d);
        std::fs::create_dir(&d).unwrap();
        let e = read_text(&d).unwrap_err().to_string();
        assert!(
            e.starts_with(&format!(
                "{}: not a regular file (a directory): give the path of a TOML file",
                d.display()
            )),
            "{e}"
        );
        #[cfg(unix)]
        {
            let target = scratch("target.toml");
            std::fs::write(&target, "a = 1\n").unwrap();
            let link = scratch("link.toml");
            std::os::unix::fs::symlink(&target, &link).unwrap();
            assert_eq!(read_text(&link).unwrap(), "a = 1\n");
            // A link to a device is refused as the device.
            let dev = scratch("dev.toml");
            std::os::unix::fs::symlink("/dev/null", &dev).unwrap();
            let e = read_text(&dev).unwrap_err().to_string();
            assert!(e.contains("not a regular file (a character device)"), "{e}");
        }
    }

    #[test]
    fn a_key_s_line_is_found_in_its_own_table_only() {
        let text = "rate_hz = 1.0\n[drive]\nnode_id = 1\n[encoder]\nheartbeat_ms = 5\nnode_id = 2\n[[drive.sdo]]\nvalue = 1\n[[drive.sdo]]\nsize = 2\nvalue = 3\n";
        assert_eq!(key_line(text, "", "rate_hz"), Some(1));
        assert_eq!(key_line(text, "", "node_id"), None);
        assert_eq!(key_line(text, "drive", "node_id"), Some(3));
        assert_eq!(key_line(text, "encoder", "node_id"), Some(6));
        assert_eq!(key_line(text, "bus", "node_id"), None);
        assert_eq!(entry_key_line(text, "drive.sdo", 1, "value"), Some(11));
        assert_eq!(entry_key_line(text, "drive.sdo", 2, "value"), None);
        let p = Path::new("r.toml");
        let e = FileError::at_entry_key(p, text, "drive.sdo", 1, "index", "m");
        assert_eq!(e.line, Some(9), "the entry's header: {e}");
    }

    #[test]
    fn problems_collected_come_out_in_file_order_on_one_line() {
        let p = Path::new("rig.toml");
        assert!(FileError::collect(p, []).is_ok());
        let e = FileError::collect(
            p,
            [
                FileError::at_line(p, Some(7), "`b` is wrong"),
                FileError::new(p, "`c` (left at its default) is wrong"),
                FileError::at_line(p, Some(2), "`a` is wrong"),
                FileError::at_line(Path::new("plant.toml"), Some(1), "`g` is wrong"),
            ],
        )
        .unwrap_err();
        assert_eq!(e.problems().count(), 4);
        assert_eq!(
            e.to_string(),
            "plant.toml:1: `g` is wrong; also rig.toml:2: `a` is wrong; also rig.toml:7: `b` is wrong; also rig.toml: `c` (left at its default) is wrong"
        );
        // Collecting an error with its own `also` flattens them.
        let again = FileError::collect(p, [e]).unwrap_err();
        assert_eq!(again.problems().count(), 4);
        assert!(again.also.iter().all(|e| e.also.is_empty()));
    }

    #[test]
    fn a_file_that_is_not_text_names_its_line() {
        let p = std::env::temp_dir().join(format!("sea-toml-{}.toml", std::process::id()));
        std::fs::write(&p, b"a = 1\nb = \"\xff\"\n").unwrap();
        let e = read_text(&p).unwrap_err();
        assert_eq!((e.path.as_path(), e.line), (p.as_path(), Some(2)), "{e}");
        std::fs::remove_file(&p).unwrap();
    }
}
