//! The vehicle's end of the native protocol around any [`PlantBackend`] (the built-in
//! simulator in `plant-native-sim`).
//!
//! The vehicle binds to the first session whose HELLO verifies and ignores every other
//! HELLO until that session ends: with a BYE, or after [`ServeOptions::session_timeout`]
//! without a frame of it. What it drops is counted in [`ServeReport`].

use super::euler_to_enu_quaternion;
use super::wire::{
    self, cmd_flags, mask, Frame, Header, HelloAck, Mac, Receiver, State, Verdict, MAX_FRAME,
};
use crate::key::LinkKey;
use quadrig::node::{LinkStats, PlantBackend};
use quadrig_msg::{flags, MotorCmd, PlantState};
use quadrig_runtime::clock::now_ns;
use quadrig_runtime::signals::termination_requested;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// What the simulator's STATEs carry: everything but the accelerometer, with the exact
/// Euler angles and rates beside the quaternion (so the rig's state is bit-identical).
const PROVIDES: u32 = mask::ALL & !mask::ACCEL;

/// The STATE frame of a simulator state answering command `ack`.
pub fn state_frame(ack: u64, x: &PlantState) -> State {
    State {
        ack,
        mask: PROVIDES,
        flags: x.flags & (flags::ON_GROUND | flags::CRASHED),
        pos: x.pos,
        vel: x.vel,
        quat: euler_to_enu_quaternion(x.euler),
        body_rates: x.body_rates,
        accel: [0.0; 3],
        motors: x.motor_speeds,
        euler: x.euler,
        euler_rates: x.euler_rates,
    }
}

/// How [`serve`] serves.
#[derive(Debug, Clone, Copy)]
pub struct ServeOptions {
    /// Stop after this long without a datagram.
    pub idle: Duration,
    /// A bound session without a frame of it for this long ends (another may bind).
    pub session_timeout: Duration,
    /// The link key; `None` serves unauthenticated (the caller keeps that to loopback).
    pub key: Option<LinkKey>,
}

/// What [`serve`] did: commands applied, sessions bound, and the frames it dropped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ServeReport {
    /// COMMANDs applied (the vehicle stepped or reported).
    pub commands: u64,
    /// Sessions bound.
    pub sessions: u64,
    /// Sessions that ended by their timeout (not a BYE).
    pub timed_out: u64,
    /// Frames whose tag did not verify (forged, or of another key or challenge); any
    /// kind, any sender.
    pub unauthenticated: u64,
    /// Authenticated HELLOs of another session while one was bound: ignored.
    pub ignored_hellos: u64,
    /// Authenticated HELLOs of a session already served (a replay): ignored.
    pub replayed_hellos: u64,
    /// Authenticated frames of no bound session, or of the bound one from another
    /// address.
    pub other_session: u64,
    /// Malformed datagrams (magic, version, kind, length or CRC).
    pub bad: u64,
    /// Repeats of the newest seq of the bound session (answered again, not applied).
    pub duplicate: u64,
    /// Frames of the bound session older than its newest (dropped).
    pub out_of_order: u64,
}

/// Sessions served, remembered so that their HELLOs cannot bind again.
const REMEMBERED: usize = 64;

/// The bound session.
struct Bound<B> {
    /// Its session and seq filter (the tags are verified before it).
    rx: Receiver,
    /// The challenge sent in its HELLO_ACK.
    challenge: u64,
    mac: Option<Mac>,
    peer: SocketAddr,
    backend: B,
    /// When it last had a new frame.
    last: Instant,
}

