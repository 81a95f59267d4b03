//! Reading the project's TOML files with errors that name the file, the line and the key.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// A file that could not be read or understood. Displays as one line:
/// `FILE:LINE: problem` (the problem names the key where there is one).
#[derive(Debug, thiserror::Error)]
#[error("{}{}: {message}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
pub struct FileError {
    /// The file.
    pub path: PathBuf,
    /// 1-based line of the problem, where known.
    pub line: Option<usize>,
    /// What is wrong, naming the key.
    pub message: String,
}

impl FileError {
    /// An error about a whole file or a key whose line is unknown.
    pub fn new(path: &Path, message: impl Into<String>) -> Self {
        Self {
            path: path.to_path_buf(),
            line: None,
            message: message.into(),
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
        Self {
            path: path.to_path_buf(),
            line: line.map(|l| l + 1),
            message: message.into(),
        }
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
        let lines: Vec<&str> = text.lines().collect();
        let Some(header) = lines.iter().position(|l| header_name(l) == Some(table)) else {
            return Self::at_key(path, text, key, message);
        };
        let line = lines[header + 1..]
            .iter()
            .take_while(|l| header_name(l).is_none())
            .position(|l| writes_key(l, key))
            .map_or(header, |i| header + 1 + i);
        Self {
            path: path.to_path_buf(),
            line: Some(line + 1),
            message: message.into(),
        }
    }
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
        FileError {
            path: path.to_path_buf(),
            line,
            message: match key {
                Some(k) => format!("`{k}`: {message}"),
                None => message,
            },
        }
    })
}

/// The largest file [`read_text`] reads: the project's files are a few kB; a larger one
/// (or an endless one such as `/dev/zero`, which would take all memory) is refused.
pub const MAX_FILE_BYTES: u64 = 1 << 20;

/// Reads the text of `path`, at most [`MAX_FILE_BYTES`].
pub fn read_text(path: &Path) -> Result<String, FileError> {
    use std::io::Read;
    let cannot = |e: std::io::Error| FileError::new(path, format!("cannot read file: {e}"));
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
        FileError {
            path: path.to_path_buf(),
            line: Some(line),
            message: "cannot read file: not UTF-8 text".into(),
        }
    })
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
    fn an_endless_file_is_refused_not_read_into_all_memory() {
        let e = read_text(Path::new("/dev/zero")).unwrap_err().to_string();
        assert!(
            e.starts_with("/dev/zero: ") && e.contains("longer than"),
            "{e}"
        );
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
