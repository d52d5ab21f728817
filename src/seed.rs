//! The seed tree: every random stream of a run is a ChaCha8 generator whose
//! 32-byte seed is derived from the run's master seed by a chain of labels.
//!
//! Derivation (documented in docs/determinism.md): `root(s) = sha256("agmr-repro/seed/v1" || s as u64 LE)`,
//! `child(k, label) = sha256(k || 0x00 || label)`. A stream for label `l` is
//! `ChaCha8Rng::from_seed(child(k, l))`. Labels are plain strings such as
//! `"env/3/reset"`, so a reviewer can recompute any stream by hand.

use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};

/// A node of the seed tree: 32 bytes from which children and streams derive.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub struct SeedKey(pub [u8; 32]);

impl SeedKey {
    /// The root key of a run with master seed `seed`.
    pub fn root(seed: u64) -> Self {
        let mut h = Sha256::new();
        h.update(b"agmr-repro/seed/v1");
        h.update(seed.to_le_bytes());
        SeedKey(h.finalize().into())
    }

    /// The child key named `label`.
    pub fn child(&self, label: &str) -> Self {
        let mut h = Sha256::new();
        h.update(self.0);
        h.update([0u8]);
        h.update(label.as_bytes());
        SeedKey(h.finalize().into())
    }

    /// The ChaCha8 stream of the child named `label`.
    pub fn stream(&self, label: &str) -> ChaCha8Rng {
        ChaCha8Rng::from_seed(self.child(label).0)
    }

    /// A u64 drawn from the child named `label` (e.g. a per-episode seed).
    pub fn derive_u64(&self, label: &str) -> u64 {
        let k = self.child(label).0;
        u64::from_le_bytes(k[..8].try_into().unwrap())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngCore;

    #[test]
    fn labels_give_distinct_streams() {
        let r = SeedKey::root(7);
        assert_ne!(r.child("a"), r.child("b"));
        assert_ne!(SeedKey::root(7), SeedKey::root(8));
        let mut a = r.stream("x");
        let mut b = r.stream("x");
        assert_eq!(a.next_u64(), b.next_u64());
    }

    #[test]
    fn derivation_is_pinned() {
        // The documented derivation, recomputed independently (Python hashlib):
        // sha256(sha256("agmr-repro/seed/v1" || 0u64 LE) || 0x00 || "env").
        let k = SeedKey::root(0).child("env");
        assert_eq!(&crate::hash::hex(&k.0)[..16], "4031f8c6a7d8c6d9");
    }
}
