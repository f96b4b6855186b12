//! A plant backend over UDP: the bridge a hardware rig or an external simulator plugs into.
//!
//! `plant-proc --backend udp:HOST:PORT` sends, each cycle, one datagram with the motor
//! command and waits (bounded) for one datagram with the resulting state. The bytes are
//! the `#[repr(C)]` topic types themselves, native endianness (both ends on one machine
//! or one architecture):
//!
//! | datagram | bytes |
//! |----------|-------|
//! | request  | [`FrameHeader`] `{magic, kind = INIT (k = 0) or STEP, tick}` + [`MotorCmd`] (zero for INIT) |
//! | reply    | [`FrameHeader`] `{magic, kind = STATE, tick}` + [`PlantState`] |
//!
//! [`serve`] is the other end, running the built-in simulator: `plant-udp-sim` is a thin
//! shell around it, useful as a stand-in for hardware and in the tests.

use super::BridgeSetupError;
use crate::signals::termination_requested;
use crate::wire::Wire;
use quadrig::msg::{MotorCmd, PlantState};
use quadrig::node::{BackendError, PlantBackend};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// `QRG1`.
pub const MAGIC: u32 = 0x5152_4731;
/// Request: report the initial state (cycle 0); the far end resets.
pub const INIT: u32 = 0;
/// Request: apply the command for one period.
pub const STEP: u32 = 1;
/// Reply: a state.
pub const STATE: u32 = 2;

/// The header of every datagram.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[repr(C)]
pub struct FrameHeader {
    /// [`MAGIC`].
    pub magic: u32,
    /// [`INIT`], [`STEP`] or [`STATE`].
    pub kind: u32,
    /// The cycle this frame belongs to.
    pub tick: u64,
}

const HDR: usize = core::mem::size_of::<FrameHeader>();
const REQ: usize = HDR + core::mem::size_of::<MotorCmd>();
const REP: usize = HDR + core::mem::size_of::<PlantState>();

/// Bytes of a request datagram.
pub const REQUEST_LEN: usize = REQ;
/// Bytes of a reply datagram.
pub const REPLY_LEN: usize = REP;

fn put_header(buf: &mut [u8; HDR], h: FrameHeader) {
    buf[0..4].copy_from_slice(&h.magic.to_ne_bytes());
    buf[4..8].copy_from_slice(&h.kind.to_ne_bytes());
    buf[8..16].copy_from_slice(&h.tick.to_ne_bytes());
}

/// The header of a datagram, `None` if it is shorter than a header or its magic is not
/// [`MAGIC`].
pub fn decode_header(buf: &[u8]) -> Option<FrameHeader> {
    let h = FrameHeader {
        magic: u32::from_ne_bytes(buf.get(0..4)?.try_into().ok()?),
        kind: u32::from_ne_bytes(buf.get(4..8)?.try_into().ok()?),
        tick: u64::from_ne_bytes(buf.get(8..16)?.try_into().ok()?),
    };
    (h.magic == MAGIC).then_some(h)
}

/// Writes a request (`kind` [`INIT`] or [`STEP`], for `tick`) into `buf`.
pub fn encode_request(buf: &mut [u8; REQ], kind: u32, tick: u64, cmd: &MotorCmd) {
    let (hdr, body) = buf.split_at_mut(HDR);
    if let Ok(hdr) = <&mut [u8; HDR]>::try_from(hdr) {
        put_header(
            hdr,
            FrameHeader {
                magic: MAGIC,
                kind,
                tick,
            },
        );
    }
    body.copy_from_slice(cmd.bytes());
}

/// Decodes a request datagram: exactly [`REQUEST_LEN`] bytes, the magic, kind [`INIT`] or
/// [`STEP`]; anything else is `None` (the far end drops it).
pub fn decode_request(buf: &[u8]) -> Option<(FrameHeader, MotorCmd)> {
    let h = decode_header(buf)?;
    if buf.len() != REQ || (h.kind != INIT && h.kind != STEP) {
        return None;
    }
    Some((h, MotorCmd::from_bytes(buf.get(HDR..REQ)?)?))
}

/// Writes a STATE reply for `tick` into `buf`.
pub fn encode_reply(buf: &mut [u8; REP], tick: u64, state: &PlantState) {
    let (hdr, body) = buf.split_at_mut(HDR);
    if let Ok(hdr) = <&mut [u8; HDR]>::try_from(hdr) {
        put_header(
            hdr,
            FrameHeader {
                magic: MAGIC,
                kind: STATE,
                tick,
            },
        );
    }
    body.copy_from_slice(state.bytes());
}

