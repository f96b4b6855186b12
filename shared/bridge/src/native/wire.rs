//! The native protocol's frames as bytes: pure encode and decode, no socket or clock
//! (docs/bridges.md, "Native protocol", has the byte tables).
//!
//! Every frame is little-endian: a 28-byte [`Header`] (magic, version, kind, session, seq,
//! timestamp), a payload whose length the kind fixes, a 16-byte tag (HMAC-SHA256 keyed
//! with the link key, truncated: [`Mac`]; zero without a key) and a CRC-32 (IEEE, as
//! `crc32fast` and Python's `zlib.crc32` compute it) over everything before it.
//!
//! The tag covers the vehicle's challenge (from its HELLO_ACK; 0 for HELLO and HELLO_ACK)
//! and the header and payload: a frame of another key, session or vehicle start does not
//! verify, and within a session [`Receiver`] passes each seq at most once, newest only.

use crate::key::LinkKey;
use hmac::{KeyInit, Mac as _};
use quadrig::node::LinkStats;

/// `QRGN` as it appears on the wire (first byte `Q`).
pub const MAGIC: u32 = u32::from_le_bytes(*b"QRGN");
/// The protocol version this code speaks.
pub const VERSION: u16 = 2;
/// Bytes of the header.
pub const HEADER_LEN: usize = 28;
/// Bytes of the MAC tag after the payload.
pub const TAG_LEN: usize = 16;
/// Bytes of the trailing CRC-32.
pub const CRC_LEN: usize = 4;
/// Bytes after the payload: the tag and the CRC.
pub const TRAILER_LEN: usize = TAG_LEN + CRC_LEN;
/// Bytes of a HELLO frame.
pub const HELLO_LEN: usize = HEADER_LEN + 32 + TRAILER_LEN;
/// Bytes of a HELLO_ACK frame.
pub const HELLO_ACK_LEN: usize = HEADER_LEN + 16 + TRAILER_LEN;
/// Bytes of a COMMAND frame.
pub const COMMAND_LEN: usize = HEADER_LEN + 8 + 32 + 64 + TRAILER_LEN;
/// Bytes of a STATE frame.
pub const STATE_LEN: usize = HEADER_LEN + 16 + 26 * 8 + TRAILER_LEN;
/// Bytes of a BYE frame.
pub const BYE_LEN: usize = HEADER_LEN + TRAILER_LEN;
/// The longest frame (a receive buffer of this size holds any valid one).
pub const MAX_FRAME: usize = STATE_LEN;

/// Frame kinds (the header's `kind`).
pub mod kind {
    /// Rig -> vehicle: open a session.
    pub const HELLO: u16 = 1;
    /// Vehicle -> rig: the session is open.
    pub const HELLO_ACK: u16 = 2;
    /// Rig -> vehicle: motor command for one period.
    pub const COMMAND: u16 = 3;
    /// Vehicle -> rig: what the vehicle measured.
    pub const STATE: u16 = 4;
    /// Either way: the sender leaves the session.
    pub const BYE: u16 = 5;
}

/// COMMAND flag bits.
pub mod cmd_flags {
    /// The motors may spin; without it the vehicle stops them (whatever the speeds say).
    pub const ARMED: u16 = 1 << 0;
    /// The rig runs in lockstep: its time advances only with the vehicle's states.
    pub const LOCKSTEP: u16 = 1 << 1;
    /// Cycle 0: report the state at rest; a simulated vehicle does not advance its time.
    pub const INITIAL: u16 = 1 << 2;
}

/// STATE validity mask bits: which fields the vehicle measured this frame.
pub mod mask {
    /// Position, world ENU.
    pub const POS: u32 = 1 << 0;
    /// Velocity, world ENU.
    pub const VEL: u32 = 1 << 1;
    /// Attitude quaternion (w, x, y, z), body FLU -> world ENU.
    pub const QUAT: u32 = 1 << 2;
    /// Body rates, FLU.
    pub const BODY_RATES: u32 = 1 << 3;
    /// Specific force (accelerometer), body FLU.
    pub const ACCEL: u32 = 1 << 4;
    /// Motor speeds, rad/s.
    pub const MOTORS: u32 = 1 << 5;
    /// The rig's ZYX Euler angles (exact, preferred over the quaternion).
    pub const EULER: u32 = 1 << 6;
    /// Euler-angle rates (exact, preferred over rates derived from body rates).
    pub const EULER_RATES: u32 = 1 << 7;
    /// Every bit defined in version 1.
    pub const ALL: u32 = (1 << 8) - 1;
}