/// Serves the vehicle `make` builds (a fresh one per session) on `sock` until the
/// termination flag is set or nothing arrives for `opts.idle`. The first HELLO that
/// verifies binds its session and resets the vehicle; it is answered with a HELLO_ACK
/// carrying a random challenge. Each new COMMAND of the session steps the vehicle one
/// period (an INITIAL one only reports it) and is answered with a STATE; a repeated
/// COMMAND or HELLO is answered again with the last reply, without stepping. Every other
/// HELLO is ignored until the session ends (BYE or `opts.session_timeout`).
pub fn serve<B: PlantBackend>(
    sock: &UdpSocket,
    mut make: impl FnMut() -> B,
    opts: &ServeOptions,
) -> std::io::Result<ServeReport> {
    let mac = opts.key.as_ref().map(Mac::new);
    let mut rep = ServeReport::default();
    let mut bound: Option<Bound<B>> = None;
    let mut served: Vec<u32> = Vec::with_capacity(REMEMBERED);
    let mut seq: u64 = 0;
    let mut buf = [0u8; MAX_FRAME + 64];
    let mut reply = [0u8; MAX_FRAME];
    let mut reply_len = 0;
    let mut last = Instant::now();
    sock.set_read_timeout(Some(Duration::from_millis(100)))?;
    // Adds an ended session's seq counters to the report.
    fn settle(rep: &mut ServeReport, s: &LinkStats) {
        rep.duplicate += s.duplicate;
        rep.out_of_order += s.out_of_order;
    }
    while !termination_requested() && last.elapsed() < opts.idle {
        if let Some(b) = bound.take() {
            if b.last.elapsed() >= opts.session_timeout {
                settle(&mut rep, &b.rx.stats);
                rep.timed_out += 1;
            } else {
                bound = Some(b);
            }
        }
        let (n, from) = match sock.recv_from(&mut buf) {
            Ok(x) => x,
            Err(e) if crate::recv_timed_out(&e) => continue,
            Err(e) => return Err(e),
        };
        last = Instant::now();
        let d = &buf[..n.min(buf.len())];
        let (h, f) = match wire::decode(d) {
            Ok(x) => x,
            Err(_) => {
                rep.bad += 1;
                continue;
            }
        };
        let challenge = bound.as_ref().map_or(0, |b| b.challenge);
        if let Some(m) = &mac {
            if !wire::authentic(d, m, challenge) {
                rep.unauthenticated += 1;
                continue;
            }
        }
        // Authenticated from here on (or no key).
        let Some(b) = bound
            .as_mut()
            .filter(|b| b.rx.session == h.session && b.peer == from)
        else {
            match (&bound, f) {
                (Some(_), Frame::Hello(_)) => rep.ignored_hellos += 1,
                (None, Frame::Hello(_)) if served.contains(&h.session) => rep.replayed_hellos += 1,
                (None, Frame::Hello(_)) => {
                    let challenge = crate::key::random_u64()
                        .map_err(|e| std::io::Error::other(e.to_string()))?;
                    if served.len() == REMEMBERED {
                        served.remove(0);
                    }
                    served.push(h.session);
                    rep.sessions += 1;
                    reply_len = 0;
                    bound = Some(Bound {
                        rx: Receiver::new(h.session, None),
                        challenge,
                        mac: mac.clone(),
                        peer: from,
                        backend: make(),
                        last: Instant::now(),
                    });
                    // Judged below as the session's first frame.
                    if let Some(b) = bound.as_mut() {
                        answer(
                            b,
                            d,
                            from,
                            &mut rep,
                            &mut seq,
                            &mut reply,
                            &mut reply_len,
                            sock,
                        )?;
                    }
                }
                _ => rep.other_session += 1,
            }
            continue;
        };
        if answer(
            b,
            d,
            from,
            &mut rep,
            &mut seq,
            &mut reply,
            &mut reply_len,
            sock,
        )? {
            if let Some(b) = bound.take() {
                settle(&mut rep, &b.rx.stats);
            }
        }
    }
    if let Some(b) = bound.take() {
        settle(&mut rep, &b.rx.stats);
    }
    Ok(rep)
}

