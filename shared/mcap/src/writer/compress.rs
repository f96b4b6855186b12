//! How the chunks are compressed: LZ4 frames (`lz4_flex`) or zstd frames
//! (`structured-zstd`), both pure Rust, both read by every MCAP reader.

/// How the chunks are compressed (`--compression`). Both are MCAP's own names, which
/// every MCAP reader decodes (PyPI `mcap` with its `lz4` and `zstandard` dependencies,
/// Foxglove), and both are pure Rust here.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// LZ4 frames (`lz4_flex`): fast enough to keep up with the simulator; the default.
    #[default]
    Lz4,
    /// Zstandard at a level in [`Compression::ZSTD_LEVELS`] (`structured-zstd`). From
    /// level 16 (an optimal parser) the 100 s spiral at 1 kHz is under a third of its CSV,
    /// at about 65 ms of CPU per second of flight.
    Zstd(i32),
}

impl Compression {
    /// The zstd levels accepted, C zstd's positive range.
    pub const ZSTD_LEVELS: std::ops::RangeInclusive<i32> = 1..=22;
    /// The level of a bare `zstd`.
    pub const ZSTD_DEFAULT_LEVEL: i32 = 16;

    /// Parses `lz4`, `zstd` (level [`Compression::ZSTD_DEFAULT_LEVEL`]) or `zstd-N`.
    pub fn parse(s: &str) -> Result<Self, CompressionParseError> {
        let levels = Self::ZSTD_LEVELS;
        match s {
            "lz4" => Ok(Self::Lz4),
            "zstd" => Ok(Self::Zstd(Self::ZSTD_DEFAULT_LEVEL)),
            _ => match s.strip_prefix("zstd-").map(str::parse::<i32>) {
                Some(Ok(n)) if levels.contains(&n) => Ok(Self::Zstd(n)),
                _ => Err(CompressionParseError(s.to_string())),
            },
        }
    }

    /// The chunk record's `compression` field.
    pub(crate) fn mcap_name(self) -> &'static str {
        match self {
            Self::Lz4 => "lz4",
            Self::Zstd(_) => "zstd",
        }
    }

    /// One chunk's records, compressed.
    pub(crate) fn compress(self, raw: &[u8]) -> Result<Vec<u8>, lz4_flex::block::CompressError> {
        match self {
            Self::Lz4 => lz4(raw),
            Self::Zstd(level) => Ok(structured_zstd::encoding::compress_to_vec(
                raw,
                structured_zstd::encoding::CompressionLevel::Level(level),
            )),
        }
    }
}

impl std::fmt::Display for Compression {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Lz4 => f.write_str("lz4"),
            Self::Zstd(n) => write!(f, "zstd-{n}"),
        }
    }
}

/// A `--compression` value that is none of the allowed ones (the value given).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "`{0}` (allowed: lz4, zstd (level {default}) or zstd-N, N in {lo}..={hi})",
    default = Compression::ZSTD_DEFAULT_LEVEL,
    lo = Compression::ZSTD_LEVELS.start(),
    hi = Compression::ZSTD_LEVELS.end()
)]
pub struct CompressionParseError(pub String);

/// The largest LZ4 block of the frames written (the frame header's block maximum).
const LZ4_BLOCK: usize = 4 << 20;

/// The LZ4 frame header of every chunk: independent blocks of at most 4 MiB, no checksums,
/// no content size (the chunk record has it). Taken from `lz4_flex`'s own frame encoder (an
/// empty frame is the header and the 4-byte end mark), so its header checksum is right.
pub(crate) fn lz4_header() -> &'static [u8] {
    static HEADER: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    HEADER.get_or_init(|| {
        use lz4_flex::frame::{BlockMode, BlockSize, FrameEncoder, FrameInfo};
        let info = FrameInfo::new()
            .block_size(BlockSize::Max4MB)
            .block_mode(BlockMode::Independent);
        let mut empty = FrameEncoder::with_frame_info(info, Vec::new())
            .finish()
            .expect("an empty LZ4 frame into a Vec");
        empty.truncate(empty.len() - 4);
        empty
    })
}

/// The chunk compression: one LZ4 frame ("lz4" in MCAP: the LZ4 frame format) of
/// independent blocks, each compressed straight into the output with `lz4_flex`'s block
/// compressor (a block that would not shrink is stored as it is, as the format allows).
fn lz4(raw: &[u8]) -> Result<Vec<u8>, lz4_flex::block::CompressError> {
    let header = lz4_header();
    let blocks = raw.len().div_ceil(LZ4_BLOCK).max(1);
    let bound = header.len()
        + blocks * 4
        + 4
        + lz4_flex::block::get_maximum_output_size(raw.len())
        + blocks * 16;
    let mut out = vec![0u8; bound];
    out[..header.len()].copy_from_slice(header);
    let mut pos = header.len();
    for src in raw.chunks(LZ4_BLOCK) {
        let n = lz4_flex::block::compress_into(src, &mut out[pos + 4..])?;
        if n < src.len() {
            out[pos..pos + 4].copy_from_slice(&(n as u32).to_le_bytes());
            pos += 4 + n;
        } else {
            // Stored: the high bit of the size marks an uncompressed block.
            out[pos..pos + 4].copy_from_slice(&(src.len() as u32 | 0x8000_0000).to_le_bytes());
            out[pos + 4..pos + 4 + src.len()].copy_from_slice(src);
            pos += 4 + src.len();
        }
    }
    out[pos..pos + 4].copy_from_slice(&0u32.to_le_bytes()); // end mark
    out.truncate(pos + 4);
    Ok(out)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use std::io::Read;

    /// The bytes of an LZ4 frame, with `lz4_flex`'s own frame decoder.
    pub(crate) fn unlz4(b: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        lz4_flex::frame::FrameDecoder::new(b)
            .read_to_end(&mut out)
            .unwrap();
        out
    }

    #[test]
    fn lz4_frames_decode_with_the_frame_decoder() {
        // Empty, short, incompressible, and several blocks (one of them stored).
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let mut noise = |n: usize| -> Vec<u8> {
            (0..n)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    x as u8
                })
                .collect()
        };
        let mut big: Vec<u8> = (0..LZ4_BLOCK + 12345).map(|i| (i % 251) as u8).collect();
        big.extend(noise(LZ4_BLOCK));
        for data in [Vec::new(), b"abcabcabcabcabcabc".to_vec(), noise(1000), big] {
            let c = lz4(&data).unwrap();
            assert_eq!(&c[..lz4_header().len()], lz4_header());
            assert_eq!(unlz4(&c), data);
        }
    }

    #[test]
    fn compressions_parse_from_their_names_and_print_back() {
        assert_eq!(Compression::parse("lz4"), Ok(Compression::Lz4));
        assert_eq!(Compression::parse("zstd"), Ok(Compression::Zstd(16)));
        assert_eq!(Compression::parse("zstd-1"), Ok(Compression::Zstd(1)));
        assert_eq!(Compression::parse("zstd-22"), Ok(Compression::Zstd(22)));
        for c in [Compression::Lz4, Compression::Zstd(3)] {
            assert_eq!(Compression::parse(&c.to_string()), Ok(c));
        }
        for bad in ["", "LZ4", "zstd-0", "zstd-23", "zstd-", "zstd-x", "gzip"] {
            let e = Compression::parse(bad).unwrap_err();
            assert_eq!(
                e.to_string(),
                format!("`{bad}` (allowed: lz4, zstd (level 16) or zstd-N, N in 1..=22)")
            );
        }
    }
}