/// STATE flag bits (equal to the rig's own `msg::flags` bits of the same names).
pub mod state_flags {
    /// The vehicle rests on the ground.
    pub const ON_GROUND: u32 = 1 << 0;
    /// The vehicle crashed.
    pub const CRASHED: u32 = 1 << 1;
}

/// The common header (magic and version are implied; kind comes from the [`Frame`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Header {
    /// The session the rig chose in its HELLO; every later frame carries it.
    pub session: u32,
    /// The sender's frame counter, from 1, one per frame sent (a re-send repeats it).
    pub seq: u64,
    /// The sender's monotonic clock, microseconds.
    pub timestamp_us: u64,
}

/// HELLO: the rig opens a session.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Hello {
    /// The rig's period, ns.
    pub period_ns: u64,
    /// Motors the rig commands (4).
    pub motors: u16,
    /// [`cmd_flags::LOCKSTEP`] if the rig starts in lockstep.
    pub flags: u16,
    /// Lowest motor speed, rad/s.
    pub w_min: f64,
    /// Highest motor speed, rad/s.
    pub w_max: f64,
}

/// HELLO_ACK: the vehicle accepts the session.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HelloAck {
    /// Motors the vehicle has.
    pub motors: u16,
    /// The [`mask`] bits its STATEs will carry.
    pub provides: u32,
    /// The vehicle's random challenge for this session: the MAC of every later frame of
    /// the session covers it.
    pub challenge: u64,
}

/// COMMAND: the motor command for one period.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Command {
    /// [`cmd_flags`].
    pub flags: u16,
    /// The period this command holds for, us.
    pub period_us: u32,
    /// Motor speeds, rad/s, in the rig's motor order.
    pub omega: [f64; 4],
    /// The same command as 0..1 actuator fractions on 16 channels (`[bridge] channels`).
    pub fractions: [f32; 16],
}

/// STATE: what the vehicle measured; a field counts only with its [`mask`] bit.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct State {
    /// The seq of the newest COMMAND applied.
    pub ack: u64,
    /// [`mask`] bits.
    pub mask: u32,
    /// [`state_flags`] bits.
    pub flags: u32,
    /// Position, world ENU, m.
    pub pos: [f64; 3],
    /// Velocity, world ENU, m/s.
    pub vel: [f64; 3],
    /// Attitude (w, x, y, z), body FLU -> world ENU.
    pub quat: [f64; 4],
    /// Body rates, FLU, rad/s.
    pub body_rates: [f64; 3],
    /// Specific force, body FLU, m/s^2.
    pub accel: [f64; 3],
    /// Motor speeds, rad/s.
    pub motors: [f64; 4],
    /// ZYX Euler angles (roll, pitch, yaw), rad.
    pub euler: [f64; 3],
    /// Euler-angle rates, rad/s.
    pub euler_rates: [f64; 3],
}

/// One decoded frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Frame {
    /// [`kind::HELLO`].
    Hello(Hello),
    /// [`kind::HELLO_ACK`].
    HelloAck(HelloAck),
    /// [`kind::COMMAND`].
    Command(Command),
    /// [`kind::STATE`].
    State(State),
    /// [`kind::BYE`].
    Bye,
}

impl Frame {
    /// The header's kind of this frame.
    pub fn kind(&self) -> u16 {
        match self {
            Frame::Hello(_) => kind::HELLO,
            Frame::HelloAck(_) => kind::HELLO_ACK,
            Frame::Command(_) => kind::COMMAND,
            Frame::State(_) => kind::STATE,
            Frame::Bye => kind::BYE,
        }
    }
}

