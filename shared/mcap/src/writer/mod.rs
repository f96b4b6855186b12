//! The MCAP writer: records ([`crate::records`]) in chunks of [`CYCLES_PER_CHUNK`] cycles,
//! each compressed ([`Compression`]); during a simulator flight a thread writes them as
//! they come ([`Streamer`]), after a `rig run` [`write`] writes them all. The summary has
//! no message or chunk indexes (why: `file::FileWriter::finish`).

mod channels;
mod chunk;
mod compress;
mod error;
mod file;
mod resume;
mod stream;
pub(crate) mod tail;

pub use chunk::CYCLES_PER_CHUNK;
pub use compress::{Compression, CompressionParseError};
pub use error::WriteError;
pub use resume::{finish_cut_short, CutShort, RecoverError};
pub use stream::Streamer;

#[cfg(test)]
pub(crate) use compress::lz4_header;

use crate::logs::ProcLogs;
use quadrig::config::RunConfig;
use quadrig::telemetry::TelemetryRow;
use std::path::Path;

/// Writes `dir/flight.mcap` for one flight of `cfg`: its telemetry `rows` and, for a
/// `rig run`, the processes' own logs (`procs`: the `/timing/*` channels, each process's
/// flag events, the host verdict), with chunks compressed as `compression` says.
pub fn write(
    dir: &Path,
    cfg: &RunConfig,
    rows: &[TelemetryRow],
    procs: Option<&ProcLogs>,
    compression: Compression,
) -> Result<(), WriteError> {
    let chunks = chunk::all_chunks(cfg, rows, procs, compression)?;
    let mut file = file::RunFile::create(dir, cfg, procs.is_some())?;
    for c in &chunks {
        file.chunk(c)?;
    }
    file.finish()
}

