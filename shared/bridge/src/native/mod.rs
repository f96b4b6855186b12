//! The rig's native protocol over UDP, for custom hardware (docs/bridges.md, "Native
//! protocol").
//!
//! Little-endian frames with a magic, version, session, seq, timestamp, a MAC keyed with
//! the link key and a CRC-32 ([`wire`]). [`NativeBridge`] is the rig's end: HELLO until HELLO_ACK at setup, then one
//! COMMAND per step and the vehicle's STATE back, converted to a [`PlantState`] with
//! [`quadrig::frames`] ([`StateMerge`]: a field the vehicle did not measure keeps its last
//! value). Loss is tolerated: silence is counted and held ([`LinkWatch`]), never an
//! error. [`serve`] is the vehicle's end around the built-in simulator (`plant-native-sim`
//! is a thin shell around it); `tests/python/native_client.py` is the reference vehicle
//! in Python.

mod serve;
pub mod wire;

pub use serve::{serve, ServeOptions, ServeReport};

use super::{
    poll, resolve, udp_to, BridgeOptions, BridgeSetupError, LinkWatch, SetupRtt, SETUP_EXCHANGES,
};
use quadrig::bridge::BridgeConfig;
use quadrig::config::RunConfig;
use quadrig::frames;
use quadrig::model::Airframe;
use quadrig::node::{BackendError, Flight, LinkStats, PlantBackend};
use quadrig_msg::{flags, MotorCmd, PlantState};
use quadrig_runtime::clock::now_ns;
use quadrig_runtime::signals::termination_requested;
use std::net::{SocketAddr, UdpSocket};
use wire::{
    cmd_flags, mask, Command, Frame, Header, Hello, Mac, Receiver, State, Verdict, MAX_FRAME,
};

/// The fields the controller needs: position, velocity, attitude, rates.
const NEEDED: [u32; 4] = [
    mask::POS,
    mask::VEL,
    mask::QUAT | mask::EULER,
    mask::BODY_RATES | mask::EULER_RATES,
];

/// Builds the rig's [`PlantState`] from the vehicle's STATE frames: each field from the
/// newest frame that carried it (pure: no socket, no clock).
#[derive(Debug, Clone, Default)]
pub struct StateMerge {
    held: PlantState,
    /// STATE frames that lacked a field the controller needs (position, velocity,
    /// attitude or rates); the field was held.
    pub incomplete: u64,
}

/// The rig's ZYX Euler angles of a quaternion `(w, x, y, z)` (body FLU -> world ENU), via
/// the rotation matrix; `None` if it is not finite or has zero norm.
pub fn enu_quaternion_to_euler(q: [f64; 4]) -> Option<[f64; 3]> {
    let q = nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]);
    let n = q.norm();
    if !n.is_finite() || n < 1e-9 {
        return None;
    }
    let r = nalgebra::UnitQuaternion::from_quaternion(q).to_rotation_matrix();
    Some(frames::matrix_to_euler(r.matrix()))
}

/// The quaternion `(w, x, y, z)`, `w >= 0`, of the rig's Euler angles (body FLU -> world
/// ENU): the inverse of [`enu_quaternion_to_euler`].
pub fn euler_to_enu_quaternion(e: [f64; 3]) -> [f64; 4] {
    let r = nalgebra::Rotation3::from_matrix_unchecked(frames::euler_to_matrix(e));
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&r);
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.w, s * q.i, s * q.j, s * q.k]
}

impl StateMerge {
    /// The state after the frame `s`; `commanded` stands in for motor speeds the vehicle
    /// did not measure.
    pub fn apply(&mut self, s: &State, commanded: &[f64; 4]) -> PlantState {
        let m = s.mask;
        let mut have = 0;
        let x = &mut self.held;
        if m & mask::POS != 0 {
            x.pos = s.pos;
            have |= mask::POS;
        }
        if m & mask::VEL != 0 {
            x.vel = s.vel;
            have |= mask::VEL;
        }
        if m & mask::EULER != 0 {
            x.euler = s.euler;
            have |= mask::EULER;
        } else if let Some(e) = (m & mask::QUAT != 0)
            .then(|| enu_quaternion_to_euler(s.quat))
            .flatten()
        {
            x.euler = e;
            have |= mask::QUAT;
        }
        match (m & mask::BODY_RATES != 0, m & mask::EULER_RATES != 0) {
            (true, true) => {
                x.body_rates = s.body_rates;
                x.euler_rates = s.euler_rates;
            }
            (true, false) => {
                x.body_rates = s.body_rates;
                x.euler_rates = frames::body_to_euler_rates(x.euler, s.body_rates);
            }
            (false, true) => {
                x.euler_rates = s.euler_rates;
                x.body_rates = frames::euler_to_body_rates(x.euler, s.euler_rates);
            }
            (false, false) => {}
        }
        have |= m & (mask::BODY_RATES | mask::EULER_RATES);
        x.motor_speeds = if m & mask::MOTORS != 0 {
            s.motors
        } else {
            *commanded
        };
        x.flags = s.flags & (flags::ON_GROUND | flags::CRASHED);
        if NEEDED.iter().any(|n| have & n == 0) {
            self.incomplete += 1;
        }
        *x
    }
}

