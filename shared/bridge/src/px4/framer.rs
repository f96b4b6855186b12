//! MAVLink 1 and 2 frames out of a byte stream, with their checksum: pure, no socket.

use super::MAX_BUFFER;
use mavlink::dialects::common::MavMessage;
use mavlink::{MavlinkVersion, Message};

/// The MAVLink X.25 checksum (CRC-16/MCRF4XX) of `bytes`, continuing from `crc`.
pub fn crc_x25(mut crc: u16, bytes: &[u8]) -> u16 {
    for b in bytes {
        let mut t = *b ^ (crc & 0xff) as u8;
        t ^= t << 4;
        let t = u16::from(t);
        crc = (crc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4);
    }
    crc
}

/// MAVLink 1 and 2 frames out of a byte stream. Whatever cannot be a valid frame (junk
/// between frames, a bad checksum, an unknown message or a payload that does not parse)
/// is dropped and counted in [`Framer::bad`].
///
/// The work is linear in the bytes pushed: the bytes consumed are passed over with an
/// offset and moved out once per [`Framer::push`] (counted in [`Framer::shifted`]), a
/// scan never passes a byte twice, and a failed candidate costs at most one frame's
/// checksum.
#[derive(Debug, Default)]
pub struct Framer {
    buf: Vec<u8>,
    /// Where the bytes not yet consumed start in `buf`.
    head: usize,
    /// A run of junk bytes (no frame marker) has been dropped and counted, and has not
    /// ended yet: the junk before the next marker belongs to it.
    in_junk: bool,
    /// Frames (or runs of junk bytes) dropped as malformed.
    pub bad: u64,
    /// Frames decoded.
    pub good: u64,
    /// Bytes moved to the front of the buffer, once per push, to make room: the framer's
    /// copying work, at most the bytes waiting at each push.
    pub shifted: u64,
    /// With signing: whole frames dropped because their signature did not verify.
    pub unauthenticated: u64,
    /// MAVLink 2 signing (`None`: frames are not required to be signed).
    pub signing: Option<crate::px4_signing::Signing>,
}

impl Framer {
    /// An empty framer with its buffer allocated.
    pub fn new() -> Self {
        Framer::signed(None)
    }

    /// An empty framer that drops every frame `signing` does not verify (`None`: frames
    /// need not be signed).
    pub fn signed(signing: Option<crate::px4_signing::Signing>) -> Self {
        Framer {
            buf: Vec::with_capacity(MAX_BUFFER),
            signing,
            ..Default::default()
        }
    }