/// Judges one authenticated datagram of the bound session, applies it and answers;
/// `true` when it ended the session (BYE).
#[allow(clippy::too_many_arguments)]
fn answer<B: PlantBackend>(
    b: &mut Bound<B>,
    d: &[u8],
    from: SocketAddr,
    rep: &mut ServeReport,
    seq: &mut u64,
    reply: &mut [u8; MAX_FRAME],
    reply_len: &mut usize,
    sock: &UdpSocket,
) -> std::io::Result<bool> {
    let v = b.rx.offer(d);
    if matches!(v, Verdict::Accepted(..)) {
        b.last = Instant::now();
    }
    let f = match v {
        Verdict::Accepted(_, Frame::Hello(_)) => Frame::HelloAck(HelloAck {
            motors: 4,
            provides: PROVIDES,
            challenge: b.challenge,
        }),
        Verdict::Accepted(h, Frame::Command(c)) => {
            let x = if c.flags & cmd_flags::INITIAL != 0 {
                b.backend.step(None)
            } else {
                let omega = if c.flags & cmd_flags::ARMED != 0 {
                    c.omega
                } else {
                    [0.0; 4]
                };
                b.backend.step(Some(&MotorCmd {
                    omega,
                    ..Default::default()
                }))
            };
            match x {
                Ok(x) => {
                    rep.commands += 1;
                    Frame::State(state_frame(h.seq, &x))
                }
                Err(_) => return Ok(false),
            }
        }
        Verdict::Accepted(_, Frame::Bye) => return Ok(true),
        Verdict::Duplicate if *reply_len > 0 => {
            sock.send_to(&reply[..*reply_len], from)?;
            return Ok(false);
        }
        _ => return Ok(false),
    };
    *seq += 1;
    let h = Header {
        session: b.rx.session,
        seq: *seq,
        timestamp_us: now_ns() / 1000,
    };
    *reply_len = wire::encode(&h, &f, b.mac.as_ref(), b.challenge, reply);
    sock.send_to(&reply[..*reply_len], from)?;
    Ok(false)
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadrig::config::RunConfig;
    use quadrig::model::Airframe;
    use quadrig::node::PlantNode;
    use wire::{Command, Hello};

    /// A rig's end by hand: one session, its frames tagged with `mac`.
    struct Rig {
        sock: UdpSocket,
        session: u32,
        seq: u64,
        mac: Option<Mac>,
        challenge: u64,
    }

    impl Rig {
        fn new(to: SocketAddr, session: u32, key: Option<&LinkKey>) -> Self {
            let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
            sock.connect(to).unwrap();
            sock.set_read_timeout(Some(Duration::from_millis(150)))
                .unwrap();
            Rig {
                sock,
                session,
                seq: 0,
                mac: key.map(Mac::new),
                challenge: 0,
            }
        }

        fn send(&mut self, f: &Frame) {
            self.seq += 1;
            self.send_seq(f, self.seq);
        }

        fn send_seq(&mut self, f: &Frame, seq: u64) {
            let h = Header {
                session: self.session,
                seq,
                timestamp_us: 1,
            };
            let mut b = [0u8; MAX_FRAME];
            let n = wire::encode(&h, f, self.mac.as_ref(), self.challenge, &mut b);
            self.sock.send(&b[..n]).unwrap();
        }

        /// The next reply, `None` within 150 ms of silence.
        fn reply(&mut self) -> Option<Frame> {
            let mut b = [0u8; MAX_FRAME + 64];
            let n = self.sock.recv(&mut b).ok()?;
            let (h, f) = wire::decode(&b[..n]).ok()?;
            assert_eq!(h.session, self.session);
            if let Some(m) = &self.mac {
                assert!(
                    wire::authentic(&b[..n], m, self.challenge),
                    "reply fails its tag"
                );
            }
            Some(f)
        }

        /// HELLO; `true` with the vehicle's HELLO_ACK (its challenge kept).
        fn hello(&mut self) -> bool {
            self.send(&Frame::Hello(Hello {
                period_ns: 1_000_000,
                motors: 4,
                ..Default::default()
            }));
            match self.reply() {
                Some(Frame::HelloAck(a)) => {
                    self.challenge = a.challenge;
                    true
                }
                _ => false,
            }
        }

        /// One armed COMMAND; `true` with a STATE acking it.
        fn command(&mut self) -> bool {
            self.send(&Frame::Command(Command {
                flags: cmd_flags::ARMED,
                period_us: 1000,
                omega: [500.0; 4],
                fractions: [0.0; 16],
            }));
            let want = self.seq;
            matches!(self.reply(), Some(Frame::State(s)) if s.ack == want)
        }
    }

    fn start(
        key: Option<LinkKey>,
        session_timeout: Duration,
    ) -> (SocketAddr, std::thread::JoinHandle<ServeReport>) {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        let addr = sock.local_addr().unwrap();
        let cfg = RunConfig::defaults(Airframe::hummingbird());
        let opts = ServeOptions {
            idle: Duration::from_millis(800),
            session_timeout,
            key,
        };
        let t = std::thread::spawn(move || serve(&sock, || PlantNode::new(&cfg), &opts).unwrap());
        (addr, t)
    }

    #[test]
    fn the_first_authenticated_session_binds_and_every_other_hello_is_ignored() {
        let key = LinkKey::generate().unwrap();
        let (addr, t) = start(Some(key), Duration::from_secs(10));
        // A forged HELLO before any session (CRC right, tag zero) binds nothing.
        let mut forger = Rig::new(addr, 7, None);
        assert!(!forger.hello());
        let mut a = Rig::new(addr, 1, Some(&key));
        assert!(a.hello());
        assert!(a.command());
        // While bound: a forged HELLO, one of another key, and an authenticated one of
        // another session are all ignored, and the bound session flies on.
        assert!(!forger.hello());
        let other_key = LinkKey::generate().unwrap();
        assert!(!Rig::new(addr, 8, Some(&other_key)).hello());
        let mut b = Rig::new(addr, 2, Some(&key));
        assert!(!b.hello());
        assert!(a.command());
        // An authenticated command of the session from another address, and one of the
        // session with an old seq: neither applied.
        let mut stale = Rig::new(addr, 1, Some(&key));
        stale.challenge = a.challenge;
        stale.seq = 100;
        assert!(!stale.command(), "a command from another address applied");
        a.send_seq(
            &Frame::Command(Command {
                flags: cmd_flags::ARMED,
                ..Default::default()
            }),
            1,
        );
        assert!(a.reply().is_none(), "an old seq was answered");
        assert!(a.command());
        let r = t.join().unwrap();
        assert_eq!(r.sessions, 1);
        assert_eq!(r.commands, 3);
        assert_eq!(r.unauthenticated, 3, "{r:?}");
        assert_eq!(r.ignored_hellos, 1, "{r:?}");
        assert_eq!((r.other_session, r.out_of_order), (1, 1), "{r:?}");
    }

    #[test]
    fn another_session_binds_after_a_bye_or_the_timeout_and_an_ended_one_never_again() {
        let key = LinkKey::generate().unwrap();
        let (addr, t) = start(Some(key), Duration::from_millis(600));
        let mut a = Rig::new(addr, 1, Some(&key));
        assert!(a.hello() && a.command());
        let mut b = Rig::new(addr, 2, Some(&key));
        assert!(!b.hello());
        a.send(&Frame::Bye);
        std::thread::sleep(Duration::from_millis(50));
        // Ended with a BYE: the ended session's HELLO is refused, the next one binds.
        let mut again = Rig::new(addr, 1, Some(&key));
        assert!(!again.hello());
        assert!(b.hello() && b.command());
        // Silent past the session timeout: the next session binds.
        std::thread::sleep(Duration::from_millis(700));
        let mut c = Rig::new(addr, 3, Some(&key));
        assert!(c.hello() && c.command());
        // A's old command under its old challenge, replayed now: refused.
        a.seq = 50;
        assert!(!a.command());
        let r = t.join().unwrap();
        // B's session and C's (silent until the server's idle end) timed out.
        assert_eq!((r.sessions, r.commands, r.timed_out), (3, 3, 2), "{r:?}");
        assert_eq!((r.ignored_hellos, r.replayed_hellos), (1, 1), "{r:?}");
        assert_eq!(r.unauthenticated, 1, "{r:?}");
    }

    #[test]
    fn without_a_key_it_serves_unauthenticated_frames() {
        let (addr, t) = start(None, Duration::from_secs(10));
        let mut a = Rig::new(addr, 1, None);
        assert!(a.hello() && a.command());
        let r = t.join().unwrap();
        assert_eq!((r.sessions, r.commands, r.unauthenticated), (1, 1, 0));
    }
}