/// The bytes of a frame's kind, `None` for an unknown kind.
pub fn frame_len(kind: u16) -> Option<usize> {
    Some(match kind {
        kind::HELLO => HELLO_LEN,
        kind::HELLO_ACK => HELLO_ACK_LEN,
        kind::COMMAND => COMMAND_LEN,
        kind::STATE => STATE_LEN,
        kind::BYE => BYE_LEN,
        _ => return None,
    })
}

/// Why a datagram was not a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Shorter than a header and a trailer.
    #[error("{0} bytes: shorter than a header")]
    Short(usize),
    /// Not the magic.
    #[error("bad magic {0:#010x}")]
    Magic(u32),
    /// Another protocol version.
    #[error("version {0} (this end speaks 2)")]
    Version(u16),
    /// A kind this version does not define.
    #[error("unknown kind {0}")]
    Kind(u16),
    /// The length does not fit the kind.
    #[error("kind {kind}: {len} bytes, expected {want}")]
    Length {
        /// The kind.
        kind: u16,
        /// Bytes received.
        len: usize,
        /// Bytes the kind has.
        want: usize,
    },
    /// The CRC does not match.
    #[error("CRC mismatch")]
    Crc,
}

struct W<'a> {
    b: &'a mut [u8; MAX_FRAME],
    at: usize,
}

impl W<'_> {
    fn put(&mut self, v: &[u8]) {
        if let Some(d) = self.b.get_mut(self.at..self.at + v.len()) {
            d.copy_from_slice(v);
        }
        self.at += v.len();
    }
    fn u16(&mut self, v: u16) {
        self.put(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.put(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.put(&v.to_le_bytes());
    }
    fn f64s(&mut self, v: &[f64]) {
        for x in v {
            self.put(&x.to_le_bytes());
        }
    }
}

struct R<'a> {
    b: &'a [u8],
    at: usize,
}

impl R<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut o = [0u8; N];
        if let Some(s) = self.b.get(self.at..self.at + N) {
            o.copy_from_slice(s);
        }
        self.at += N;
        o
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
    fn f64s<const N: usize>(&mut self) -> [f64; N] {
        std::array::from_fn(|_| self.f64())
    }
}

/// The challenge a frame of `kind` is tagged under: 0 for HELLO and HELLO_ACK (sent
/// before the rig knows it), the session's `challenge` for every other kind.
pub fn challenge_for(kind: u16, challenge: u64) -> u64 {
    match kind {
        kind::HELLO | kind::HELLO_ACK => 0,
        _ => challenge,
    }
}

/// The link key, ready to tag and verify frames. Its `Debug` never shows the key.
#[derive(Clone)]
pub struct Mac(hmac::Hmac<sha2::Sha256>);

impl std::fmt::Debug for Mac {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Mac(..)")
    }
}

impl Mac {
    /// HMAC-SHA256 keyed with `key`.
    pub fn new(key: &LinkKey) -> Self {
        // HMAC takes a key of any length.
        Mac(hmac::Hmac::new_from_slice(key.bytes()).expect("HMAC takes any key length"))
    }

    fn keyed(&self, challenge: u64, body: &[u8]) -> hmac::Hmac<sha2::Sha256> {
        let mut m = self.0.clone();
        m.update(&challenge.to_le_bytes());
        m.update(body);
        m
    }

    /// The tag of `body` (a frame's header and payload) under `challenge`: the first 16
    /// bytes of HMAC-SHA256(key, challenge as u64 LE || body).
    pub fn tag(&self, challenge: u64, body: &[u8]) -> [u8; TAG_LEN] {
        let full = self.keyed(challenge, body).finalize().into_bytes();
        let mut t = [0u8; TAG_LEN];
        t.copy_from_slice(&full[..TAG_LEN]);
        t
    }

    /// Whether `tag` is the tag of `body` under `challenge` (compared in constant time).
    pub fn verify(&self, challenge: u64, body: &[u8], tag: &[u8]) -> bool {
        self.keyed(challenge, body)
            .verify_truncated_left(tag)
            .is_ok()
    }
}