    /// Appends received bytes. A buffer that grows past 64 KiB without a frame is dropped
    /// (counted bad).
    pub fn push(&mut self, bytes: &[u8]) {
        if self.head > 0 {
            let rest = self.buf.len() - self.head;
            self.buf.copy_within(self.head.., 0);
            self.buf.truncate(rest);
            self.shifted += rest as u64;
            self.head = 0;
        }
        if self.buf.len() + bytes.len() > MAX_BUFFER {
            self.buf.clear();
            self.bad += 1;
            if bytes.len() > MAX_BUFFER {
                return;
            }
        }
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes waiting for the rest of a frame.
    pub fn pending(&self) -> usize {
        self.buf.len() - self.head
    }

    /// The next complete, valid message, `None` when more bytes are needed.
    pub fn next_message(&mut self) -> Option<MavMessage> {
        loop {
            let rest = self.buf.get(self.head..)?;
            let Some(start) = rest
                .iter()
                .position(|b| *b == mavlink::MAV_STX_V2 || *b == mavlink::MAV_STX)
            else {
                // Junk to the end: dropped now (counted once per run), so that no byte is
                // scanned twice.
                if !rest.is_empty() && !self.in_junk {
                    self.bad += 1;
                    self.in_junk = true;
                }
                self.head = self.buf.len();
                return None;
            };
            if start > 0 && !self.in_junk {
                self.bad += 1;
            }
            self.in_junk = false;
            self.head += start;
            let frame = &self.buf[self.head..];
            let (hdr, id, version) = match *frame.first()? {
                mavlink::MAV_STX_V2 => {
                    let h = frame.get(..10)?;
                    (
                        10,
                        u32::from_le_bytes([h[7], h[8], h[9], 0]),
                        MavlinkVersion::V2,
                    )
                }
                _ => {
                    let h = frame.get(..6)?;
                    (6, u32::from(h[5]), MavlinkVersion::V1)
                }
            };
            let len = usize::from(frame[1]);
            let signed = version == MavlinkVersion::V2 && frame[2] & 1 != 0;
            let total = hdr + len + 2 + if signed { 13 } else { 0 };
            let frame = frame.get(..total)?;
            let crc = crc_x25(
                crc_x25(0xffff, &frame[1..hdr + len]),
                &[MavMessage::extra_crc(id)],
            );
            let got = u16::from_le_bytes([frame[hdr + len], frame[hdr + len + 1]]);
            if crc == got && self.signing.as_ref().is_some_and(|s| !s.verify(frame)) {
                self.head += total;
                self.unauthenticated += 1;
                continue;
            }
            let msg = if crc == got {
                MavMessage::parse(version, id, &frame[hdr..hdr + len]).ok()
            } else {
                None
            };
            match msg {
                Some(m) => {
                    self.head += total;
                    self.good += 1;
                    return Some(m);
                }
                None => {
                    // Not a frame after all: resynchronise on the next marker.
                    self.head += 1;
                    self.bad += 1;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::HIL_STATE_QUATERNION_DATA;

    fn state_at(t: u64) -> HIL_STATE_QUATERNION_DATA {
        HIL_STATE_QUATERNION_DATA {
            time_usec: t,
            attitude_quaternion: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    fn frame(msg: &MavMessage) -> Vec<u8> {
        let mut v = Vec::new();
        super::super::encode(&mut v, 7, msg);
        v
    }

    #[test]
    fn crc_matches_the_reference_check_value() {
        // CRC-16/MCRF4XX of "123456789".
        assert_eq!(crc_x25(0xffff, b"123456789"), 0x6f91);
    }

    #[test]
    fn framer_decodes_split_frames_and_counts_junk() {
        let f = frame(&MavMessage::HIL_STATE_QUATERNION(state_at(4000)));
        let mut fr = Framer::new();
        fr.push(b"junk");
        fr.push(&f[..5]);
        assert!(fr.next_message().is_none());
        fr.push(&f[5..]);
        let m = fr.next_message().expect("a frame");
        assert!(matches!(m, MavMessage::HIL_STATE_QUATERNION(s) if s.time_usec == 4000));
        assert_eq!((fr.bad, fr.good), (1, 1));
        let mut bad = f.clone();
        let n = bad.len();
        bad[n - 3] ^= 0x55;
        fr.push(&bad);
        fr.push(&f);
        assert!(fr.next_message().is_some());
        assert!(fr.bad >= 2, "{}", fr.bad);
        assert_eq!(fr.pending(), 0);
    }

    /// 64 KiB of garbage that is all frame markers (each byte a candidate whose header
    /// claims a signed 253-byte payload), read in 4 KiB chunks as the bridge reads, then
    /// a frame: the frame is found, and the bytes moved are at most one longest frame per
    /// push, not the square of what waits (`drain(..1)` moved about 4096^2 / 2 bytes per
    /// push here, and 2^31 for 64 KiB pushed at once).
    #[test]
    fn framer_resynchronises_in_linear_work() {
        let f = frame(&MavMessage::HIL_STATE_QUATERNION(state_at(4000)));
        for garbage in [vec![mavlink::MAV_STX_V2; 1 << 16], {
            // Markers of both versions between bytes of every value.
            (0..1u32 << 16)
                .map(|i| match i % 3 {
                    0 => mavlink::MAV_STX_V2,
                    1 => mavlink::MAV_STX,
                    _ => (i.wrapping_mul(2_654_435_761) >> 24) as u8,
                })
                .collect()
        }] {
            let mut fr = Framer::new();
            let mut pushes = 0u64;
            for c in garbage.chunks(4096) {
                fr.push(c);
                pushes += 1;
                assert!(fr.next_message().is_none());
            }
            // A candidate near the end waits for the bytes its header claims: the stream
            // goes on (zeros here), and then each is checked and dropped.
            fr.push(&f);
            assert!(fr.next_message().is_none());
            fr.push(&[0; 300]);
            pushes += 2;
            let m = fr.next_message().expect("the frame after the garbage");
            assert!(matches!(m, MavMessage::HIL_STATE_QUATERNION(s) if s.time_usec == 4000));
            assert_eq!(fr.good, 1);
            assert!(
                fr.bad > 1000,
                "every failed candidate is counted: {}",
                fr.bad
            );
            // At most one longest frame (280 bytes) waits at each push.
            assert!(
                fr.shifted <= pushes * 280,
                "{} bytes moved in {pushes} pushes",
                fr.shifted
            );
            assert!(fr.next_message().is_none());
            assert_eq!(fr.pending(), 0, "the zeros are junk, dropped");
        }
    }

    #[test]
    fn a_run_of_junk_is_counted_once_across_pushes() {
        let f = frame(&MavMessage::HIL_STATE_QUATERNION(state_at(4000)));
        let mut fr = Framer::new();
        fr.push(b"ab");
        assert!(fr.next_message().is_none());
        assert_eq!((fr.bad, fr.pending()), (1, 0), "junk is dropped at once");
        fr.push(b"cd");
        assert!(fr.next_message().is_none());
        fr.push(b"ef");
        fr.push(&f);
        assert!(fr.next_message().is_some());
        assert_eq!((fr.bad, fr.good), (1, 1), "one run of junk, one frame");
        fr.push(b"gh");
        fr.push(&f);
        assert!(fr.next_message().is_some());
        assert_eq!((fr.bad, fr.good), (2, 2));
    }
}
