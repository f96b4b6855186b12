//! The link key: a 32-byte pre-shared secret for a bridge's link (the native protocol's
//! frame MAC, PX4's MAVLink 2 signing), as 64 hex digits (`openssl rand -hex 32`).
//!
//! It comes from the environment ([`ENV`]) or from a file ([`ENV_FILE`], or a
//! `--link-key-file` flag) that must be the user's own and not open to group or others;
//! never from a command line (`/proc/PID/cmdline` is world-readable). Its `Debug` and the
//! errors never show it.

use std::fmt;
use std::io::Read;
use std::path::Path;

/// The environment variable holding the link key, 64 hex digits.
pub const ENV: &str = "QUADRIG_LINK_KEY";
/// The environment variable naming a file that holds the link key (mode 0600).
pub const ENV_FILE: &str = "QUADRIG_LINK_KEY_FILE";
/// Bytes of a link key.
pub const KEY_LEN: usize = 32;

/// A link key. Its `Debug` never shows the value.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct LinkKey([u8; KEY_LEN]);

impl fmt::Debug for LinkKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("LinkKey(..)")
    }
}

/// Why the link key could not be had.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// The value is not 64 hex digits.
    #[error("{what} is not a link key: expected 64 hex digits (32 bytes; `openssl rand -hex 32`)")]
    Format {
        /// Where it came from (the variable or file, never the value).
        what: String,
    },
    /// More than one source is set.
    #[error("the link key is given twice ({0}): give one of them")]
    Both(String),
    /// The key file could not be read.
    #[error("reading the link key file {path}: {source}")]
    File {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The key file is open to others or owned by another user.
    #[error("the link key file {path} is {why}: `chmod 600` it and keep it your own")]
    FileMode {
        /// The file.
        path: String,
        /// What is wrong with it.
        why: String,
    },
    /// Authentication is on but no key is given.
    #[error(
        "{backend}: --link-auth key{default} needs the link key: set {ENV} to 64 hex digits, \
         or name a file of them (mode 0600) with --link-key-file or {ENV_FILE}; or, on \
         loopback only, --link-auth none"
    )]
    Missing {
        /// The backend's name.
        backend: &'static str,
        /// " (the default)" when it was not asked for.
        default: &'static str,
    },
    /// The backend has no authentication.
    #[error("{backend}: --link-auth key is not available ({backend} has no authentication; allowed: none)")]
    Unsupported {
        /// The backend's name.
        backend: &'static str,
    },
    /// A key file is named while authentication is off.
    #[error("--link-key-file is given with --link-auth none: drop one of them")]
    Unused,
    /// Reading /dev/urandom failed.
    #[error("reading /dev/urandom: {0}")]
    Random(std::io::Error),
}

impl LinkKey {
    /// A key of these bytes.
    pub fn from_bytes(b: [u8; KEY_LEN]) -> Self {
        LinkKey(b)
    }

    /// The key's bytes.
    pub fn bytes(&self) -> &[u8; KEY_LEN] {
        &self.0
    }

    /// A fresh random key from /dev/urandom.
    pub fn generate() -> Result<Self, KeyError> {
        let mut b = [0u8; KEY_LEN];
        random_bytes(&mut b)?;
        Ok(LinkKey(b))
    }

    /// The hex form (64 digits), as [`ENV`] and a key file hold it.
    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }

    /// Writes the key's hex form to a new file `path` of mode 0600 (refused if it exists).
    pub fn write_file(&self, path: &Path) -> std::io::Result<()> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(path)?;
        writeln!(f, "{}", self.to_hex())
    }

    /// Parses 64 hex digits (surrounding whitespace ignored); `what` names the source in
    /// the error (the value is never repeated).
    pub fn parse(text: &str, what: &str) -> Result<Self, KeyError> {
        let t = text.trim().as_bytes();
        let bad = || KeyError::Format { what: what.into() };
        if t.len() != 2 * KEY_LEN {
            return Err(bad());
        }
        let nib = |c: u8| (c as char).to_digit(16).map(|d| d as u8);
        let mut b = [0u8; KEY_LEN];
        for (i, d) in b.iter_mut().enumerate() {
            *d = nib(t[2 * i]).ok_or_else(bad)? << 4 | nib(t[2 * i + 1]).ok_or_else(bad)?;
        }
        Ok(LinkKey(b))
    }

    /// Reads a key file, which must be the user's own and not open to group or others.
    pub fn from_file(path: &Path) -> Result<Self, KeyError> {
        use quadrig_runtime::nonce::{read_private, PrivateFileError};
        let shown = path.display().to_string();
        let text = read_private(path).map_err(|e| match e {
            PrivateFileError::Io(source) => KeyError::File {
                path: shown.clone(),
                source,
            },
            PrivateFileError::Mode(why) => KeyError::FileMode {
                path: shown.clone(),
                why,
            },
        })?;
        LinkKey::parse(&text, &format!("the contents of the link key file {shown}"))
    }

    /// The key of the flag `file`, else of this process's environment ([`ENV_FILE`] or
    /// [`ENV`]); `None` if none is set. Two sources set is an error.
    pub fn load(file: Option<&Path>) -> Result<Option<Self>, KeyError> {
        let var = std::env::var_os(ENV);
        let env_file = std::env::var_os(ENV_FILE);
        let set: Vec<&str> = [
            file.map(|_| "--link-key-file"),
            env_file.as_ref().map(|_| ENV_FILE),
            var.as_ref().map(|_| ENV),
        ]
        .into_iter()
        .flatten()
        .collect();
        if set.len() > 1 {
            return Err(KeyError::Both(set.join(", ")));
        }
        if let Some(p) = file {
            return LinkKey::from_file(p).map(Some);
        }
        if let Some(p) = env_file {
            return LinkKey::from_file(Path::new(&p)).map(Some);
        }
        match var {
            Some(v) => LinkKey::parse(&v.to_string_lossy(), ENV).map(Some),
            None => Ok(None),
        }
    }
}

/// Fills `b` from /dev/urandom.
pub fn random_bytes(b: &mut [u8]) -> Result<(), KeyError> {
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(b))
        .map_err(KeyError::Random)
}

/// A random `u64` from /dev/urandom, never 0.
pub fn random_u64() -> Result<u64, KeyError> {
    loop {
        let mut b = [0u8; 8];
        random_bytes(&mut b)?;
        let v = u64::from_le_bytes(b);
        if v != 0 {
            return Ok(v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_takes_64_hex_digits_and_never_shows_them() {
        let k = LinkKey::generate().unwrap();
        assert_eq!(
            LinkKey::parse(&format!(" {}\n", k.to_hex()), "x").unwrap(),
            k
        );
        assert_eq!(format!("{k:?}"), "LinkKey(..)");
        let hex = "ab".repeat(32);
        for bad in ["", "ab", &"ab".repeat(33), &format!("{}zz", &hex[2..])] {
            let e = LinkKey::parse(bad, "SRC").unwrap_err().to_string();
            assert!(e.starts_with("SRC is not a link key"), "{e}");
            assert!(!e.contains("abab"), "{e}");
        }
    }

    #[test]
    fn key_file_must_be_private() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("quadrig-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("key");
        let k = LinkKey::generate().unwrap();
        std::fs::write(&p, k.to_hex()).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o640)).unwrap();
        let e = LinkKey::from_file(&p).unwrap_err().to_string();
        assert!(
            e.contains(&p.display().to_string())
                && e.contains("mode 0640")
                && e.contains("chmod 600"),
            "{e}"
        );
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(LinkKey::from_file(&p).unwrap(), k);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