/// A session id: random (/dev/urandom), not zero.
fn new_session() -> Result<u32, BridgeSetupError> {
    let v = crate::key::random_u64().map_err(|e| BridgeSetupError::Config {
        backend: "native",
        what: e.to_string(),
    })?;
    Ok((v as u32).max(1))
}

/// Refuses an unauthenticated link to anything but loopback, and says so on stderr.
pub(crate) fn check_unauthenticated(
    backend: &'static str,
    remote: SocketAddr,
) -> Result<(), BridgeSetupError> {
    if !remote.ip().is_loopback() {
        return Err(BridgeSetupError::Config {
            backend,
            what: format!(
                "--link-auth none is allowed on loopback only, and {remote} is not: give the \
                 link key ({}, {} or --link-key-file) and leave --link-auth at key",
                crate::key::ENV,
                crate::key::ENV_FILE
            ),
        });
    }
    eprintln!(
        "{backend}: WARNING: the link to {remote} is unauthenticated (--link-auth none): any \
         process on this host can command the vehicle and forge its states"
    );
    Ok(())
}

/// The plant as a vehicle speaking the native protocol over UDP.
pub struct NativeBridge {
    sock: UdpSocket,
    remote: SocketAddr,
    mac: Option<Mac>,
    challenge: u64,
    opts: BridgeOptions,
    flight: Flight,
    session: u32,
    seq: u64,
    period_us: u32,
    bridge: BridgeConfig,
    airframe: Airframe,
    fractions: bool,
    rx: Receiver,
    watch: LinkWatch,
    merge: StateMerge,
    since_ns: Option<u64>,
    sent: u64,
    resent: u64,
    setup: SetupRtt,
    first_state_us: u64,
    tx: [u8; MAX_FRAME],
    buf: [u8; MAX_FRAME + 64],
}

impl NativeBridge {
    /// Opens a session with the vehicle at `addr` (`HOST:PORT`): HELLO every 100 ms until
    /// its HELLO_ACK, for at most the connect timeout.
    pub fn connect(
        addr: &str,
        cfg: &RunConfig,
        opts: &BridgeOptions,
    ) -> Result<Self, BridgeSetupError> {
        let bad_cfg = |what: String| BridgeSetupError::Config {
            backend: "native",
            what,
        };
        // Fractions need a finite motor range (an ideal actuator has none: they go out 0).
        let fractions = cfg.bridge.validate(&cfg.airframe).is_ok();
        let remote = resolve(addr, addr)?;
        let mac = opts.key.as_ref().map(Mac::new);
        if mac.is_none() {
            check_unauthenticated("native", remote)?;
        }
        let sock = udp_to(addr, remote)?;
        let period_ns = (1e9 / cfg.sim.rate_hz).round() as u64;
        let session = new_session()?;
        let mut b = NativeBridge {
            sock,
            remote,
            mac: mac.clone(),
            challenge: 0,
            opts: *opts,
            flight: Flight::lockstep(period_ns),
            session,
            seq: 0,
            period_us: u32::try_from(period_ns / 1000).unwrap_or(u32::MAX),
            bridge: cfg.bridge,
            airframe: cfg.airframe.clone(),
            fractions,
            rx: Receiver::new(session, mac),
            watch: LinkWatch::new(opts.link_timeout),
            merge: StateMerge::default(),
            since_ns: None,
            sent: 0,
            resent: 0,
            setup: SetupRtt::default(),
            first_state_us: 0,
            tx: [0; MAX_FRAME],
            buf: [0; MAX_FRAME + 64],
        };
        let hello = Frame::Hello(Hello {
            period_ns,
            motors: 4,
            flags: cmd_flags::LOCKSTEP,
            w_min: cfg.airframe.motor.w_min,
            w_max: cfg.airframe.motor.w_max,
        });
        let end = now_ns().saturating_add(opts.connect_timeout.as_nanos() as u64);
        let no_peer = || BridgeSetupError::NoPeer {
            backend: "native",
            addr: addr.into(),
            secs: opts.connect_timeout.as_secs_f64(),
        };
        b.seq = 1;
        let mut next_hello = 0;
        loop {
            let now = now_ns();
            if now >= end || termination_requested() {
                return Err(no_peer());
            }
            if now >= next_hello {
                b.send(&hello);
                next_hello = now + 100_000_000;
            }
            let until = next_hello.min(end).max(now + 1_000_000);
            match b.recv(until) {
                Some((_, Frame::HelloAck(a))) if a.motors == 4 => {
                    // Every later frame of the session, either way, is tagged under it.
                    b.challenge = a.challenge;
                    b.rx.challenge = a.challenge;
                    return Ok(b);
                }
                Some((_, Frame::HelloAck(a))) => {
                    return Err(bad_cfg(format!(
                        "the vehicle has {} motors; the rig commands 4",
                        a.motors
                    )))
                }
                _ => {}
            }
        }
    }

