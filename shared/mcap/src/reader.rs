//! The telemetry rows read back from a recording, bit-exact (`rig report`, `rig export
//! --csv`): the records with the `mcap` crate's record parser, the chunks inflated with
//! `lz4_flex` or `structured-zstd`, the full-rate CDR messages decoded and joined by
//! cycle. Any bytes give rows or an error, never a panic.

use crate::cdr::{ControlMsg, DecodeError, MotorMsg, ReferenceMsg, StateMsg, TimingMsg};
use crate::records::{op, records, Framing, FILE, MAGIC};
use crate::schema::topic;
use quadrig::telemetry::TelemetryRow;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

/// Reading the telemetry back from a recording failed.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be read.
    #[error("reading {}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// It does not start with MCAP's magic, or is too short for a header and a footer.
    #[error("{}: not an MCAP file", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// A record in it is damaged, or is not what the rig writes.
    #[error("reading {}", path.display())]
    Malformed {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        #[source]
        source: Malformed,
    },
    /// It has no `quadrig` metadata record: not a recording of the rig.
    #[error("{}: no `quadrig` metadata record", path.display())]
    NoMetadata {
        /// The file.
        path: PathBuf,
    },
    /// The full-rate channels do not have a message per cycle each.
    #[error(
        "{}: {states} states but {control} control, {motor} motor and {reference} reference messages",
        path.display()
    )]
    Unmatched {
        /// The file.
        path: PathBuf,
        /// Messages on `/plant/state`.
        states: usize,
        /// Messages on `/control/command`.
        control: usize,
        /// Messages on `/motor/command`.
        motor: usize,
        /// Messages on `/reference`.
        reference: usize,
    },
    /// The messages of one cycle carry different ticks.
    #[error("{}: messages of tick {tick} out of step", path.display())]
    OutOfStep {
        /// The file.
        path: PathBuf,
        /// The state's tick.
        tick: u64,
    },
}

