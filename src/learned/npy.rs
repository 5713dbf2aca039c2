//! The NumPy `.npy` format (version 1.0, little-endian, C order), for the arrays exchanged with
//! the training code: training inputs written here, golden outputs read back in parity tests.
//! Only what that exchange needs: `f32`, `i64`, `i8` arrays of any rank.

use std::io::{self, Read, Write};
use std::path::Path;

/// An element type `.npy` files hold here.
pub trait NpyElement: Copy {
    const DESCR: &'static str;
    const SIZE: usize;
    fn write_le(&self, out: &mut Vec<u8>);
    fn read_le(b: &[u8]) -> Self;
}

impl NpyElement for f32 {
    const DESCR: &'static str = "<f4";
    const SIZE: usize = 4;
    fn write_le(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn read_le(b: &[u8]) -> Self {
        f32::from_le_bytes(b.try_into().expect("4 bytes"))
    }
}

impl NpyElement for i64 {
    const DESCR: &'static str = "<i8";
    const SIZE: usize = 8;
    fn write_le(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn read_le(b: &[u8]) -> Self {
        i64::from_le_bytes(b.try_into().expect("8 bytes"))
    }
}

impl NpyElement for i8 {
    const DESCR: &'static str = "|i1";
    const SIZE: usize = 1;
    fn write_le(&self, out: &mut Vec<u8>) {
        out.push(*self as u8);
    }
    fn read_le(b: &[u8]) -> Self {
        b[0] as i8
    }
}

/// A dense array: shape and row-major data.
#[derive(Debug, Clone, PartialEq)]
pub struct Array<T> {
    pub shape: Vec<usize>,
    pub data: Vec<T>,
}

impl<T: NpyElement> Array<T> {
    pub fn new(shape: Vec<usize>, data: Vec<T>) -> Self {
        assert_eq!(shape.iter().product::<usize>(), data.len(), "shape {shape:?} does not fit the data");
        Self { shape, data }
    }

    /// Encodes as a complete `.npy` file.
    pub fn to_bytes(&self) -> Vec<u8> {
        let shape = match self.shape.len() {
            1 => format!("({},)", self.shape[0]),
            _ => format!("({})", self.shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
        };
        let mut header = format!("{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}", T::DESCR);
        // Magic (6) + version (2) + header length (2) + header + '\n' is a multiple of 64.
        let pad = (64 - (10 + header.len() + 1) % 64) % 64;
        header.push_str(&" ".repeat(pad));
        header.push('\n');
        let mut out = Vec::with_capacity(10 + header.len() + self.data.len() * T::SIZE);
        out.extend_from_slice(b"\x93NUMPY\x01\x00");
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        for v in &self.data {
            v.write_le(&mut out);
        }
        out
    }

    pub fn write(&self, path: &Path) -> io::Result<()> {
        std::fs::File::create(path)?.write_all(&self.to_bytes())
    }

    /// Decodes a `.npy` file of this element type.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, String> {
        if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
            return Err("not a .npy file".into());
        }
        let (hlen, start) = match bytes[6] {
            1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
            2 | 3 if bytes.len() >= 12 => {
                (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
            }
            v => return Err(format!("unsupported .npy version {v}")),
        };
        let header = std::str::from_utf8(bytes.get(start..start + hlen).ok_or("truncated header")?)
            .map_err(|_| "header is not text")?;
        if !header.contains(&format!("'descr': '{}'", T::DESCR)) {
            return Err(format!("element type is not {}: {header}", T::DESCR));
        }
        if header.contains("'fortran_order': True") {
            return Err("Fortran order is not supported".into());
        }
        let inner = header.split("'shape': (").nth(1).and_then(|s| s.split(')').next()).ok_or("no shape")?;
        let shape: Vec<usize> = inner
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| s.parse().map_err(|_| format!("bad shape entry '{s}'")))
            .collect::<Result<_, _>>()?;
        let n: usize = shape.iter().product();
        let body = &bytes[start + hlen..];
        if body.len() != n * T::SIZE {
            return Err(format!("{} data bytes for shape {shape:?}", body.len()));
        }
        Ok(Self { shape, data: body.chunks_exact(T::SIZE).map(T::read_le).collect() })
    }

    pub fn read(path: &Path) -> Result<Self, String> {
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(|e| format!("{}: {e}", path.display()))?;
        Self::from_bytes(&bytes).map_err(|e| format!("{}: {e}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_pads_the_header() {
        let a = Array::new(vec![2, 3], vec![1.0f32, 2.0, 3.0, 4.0, 5.5, -6.0]);
        let bytes = a.to_bytes();
        let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        assert_eq!(Array::<f32>::from_bytes(&bytes).unwrap(), a);
        let b = Array::new(vec![4], vec![1i64, -2, 3, 1 << 40]);
        assert_eq!(Array::<i64>::from_bytes(&b.to_bytes()).unwrap(), b);
        let c = Array::new(vec![1, 2, 2], vec![1i8, 0, -1, 1]);
        assert_eq!(Array::<i8>::from_bytes(&c.to_bytes()).unwrap(), c);
    }

    #[test]
    fn rejects_wrong_type_and_truncation() {
        let bytes = Array::new(vec![2], vec![1.0f32, 2.0]).to_bytes();
        assert!(Array::<i64>::from_bytes(&bytes).unwrap_err().contains("element type"));
        assert!(Array::<f32>::from_bytes(&bytes[..bytes.len() - 1]).is_err());
        assert!(Array::<f32>::from_bytes(b"hello").is_err());
    }
}
