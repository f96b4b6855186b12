//! The per-run nonce: a random 64-bit value the launcher generates for each run and hands
//! to the processes it starts through the environment ([`ENV`], hex), never on a command
//! line (`/proc/PID/cmdline` is world-readable; `/proc/PID/environ` only to the same user
//! and root) and never over a shared service.
//!
//! START, STOP and ABORT carry it ([`crate::handshake::Command::nonce`]); a process ignores
//! a command whose nonce is not its own. Statuses carry [`RunNonce::status_tag`], a keyed
//! hash of it (SipHash-2-4 keyed with the nonce), so a reader of `status` does not learn
//! the nonce, and the launcher ignores statuses of processes that are not its own.
//!
//! Hand-started processes (`rig run --external`) read it from [`ENV`] or from the file named
//! by [`ENV_FILE`] (mode 0600, owned by the user). No nonce on either side is the nonce
//! "none" (0 on the wire): such a run trusts every same-user process on its prefix, and a
//! side with a nonce never talks to a side without one.
//!
//! It stops accidents (a second rig on the same prefix, a stale shell), not a hostile
//! process of the same user: see docs/design.md, threat model.

use std::fmt;
use std::io::Read;
use std::os::unix::fs::MetadataExt;
use std::path::Path;

/// The environment variable holding the nonce, hex.
pub const ENV: &str = "QUADRIG_RUN_NONCE";
/// The environment variable naming a file that holds the nonce, hex (mode 0600).
pub const ENV_FILE: &str = "QUADRIG_RUN_NONCE_FILE";

/// A run's nonce, or none. Its `Debug` never shows the value.
#[derive(Clone, Copy, PartialEq, Eq, Default)]
pub struct RunNonce(u64);

impl fmt::Debug for RunNonce {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_set() {
            f.write_str("RunNonce(set)")
        } else {
            f.write_str("RunNonce(none)")
        }
    }
}

/// Why the nonce could not be had.
#[derive(Debug, thiserror::Error)]
pub enum NonceError {
    /// Reading /dev/urandom failed.
    #[error("reading /dev/urandom for the run nonce: {0}")]
    Random(std::io::Error),
    /// The value is not 1 to 16 hex digits, or is 0.
    #[error("{what} is not a run nonce: expected 1 to 16 hex digits, not 0 (0 is no nonce: unset it instead)")]
    Format {
        /// Where it came from (the variable or file, never the value).
        what: String,
    },
    /// Both variables are set.
    #[error("both {ENV} and {ENV_FILE} are set: set one of them")]
    Both,
    /// The nonce file could not be read.
    #[error("reading {ENV_FILE} {path}: {source}")]
    File {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The nonce file is open to others or owned by another user.
    #[error("{ENV_FILE} {path} is {why}: `chmod 600` it and keep it your own")]
    FileMode {
        /// The file.
        path: String,
        /// What is wrong with it.
        why: String,
    },
}

impl RunNonce {
    /// No nonce: trusts every same-user process on the prefix.
    pub const NONE: RunNonce = RunNonce(0);

    /// A fresh random nonce from /dev/urandom (never 0).
    pub fn generate() -> Result<Self, NonceError> {
        let mut f = std::fs::File::open("/dev/urandom").map_err(NonceError::Random)?;
        loop {
            let mut b = [0u8; 8];
            f.read_exact(&mut b).map_err(NonceError::Random)?;
            let v = u64::from_ne_bytes(b);
            if v != 0 {
                return Ok(RunNonce(v));
            }
        }
    }

    /// The nonce as it travels in a [`crate::handshake::Command`] (0 = none).
    pub fn from_wire(v: u64) -> Self {
        RunNonce(v)
    }

    /// The value for a [`crate::handshake::Command`] (0 = none).
    pub fn wire(self) -> u64 {
        self.0
    }

    /// Whether a nonce is set.
    pub fn is_set(self) -> bool {
        self.0 != 0
    }

    /// The hex form for [`ENV`] (16 digits).
    pub fn to_hex(self) -> String {
        format!("{:016x}", self.0)
    }