/// What was wrong with a record of a recording.
#[derive(Debug, thiserror::Error)]
pub enum Malformed {
    /// Fewer bytes are left than a record's opcode and length.
    #[error("truncated record")]
    Truncated,
    /// A record's length runs past the end of the bytes it is in (its opcode).
    #[error("record 0x{0:02x} runs past the end")]
    PastEnd(u8),
    /// The `mcap` crate's parser refused a record.
    #[error(transparent)]
    Record(#[from] mcap::McapError),
    /// The `quadrig` metadata record has no `period_s`.
    #[error("no period_s in its metadata")]
    NoPeriod,
    /// The `quadrig` metadata's `period_s` is not a positive number (its text).
    #[error("period_s {0:?} in its metadata")]
    BadPeriod(String),
    /// A chunk is compressed with neither lz4 nor zstd (the compression's name).
    #[error("chunk compression {0:?} not supported (lz4, zstd or none)")]
    Compression(String),
    /// A chunk did not decompress.
    #[error("decompressing a chunk")]
    Inflate(#[source] std::io::Error),
    /// A chunk decompressed to a size other than its header's.
    #[error("chunk of {got} bytes, its header says {header}")]
    ChunkSize {
        /// The bytes it decompressed to (at most one more than the header says).
        got: usize,
        /// The size in its header.
        header: u64,
    },
    /// A chunk's records do not have its CRC.
    #[error("chunk CRC mismatch")]
    ChunkCrc,
    /// A chunk holds a chunk record.
    #[error("a chunk inside a chunk")]
    NestedChunk,
    /// A message on a full-rate channel does not have its schema's layout.
    #[error("bad message on {topic}")]
    Message {
        /// The channel's topic.
        topic: String,
        /// What was wrong.
        #[source]
        source: DecodeError,
    },
}

impl From<Framing> for Malformed {
    fn from(f: Framing) -> Self {
        match f {
            Framing::Truncated => Self::Truncated,
            Framing::PastEnd(opcode) => Self::PastEnd(opcode),
        }
    }
}

/// The telemetry columns read back from the recording.
#[derive(Default)]
struct Reader {
    topics: BTreeMap<u16, String>,
    /// The period from the `quadrig` metadata: t = tick x period, as the telemetry's.
    period_s: Option<f64>,
    rows: Vec<TelemetryRow>,
    ctrl: Vec<ControlMsg>,
    motor: Vec<MotorMsg>,
    refs: Vec<ReferenceMsg>,
}

impl Reader {
    fn record(&mut self, opcode: u8, body: &[u8]) -> Result<(), Malformed> {
        match opcode {
            op::CHANNEL | op::CHUNK | op::MESSAGE | op::METADATA => {}
            _ => return Ok(()),
        }
        match mcap::parse_record(opcode, body)? {
            mcap::records::Record::Channel(c) => {
                self.topics.insert(c.id, c.topic);
            }
            mcap::records::Record::Metadata(m) if m.name == "quadrig" => {
                let p = m.metadata.get("period_s").ok_or(Malformed::NoPeriod)?;
                let h: f64 = p
                    .parse()
                    .ok()
                    .filter(|h: &f64| h.is_finite() && *h > 0.0)
                    .ok_or_else(|| Malformed::BadPeriod(p.clone()))?;
                self.period_s = Some(h);
            }
            mcap::records::Record::Chunk { header, data } => {
                let raw = chunk_raw(&header, data)?;
                for r in records(&raw) {
                    let (o, b) = r?;
                    if o == op::CHUNK {
                        return Err(Malformed::NestedChunk);
                    }
                    self.record(o, b)?;
                }
            }
            mcap::records::Record::Message { header, data } => {
                let t = self
                    .topics
                    .get(&header.channel_id)
                    .map(String::as_str)
                    .unwrap_or("");
                let bad = |source| Malformed::Message {
                    topic: t.to_string(),
                    source,
                };
                match t {
                    topic::STATE => {
                        let s = StateMsg::decode(&data).map_err(bad)?;
                        self.rows.push(TelemetryRow {
                            tick: s.tick,
                            pos: s.pos,
                            vel: s.vel,
                            euler: s.euler,
                            rates: s.rates,
                            motor_speeds: s.motor_speeds,
                            flags: s.flags,
                            ..TelemetryRow::default()
                        });
                    }
                    topic::CONTROL => self.ctrl.push(ControlMsg::decode(&data).map_err(bad)?),
                    topic::MOTOR => self.motor.push(MotorMsg::decode(&data).map_err(bad)?),
                    topic::REFERENCE => self.refs.push(ReferenceMsg::decode(&data).map_err(bad)?),
                    t if topic::TIMING.contains(&t) => {
                        // Not part of the telemetry, but checked against its layout.
                        TimingMsg::decode(&data).map_err(bad)?;
                    }
                    _ => {}
                }
            }
            _ => {}
        }
        Ok(())
    }
}

/// A chunk's records, decompressed and checked against its header's size and CRC.
fn chunk_raw<'a>(
    header: &mcap::records::ChunkHeader,
    data: Cow<'a, [u8]>,
) -> Result<Cow<'a, [u8]>, Malformed> {
    let raw: Cow<[u8]> = match header.compression.as_str() {
        "" => data,
        "lz4" => Cow::Owned(inflate(
            lz4_flex::frame::FrameDecoder::new(&data[..]),
            header.uncompressed_size,
        )?),
        "zstd" => Cow::Owned(inflate(
            structured_zstd::decoding::StreamingDecoder::new(&data[..]),
            header.uncompressed_size,
        )?),
        c => return Err(Malformed::Compression(c.to_string())),
    };
    if raw.len() as u64 != header.uncompressed_size {
        return Err(Malformed::ChunkSize {
            got: raw.len(),
            header: header.uncompressed_size,
        });
    }
    if header.uncompressed_crc != 0 && crc32fast::hash(&raw) != header.uncompressed_crc {
        return Err(Malformed::ChunkCrc);
    }
    Ok(raw)
}

/// The message time range and the records of the chunk record whose body is `body`.
pub(crate) fn chunk_records(body: &[u8]) -> Result<(u64, u64, Vec<u8>), Malformed> {
    match mcap::parse_record(op::CHUNK, body)? {
        mcap::records::Record::Chunk { header, data } => {
            let (a, b) = (header.message_start_time, header.message_end_time);
            Ok((a, b, chunk_raw(&header, data)?.into_owned()))
        }
        _ => Err(Malformed::NestedChunk),
    }
}

/// A chunk's records from its decompressor. The header's size comes from the file: it
/// bounds what is read (one byte more shows a lie) but is never trusted to allocate.
fn inflate(decoder: impl Read, want: u64) -> Result<Vec<u8>, Malformed> {
    let mut out = Vec::with_capacity(want.min(MAX_CHUNK_PREALLOC) as usize);
    decoder
        .take(want.saturating_add(1))
        .read_to_end(&mut out)
        .map_err(Malformed::Inflate)?;
    Ok(out)
}