    /// Frames the vehicle sent that lacked a field the controller needs.
    pub fn incomplete(&self) -> u64 {
        self.merge.incomplete
    }

    fn send(&mut self, f: &Frame) {
        let h = Header {
            session: self.session,
            seq: self.seq,
            timestamp_us: now_ns() / 1000,
        };
        let n = wire::encode(&h, f, self.mac.as_ref(), self.challenge, &mut self.tx);
        // A failed send is loss like any other: the link watch sees the silence.
        let _ = self.sock.send(&self.tx[..n]);
        self.sent += 1;
    }

    /// The next accepted frame before the monotonic clock reaches `until_ns`, `None` on
    /// silence (or a socket error: loss like any other, for the link watch to judge).
    fn recv(&mut self, until_ns: u64) -> Option<(Header, Frame)> {
        loop {
            let n = poll::recv_until(&self.sock, &mut self.buf, until_ns).ok()??;
            if let Verdict::Accepted(h, f) = self.rx.offer(&self.buf[..n.min(MAX_FRAME + 64)]) {
                return Some((h, f));
            }
        }
    }
}

impl PlantBackend for NativeBridge {
    /// Times [`SETUP_EXCHANGES`] round trips of an INITIAL command (the vehicle reports
    /// its state without stepping); the first answer is the first state. In realtime a
    /// round trip (p90) longer than the plant's slot is refused unless stale steps are
    /// accepted.
    fn begin(
        &mut self,
        flight: &Flight,
        keepalive: &mut dyn FnMut() -> bool,
    ) -> Result<(), BackendError> {
        self.flight = *flight;
        let begun = now_ns();
        let frame = Frame::Command(Command {
            flags: cmd_flags::INITIAL
                | if flight.lockstep {
                    cmd_flags::LOCKSTEP
                } else {
                    0
                },
            period_us: self.period_us,
            omega: [0.0; 4],
            fractions: [0.0; 16],
        });
        for _ in 0..SETUP_EXCHANGES {
            if !keepalive() {
                return Err(BackendError::Stopped);
            }
            self.seq += 1;
            let want = self.seq;
            let sent = now_ns();
            self.send(&frame);
            let until = sent.saturating_add(self.opts.link_timeout.as_nanos() as u64);
            let answered = loop {
                match self.recv(until) {
                    Some((_, Frame::State(s))) if s.ack >= want => break true,
                    Some(_) => {}
                    None => break false,
                }
            };
            if !answered {
                break;
            }
            let now = now_ns();
            if self.setup.is_empty() {
                self.first_state_us = now.saturating_sub(begun) / 1000;
            }
            self.setup.push((now.saturating_sub(sent) / 1000).max(1));
        }
        self.setup.judge("native", flight, self.opts.accept_stale)
    }

