//! MATLAB v5 `.mat` files: numeric arrays read through the `matfile` crate (plain or
//! zlib-compressed), v7.3 (HDF5) files recognised and refused with a clear message, and a small
//! writer of double arrays (plain or compressed) for tests and the synthetic renderer.

use std::io::Write as _;
use std::path::Path;

use handtree_core::write_atomic;

use crate::error::DataError;

/// A numeric array: MATLAB dimensions and its values in MATLAB's column-major order.
#[derive(Debug, Clone, PartialEq)]
pub struct MatArray {
    /// Dimensions, as MATLAB reports them.
    pub dims: Vec<usize>,
    /// Values, column-major (the first dimension varies fastest).
    pub data: Vec<f64>,
}

/// Parses the numeric arrays of a `.mat` file's bytes; `path` names the file in errors.
pub fn parse_mat(bytes: &[u8], path: &Path) -> Result<Vec<(String, MatArray)>, DataError> {
    if bytes.len() < 128 {
        return Err(DataError::format(path, "truncated: shorter than a MATLAB file header"));
    }
    let header = String::from_utf8_lossy(&bytes[..116]);
    if header.starts_with("MATLAB 7.3") || bytes.get(512..516) == Some(b"\x89HDF") {
        return Err(DataError::format(
            path,
            "a MATLAB v7.3 (HDF5) file; re-save it as v5/v7 (MATLAB: save(name, '-v7'); \
             Python: scipy.io.savemat) to read it here",
        ));
    }
    if !header.starts_with("MATLAB 5.0") {
        return Err(DataError::format(path, "not a MATLAB v5 .mat file"));
    }
    check_elements(bytes, path)?;
    // `matfile` is a nom parser of untrusted input; a panic inside it is a malformed file.
    let parsed = std::panic::catch_unwind(|| matfile::MatFile::parse(bytes))
        .map_err(|_| DataError::format(path, "malformed MATLAB file"))?
        .map_err(|e| DataError::format(path, format!("malformed MATLAB file ({e})")))?;
    parsed
        .arrays()
        .iter()
        .map(|a| {
            let data = numeric_as_f64(a.data())
                .ok_or_else(|| DataError::format(path, format!("array {} is complex", a.name())))?;
            let dims = a.size().clone();
            if dims.iter().product::<usize>() != data.len() {
                return Err(DataError::format(path, format!("array {} has inconsistent size", a.name())));
            }
            Ok((a.name().to_string(), MatArray { dims, data }))
        })
        .collect()
}

/// Walks the top-level data elements and checks that they tile the file exactly, so that a
/// truncated file is reported as such (the parser below would silently drop a partial element).
fn check_elements(bytes: &[u8], path: &Path) -> Result<(), DataError> {
    if &bytes[126..128] != b"IM" {
        return Err(DataError::format(path, "big-endian MATLAB files are not supported"));
    }
    let mut p = 128;
    while p < bytes.len() {
        if p + 8 > bytes.len() {
            return Err(DataError::format(path, format!("truncated: partial element tag at byte {p}")));
        }
        let ty = u32::from_le_bytes([bytes[p], bytes[p + 1], bytes[p + 2], bytes[p + 3]]);
        let size = u32::from_le_bytes([bytes[p + 4], bytes[p + 5], bytes[p + 6], bytes[p + 7]]) as usize;
        // Small elements pack their data into the tag; others are padded to 8 bytes, except
        // compressed ones (the padding of the last element may be missing).
        let (data_end, padded_end) = match (ty >> 16 != 0, ty == MI_COMPRESSED) {
            (true, _) => (p + 8, p + 8),
            (false, true) => (p + 8 + size, p + 8 + size),
            (false, false) => (p + 8 + size, p + 8 + size.next_multiple_of(8)),
        };
        if data_end > bytes.len() {
            return Err(DataError::format(
                path,
                format!(
                    "truncated: element at byte {p} needs {} bytes, {} remain",
                    data_end - p,
                    bytes.len() - p
                ),
            ));
        }
        let end = padded_end.min(bytes.len());
        p = end;
    }
    Ok(())
}

