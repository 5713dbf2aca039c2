//! Binary container of a [`PreparedModel`]:
//!
//! ```text
//! offset  size  field
//! 0       16    magic "FOCUSREG-MODEL\0\0"
//! 16      4     container version (u32 LE)
//! 20      4     feature version (u32 LE), see FEATURE_VERSION
//! 24      8     payload length (u64 LE)
//! 32      4     CRC-32 (IEEE) of the payload (u32 LE)
//! 36      n     payload: postcard encoding of PreparedModel
//! ```
//!
//! The versions are read before the payload, so a file from an older build is rejected with
//! the versions named instead of being misread; the checksum catches truncation and bit rot.

use super::{FEATURE_VERSION, PreparedModel};

const MAGIC: &[u8; 16] = b"FOCUSREG-MODEL\0\0";
const CONTAINER_VERSION: u32 = 1;
const HEADER: usize = 36;

/// Why stored bytes are not a usable model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelFileError {
    #[error("not a focusreg model file (bad magic)")]
    BadMagic,
    #[error("model container version {found} is not supported (this build reads {supported})")]
    ContainerVersion { found: u32, supported: u32 },
    #[error(
        "model features are version {found}, this build needs {expected}: re-upload or re-prepare the model"
    )]
    FeatureVersion { found: u32, expected: u32 },
    #[error("model file truncated: {got} bytes, header says {expected}")]
    Truncated { expected: u64, got: u64 },
    #[error(
        "model file checksum mismatch (stored {stored:08x}, computed {computed:08x}): the file is corrupt"
    )]
    Checksum { stored: u32, computed: u32 },
    #[error("model payload does not decode: {0}")]
    Decode(String),
}

/// Serialises a model with header and checksum.
pub fn encode(model: &PreparedModel) -> Vec<u8> {
    let payload = postcard::to_stdvec(model).expect("in-memory serialisation of plain data cannot fail");
    let mut out = Vec::with_capacity(HEADER + payload.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&CONTAINER_VERSION.to_le_bytes());
    out.extend_from_slice(&model.feature_version.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    out.extend_from_slice(&payload);
    out
}

/// Parses and verifies a stored model.
pub fn decode(bytes: &[u8]) -> Result<PreparedModel, ModelFileError> {
    if bytes.len() < HEADER {
        if bytes.len() < 16 || &bytes[..16] != MAGIC {
            return Err(ModelFileError::BadMagic);
        }
        return Err(ModelFileError::Truncated { expected: HEADER as u64, got: bytes.len() as u64 });
    }
    if &bytes[..16] != MAGIC {
        return Err(ModelFileError::BadMagic);
    }
    let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().expect("4 bytes"));
    let container = u32_at(16);
    if container != CONTAINER_VERSION {
        return Err(ModelFileError::ContainerVersion { found: container, supported: CONTAINER_VERSION });
    }
    let features = u32_at(20);
    if features != FEATURE_VERSION {
        return Err(ModelFileError::FeatureVersion { found: features, expected: FEATURE_VERSION });
    }
    let len = u64::from_le_bytes(bytes[24..32].try_into().expect("8 bytes"));
    let got = (bytes.len() - HEADER) as u64;
    if got != len {
        return Err(ModelFileError::Truncated { expected: len, got });
    }
    let payload = &bytes[HEADER..];
    let (stored, computed) = (u32_at(32), crc32fast::hash(payload));
    if stored != computed {
        return Err(ModelFileError::Checksum { stored, computed });
    }
    let model: PreparedModel =
        postcard::from_bytes(payload).map_err(|e| ModelFileError::Decode(e.to_string()))?;
    if model.feature_version != features {
        return Err(ModelFileError::Decode("feature version in payload disagrees with the header".into()));
    }
    Ok(model)
}

#[cfg(test)]
mod tests {
    use nalgebra::Point3;

    use super::*;
    use crate::cloud::Mesh;
    use crate::model::PrepareParams;

    fn tetra() -> PreparedModel {
        let s = 0.05f32;
        let mesh = Mesh {
            vertices: vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(s, 0.0, 0.0),
                Point3::new(0.0, s, 0.0),
                Point3::new(0.0, 0.0, s),
            ],
            normals: None,
            faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        };
        PreparedModel::prepare(&mesh, &PrepareParams::default()).unwrap()
    }

    #[test]
    fn round_trip() {
        let m = tetra();
        assert_eq!(decode(&encode(&m)).unwrap(), m);
    }

    #[test]
    fn corruption_is_detected() {
        let bytes = encode(&tetra());
        assert_eq!(decode(&bytes[..10]), Err(ModelFileError::BadMagic));
        assert!(matches!(decode(&bytes[..bytes.len() - 1]), Err(ModelFileError::Truncated { .. })));
        let mut flipped = bytes.clone();
        let last = flipped.len() - 5;
        flipped[last] ^= 0x40;
        assert!(matches!(decode(&flipped), Err(ModelFileError::Checksum { .. })));
        let mut old = bytes.clone();
        old[20..24].copy_from_slice(&0u32.to_le_bytes());
        assert_eq!(decode(&old), Err(ModelFileError::FeatureVersion { found: 0, expected: FEATURE_VERSION }));
        let mut future = bytes;
        future[16..20].copy_from_slice(&9u32.to_le_bytes());
        assert!(matches!(decode(&future), Err(ModelFileError::ContainerVersion { found: 9, .. })));
    }
}