/// Whether the frame `buf` (already [`decode`]d) carries a valid tag of `mac` under the
/// session's `challenge` (see [`challenge_for`]).
pub fn authentic(buf: &[u8], mac: &Mac, challenge: u64) -> bool {
    let Some(body_len) = buf.len().checked_sub(TRAILER_LEN) else {
        return false;
    };
    let k = u16::from_le_bytes([buf[6], buf[7]]);
    mac.verify(
        challenge_for(k, challenge),
        &buf[..body_len],
        &buf[body_len..body_len + TAG_LEN],
    )
}

/// Writes `frame` with header `h` into `buf`, tagged with `mac` under the session's
/// `challenge` (a zero tag without a key); returns its length.
pub fn encode(
    h: &Header,
    frame: &Frame,
    mac: Option<&Mac>,
    challenge: u64,
    buf: &mut [u8; MAX_FRAME],
) -> usize {
    let mut w = W { b: buf, at: 0 };
    w.u32(MAGIC);
    w.u16(VERSION);
    w.u16(frame.kind());
    w.u32(h.session);
    w.u64(h.seq);
    w.u64(h.timestamp_us);
    match frame {
        Frame::Hello(p) => {
            w.u64(p.period_ns);
            w.u16(p.motors);
            w.u16(p.flags);
            w.u32(0);
            w.f64s(&[p.w_min, p.w_max]);
        }
        Frame::HelloAck(p) => {
            w.u16(p.motors);
            w.u16(0);
            w.u32(p.provides);
            w.u64(p.challenge);
        }
        Frame::Command(p) => {
            w.u16(p.flags);
            w.u16(4);
            w.u32(p.period_us);
            w.f64s(&p.omega);
            for f in p.fractions {
                w.put(&f.to_le_bytes());
            }
        }
        Frame::State(p) => {
            w.u64(p.ack);
            w.u32(p.mask);
            w.u32(p.flags);
            w.f64s(&p.pos);
            w.f64s(&p.vel);
            w.f64s(&p.quat);
            w.f64s(&p.body_rates);
            w.f64s(&p.accel);
            w.f64s(&p.motors);
            w.f64s(&p.euler);
            w.f64s(&p.euler_rates);
        }
        Frame::Bye => {}
    }
    let n = w.at;
    let tag = match mac {
        Some(m) => m.tag(
            challenge_for(frame.kind(), challenge),
            w.b.get(..n).unwrap_or_default(),
        ),
        None => [0; TAG_LEN],
    };
    w.put(&tag);
    let n = w.at;
    let crc = crc32fast::hash(w.b.get(..n).unwrap_or_default());
    w.u32(crc);
    w.at
}

/// Decodes one datagram: magic, version, a known kind at its exact length, and the CRC
/// over everything before it; neither the tag ([`authentic`]) nor the payload's values
/// are judged here.
pub fn decode(buf: &[u8]) -> Result<(Header, Frame), DecodeError> {
    if buf.len() < HEADER_LEN + TRAILER_LEN {
        return Err(DecodeError::Short(buf.len()));
    }
    let mut r = R { b: buf, at: 0 };
    let magic = r.u32();
    if magic != MAGIC {
        return Err(DecodeError::Magic(magic));
    }
    let version = r.u16();
    if version != VERSION {
        return Err(DecodeError::Version(version));
    }
    let k = r.u16();
    let want = frame_len(k).ok_or(DecodeError::Kind(k))?;
    if buf.len() != want {
        return Err(DecodeError::Length {
            kind: k,
            len: buf.len(),
            want,
        });
    }
    let body = want - CRC_LEN;
    let crc = u32::from_le_bytes(buf[body..].try_into().map_err(|_| DecodeError::Crc)?);
    if crc32fast::hash(&buf[..body]) != crc {
        return Err(DecodeError::Crc);
    }
    let h = Header {
        session: r.u32(),
        seq: r.u64(),
        timestamp_us: r.u64(),
    };
    let f = match k {
        kind::HELLO => {
            let period_ns = r.u64();
            let motors = r.u16();
            let flags = r.u16();
            let _ = r.u32();
            Frame::Hello(Hello {
                period_ns,
                motors,
                flags,
                w_min: r.f64(),
                w_max: r.f64(),
            })
        }
        kind::HELLO_ACK => {
            let motors = r.u16();
            let _ = r.u16();
            let provides = r.u32();
            Frame::HelloAck(HelloAck {
                motors,
                provides,
                challenge: r.u64(),
            })
        }
        kind::COMMAND => {
            let flags = r.u16();
            let _motors = r.u16();
            let period_us = r.u32();
            let omega = r.f64s();
            let fractions = std::array::from_fn(|_| f32::from_le_bytes(r.take()));
            Frame::Command(Command {
                flags,
                period_us,
                omega,
                fractions,
            })
        }
        kind::STATE => Frame::State(State {
            ack: r.u64(),
            mask: r.u32(),
            flags: r.u32(),
            pos: r.f64s(),
            vel: r.f64s(),
            quat: r.f64s(),
            body_rates: r.f64s(),
            accel: r.f64s(),
            motors: r.f64s(),
            euler: r.f64s(),
            euler_rates: r.f64s(),
        }),
        _ => Frame::Bye,
    };
    Ok((h, f))
}

