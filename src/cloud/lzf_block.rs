//! LZF blocks as PCD's `binary_compressed` stores them. The `lzf` crate refuses input it cannot
//! shrink; PCL files must still be writable then, so we fall back to a valid all-literal block.

/// Longest literal run an LZF control byte can announce.
const MAX_LITERAL: usize = 32;

/// Compresses `data` into a block any LZF decoder reads back; never fails.
pub(crate) fn compress(data: &[u8]) -> Vec<u8> {
    if data.is_empty() {
        return Vec::new();
    }
    lzf::compress(data).unwrap_or_else(|_| literal_block(data))
}

/// Stores `data` uncompressed: runs of up to 32 bytes, each after a control byte `len - 1`.
fn literal_block(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len() + data.len().div_ceil(MAX_LITERAL));
    for run in data.chunks(MAX_LITERAL) {
        out.push((run.len() - 1) as u8);
        out.extend_from_slice(run);
    }
    out
}

/// Most output per input byte: a 3-byte back-reference copies at most 264 bytes.
const MAX_RATIO: usize = 88;

/// Decompresses a block that must expand to exactly `expected` bytes. The decoder allocates
/// `expected` up front, so a size no LZF block of this length can reach is refused first.
pub(crate) fn decompress(block: &[u8], expected: usize) -> Result<Vec<u8>, String> {
    if expected == 0 {
        return if block.is_empty() { Ok(Vec::new()) } else { Err("data for zero bytes".into()) };
    }
    if expected > block.len().saturating_mul(MAX_RATIO) {
        return Err(format!("{} LZF bytes cannot expand to {expected}", block.len()));
    }
    let out = lzf::decompress(block, expected).map_err(|e| format!("LZF: {e}"))?;
    if out.len() != expected {
        return Err(format!("LZF data expands to {} bytes, the header says {expected}", out.len()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngCore, SeedableRng};

    #[test]
    fn round_trips_compressible_incompressible_and_tiny_data() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut noise = vec![0u8; 10_000];
        rng.fill_bytes(&mut noise);
        let zeros = vec![0u8; 10_000];
        for data in [&noise[..], &zeros[..], &[7u8][..], &[1, 2][..], &[][..]] {
            let block = compress(data);
            assert_eq!(decompress(&block, data.len()).unwrap(), data);
        }
        assert!(compress(&zeros).len() < 500);
    }

    #[test]
    fn lying_sizes_and_garbage_are_errors() {
        let data: Vec<u8> = (0..1000u32).map(|i| (i % 7) as u8).collect();
        let block = compress(&data);
        assert!(decompress(&block, 999).is_err());
        assert!(decompress(&block, 1001).is_err());
        assert!(decompress(&block[..block.len() / 2], 1000).is_err());
        assert!(decompress(&[0xff, 0xff, 0xff], 1000).is_err());
        assert!(decompress(&[], 10).is_err());
        assert!(decompress(&[1], 0).is_err());
        // An allocation bomb is refused before the decoder allocates.
        assert!(decompress(&[0xff, 0xff, 0xff], 1 << 40).unwrap_err().contains("cannot expand"));
        // The densest possible block (all zeros) stays within the ratio.
        let zeros = vec![0u8; 1 << 20];
        assert_eq!(decompress(&compress(&zeros), zeros.len()).unwrap(), zeros);
    }
}
