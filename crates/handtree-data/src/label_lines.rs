//! Label files of one line per frame, an image name and then `J` joints of three numbers each,
//! separated by spaces or tabs: ICVL's `labels.txt` (uvd) and HANDS2017's
//! `Training_Annotation.txt` (xyz mm). One parser and one writer for both.

use std::fmt::Write as _;
use std::path::Path;

use handtree_core::write_atomic;

use crate::error::{DataError, parse_numbers};

/// One line: the image name as written, and its joints.
pub type LabelLine<const J: usize> = (String, [[f64; 3]; J]);

/// Parses label-line text; `path` names the file in errors, which give the line. Blank lines
/// are skipped; a file without labels is an error.
pub fn parse<const J: usize>(text: &str, path: &Path) -> Result<Vec<LabelLine<J>>, DataError> {
    let mut out = Vec::new();
    let mut values = Vec::with_capacity(3 * J);
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let (image, rest) = line.trim_start().split_once(char::is_whitespace).unwrap_or((line.trim(), ""));
        values.clear();
        parse_numbers(rest, 3 * J, path, i + 1, &mut values)?;
        let joints = std::array::from_fn(|j| [values[3 * j], values[3 * j + 1], values[3 * j + 2]]);
        out.push((image.to_string(), joints));
    }
    if out.is_empty() {
        return Err(DataError::format(path, "no labels"));
    }
    Ok(out)
}

/// Writes label lines atomically, the name and the numbers separated by `separator` (ICVL: a
/// space; HANDS2017: a tab). Names must not contain whitespace.
pub fn write<'a, const J: usize>(
    path: &Path,
    lines: impl IntoIterator<Item = (&'a str, &'a [[f64; 3]; J])>,
    separator: char,
) -> Result<(), DataError> {
    let mut text = String::new();
    for (i, (image, joints)) in lines.into_iter().enumerate() {
        if image.is_empty() || image.contains(char::is_whitespace) {
            return Err(DataError::format(
                path,
                format!("label {}: image name {image:?} cannot be written", i + 1),
            ));
        }
        text.push_str(image);
        for p in joints {
            // `{}` prints the shortest representation that parses back to the same f64.
            let _ = write!(text, "{separator}{}{separator}{}{separator}{}", p[0], p[1], p[2]);
        }
        text.push('\n');
    }
    write_atomic(path, text.as_bytes()).map_err(|e| DataError::io(path, e))
}
