//! Digests of what crossed a link: FNV-1a 64 over each message's bytes, and over a stream
//! of them, to compare a sender's messages with a receiver's.

use crate::topic::Topic;

/// FNV-1a 64 over one message's bytes: what identifies a sample on both sides of a link.
#[inline]
pub fn fnv<M: Topic>(m: &M) -> u64 {
    fnv_fold(FNV_OFFSET, m.bytes())
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

#[inline]
fn fnv_fold(mut state: u64, bytes: &[u8]) -> u64 {
    for b in bytes {
        state ^= u64::from(*b);
        state = state.wrapping_mul(0x0000_0100_0000_01b3);
    }
    state
}

/// FNV-1a 64 over a stream of messages' own hashes ([`fnv`]), in order: the digest of what
/// a sender sent or a receiver got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Digest {
    state: u64,
    count: u64,
}

impl Default for Digest {
    fn default() -> Self {
        Digest {
            state: FNV_OFFSET,
            count: 0,
        }
    }
}

impl Digest {
    /// Folds one message in.
    #[inline]
    pub fn add<M: Topic>(&mut self, m: &M) {
        self.add_hash(fnv(m));
    }

    /// Folds in one message by its [`fnv`] hash (for a caller that keeps the hash too).
    #[inline]
    pub fn add_hash(&mut self, h: u64) {
        self.state = fnv_fold(self.state, &h.to_le_bytes());
        self.count += 1;
    }

    /// The digest value.
    pub fn value(&self) -> u64 {
        self.state
    }

    /// Messages folded in.
    pub fn count(&self) -> u64 {
        self.count
    }
}
