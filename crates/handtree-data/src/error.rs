//! The one error type of dataset I/O: every variant names the file, and the line where one applies.

use std::io;
use std::path::{Path, PathBuf};

/// A dataset file that could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file could not be opened, read or written.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error (shown in the message, not chained, so it prints once).
        error: io::Error,
    },
    /// The file's content is not what its format requires.
    #[error("{}: {message}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A line of a text file is malformed.
    #[error("{}:{line}: {message}", path.display())]
    Line {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
}

impl DataError {
    /// An I/O error on `path`.
    pub fn io(path: &Path, error: io::Error) -> Self {
        DataError::Io { path: path.to_path_buf(), error }
    }

    /// A format error in `path`.
    pub fn format(path: &Path, message: impl Into<String>) -> Self {
        DataError::Format { path: path.to_path_buf(), message: message.into() }
    }

    /// A malformed line `line` (1-based) of `path`.
    pub fn line(path: &Path, line: usize, message: impl Into<String>) -> Self {
        DataError::Line { path: path.to_path_buf(), line, message: message.into() }
    }
}

/// Reads a whole file, naming it on failure.
pub fn read_file(path: &Path) -> Result<Vec<u8>, DataError> {
    std::fs::read(path).map_err(|e| DataError::io(path, e))
}

/// Reads a whole text file, naming it on failure (including non-UTF-8 content).
pub fn read_text(path: &Path) -> Result<String, DataError> {
    String::from_utf8(read_file(path)?).map_err(|_| DataError::format(path, "not UTF-8 text"))
}

/// Parses whitespace-separated finite numbers of one line into `out`, which must end with
/// exactly `expected` values; errors name the file, the line and the value.
pub fn parse_numbers(
    text: &str,
    expected: usize,
    path: &Path,
    line: usize,
    out: &mut Vec<f64>,
) -> Result<(), DataError> {
    let start = out.len();
    for (k, tok) in text.split_ascii_whitespace().enumerate() {
        let v: f64 = tok
            .parse()
            .map_err(|_| DataError::line(path, line, format!("value {} {tok:?} is not a number", k + 1)))?;
        if !v.is_finite() {
            return Err(DataError::line(path, line, format!("value {} is {v} (must be finite)", k + 1)));
        }
        out.push(v);
    }
    let found = out.len() - start;
    if found != expected {
        return Err(DataError::line(path, line, format!("expected {expected} values, found {found}")));
    }
    Ok(())
}