    /// Parses 1 to 16 hex digits (surrounding whitespace ignored); `what` names the source
    /// in the error (the value is never repeated).
    pub fn parse(text: &str, what: &str) -> Result<Self, NonceError> {
        let t = text.trim();
        let t = t
            .strip_prefix("0x")
            .or_else(|| t.strip_prefix("0X"))
            .unwrap_or(t);
        let bad = || NonceError::Format { what: what.into() };
        if t.is_empty() || t.len() > 16 || !t.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(bad());
        }
        match u64::from_str_radix(t, 16) {
            Ok(0) | Err(_) => Err(bad()),
            Ok(v) => Ok(RunNonce(v)),
        }
    }

    /// The nonce of this process's environment: [`ENV`], or the file [`ENV_FILE`] names
    /// (which must be the user's own and not open to group or others); none if neither is
    /// set.
    pub fn from_env() -> Result<Self, NonceError> {
        let var = std::env::var_os(ENV);
        let file = std::env::var_os(ENV_FILE);
        match (var, file) {
            (Some(_), Some(_)) => Err(NonceError::Both),
            (Some(v), None) => RunNonce::parse(&v.to_string_lossy(), ENV),
            (None, Some(p)) => RunNonce::from_file(Path::new(&p)),
            (None, None) => Ok(RunNonce::NONE),
        }
    }

    /// Reads a nonce file (see [`RunNonce::from_env`]).
    pub fn from_file(path: &Path) -> Result<Self, NonceError> {
        let shown = path.display().to_string();
        let text = read_private(path).map_err(|e| match e {
            PrivateFileError::Io(source) => NonceError::File {
                path: shown.clone(),
                source,
            },
            PrivateFileError::Mode(why) => NonceError::FileMode {
                path: shown.clone(),
                why,
            },
        })?;
        RunNonce::parse(&text, &format!("the contents of {ENV_FILE} {shown}"))
    }

    /// What a process echoes in [`crate::handshake::Status::run_tag`]: SipHash-2-4 keyed
    /// with the nonce over a fixed message, so the status shows that the sender has the
    /// nonce without showing the nonce. 0 when no nonce is set (and never 0 otherwise).
    pub fn status_tag(self) -> u64 {
        if !self.is_set() {
            return 0;
        }
        siphash24(self.0, !self.0, b"quadrig status tag v1").max(1)
    }
}

/// SipHash-2-4 of `msg` with the key `(k0, k1)`.
fn siphash24(k0: u64, k1: u64, msg: &[u8]) -> u64 {
    let mut v = [
        k0 ^ 0x736f_6d65_7073_6575,
        k1 ^ 0x646f_7261_6e64_6f6d,
        k0 ^ 0x6c79_6765_6e65_7261,
        k1 ^ 0x7465_6462_7974_6573,
    ];
    fn round(v: &mut [u64; 4]) {
        v[0] = v[0].wrapping_add(v[1]);
        v[1] = v[1].rotate_left(13) ^ v[0];
        v[0] = v[0].rotate_left(32);
        v[2] = v[2].wrapping_add(v[3]);
        v[3] = v[3].rotate_left(16) ^ v[2];
        v[0] = v[0].wrapping_add(v[3]);
        v[3] = v[3].rotate_left(21) ^ v[0];
        v[2] = v[2].wrapping_add(v[1]);
        v[1] = v[1].rotate_left(17) ^ v[2];
        v[2] = v[2].rotate_left(32);
    }
    fn compress(v: &mut [u64; 4], m: u64) {
        v[3] ^= m;
        round(v);
        round(v);
        v[0] ^= m;
    }
    let mut chunks = msg.chunks_exact(8);
    for c in &mut chunks {
        let mut b = [0u8; 8];
        b.copy_from_slice(c);
        compress(&mut v, u64::from_le_bytes(b));
    }
    let rest = chunks.remainder();
    let mut last = [0u8; 8];
    last[..rest.len()].copy_from_slice(rest);
    last[7] = msg.len() as u8;
    compress(&mut v, u64::from_le_bytes(last));
    v[2] ^= 0xff;
    for _ in 0..4 {
        round(&mut v);
    }
    v[0] ^ v[1] ^ v[2] ^ v[3]
}

