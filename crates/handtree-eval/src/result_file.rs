//! The field's result format: one line per frame, J x (u v d), u and v in pixels, d in mm.
//!
//! Accepted: any whitespace between values, trailing whitespace, blank lines at the end, and
//! lines that start with an image name (ICVL's `test_seq_*.txt` style: `path u v d ...`).
//! Rejected with the file and line: a wrong count, a non-number, NaN or infinity, an empty file.

use std::fmt::Write as _;
use std::io;
use std::path::{Path, PathBuf};

use handtree_core::write_atomic;

/// Per-frame joints in uvd (u, v pixels; d mm), frame-major: frame f, joint j at `f * joints + j`.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseTable {
    joints: usize,
    uvd: Vec<[f64; 3]>,
}

/// Why a result file could not be read. Every variant names the file; line numbers are 1-based.
#[derive(Debug, thiserror::Error)]
pub enum ResultFileError {
    /// The file could not be opened or read.
    #[error("{}: cannot read: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error (in the message, not chained).
        error: io::Error,
    },
    /// The file holds no frames.
    #[error("{}: the file is empty (no frames)", path.display())]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// The file is not UTF-8 text.
    #[error("{}:{line}: not UTF-8 text", path.display())]
    NotText {
        /// The file.
        path: PathBuf,
        /// The first line that is not text.
        line: usize,
    },
    /// A line with a number of values other than 3 x joints.
    #[error("{}:{line}: expected {expected} values ({joints} joints x 3), found {found}", path.display())]
    Count {
        /// The file.
        path: PathBuf,
        /// The line.
        line: usize,
        /// Joints per frame.
        joints: usize,
        /// Values expected (3 x joints).
        expected: usize,
        /// Values found.
        found: usize,
    },
    /// A value that is not a number.
    #[error("{}:{line}: value {column} {token:?} is not a number", path.display())]
    NotANumber {
        /// The file.
        path: PathBuf,
        /// The line.
        line: usize,
        /// 1-based position of the value on its line (image name not counted).
        column: usize,
        /// The offending text.
        token: String,
    },
    /// A NaN or infinite value.
    #[error("{}:{line}: value {column} is {value} (must be finite)", path.display())]
    NotFinite {
        /// The file.
        path: PathBuf,
        /// The line.
        line: usize,
        /// 1-based position of the value on its line (image name not counted).
        column: usize,
        /// The value.
        value: f64,
    },
    /// A blank line between frames (it would shift every later frame).
    #[error("{}:{line}: blank line between frames", path.display())]
    BlankLine {
        /// The file.
        path: PathBuf,
        /// The line.
        line: usize,
    },
}

impl PoseTable {
    /// A table from frame-major uvd triples. Panics if `uvd.len()` is not a multiple of `joints`
    /// (a programming error, not an input error).
    pub fn new(joints: usize, uvd: Vec<[f64; 3]>) -> Self {
        assert!(joints > 0 && uvd.len().is_multiple_of(joints), "uvd length must be frames x joints");
        Self { joints, uvd }
    }

    /// Joints per frame.
    pub fn joints(&self) -> usize {
        self.joints
    }

    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.uvd.len() / self.joints
    }

    /// The joints of frame `f` (uvd).
    pub fn frame(&self, f: usize) -> &[[f64; 3]] {
        &self.uvd[f * self.joints..(f + 1) * self.joints]
    }

    /// All uvd triples, frame-major.
    pub fn uvd(&self) -> &[[f64; 3]] {
        &self.uvd
    }

    /// Reads a result file with `joints` joints per line.
    pub fn read(path: &Path, joints: usize) -> Result<Self, ResultFileError> {
        let bytes =
            std::fs::read(path).map_err(|error| ResultFileError::Io { path: path.to_path_buf(), error })?;
        Self::parse_bytes(&bytes, path, joints)
    }

    /// Parses a result file's bytes; `path` is only used in error messages.
    pub fn parse_bytes(bytes: &[u8], path: &Path, joints: usize) -> Result<Self, ResultFileError> {
        let text = std::str::from_utf8(bytes).map_err(|e| {
            let line = 1 + bytes[..e.valid_up_to()].iter().filter(|&&b| b == b'\n').count();
            ResultFileError::NotText { path: path.to_path_buf(), line }
        })?;
        Self::parse(text, path, joints)
    }

    /// Parses result-file text; `path` is only used in error messages.
    pub fn parse(text: &str, path: &Path, joints: usize) -> Result<Self, ResultFileError> {
        let expected = 3 * joints;
        let mut uvd = Vec::with_capacity(text.len() / (expected * 7).max(1) * joints);
        let mut blank_at = None;
        for (i, line) in text.lines().enumerate() {
            let line_no = i + 1;
            if line.trim().is_empty() {
                blank_at.get_or_insert(line_no);
                continue;
            }
            if let Some(line) = blank_at {
                return Err(ResultFileError::BlankLine { path: path.to_path_buf(), line });
            }
            parse_line(line, joints, &mut uvd).map_err(|e| e.at(path, line_no, joints))?;
        }
        if uvd.is_empty() {
            return Err(ResultFileError::Empty { path: path.to_path_buf() });
        }
        Ok(Self { joints, uvd })
    }

    /// The table as result-file text: one line per frame, values with 3 decimals.
    pub fn to_text(&self) -> String {
        let mut out = String::with_capacity(self.uvd.len() * 3 * 9);
        for f in 0..self.frames() {
            for (k, [u, v, d]) in self.frame(f).iter().enumerate() {
                let sep = if k == 0 { "" } else { " " };
                let _ = write!(out, "{sep}{u:.3} {v:.3} {d:.3}");
            }
            out.push('\n');
        }
        out
    }

    /// Writes the table atomically (temp file + rename) in the field's format.
    pub fn write(&self, path: &Path) -> io::Result<()> {
        write_atomic(path, self.to_text().as_bytes())
    }
}