fn numeric_as_f64(data: &matfile::NumericData) -> Option<Vec<f64>> {
    use matfile::NumericData as N;
    Some(match data {
        N::Double { real, imag: None } => real.clone(),
        N::Single { real, imag: None } => real.iter().map(|&x| x as f64).collect(),
        N::Int8 { real, imag: None } => real.iter().map(|&x| x as f64).collect(),
        N::UInt8 { real, imag: None } => real.iter().map(|&x| x as f64).collect(),
        N::Int16 { real, imag: None } => real.iter().map(|&x| x as f64).collect(),
        N::UInt16 { real, imag: None } => real.iter().map(|&x| x as f64).collect(),
        N::Int32 { real, imag: None } => real.iter().map(|&x| x as f64).collect(),
        N::UInt32 { real, imag: None } => real.iter().map(|&x| x as f64).collect(),
        N::Int64 { real, imag: None } => real.iter().map(|&x| x as f64).collect(),
        N::UInt64 { real, imag: None } => real.iter().map(|&x| x as f64).collect(),
        _ => return None,
    })
}

const MI_INT8: u32 = 1;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_DOUBLE: u32 = 9;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MX_DOUBLE_CLASS: u32 = 6;

/// One data element: tag, payload, padding to 8 bytes.
fn element(out: &mut Vec<u8>, ty: u32, payload: &[u8]) {
    out.extend_from_slice(&ty.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(payload);
    out.resize(out.len().next_multiple_of(8), 0);
}

/// The bytes of a v5 file holding the given double arrays (little-endian), each element
/// optionally zlib-compressed as MATLAB's `-v7` does.
pub fn mat_bytes(arrays: &[(&str, &MatArray)], compressed: bool) -> Vec<u8> {
    let mut out = Vec::new();
    let mut text = b"MATLAB 5.0 MAT-file, Platform: handtree, Created by: handtree-data".to_vec();
    text.resize(116, b' ');
    out.extend_from_slice(&text);
    out.extend_from_slice(&[0u8; 8]);
    out.extend_from_slice(&0x0100u16.to_le_bytes());
    out.extend_from_slice(b"IM");
    for (name, a) in arrays {
        let mut body = Vec::new();
        let mut flags = Vec::new();
        flags.extend_from_slice(&MX_DOUBLE_CLASS.to_le_bytes());
        flags.extend_from_slice(&0u32.to_le_bytes());
        element(&mut body, MI_UINT32, &flags);
        let dims: Vec<u8> = a.dims.iter().flat_map(|&d| (d as i32).to_le_bytes()).collect();
        element(&mut body, MI_INT32, &dims);
        element(&mut body, MI_INT8, name.as_bytes());
        let data: Vec<u8> = a.data.iter().flat_map(|x| x.to_le_bytes()).collect();
        element(&mut body, MI_DOUBLE, &data);
        let mut matrix = Vec::new();
        element(&mut matrix, MI_MATRIX, &body);
        if compressed {
            let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::fast());
            z.write_all(&matrix).expect("writing to memory");
            let z = z.finish().expect("writing to memory");
            // Compressed elements are not padded.
            out.extend_from_slice(&MI_COMPRESSED.to_le_bytes());
            out.extend_from_slice(&(z.len() as u32).to_le_bytes());
            out.extend_from_slice(&z);
        } else {
            out.extend_from_slice(&matrix);
        }
    }
    out
}

/// Writes a v5 `.mat` file atomically (see [`mat_bytes`]).
pub fn write_mat(path: &Path, arrays: &[(&str, &MatArray)], compressed: bool) -> Result<(), DataError> {
    write_atomic(path, &mat_bytes(arrays, compressed)).map_err(|e| DataError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_plain_and_compressed() {
        let a = MatArray { dims: vec![2, 3, 4], data: (0..24).map(|i| i as f64 * 0.5 - 3.0).collect() };
        let b = MatArray { dims: vec![1, 1], data: vec![42.0] };
        for compressed in [false, true] {
            let bytes = mat_bytes(&[("a", &a), ("bb", &b)], compressed);
            let parsed = parse_mat(&bytes, Path::new("t.mat")).unwrap();
            assert_eq!(parsed, vec![("a".to_string(), a.clone()), ("bb".to_string(), b.clone())]);
        }
    }

    #[test]
    fn v73_and_garbage_are_refused_by_name() {
        let mut h = b"MATLAB 7.3 MAT-file, Platform: GLNXA64".to_vec();
        h.resize(600, 0);
        let e = parse_mat(&h, Path::new("joint_data.mat")).unwrap_err().to_string();
        assert!(e.starts_with("joint_data.mat: a MATLAB v7.3 (HDF5) file"), "{e}");
        let e = parse_mat(&[0u8; 200], Path::new("x.mat")).unwrap_err().to_string();
        assert!(e.contains("not a MATLAB v5"), "{e}");
        let mut bytes = mat_bytes(&[("a", &MatArray { dims: vec![3], data: vec![1.0, 2.0, 3.0] })], false);
        bytes.truncate(bytes.len() - 5);
        assert!(parse_mat(&bytes, Path::new("t.mat")).is_err());
    }
}