/// The most a chunk's decompression preallocates, bytes (a chunk of 4096 rows is far
/// smaller; the buffer grows if a chunk really is larger).
const MAX_CHUNK_PREALLOC: u64 = 64 << 20;

/// Reads the telemetry rows back from `dir/flight.mcap` (bit-exact).
pub fn read_rows(dir: &Path) -> Result<Vec<TelemetryRow>, ReadError> {
    let path = dir.join(FILE);
    match std::fs::read(&path) {
        Ok(bytes) => rows_from_bytes(&bytes, &path),
        Err(source) => Err(ReadError::Io { path, source }),
    }
}

/// [`read_rows`] on the bytes of a recording (`path` names it in errors). Any bytes give
/// rows or an error, never a panic.
pub(crate) fn rows_from_bytes(bytes: &[u8], path: &Path) -> Result<Vec<TelemetryRow>, ReadError> {
    let path = || path.to_path_buf();
    if bytes.len() < 16 || !bytes.starts_with(MAGIC) {
        return Err(ReadError::NotMcap { path: path() });
    }
    let malformed = |source| ReadError::Malformed {
        path: path(),
        source,
    };
    let mut rd = Reader::default();
    for r in records(&bytes[8..]) {
        let (opcode, body) = r.map_err(|e| malformed(e.into()))?;
        if opcode == op::DATA_END || opcode == op::FOOTER {
            break;
        }
        rd.record(opcode, body).map_err(malformed)?;
    }
    let Reader {
        mut rows,
        ctrl,
        motor,
        refs,
        period_s,
        ..
    } = rd;
    let h = period_s.ok_or_else(|| ReadError::NoMetadata { path: path() })?;
    if ctrl.len() != rows.len() || motor.len() != rows.len() || refs.len() != rows.len() {
        return Err(ReadError::Unmatched {
            path: path(),
            states: rows.len(),
            control: ctrl.len(),
            motor: motor.len(),
            reference: refs.len(),
        });
    }
    for (((r, c), m), x) in rows.iter_mut().zip(ctrl).zip(motor).zip(refs) {
        if c.tick != r.tick || m.tick != r.tick || x.tick != r.tick {
            return Err(ReadError::OutOfStep {
                path: path(),
                tick: r.tick,
            });
        }
        r.t = r.tick as f64 * h;
        r.wrench = c.wrench;
        r.omega_cmd = m.omega;
        r.wrench_applied = m.wrench_applied;
        r.clamp_depth = m.clamp_depth;
        r.pos_ref = x.pos;
        r.euler_ref = x.euler;
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::logs::{fixture, ProcLogs};
    use crate::writer::{lz4_header, to_bytes, Compression};
    use std::error::Error;

    /// A small recording's bytes in each codec, written once.
    fn small_recordings() -> &'static [Vec<u8>; 2] {
        static BYTES: std::sync::OnceLock<[Vec<u8>; 2]> = std::sync::OnceLock::new();
        BYTES.get_or_init(|| [Compression::Lz4, Compression::Zstd(3)].map(small_recording))
    }

    fn small_recording(codec: Compression) -> Vec<u8> {
        let cfg = crate::logs::fixture::config(0.5);
        let b = to_bytes(&cfg, &quadrig::sim::simulate(&cfg).rows, None, codec);
        assert_eq!(rows_from_bytes(&b, Path::new("ok")).unwrap().len(), 500);
        b
    }

    /// Every message of a recording, in file order: (topic, publish time, data).
    fn messages(file: &[u8]) -> Vec<(String, u64, Vec<u8>)> {
        use mcap::records::Record;
        let mut topics = BTreeMap::new();
        let mut out = Vec::new();
        for r in records(&file[8..file.len() - 8]) {
            let (o, body) = r.unwrap();
            match mcap::parse_record(o, body).unwrap() {
                Record::Channel(c) => {
                    topics.insert(c.id, c.topic);
                }
                Record::Chunk { header, data } => {
                    let decoder = lz4_flex::frame::FrameDecoder::new(&data[..]);
                    let raw = inflate(decoder, header.uncompressed_size).unwrap();
                    for m in records(&raw) {
                        let (o, body) = m.unwrap();
                        if let Record::Message { header, data } =
                            mcap::parse_record(o, body).unwrap()
                        {
                            let t = topics[&header.channel_id].clone();
                            out.push((t, header.publish_time, data.to_vec()));
                        }
                    }
                }
                _ => {}
            }
        }
        out
    }

    #[test]
    fn the_rows_read_back_bit_exact_from_a_file_written_in_memory() {
        // Two full chunks and a tail.
        let cfg = crate::logs::fixture::config(9.0);
        let rows = quadrig::sim::simulate(&cfg).rows;
        for codec in [Compression::Lz4, Compression::Zstd(3)] {
            let bytes = to_bytes(&cfg, &rows, None, codec);
            let back = rows_from_bytes(&bytes, Path::new("memory")).unwrap();
            assert_eq!(format!("{back:?}"), format!("{rows:?}"), "{codec}");
        }
    }

    #[test]
    fn a_rig_run_recording_reads_back_with_each_process_timing_and_events() {
        let cfg = crate::logs::fixture::config(5.0);
        let rows = quadrig::sim::simulate(&cfg).rows;
        let n = rows.len();
        let (plant, ctrl, mixer) = fixture::logs(n);
        let procs = ProcLogs {
            plant: &plant,
            ctrl: &ctrl,
            mixer: &mixer,
            verdict: Some("host ok".into()),
        };
        let bytes = to_bytes(&cfg, &rows, Some(&procs), Compression::Lz4);
        let back = rows_from_bytes(&bytes, Path::new("run")).unwrap();
        assert_eq!(format!("{back:?}"), format!("{rows:?}"));
        let msgs = messages(&bytes);
        let on = |t: &'static str| msgs.iter().filter(move |m| m.0 == t);
        // Each process's timing for as long as its log goes, stamped by its own clock.
        let counts = topic::TIMING.map(|t| on(t).count());
        assert_eq!(counts, [n, n - 10, n]);
        for (k, (_, publ, data)) in on(topic::TIMING[0]).enumerate() {
            let m = TimingMsg::decode(data).unwrap();
            assert_eq!(m.tick, k as u64);
            assert_eq!(*publ, fixture::header(k).t_ns);
            assert_eq!(m.present, plant[k].is_present());
        }
        // The controller's publish stamp (on /control/command) is the log time once its
        // log has ended.
        let (_, publ, _) = on(topic::CONTROL).nth(n - 5).unwrap();
        assert_eq!(*publ, (n as u64 - 5) * 1_000_000);
        let events: Vec<serde_json::Value> = on(topic::EVENTS)
            .map(|m| serde_json::from_slice(&m.2).unwrap())
            .collect();
        let has = |tick: u64, kind: &str, process: &str, active: bool| {
            events.iter().any(|e| {
                e["tick"] == tick
                    && e["kind"] == kind
                    && e["process"] == process
                    && e["active"] == active
            })
        };
        assert!(has(4000, "failsafe", "mixer", true), "{events:?}");
        assert!(has(4300, "failsafe", "mixer", false));
        for process in ["plant", "ctrl", "mixer"] {
            assert!(has(0, "stale", process, true), "{process}");
            assert!(has(9, "lost", process, true), "{process}");
            assert!(has(5, "missed", process, true), "{process}");
        }
        let ticks: Vec<u64> = events.iter().map(|e| e["tick"].as_u64().unwrap()).collect();
        assert!(ticks.is_sorted());
        let last = events.last().unwrap();
        assert_eq!(
            (&last["kind"], &last["detail"]),
            (&"host_verdict".into(), &"host ok".into())
        );
    }

    #[test]
    fn errors_name_the_file_and_what_was_wrong() {
        let nowhere =
            std::env::temp_dir().join(format!("quadrig-mcap-none-{}", std::process::id()));
        let e = read_rows(&nowhere).unwrap_err();
        assert!(matches!(e, ReadError::Io { .. }), "{e:?}");
        assert_eq!(
            e.to_string(),
            format!("reading {}", nowhere.join(FILE).display())
        );
        let e = rows_from_bytes(b"PK\x03\x04 not a recording", Path::new("a.zip")).unwrap_err();
        assert_eq!(e.to_string(), "a.zip: not an MCAP file");
        // The first chunk, cut in its middle, then with its CRC flipped.
        let good = &small_recordings()[0];
        let mut at = 8;
        for r in records(&good[8..]) {
            let (o, body) = r.unwrap();
            if o == op::CHUNK {
                break;
            }
            at += 9 + body.len();
        }
        let e = rows_from_bytes(&good[..at + 100], Path::new("cut")).unwrap_err();
        assert!(
            matches!(
                e,
                ReadError::Malformed {
                    source: Malformed::PastEnd(op::CHUNK),
                    ..
                }
            ),
            "{e:?}"
        );
        assert_eq!(e.to_string(), "reading cut");
        assert_eq!(
            e.source().unwrap().to_string(),
            "record 0x06 runs past the end"
        );
        let mut bad = good.clone();
        bad[at + 9 + 24] ^= 1; // the chunk's uncompressed_crc
        let e = rows_from_bytes(&bad, Path::new("crc")).unwrap_err();
        assert!(
            matches!(
                e,
                ReadError::Malformed {
                    source: Malformed::ChunkCrc,
                    ..
                }
            ),
            "{e:?}"
        );
        // A message that lost its last byte names its topic and what was wrong.
        let mut raw = Vec::new();
        crate::cdr::ControlMsg {
            tick: 0,
            wrench: [0.0; 4],
        }
        .encode(&mut raw);
        let e = ControlMsg::decode(&raw[..raw.len() - 1]).unwrap_err();
        let m = Malformed::Message {
            topic: topic::CONTROL.into(),
            source: e,
        };
        assert_eq!(m.to_string(), "bad message on /control/command");
        assert_eq!(m.source().unwrap().to_string(), "CDR message too short");
    }

    /// Found by the property test below: a chunk header claiming a huge uncompressed size
    /// made the reader preallocate it (capacity overflow).
    #[test]
    fn a_chunk_header_lying_about_its_size_is_an_error_not_an_abort() {
        let mut chunk = Vec::new();
        let empty_zstd = structured_zstd::encoding::compress_to_vec(
            &[][..],
            structured_zstd::encoding::CompressionLevel::Level(3),
        );
        let frames: [(&[u8], &[u8]); 2] = [(b"lz4", lz4_header()), (b"zstd", &empty_zstd)];
        for (v, (name, frame)) in [0u64, u64::MAX / 2, u64::MAX, 1 << 40]
            .into_iter()
            .flat_map(|v| frames.map(|f| (v, f)))
        {
            chunk.clear();
            chunk.extend(0u64.to_le_bytes()); // message_start_time
            chunk.extend(0u64.to_le_bytes()); // message_end_time
            chunk.extend(v.to_le_bytes()); // uncompressed_size
            chunk.extend(0u32.to_le_bytes()); // uncompressed_crc
            chunk.extend((name.len() as u32).to_le_bytes());
            chunk.extend(name);
            chunk.extend((frame.len() as u64).to_le_bytes());
            chunk.extend(frame);
            let mut file = MAGIC.to_vec();
            file.push(op::CHUNK);
            file.extend((chunk.len() as u64).to_le_bytes());
            file.extend(&chunk);
            file.extend([0u8; 16]);
            assert!(rows_from_bytes(&file, Path::new("lie")).is_err(), "{v}");
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]

        /// Any bytes after the magic, and any damage to a real recording, give rows or an
        /// error, never a panic.
        #[test]
        fn recordings_from_any_bytes_never_panic(
            tail in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..600),
            at in proptest::prelude::any::<usize>(),
            byte in proptest::prelude::any::<u8>(),
            cut in proptest::prelude::any::<usize>(),
        ) {
            let mut junk = MAGIC.to_vec();
            junk.extend(&tail);
            let _ = rows_from_bytes(&junk, Path::new("junk"));
            for good in small_recordings() {
                let mut bad = good.to_vec();
                let i = at % bad.len();
                bad[i] ^= byte | 1;
                let _ = rows_from_bytes(&bad, Path::new("flipped"));
                let _ = rows_from_bytes(&good[..cut % good.len()], Path::new("cut"));
            }
            for decode in [
                |d: &[u8]| StateMsg::decode(d).is_ok(),
                |d: &[u8]| ControlMsg::decode(d).is_ok(),
                |d: &[u8]| MotorMsg::decode(d).is_ok(),
                |d: &[u8]| ReferenceMsg::decode(d).is_ok(),
                |d: &[u8]| TimingMsg::decode(d).is_ok(),
            ] {
                let _ = decode(&tail);
            }
        }
    }
}
