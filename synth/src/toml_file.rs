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

/// Parses `text` (the contents of `path`) as `T`.
pub fn parse<T: DeserializeOwned>(path: &Path, text: &str) -> Result<T, FileError> {
    toml::from_str(text).map_err(|e| {
        let line = e
            .span()
            .map(|span| text[..span.start.min(text.len())].matches('\n').count() + 1);
        FileError {
            path: path.to_path_buf(),
            line,
            message: e.message().replace('\n', " "),
        }
    })
}

/// Reads and parses `path` as `T`.
pub fn read<T: DeserializeOwned>(path: &Path) -> Result<(T, String), FileError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| FileError::new(path, format!("cannot read file: {e}")))?;
    Ok((parse(path, &text)?, text))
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
