//! NumPy `.npy` files for the arrays exchanged with the training code (training inputs written
//! here, golden outputs read back in parity tests), through `ndarray-npy`; [`Array`] is the
//! plain shape-and-data form the rest of this crate passes around.

use std::path::Path;

use ndarray::{ArrayD, IxDyn};
use ndarray_npy::{ReadNpyExt, ReadableElement, WritableElement, WriteNpyExt};

/// The element types exchanged with the training code: `f32`, `i64`, `i8`.
pub trait NpyElement: ReadableElement + WritableElement + Copy {}

impl NpyElement for f32 {}
impl NpyElement for i64 {}
impl NpyElement for i8 {}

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

    fn view(&self) -> ndarray::ArrayViewD<'_, T> {
        ndarray::ArrayViewD::from_shape(IxDyn(&self.shape), &self.data).expect("shape checked in new")
    }

    /// Encodes as a complete `.npy` file (version 1.0, C order, little-endian).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        self.view().write_npy(&mut out).expect("writing to memory cannot fail");
        out
    }

    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let file = std::io::BufWriter::new(std::fs::File::create(path)?);
        self.view().write_npy(file).map_err(std::io::Error::other)
    }

    /// Decodes a `.npy` file of this element type.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, String> {
        let a = ArrayD::<T>::read_npy(bytes).map_err(|e| e.to_string())?;
        let shape = a.shape().to_vec();
        // Standard (C) layout after reading; `into_raw_vec` is row-major then.
        let a = if a.is_standard_layout() { a } else { a.as_standard_layout().into_owned() };
        Ok(Self { shape, data: a.into_raw_vec_and_offset().0 })
    }

    pub fn read(path: &Path) -> Result<Self, String> {
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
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
        assert_eq!(&bytes[..6], b"\x93NUMPY");
        let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + hlen) % 16, 0, "the header is padded to an aligned data start");
        assert_eq!(Array::<f32>::from_bytes(&bytes).unwrap(), a);
        let b = Array::new(vec![4], vec![1i64, -2, 3, 1 << 40]);
        assert_eq!(Array::<i64>::from_bytes(&b.to_bytes()).unwrap(), b);
        let c = Array::new(vec![1, 2, 2], vec![1i8, 0, -1, 1]);
        assert_eq!(Array::<i8>::from_bytes(&c.to_bytes()).unwrap(), c);
    }

    #[test]
    fn rejects_wrong_type_and_truncation() {
        let bytes = Array::new(vec![2], vec![1.0f32, 2.0]).to_bytes();
        assert!(Array::<i64>::from_bytes(&bytes).is_err());
        assert!(Array::<f32>::from_bytes(&bytes[..bytes.len() - 1]).is_err());
        assert!(Array::<f32>::from_bytes(b"hello").is_err());
    }
}
