//! Binary scalar types as PLY and PCD headers declare them, and decoding them from raw bytes in
//! either byte order. Callers always pass a slice of at least `size()` bytes.

/// A fixed-size number type of a binary record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Scalar {
    /// PLY's type names (classic and sized aliases).
    pub(crate) fn from_ply(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    /// PCD's TYPE letter and SIZE.
    pub(crate) fn from_pcd(ty: char, size: usize) -> Option<Scalar> {
        Some(match (ty, size) {
            ('I', 1) => Scalar::I8,
            ('U', 1) => Scalar::U8,
            ('I', 2) => Scalar::I16,
            ('U', 2) => Scalar::U16,
            ('I', 4) => Scalar::I32,
            ('U', 4) => Scalar::U32,
            ('I', 8) => Scalar::I64,
            ('U', 8) => Scalar::U64,
            ('F', 4) => Scalar::F32,
            ('F', 8) => Scalar::F64,
            _ => return None,
        })
    }

    pub(crate) fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::I64 | Scalar::U64 | Scalar::F64 => 8,
        }
    }

    pub(crate) fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// The value as `f32` (the coordinate type); `b` holds at least `size()` bytes.
    #[inline]
    pub(crate) fn read_f32(self, b: &[u8], big_endian: bool) -> f32 {
        match self {
            Scalar::F32 => {
                let a = [b[0], b[1], b[2], b[3]];
                if big_endian { f32::from_be_bytes(a) } else { f32::from_le_bytes(a) }
            }
            _ => self.read_f64(b, big_endian) as f32,
        }
    }

    /// The value as `f64`, exact for every type but the 64-bit integers.
    #[inline]
    pub(crate) fn read_f64(self, b: &[u8], big_endian: bool) -> f64 {
        match self {
            Scalar::F64 => f64::from_bits(u64_bytes(b, big_endian)),
            Scalar::F32 => self.read_f32(b, big_endian) as f64,
            Scalar::U64 => u64_bytes(b, big_endian) as f64,
            _ => self.read_int(b, big_endian).unwrap_or(0) as f64,
        }
    }

    /// The value of an integer type (`None` for floats and for `u64` values beyond `i64`).
    #[inline]
    pub(crate) fn read_int(self, b: &[u8], be: bool) -> Option<i64> {
        Some(match self {
            Scalar::I8 => b[0] as i8 as i64,
            Scalar::U8 => b[0] as i64,
            Scalar::I16 => u16_bytes(b, be) as i16 as i64,
            Scalar::U16 => u16_bytes(b, be) as i64,
            Scalar::I32 => u32_bytes(b, be) as i32 as i64,
            Scalar::U32 => u32_bytes(b, be) as i64,
            Scalar::I64 => u64_bytes(b, be) as i64,
            Scalar::U64 => i64::try_from(u64_bytes(b, be)).ok()?,
            Scalar::F32 | Scalar::F64 => return None,
        })
    }
}

#[inline]
fn u16_bytes(b: &[u8], be: bool) -> u16 {
    let a = [b[0], b[1]];
    if be { u16::from_be_bytes(a) } else { u16::from_le_bytes(a) }
}

#[inline]
fn u32_bytes(b: &[u8], be: bool) -> u32 {
    let a = [b[0], b[1], b[2], b[3]];
    if be { u32::from_be_bytes(a) } else { u32::from_le_bytes(a) }
}

#[inline]
fn u64_bytes(b: &[u8], be: bool) -> u64 {
    let a = [b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]];
    if be { u64::from_be_bytes(a) } else { u64::from_le_bytes(a) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_every_type_in_both_orders() {
        assert_eq!(Scalar::I8.read_int(&[0xfe], false), Some(-2));
        assert_eq!(Scalar::U8.read_int(&[0xfe], true), Some(254));
        assert_eq!(Scalar::I16.read_int(&(-300i16).to_be_bytes(), true), Some(-300));
        assert_eq!(Scalar::U16.read_int(&60000u16.to_le_bytes(), false), Some(60000));
        assert_eq!(Scalar::I32.read_int(&(-7i32).to_le_bytes(), false), Some(-7));
        assert_eq!(Scalar::U32.read_int(&u32::MAX.to_be_bytes(), true), Some(u32::MAX as i64));
        assert_eq!(Scalar::I64.read_int(&(-9i64).to_le_bytes(), false), Some(-9));
        assert_eq!(Scalar::U64.read_int(&u64::MAX.to_le_bytes(), false), None);
        assert_eq!(Scalar::F32.read_f32(&1.5f32.to_be_bytes(), true), 1.5);
        assert_eq!(Scalar::F64.read_f32(&(-2.25f64).to_le_bytes(), false), -2.25);
        assert_eq!(Scalar::U16.read_f32(&7u16.to_le_bytes(), false), 7.0);
        assert_eq!(Scalar::F32.read_int(&[0; 4], false), None);
    }

    #[test]
    fn names_and_sizes() {
        for (n, s) in [("char", 1), ("uint8", 1), ("short", 2), ("uint16", 2), ("int", 4), ("float32", 4)] {
            assert_eq!(Scalar::from_ply(n).unwrap().size(), s);
        }
        assert_eq!(Scalar::from_ply("double"), Some(Scalar::F64));
        assert_eq!(Scalar::from_ply("float16"), None);
        assert_eq!(Scalar::from_pcd('F', 8), Some(Scalar::F64));
        assert_eq!(Scalar::from_pcd('F', 2), None);
        assert_eq!(Scalar::from_pcd('X', 4), None);
        assert!(Scalar::U64.is_integer() && !Scalar::F32.is_integer());
    }
}