/// A line-level failure, before the file and line are known.
enum LineError {
    Count(usize),
    NotANumber(usize, String),
    NotFinite(usize, f64),
}

impl LineError {
    fn at(self, path: &Path, line: usize, joints: usize) -> ResultFileError {
        let path = path.to_path_buf();
        match self {
            LineError::Count(found) => {
                ResultFileError::Count { path, line, joints, expected: 3 * joints, found }
            }
            LineError::NotANumber(column, token) => ResultFileError::NotANumber { path, line, column, token },
            LineError::NotFinite(column, value) => ResultFileError::NotFinite { path, line, column, value },
        }
    }
}

/// Parses one non-blank line, appending its `joints` triples to `out`.
fn parse_line(line: &str, joints: usize, out: &mut Vec<[f64; 3]>) -> Result<(), LineError> {
    let expected = 3 * joints;
    let count = line.split_ascii_whitespace().count();
    let mut tokens = line.split_ascii_whitespace().peekable();
    // A leading image name is skipped when it is not itself a number and the rest is complete.
    if count == expected + 1 && tokens.peek().is_some_and(|t| t.parse::<f64>().is_err()) {
        tokens.next();
    } else if count != expected {
        return Err(LineError::Count(count));
    }
    let start = out.len();
    let mut triple = [0.0; 3];
    for (k, token) in tokens.enumerate() {
        let value: f64 = token.parse().map_err(|_| {
            out.truncate(start);
            LineError::NotANumber(k + 1, token.to_string())
        })?;
        if !value.is_finite() {
            out.truncate(start);
            return Err(LineError::NotFinite(k + 1, value));
        }
        triple[k % 3] = value;
        if k % 3 == 2 {
            out.push(triple);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str, joints: usize) -> Result<PoseTable, ResultFileError> {
        PoseTable::parse(text, Path::new("r.txt"), joints)
    }

    #[test]
    fn reads_plain_and_named_lines_with_any_whitespace() {
        let t = parse("1 2 3 4 5 6 \n 7\t8 9  10 11 12\nimg/a.png 1 1 1 2 2 2\n\n", 2).unwrap();
        assert_eq!(t.frames(), 3);
        assert_eq!(t.frame(1), &[[7.0, 8.0, 9.0], [10.0, 11.0, 12.0]]);
        assert_eq!(t.frame(2), &[[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]]);
    }

    #[test]
    fn round_trips_through_text() {
        let t = PoseTable::new(2, vec![[1.5, 2.25, 700.125], [3.0, 4.0, 5.0]]);
        assert_eq!(parse(&t.to_text(), 2).unwrap(), t);
    }

    #[test]
    fn errors_name_file_and_line() {
        let e = parse("1 2 3 4 5 6\n1 2 3 4 5\n", 2).unwrap_err().to_string();
        assert_eq!(e, "r.txt:2: expected 6 values (2 joints x 3), found 5");
        let e = parse("1 2 3 4 5 6\n1 2 x 4 5 6\n", 2).unwrap_err().to_string();
        assert_eq!(e, "r.txt:2: value 3 \"x\" is not a number");
        let e = parse("1 2 3 4 NaN 6\n", 2).unwrap_err().to_string();
        assert_eq!(e, "r.txt:1: value 5 is NaN (must be finite)");
        let e = parse("1 2 3 inf 5 6\n", 2).unwrap_err().to_string();
        assert_eq!(e, "r.txt:1: value 4 is inf (must be finite)");
        let e = parse("\n \n", 2).unwrap_err().to_string();
        assert_eq!(e, "r.txt: the file is empty (no frames)");
        let e = parse("1 2 3 4 5 6\n\n1 2 3 4 5 6\n", 2).unwrap_err().to_string();
        assert_eq!(e, "r.txt:2: blank line between frames");
        // A name is only skipped when the rest is a full line.
        let e = parse("a.png 1 2 3 4 5\n", 2).unwrap_err().to_string();
        assert_eq!(e, "r.txt:1: value 1 \"a.png\" is not a number");
        let e = PoseTable::parse_bytes(b"1 2 3\n\xff\xfe", Path::new("r.txt"), 1).unwrap_err().to_string();
        assert_eq!(e, "r.txt:2: not UTF-8 text");
    }

    #[test]
    fn missing_file_is_named() {
        let e = PoseTable::read(Path::new("/nonexistent/x.txt"), 14).unwrap_err().to_string();
        assert!(e.starts_with("/nonexistent/x.txt: cannot read"), "{e}");
    }
}
