//! NumPy `.npy` arrays (format versions 1 to 3), the form the research tools keep templates
//! and profiles in: little-endian floats and integers, C or Fortran order, read into `f64`
//! in C (row-major) order. Errors name the file and what is wrong with it.

use crate::error::{Error, Result};

/// An array: its shape and its values in row-major order.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

fn bad(name: &str, what: impl std::fmt::Display) -> Error {
    Error::Io { path: name.into(), message: format!("not a readable .npy array: {what}") }
}

/// The value of `key` in the header's Python dict literal, as text.
fn field<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let at = header.find(&format!("'{key}'"))? + key.len() + 2;
    let rest = header[at..].trim_start().strip_prefix(':')?.trim_start();
    let end = if rest.starts_with('(') {
        rest.find(')')? + 1
    } else if let Some(quoted) = rest.strip_prefix('\'') {
        quoted.find('\'')? + 2
    } else {
        rest.find([',', '}']).unwrap_or(rest.len())
    };
    Some(rest[..end].trim())
}

/// Parses `bytes` (the contents of `name`).
pub fn read_npy(bytes: &[u8], name: &str) -> Result<NpyArray> {
    let magic = b"\x93NUMPY";
    if bytes.len() < 10 || &bytes[..6] != magic {
        return Err(bad(name, "no \\x93NUMPY magic"));
    }
    let (header_len, start) = match bytes[6] {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 if bytes.len() >= 12 => {
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        v => return Err(bad(name, format!("format version {v} (1 to 3 are known)"))),
    };
    let header = bytes
        .get(start..start + header_len)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| bad(name, "truncated or non-text header"))?;
    let descr = field(header, "descr").ok_or_else(|| bad(name, "header has no 'descr'"))?;
    let fortran = match field(header, "fortran_order") {
        Some("False") => false,
        Some("True") => true,
        other => return Err(bad(name, format!("'fortran_order' is {other:?}"))),
    };
    let shape_text = field(header, "shape").ok_or_else(|| bad(name, "header has no 'shape'"))?;
    let shape: Vec<usize> = shape_text
        .trim_matches(|c| c == '(' || c == ')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| bad(name, format!("'shape' {shape_text}"))))
        .collect::<Result<_>>()?;
    let n: usize = shape.iter().product();
    let body = &bytes[start + header_len..];
    let (size, read): (usize, fn(&[u8]) -> f64) = match descr.trim_matches('\'') {
        "<f8" => (8, |b| f64::from_le_bytes(b.try_into().unwrap_or_default())),
        "<f4" => (4, |b| f64::from(f32::from_le_bytes(b.try_into().unwrap_or_default()))),
        "<i8" => (8, |b| i64::from_le_bytes(b.try_into().unwrap_or_default()) as f64),
        "<i4" => (4, |b| f64::from(i32::from_le_bytes(b.try_into().unwrap_or_default()))),
        "<u2" => (2, |b| f64::from(u16::from_le_bytes(b.try_into().unwrap_or_default()))),
        "<i2" => (2, |b| f64::from(i16::from_le_bytes(b.try_into().unwrap_or_default()))),
        "|u1" => (1, |b| f64::from(b[0])),
        d => return Err(bad(name, format!("element type {d} (little-endian numbers only)"))),
    };
    if body.len() != n * size {
        return Err(bad(
            name,
            format!(
                "shape {shape:?} needs {} bytes of data, the file has {}",
                n * size,
                body.len()
            ),
        ));
    }
    let mut data: Vec<f64> = body.chunks_exact(size).map(read).collect();
    if fortran && shape.len() == 2 {
        let (rows, cols) = (shape[0], shape[1]);
        data = (0..rows * cols).map(|i| data[(i % cols) * rows + i / cols]).collect();
    } else if fortran && shape.len() > 2 {
        return Err(bad(name, "Fortran order of more than two dimensions"));
    }
    if let Some(v) = data.iter().find(|v| !v.is_finite()) {
        return Err(bad(name, format!("a value is {v}")));
    }
    Ok(NpyArray { shape, data })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn npy(descr: &str, fortran: bool, shape: &str, body: &[u8]) -> Vec<u8> {
        let mut h = format!(
            "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}",
            if fortran { "True" } else { "False" }
        );
        while (10 + h.len() + 1) % 64 != 0 {
            h.push(' ');
        }
        h.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(h.len() as u16).to_le_bytes());
        out.extend_from_slice(h.as_bytes());
        out.extend_from_slice(body);
        out
    }

    #[test]
    fn arrays_read_in_row_major_order_and_bad_files_are_named() {
        let body: Vec<u8> =
            [1.0f64, 2.0, 3.0, 4.0, 5.0, 6.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let c = read_npy(&npy("<f8", false, "(2, 3)", &body), "a.npy").unwrap();
        assert_eq!((c.shape, c.data), (vec![2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]));
        // The same bytes in Fortran order are the columns.
        let f = read_npy(&npy("<f8", true, "(2, 3)", &body), "a.npy").unwrap();
        assert_eq!(f.data, vec![1.0, 3.0, 5.0, 2.0, 4.0, 6.0]);
        let u: Vec<u8> = [7u16, 65535].iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(
            read_npy(&npy("<u2", false, "(2,)", &u), "b.npy").unwrap().data,
            vec![7.0, 65535.0]
        );
        for (bytes, what) in [
            (npy("<f8", false, "(2, 4)", &body), "needs 64 bytes"),
            (npy(">f8", false, "(2, 3)", &body), "element type >f8"),
            (b"PK\x03\x04".to_vec(), "magic"),
        ] {
            let e = read_npy(&bytes, "t.npy").unwrap_err().to_string();
            assert!(e.contains("t.npy") && e.contains(what), "{e}");
        }
    }
}
