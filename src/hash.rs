//! Canonical hashing. Every trajectory and artifact is hashed with SHA-256;
//! f32 data by its little-endian bits, with -0.0 mapped to +0.0 and every NaN
//! to the one quiet NaN 0x7fc00000, so that equal values always hash equal.

use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// Lower-case hex of bytes.
pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The canonical bits of an f32.
#[inline]
pub(crate) fn canonical_bits(x: f32) -> u32 {
    if x.is_nan() {
        0x7fc0_0000
    } else if x == 0.0 {
        0
    } else {
        x.to_bits()
    }
}

/// A streaming SHA-256 over canonicalised values.
#[derive(Clone, Default)]
pub struct Hasher(Sha256);

impl Hasher {
    /// An empty hash.
    pub fn new() -> Self {
        Self(Sha256::new())
    }
    /// Adds each value's canonical bits (`canonical_bits`), little-endian, with no length prefix.
    pub fn f32s(&mut self, xs: &[f32]) -> &mut Self {
        for &x in xs {
            self.0.update(canonical_bits(x).to_le_bytes());
        }
        self
    }
    /// Adds one value, as [`Hasher::f32s`] does.
    pub fn f32(&mut self, x: f32) -> &mut Self {
        self.f32s(&[x])
    }
    /// Adds `x`, little-endian.
    pub(crate) fn u64(&mut self, x: u64) -> &mut Self {
        self.0.update(x.to_le_bytes());
        self
    }
    /// Adds `b` as one byte, 0 or 1.
    pub fn bool(&mut self, b: bool) -> &mut Self {
        self.0.update([b as u8]);
        self
    }
    /// Adds `b` after its length as a little-endian u64, so that concatenations hash apart.
    pub fn bytes(&mut self, b: &[u8]) -> &mut Self {
        self.0.update((b.len() as u64).to_le_bytes());
        self.0.update(b);
        self
    }
    /// The SHA-256 of everything added, lower-case hex.
    pub fn finish(self) -> String {
        hex(&self.0.finalize())
    }
}

/// The first 16 characters of a digest, to show it: a recorded one read
/// back from an edited file may be shorter, or no ASCII at all.
pub(crate) fn short(hex: &str) -> &str {
    hex.char_indices().nth(16).map_or(hex, |(i, _)| &hex[..i])
}

/// SHA-256 of raw bytes, hex.
pub fn sha256_bytes(b: &[u8]) -> String {
    hex(&Sha256::digest(b))
}

/// A file that could not be read to be hashed.
#[derive(Debug, thiserror::Error)]
#[error("cannot read {}", path.display())]
pub struct HashError {
    /// The file.
    pub(crate) path: PathBuf,
    /// The I/O error.
    #[source]
    pub(crate) source: std::io::Error,
}

/// SHA-256 of a file's bytes, hex; the error names the file. Only a
/// regular file (a FIFO or a device never ends), streamed, so that memory
/// does not grow with the file, and at most `fsio::MAX_TENSORS_BYTES`.
pub fn sha256_file(path: &Path) -> Result<String, HashError> {
    let bound = crate::fsio::MAX_TENSORS_BYTES;
    let err = |source| HashError { path: path.to_path_buf(), source };
    let mut r = crate::fsio::open(path, bound, "file").map_err(|e| err(e.into_io()))?;
    let mut h = Sha256::new();
    let n = std::io::copy(&mut r, &mut h).map_err(err)?;
    if n > bound {
        return Err(err(std::io::Error::other(format!("more than the {bound} bytes a file may have"))));
    }
    Ok(hex(&h.finalize()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_and_nan_are_canonical() {
        let mut a = Hasher::new();
        a.f32s(&[0.0, f32::NAN]);
        let mut b = Hasher::new();
        b.f32s(&[-0.0, f32::from_bits(0xffff_ffff)]);
        assert_eq!(a.finish(), b.finish());
    }

    #[test]
    fn values_matter() {
        let mut a = Hasher::new();
        a.f32(1.0);
        let mut b = Hasher::new();
        b.f32(1.0000001);
        assert_ne!(a.finish(), b.finish());
    }

    #[test]
    fn sha256_known_vector() {
        assert_eq!(sha256_bytes(b"abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
    }
}