/// What [`Receiver::offer`] made of a datagram.
// A verdict lives on the stack for one datagram; boxing the frame would allocate per step.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// A new frame of this session, newer than any before.
    Accepted(Header, Frame),
    /// Not a frame (counted in `bad`).
    Bad(DecodeError),
    /// A frame whose tag does not verify under the link key (counted in
    /// `unauthenticated`): forged, of another key, or of another challenge.
    Unauthenticated,
    /// A frame of another session (counted in `bad`).
    OtherSession(u32),
    /// The seq of the newest frame again (counted in `duplicate`).
    Duplicate,
    /// Older than the newest frame (counted in `out_of_order`).
    OutOfOrder,
}

/// One end's filter for the frames it receives: decodes, verifies the tag (with a key),
/// keeps only its session, and passes each seq at most once, newest only; counts what it
/// drops in [`LinkStats`].
#[derive(Debug, Clone, Default)]
pub struct Receiver {
    /// The session accepted.
    pub session: u32,
    /// The session's challenge (the vehicle's, from its HELLO_ACK; 0 before).
    pub challenge: u64,
    mac: Option<Mac>,
    last_seq: Option<u64>,
    /// `received`, `bad`, `unauthenticated`, `duplicate`, `out_of_order`.
    pub stats: LinkStats,
}

impl Receiver {
    /// A filter for `session`, verifying tags with `mac` (none: tags are not checked).
    pub fn new(session: u32, mac: Option<Mac>) -> Self {
        Receiver {
            session,
            mac,
            ..Default::default()
        }
    }

    /// Whether this filter checks tags.
    pub fn authenticates(&self) -> bool {
        self.mac.is_some()
    }

    /// The seq of the newest frame accepted.
    pub fn last_seq(&self) -> Option<u64> {
        self.last_seq
    }

    /// Judges one datagram and counts it.
    pub fn offer(&mut self, buf: &[u8]) -> Verdict {
        let (h, f) = match decode(buf) {
            Ok(x) => x,
            Err(e) => {
                self.stats.bad += 1;
                return Verdict::Bad(e);
            }
        };
        if let Some(m) = &self.mac {
            if !authentic(buf, m, self.challenge) {
                self.stats.unauthenticated += 1;
                return Verdict::Unauthenticated;
            }
        }
        if h.session != self.session {
            self.stats.bad += 1;
            return Verdict::OtherSession(h.session);
        }
        match self.last_seq {
            Some(l) if h.seq == l => {
                self.stats.duplicate += 1;
                Verdict::Duplicate
            }
            Some(l) if h.seq < l => {
                self.stats.out_of_order += 1;
                Verdict::OutOfOrder
            }
            _ => {
                self.last_seq = Some(h.seq);
                self.stats.received += 1;
                Verdict::Accepted(h, f)
            }
        }
    }
}