/// Reading a secret's file failed ([`read_private`]).
#[derive(Debug, thiserror::Error)]
pub enum PrivateFileError {
    /// It could not be opened or read.
    #[error("{0}")]
    Io(#[source] std::io::Error),
    /// It is not the user's own, or group or others may read it.
    #[error("{0}")]
    Mode(String),
}

/// The text (at most 256 bytes) of a file holding a secret: the run's nonce, a link key.
/// The file must be the user's own and closed to group and others (mode 0600 or
/// stricter).
pub fn read_private(path: &Path) -> Result<String, PrivateFileError> {
    let mut f = std::fs::File::open(path).map_err(PrivateFileError::Io)?;
    let meta = f.metadata().map_err(PrivateFileError::Io)?;
    // SAFETY: geteuid has no preconditions and cannot fail.
    let me = unsafe { libc::geteuid() };
    if meta.uid() != me {
        return Err(PrivateFileError::Mode(format!(
            "owned by uid {}, not by you (uid {me})",
            meta.uid()
        )));
    }
    if meta.mode() & 0o077 != 0 {
        return Err(PrivateFileError::Mode(format!(
            "mode {:04o}, open to group or others",
            meta.mode() & 0o7777
        )));
    }
    let mut text = String::new();
    f.by_ref()
        .take(256)
        .read_to_string(&mut text)
        .map_err(PrivateFileError::Io)?;
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reference vectors of the SipHash paper (key 00..0f, message 00..len-1).
    #[test]
    fn siphash_matches_the_reference_vectors() {
        let k0 = u64::from_le_bytes([0, 1, 2, 3, 4, 5, 6, 7]);
        let k1 = u64::from_le_bytes([8, 9, 10, 11, 12, 13, 14, 15]);
        let msg: Vec<u8> = (0u8..64).collect();
        assert_eq!(siphash24(k0, k1, &msg[..0]), 0x726f_db47_dd0e_0e31);
        assert_eq!(siphash24(k0, k1, &msg[..1]), 0x74f8_39c5_93dc_67fd);
        assert_eq!(siphash24(k0, k1, &msg[..8]), 0x93f5_f579_9a93_2462);
        assert_eq!(siphash24(k0, k1, &msg[..15]), 0xa129_ca61_49be_45e5);
        assert_eq!(siphash24(k0, k1, &msg[..63]), 0x958a_324c_eb06_4572);
    }

    #[test]
    fn parse_takes_hex_and_refuses_zero_and_junk() {
        assert_eq!(RunNonce::parse(" 00ff\n", "x").unwrap().wire(), 0xff);
        assert_eq!(RunNonce::parse("0xABC", "x").unwrap().wire(), 0xabc);
        let n = RunNonce::generate().unwrap();
        assert_eq!(RunNonce::parse(&n.to_hex(), "x").unwrap(), n);
        for bad in ["", "0", "0000", "xyz", "12345678901234567", "-1", "1 2"] {
            let e = RunNonce::parse(bad, "SRC").unwrap_err().to_string();
            assert!(e.starts_with("SRC is not a run nonce"), "{bad}: {e}");
        }
    }

    #[test]
    fn debug_and_errors_never_show_the_value() {
        let n = RunNonce::parse("1234abcd", "x").unwrap();
        assert_eq!(format!("{n:?}"), "RunNonce(set)");
        let e = RunNonce::parse("1234abcdz", ENV).unwrap_err().to_string();
        assert!(!e.contains("1234abcd"), "{e}");
    }

    #[test]
    fn status_tag_depends_on_the_nonce_and_is_not_it() {
        assert_eq!(RunNonce::NONE.status_tag(), 0);
        let a = RunNonce::from_wire(0xa);
        let b = RunNonce::from_wire(0xb);
        assert_ne!(a.status_tag(), 0);
        assert_ne!(a.status_tag(), a.wire());
        assert_ne!(a.status_tag(), b.status_tag());
        assert_eq!(a.status_tag(), RunNonce::from_wire(0xa).status_tag());
    }

    #[test]
    fn nonce_file_must_be_private() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("quadrig-nonce-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("nonce");
        std::fs::write(&p, "beef\n").unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = RunNonce::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("mode 0644") && e.contains("chmod 600"), "{e}");
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(RunNonce::from_file(&p).unwrap().wire(), 0xbeef);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