/// The bytes of the recording [`write`] makes, written into memory.
#[cfg(test)]
pub(crate) fn to_bytes(
    cfg: &RunConfig,
    rows: &[TelemetryRow],
    procs: Option<&ProcLogs>,
    compression: Compression,
) -> Vec<u8> {
    let chunks = chunk::all_chunks(cfg, rows, procs, compression).unwrap();
    let mut file = file::FileWriter::new(Vec::new(), cfg, procs.is_some()).unwrap();
    for c in &chunks {
        file.chunk(c).unwrap();
    }
    file.finish().unwrap()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::records::{op, records, FILE};
    use std::io::Read;

    #[test]
    fn streamed_whole_and_in_memory_writes_give_the_same_file() {
        // Two full blocks and a tail; exactly two blocks (the last row's pose in the last
        // chunk).
        let codecs = [
            Compression::Lz4,
            Compression::Zstd(Compression::ZSTD_DEFAULT_LEVEL),
        ];
        for (duration, codec) in [9.0, 8.192]
            .into_iter()
            .flat_map(|d| codecs.map(|c| (d, c)))
        {
            let cfg = crate::logs::fixture::config(duration);
            let base = std::env::temp_dir().join(format!(
                "quadrig-mcap-writer-test-{}-{duration}-{codec}",
                std::process::id()
            ));
            let (a, b) = (base.join("a"), base.join("b"));
            std::fs::create_dir_all(&a).unwrap();
            std::fs::create_dir_all(&b).unwrap();
            let mut rec = Streamer::start(&a, &cfg, codec).unwrap();
            let flight =
                quadrig::sim::simulate_blocks(&cfg, CYCLES_PER_CHUNK, &mut |b| rec.push(b));
            assert!(rec.rows >= 2 * CYCLES_PER_CHUNK);
            rec.finish(&flight.rows).unwrap();
            write(&b, &cfg, &flight.rows, None, codec).unwrap();
            let fa = std::fs::read(a.join(FILE)).unwrap();
            assert!(
                fa == std::fs::read(b.join(FILE)).unwrap(),
                "{duration} s, {codec}"
            );
            assert!(!a.join("flight.mcap.tmp").exists());
            assert!(
                fa == to_bytes(&cfg, &flight.rows, None, codec),
                "{duration} s, {codec}, in memory"
            );
            check_layout(&fa, flight.rows.len(), codec);
            std::fs::remove_dir_all(&base).unwrap();
        }
    }

    #[test]
    fn a_recording_cut_short_is_made_whole_from_its_whole_chunks() {
        let cfg = crate::logs::fixture::config(9.0);
        let base = std::env::temp_dir().join(format!("quadrig-mcap-cut-{}", std::process::id()));
        let (a, b) = (base.join("a"), base.join("b"));
        std::fs::create_dir_all(&a).unwrap();
        std::fs::create_dir_all(&b).unwrap();
        let flight = quadrig::sim::simulate(&cfg);
        write(&a, &cfg, &flight.rows, None, Compression::Lz4).unwrap();
        let whole = std::fs::read(a.join(FILE)).unwrap();
        // Where the second chunk ends: the file as a kill after it was flushed left it,
        // with half of the third chunk's record after it.
        let mut at = 8;
        let mut ends = Vec::new();
        for r in records(&whole[8..whole.len() - 8]) {
            let (o, body) = r.unwrap();
            at += 9 + body.len();
            if o == op::CHUNK {
                ends.push(at);
            }
        }
        let cut = &whole[..ends[1] + (ends[2] - ends[1]) / 2];
        let tmp = b.join(FILE).with_extension("mcap.tmp");
        std::fs::write(&tmp, cut).unwrap();
        let got = finish_cut_short(&b, &cfg).unwrap();
        assert_eq!((got.rows, got.chunks), (2 * CYCLES_PER_CHUNK, 2));
        assert_eq!(got.kept_bytes, ends[1] as u64);
        assert_eq!(got.cut_bytes, ((ends[2] - ends[1]) / 2) as u64);
        assert!(!tmp.exists());
        let rows = crate::read_rows(&b).unwrap();
        assert_eq!(rows.len(), 2 * CYCLES_PER_CHUNK);
        for (x, y) in rows.iter().zip(&flight.rows) {
            assert!(x.compared_bits().eq(y.compared_bits()), "tick {}", x.tick);
        }
        let file = std::fs::read(b.join(FILE)).unwrap();
        check_layout(&file, rows.len(), Compression::Lz4);
        // Nothing to recover twice; another flight's file is refused.
        assert!(matches!(
            finish_cut_short(&b, &cfg),
            Err(RecoverError::NoPartial { .. })
        ));
        std::fs::write(&tmp, cut).unwrap();
        let other = crate::logs::fixture::config(5.0);
        assert!(matches!(
            finish_cut_short(&b, &other),
            Err(RecoverError::NotThisFlight { .. })
        ));
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn a_run_directory_that_is_not_there_is_an_error_naming_the_file() {
        let cfg = crate::logs::fixture::config(0.01);
        let dir = std::env::temp_dir().join(format!("quadrig-mcap-nowhere-{}", std::process::id()));
        let rows = quadrig::sim::simulate(&cfg).rows;
        let e = write(&dir, &cfg, &rows, None, Compression::Lz4).unwrap_err();
        assert!(matches!(e, WriteError::Create { .. }), "{e:?}");
        assert_eq!(
            e.to_string(),
            format!("creating {}", dir.join("flight.mcap.tmp").display())
        );
        let e = Streamer::start(&dir, &cfg, Compression::Lz4).err().unwrap();
        assert!(matches!(e, WriteError::Create { .. }), "{e:?}");
    }

    /// The top-level records: no message or chunk index; the statistics count the messages
    /// in the chunks (four per cycle, a pose pair every 20 cycles and the last, the path).
    fn check_layout(file: &[u8], cycles: usize, codec: Compression) {
        use mcap::records::Record;
        let mut ops = Vec::new();
        let (mut in_chunks, mut chunks, mut stats) = (0u64, 0u32, None);
        for r in records(&file[8..file.len() - 8]) {
            let (o, body) = r.unwrap();
            ops.push(o);
            match mcap::parse_record(o, body).unwrap() {
                Record::Chunk { header, data } => {
                    chunks += 1;
                    assert_eq!(header.compression, codec.mcap_name());
                    let raw = match codec {
                        Compression::Lz4 => super::compress::tests::unlz4(&data),
                        Compression::Zstd(_) => {
                            let mut out = Vec::new();
                            structured_zstd::decoding::StreamingDecoder::new(&data[..])
                                .read_to_end(&mut out)
                                .unwrap();
                            out
                        }
                    };
                    assert_eq!(raw.len() as u64, header.uncompressed_size);
                    for m in records(&raw) {
                        assert_eq!(m.unwrap().0, op::MESSAGE);
                        in_chunks += 1;
                    }
                }
                Record::Statistics(s) => stats = Some(s),
                _ => {}
            }
        }
        assert!(!ops.contains(&0x07) && !ops.contains(&0x08), "{ops:?}");
        // The footer's summary CRC, computed here from the spec: the bytes from the start
        // of the summary through the footer's summary offset field (Foxglove's indexed
        // reader refused the files when it covered a zero footer length instead).
        let end = file.len() - 8;
        let footer = &file[end - 29..end];
        assert_eq!(footer[0], op::FOOTER);
        assert_eq!(u64::from_le_bytes(footer[1..9].try_into().unwrap()), 20);
        let summary_start = u64::from_le_bytes(footer[9..17].try_into().unwrap()) as usize;
        let crc = u32::from_le_bytes(footer[25..29].try_into().unwrap());
        assert_eq!(
            crc,
            crc32fast::hash(&file[summary_start..end - 4]),
            "summary CRC"
        );
        let s = stats.expect("statistics");
        let poses = cycles.div_ceil(20) + usize::from(!(cycles - 1).is_multiple_of(20));
        assert_eq!(in_chunks, (4 * cycles + 2 * poses + 1) as u64);
        assert_eq!(s.message_count, in_chunks);
        assert_eq!(s.chunk_count, chunks);
        assert_eq!(s.message_end_time, (cycles as u64 - 1) * 1_000_000);
        let summary: Vec<u8> = ops
            .iter()
            .copied()
            .skip_while(|&o| o != op::DATA_END)
            .collect();
        let mut want = vec![op::DATA_END];
        want.extend([op::SCHEMA; 9]);
        want.extend([op::CHANNEL; 8]);
        want.extend([op::STATISTICS, op::METADATA_INDEX]);
        want.extend([op::SUMMARY_OFFSET; 4]);
        want.push(op::FOOTER);
        assert_eq!(summary, want);
    }
}