    fn step(&mut self, cmd: Option<&MotorCmd>) -> Result<PlantState, BackendError> {
        let start = now_ns();
        let since = *self.since_ns.get_or_insert(start);
        let lockstep = self.flight.lockstep;
        let armed = cmd.is_some_and(|c| c.flags & flags::CMD_EXPIRED == 0);
        let omega = match cmd {
            Some(c) if armed => c.omega,
            _ => [0.0; 4],
        };
        let mut f = if armed { cmd_flags::ARMED } else { 0 };
        if lockstep {
            f |= cmd_flags::LOCKSTEP;
        }
        if cmd.is_none() {
            f |= cmd_flags::INITIAL;
        }
        let mut fractions = [0f32; 16];
        if armed && self.fractions {
            let out = self.bridge.outputs(&self.airframe, &omega);
            for (d, s) in fractions.iter_mut().zip(out) {
                *d = s as f32;
            }
        }
        let frame = Frame::Command(Command {
            flags: f,
            period_us: self.period_us,
            omega,
            fractions,
        });
        self.seq += 1;
        let want = self.seq;
        self.send(&frame);
        if lockstep {
            // Timed in lockstep only, where the awaited state answers this command.
            self.watch.sent(start);
        }
        // Realtime: within the plant's slot; lockstep: on to the link timeout, re-sending
        // the command (same seq) four times per step timeout.
        let end = self
            .opts
            .step_until(&self.flight, now_ns(), self.watch.is_lost());
        let resend_every = (self.opts.step_timeout.as_nanos() as u64 / 4).max(1_000_000);
        let mut next_resend = start.saturating_add(resend_every);
        let mut late: Option<(Header, State)> = None;
        loop {
            let now = now_ns();
            if now >= end || termination_requested() {
                break;
            }
            if lockstep && now >= next_resend {
                self.send(&frame);
                self.resent += 1;
                next_resend = now.saturating_add(resend_every);
            }
            let until = if lockstep { end.min(next_resend) } else { end };
            match self.recv(until) {
                Some((h, Frame::State(s))) if s.ack >= want => {
                    let mut x = self.merge.apply(&s, &omega);
                    x.header.tick = h.timestamp_us;
                    return Ok(self.watch.fresh(now_ns(), x));
                }
                Some((h, Frame::State(s))) => late = Some((h, s)),
                Some((_, Frame::Bye)) => {
                    self.watch.close();
                    break;
                }
                _ => {}
            }
        }
        match late {
            // Realtime flies on with the newest state, even one that answers an older
            // command; lockstep only with the answer to this one.
            Some((h, s)) if !lockstep && !self.watch.is_lost() => {
                let mut x = self.merge.apply(&s, &omega);
                x.header.tick = h.timestamp_us;
                Ok(self.watch.fresh(now_ns(), x))
            }
            _ => Ok(self.watch.missing(now_ns(), since)),
        }
    }

    fn link(&self) -> Option<LinkStats> {
        let r = &self.rx.stats;
        let (n, p50, p90) = self.setup.summary();
        Some(LinkStats {
            sent: self.sent,
            received: r.received,
            bad: r.bad,
            unauthenticated: r.unauthenticated,
            duplicate: r.duplicate,
            out_of_order: r.out_of_order,
            resent: self.resent,
            first_state_us: self.first_state_us,
            setup_rtt_count: n,
            setup_rtt_p50_us: p50,
            setup_rtt_p90_us: p90,
            ..self.watch.report()
        })
    }

    fn describe(&self) -> String {
        format!("native udp:{}", self.remote)
    }
}

impl Drop for NativeBridge {
    fn drop(&mut self) {
        self.seq += 1;
        self.send(&Frame::Bye);
        if let Some(s) = self.link() {
            eprintln!(
                "{}: sent {} (resent {}), received {}, fresh {}, missing {}, bad {}, \
                 unauthenticated {}, duplicate {}, out of order {}, incomplete {}, lost {}, \
                 max gap {} us",
                self.describe(),
                s.sent,
                s.resent,
                s.received,
                s.fresh,
                s.missing,
                s.bad,
                s.unauthenticated,
                s.duplicate,
                s.out_of_order,
                self.merge.incomplete,
                s.lost,
                s.max_gap_us
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unauthenticated_link_is_refused_off_loopback_naming_the_option() {
        let cfg = RunConfig::defaults(Airframe::hummingbird());
        let opts = BridgeOptions::default();
        assert!(opts.key.is_none());
        // A documentation address (TEST-NET-1): refused before any socket is opened.
        let e = NativeBridge::connect("192.0.2.1:9100", &cfg, &opts)
            .err()
            .expect("refused")
            .to_string();
        assert!(
            e.contains("--link-auth none") && e.contains("loopback"),
            "{e}"
        );
        assert!(check_unauthenticated("native", "127.0.0.1:9".parse().unwrap()).is_ok());
        assert!(check_unauthenticated("native", "[::1]:9".parse().unwrap()).is_ok());
    }
}
