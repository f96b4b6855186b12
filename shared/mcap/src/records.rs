//! MCAP's record framing (<https://mcap.dev/spec>): the magic, the opcodes, the
//! little-endian primitives records are written with, and the records of a byte range
//! read back.

use std::collections::BTreeMap;

/// The recording's file name inside a run directory.
pub const FILE: &str = "flight.mcap";

/// MCAP opcodes (<https://mcap.dev/spec>).
pub(crate) mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const SUMMARY_OFFSET: u8 = 0x0E;
    pub const DATA_END: u8 = 0x0F;
}

/// The magic at the start and at the end of every MCAP file.
pub(crate) const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Little-endian MCAP primitives appended to a byte buffer.
pub(crate) trait Put {
    fn u16(&mut self, x: u16);
    fn u32(&mut self, x: u32);
    fn u64(&mut self, x: u64);
    fn string(&mut self, s: &str);
    /// Opens a record: the opcode and a length to be patched by [`Put::close`].
    fn open(&mut self, op: u8) -> usize;
    /// Patches the length of the record opened at `at`.
    fn close(&mut self, at: usize);
}

impl Put for Vec<u8> {
    fn u16(&mut self, x: u16) {
        self.extend_from_slice(&x.to_le_bytes());
    }
    fn u32(&mut self, x: u32) {
        self.extend_from_slice(&x.to_le_bytes());
    }
    fn u64(&mut self, x: u64) {
        self.extend_from_slice(&x.to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32);
        self.extend_from_slice(s.as_bytes());
    }
    fn open(&mut self, op: u8) -> usize {
        let at = self.len();
        self.push(op);
        self.u64(0);
        at
    }
    fn close(&mut self, at: usize) {
        let len = (self.len() - at - 9) as u64;
        self[at + 1..at + 9].copy_from_slice(&len.to_le_bytes());
    }
}

/// Appends a `Map<string, string>`: its byte length, then each key and value.
pub(crate) fn string_map(b: &mut Vec<u8>, m: &BTreeMap<String, String>) {
    let at = b.len();
    b.u32(0);
    for (k, v) in m {
        b.string(k);
        b.string(v);
    }
    let n = (b.len() - at - 4) as u32;
    b[at..at + 4].copy_from_slice(&n.to_le_bytes());
}

/// A record that does not fit in the bytes it is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Framing {
    /// Fewer bytes are left than an opcode and a length.
    Truncated,
    /// The record's length runs past the end (its opcode).
    PastEnd(u8),
}

/// The records of an MCAP byte range: (opcode, body).
pub(crate) fn records(mut b: &[u8]) -> impl Iterator<Item = Result<(u8, &[u8]), Framing>> {
    std::iter::from_fn(move || {
        if b.is_empty() {
            return None;
        }
        if b.len() < 9 {
            b = &[];
            return Some(Err(Framing::Truncated));
        }
        let opcode = b[0];
        let len = u64::from_le_bytes(b[1..9].try_into().expect("8 bytes")) as usize;
        if b.len() - 9 < len {
            b = &[];
            return Some(Err(Framing::PastEnd(opcode)));
        }
        let body = &b[9..9 + len];
        b = &b[9 + len..];
        Some(Ok((opcode, body)))
    })
}