/// Decodes a reply datagram: exactly [`REPLY_LEN`] bytes, the magic, kind [`STATE`] and
/// the awaited `tick`; anything else (a late reply to an earlier request, a stray
/// datagram) is `None`. The state's values are not judged here: the controller rejects a
/// non-finite one.
pub fn decode_reply(buf: &[u8], want: u64) -> Option<PlantState> {
    let h = decode_header(buf)?;
    if h.kind != STATE || h.tick != want || buf.len() != REP {
        return None;
    }
    PlantState::from_bytes(buf.get(HDR..REP)?)
}

/// The plant as a remote over UDP.
pub struct NativeBridge {
    sock: UdpSocket,
    timeout: Duration,
    tick: u64,
    req: [u8; REQ],
    rep: [u8; REP + 16],
}

impl NativeBridge {
    /// Connects to `addr` (`HOST:PORT`); each step waits at most the step timeout for the
    /// reply.
    pub fn connect(
        addr: &str,
        _cfg: &quadrig::config::RunConfig,
        opts: &super::BridgeOptions,
    ) -> Result<Self, BridgeSetupError> {
        let timeout = opts.step_timeout;
        use std::net::ToSocketAddrs;
        let remote: SocketAddr = addr
            .to_socket_addrs()
            .ok()
            .and_then(|mut a| a.next())
            .ok_or_else(|| BridgeSetupError::Address(addr.into()))?;
        let sock_err = |source| BridgeSetupError::Socket {
            addr: addr.into(),
            source,
        };
        let local = if remote.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        };
        let sock = UdpSocket::bind(local).map_err(sock_err)?;
        sock.connect(remote).map_err(sock_err)?;
        Ok(NativeBridge {
            sock,
            timeout,
            tick: 0,
            req: [0; REQ],
            rep: [0; REP + 16],
        })
    }
}

impl PlantBackend for NativeBridge {
    fn step(&mut self, cmd: Option<&MotorCmd>) -> Result<PlantState, BackendError> {
        let kind = if cmd.is_some() { STEP } else { INIT };
        if cmd.is_none() {
            self.tick = 0;
        }
        let want = if cmd.is_some() {
            self.tick.wrapping_add(1)
        } else {
            0
        };
        let zero = MotorCmd::default();
        encode_request(&mut self.req, kind, want, cmd.unwrap_or(&zero));
        let link = |e: std::io::Error| BackendError::Link(e.to_string());
        self.sock.send(&self.req).map_err(link)?;
        let end = Instant::now()
            .checked_add(self.timeout)
            .ok_or_else(|| BackendError::Link(format!("timeout {:?} too long", self.timeout)))?;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            if left.is_zero() || termination_requested() {
                return Err(BackendError::Timeout(self.timeout.as_micros() as u64));
            }
            self.sock.set_read_timeout(Some(left)).map_err(link)?;
            let n = match self.sock.recv(&mut self.rep) {
                Ok(n) => n,
                Err(e) if matches!(e.kind(), std::io::ErrorKind::Interrupted) => continue,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    continue
                }
                Err(e) => return Err(link(e)),
            };
            // A late reply to an earlier request is dropped.
            let Some(s) = decode_reply(&self.rep[..n.min(self.rep.len())], want) else {
                continue;
            };
            self.tick = want;
            return Ok(s);
        }
    }
}

/// Serves the plant over UDP on `sock` with `make` building a fresh backend at each INIT,
/// until the termination flag is set or nothing arrives for `idle`. Returns the number of
/// requests served.
pub fn serve<B: PlantBackend>(
    sock: &UdpSocket,
    mut make: impl FnMut() -> B,
    idle: Duration,
) -> std::io::Result<u64> {
    let mut backend: Option<B> = None;
    let mut req = [0u8; REQ + 16];
    let mut rep = [0u8; REP];
    let mut served = 0;
    let mut last = Instant::now();
    sock.set_read_timeout(Some(Duration::from_millis(100)))?;
    while !termination_requested() && last.elapsed() < idle {
        let (n, from) = match sock.recv_from(&mut req) {
            Ok(x) => x,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) =>
            {
                continue
            }
            Err(e) => return Err(e),
        };
        last = Instant::now();
        let Some((h, cmd)) = decode_request(&req[..n.min(req.len())]) else {
            continue;
        };
        if h.kind == INIT {
            backend = Some(make());
        }
        let Some(b) = backend.as_mut() else {
            continue;
        };
        let state = match b.step(if h.kind == INIT { None } else { Some(&cmd) }) {
            Ok(s) => s,
            Err(_) => continue,
        };
        encode_reply(&mut rep, h.tick, &state);
        sock.send_to(&rep, from)?;
        served += 1;
    }
    Ok(served)
}
