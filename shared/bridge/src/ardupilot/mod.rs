//! ArduPilot's JSON physics interface (`SIM_JSON`), with the rig in the autopilot's place.
//!
//! Each step the rig sends the physics backend (UDP, default `127.0.0.1:9002`) one
//! 40-byte little-endian servo packet, and the backend answers the sender with one JSON
//! object (as ArduPilot documents its SIM_JSON backend, in its SITL JSON example):
//!
//! | offset | field         | type       | meaning                                      |
//! |--------|---------------|------------|----------------------------------------------|
//! | 0      | `magic`       | `u16`      | [`MAGIC`] = 18458                            |
//! | 2      | `frame_rate`  | `u16`      | the rig's loop rate, Hz                      |
//! | 4      | `frame_count` | `u32`      | one more each step, the same on a re-send    |
//! | 8      | `pwm[16]`     | `u16` x 16 | servo outputs, us                            |
//!
//! The reply, preceded and/or followed by a newline:
//! `{"timestamp":T,"imu":{"gyro":[p,q,r],"accel_body":[x,y,z]},"position":[n,e,d],
//! "velocity":[vn,ve,vd],"attitude":[roll,pitch,yaw]}` (or `"quaternion":[w,x,y,z]`,
//! FRD to NED, in place of `attitude`): seconds, FRD body rates rad/s, FRD specific force
//! m/s^2, NED position m and velocity m/s. Other fields (`rng_1`, `airspeed`, `windvane`,
//! `battery`, ...) are accepted and ignored.
//!
//! # Freshness, re-sends and resets
//!
//! A reply is fresh when its timestamp is newer than the newest one used. The same
//! timestamp again is a `duplicate` (a reply to a re-send). A timestamp behind the newest
//! by at most [`LATE_WINDOW_PERIODS`] periods is a late reply to an old frame
//! (`out_of_order`, dropped); further behind, the physics was reset: counted in `resets`,
//! the reply is used, and with `origin = "first-fix"` its position is the new origin.
//! Anything that is not such a JSON object (not JSON, wrong types, a required field
//! missing, a non-finite number) is counted `bad` and dropped. The reply is decoded
//! without allocating ([`decode_state`], a strict JSON scanner in `reply.rs`), and every
//! receive waits in one `ppoll` on the non-blocking socket.
//!
//! In lockstep each step waits for its reply, re-sending the same packet (same frame
//! count, counted in `resent`) after each step timeout without one, and hands over to
//! [`LinkWatch`] (STALE, LINK_LOST) once the link timeout has passed. In realtime a step
//! takes the newest fresh reply that arrives within [`BridgeOptions::step_wait`] (the
//! step timeout, at most half a period; past the first fresh one it reads the replies
//! already queued, at most [`DRAIN_MAX`]), and the next step's packet is the next
//! attempt. At setup the bridge sends a disarmed packet (frame 1,
//! re-sent every 100 ms, not counted in `resent`) until the physics answers, for at most
//! the connect timeout: that answer is the initial state.
//!
//! When the flight ends the bridge sends one more, disarmed, packet.
//!
//! # Outputs
//!
//! Motor speeds map to channel fractions with `[bridge] channels` and `law`, then to PWM
//! with `[bridge.pwm]` (`min_us`, `max_us`, `spin_min`). With no command, or one flagged
//! CMD_EXPIRED, every channel is `pwm.min_us` (disarmed).
//!
//! ArduPilot numbers its motors its own way; `[bridge] motor_order = "quad-x"` or
//! `"quad-plus"` ([`quadrig::bridge::MotorOrder`]) maps the rig's motors onto them from the
//! airframe's rotor positions ([`Airframe::rotor_positions`]):
//!
//! - `quad-x` (FRAME_CLASS 1, FRAME_TYPE 1): motor 1 front-right, 2 back-left,
//!   3 front-left, 4 back-right;
//! - `quad-plus` (FRAME_TYPE 0): motor 1 right, 2 left, 3 front, 4 back.
//!
//! For the rig's `x` geometry (motors 1..4 back-right, front-right, front-left, back-left)
//! that is `channels = [3, 0, 2, 1]` for `quad-x`; for `plus` (rear, right, front, left)
//! also `[3, 0, 2, 1]`, for `quad-plus`; for `rotorpy-hummingbird` (front-left,
//! front-right, rear-right, rear-left) `[2, 0, 3, 1]` for `quad-x`. Write the result in
//! the config's `[bridge] channels`, or let `motor_order` do it. A physics that numbers its rotors as the rig does
//! (the RotorPy backend of the tests) takes the default identity channels.

mod reply;

pub use reply::{decode_state, Attitude, DecodeError, JsonState};

use super::{
    check_config, poll, resolve, udp_to, BridgeOptions, BridgeSetupError, LinkWatch, SetupRtt,
    SETUP_EXCHANGES,
};
use quadrig::bridge::{BridgeConfig, Origin, CHANNELS};
use quadrig::config::RunConfig;
use quadrig::frames;
use quadrig::model::Airframe;
use quadrig::node::{BackendError, Flight, LinkStats, PlantBackend};
use quadrig_msg::{flags, MotorCmd, PlantState};
use quadrig_runtime::clock::now_ns;
use quadrig_runtime::signals::termination_requested;
use std::net::UdpSocket;
use std::time::Duration;

/// The servo packet's magic number.
pub const MAGIC: u16 = 18458;
/// Bytes of a servo packet.
pub const SERVO_LEN: usize = 8 + 2 * CHANNELS;
/// A reply at most this many periods behind the newest one used is a late reply to an
/// old frame; further behind, the physics was reset.
pub const LATE_WINDOW_PERIODS: f64 = 8.0;
/// Height (m) under which, with a speed under [`GROUND_SPEED`], the vehicle is on the
/// ground (ON_GROUND).
pub const GROUND_Z: f64 = 0.01;
/// Speed (m/s) under which a vehicle at [`GROUND_Z`] or lower is on the ground.
pub const GROUND_SPEED: f64 = 0.05;
/// Datagrams a realtime step reads, at most, past the first fresh reply (the replies
/// already queued); the rest waits for the next step.
pub const DRAIN_MAX: usize = 16;
/// How often setup re-sends its packet while waiting for the physics.
const HANDSHAKE_RESEND: Duration = Duration::from_millis(100);

/// One servo packet (the rig to the physics).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ServoPacket {
    /// The rig's loop rate, Hz.
    pub frame_rate: u16,
    /// The step's number: one more each step, the same on a re-send.
    pub frame_count: u32,
    /// Servo outputs, us.
    pub pwm: [u16; CHANNELS],
}

/// The 40 little-endian bytes of a servo packet.
pub fn encode_servo(p: &ServoPacket) -> [u8; SERVO_LEN] {
    let mut b = [0u8; SERVO_LEN];
    b[0..2].copy_from_slice(&MAGIC.to_le_bytes());
    b[2..4].copy_from_slice(&p.frame_rate.to_le_bytes());
    b[4..8].copy_from_slice(&p.frame_count.to_le_bytes());
    for (i, v) in p.pwm.iter().enumerate() {
        b[8 + 2 * i..10 + 2 * i].copy_from_slice(&v.to_le_bytes());
    }
    b
}

/// A servo packet from its bytes: exactly [`SERVO_LEN`] of them with the [`MAGIC`];
/// anything else is `None`.
pub fn decode_servo(b: &[u8]) -> Option<ServoPacket> {
    if b.len() != SERVO_LEN {
        return None;
    }
    let u16_at =
        |o: usize| -> Option<u16> { Some(u16::from_le_bytes(b.get(o..o + 2)?.try_into().ok()?)) };
    if u16_at(0)? != MAGIC {
        return None;
    }
    let mut pwm = [0u16; CHANNELS];
    for (i, v) in pwm.iter_mut().enumerate() {
        *v = u16_at(8 + 2 * i)?;
    }
    Some(ServoPacket {
        frame_rate: u16_at(2)?,
        frame_count: u32::from_le_bytes(b.get(4..8)?.try_into().ok()?),
        pwm,
    })
}

/// The aerospace quaternion (w, x, y, z; FRD to NED) of ZYX roll, pitch, yaw.
pub fn ned_euler_to_quaternion(rpy: [f64; 3]) -> [f64; 4] {
    let (sr, cr) = (rpy[0] / 2.0).sin_cos();
    let (sp, cp) = (rpy[1] / 2.0).sin_cos();
    let (sy, cy) = (rpy[2] / 2.0).sin_cos();
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

/// The rig's state of a reply: ENU position less `origin` (ENU), ENU velocity, rig Euler
/// angles and rates, FLU body rates, `motors` as the motor speeds, ON_GROUND at
/// `z <= GROUND_Z` with a speed under [`GROUND_SPEED`]. `None` if the attitude does not
/// convert.
pub fn to_plant_state(js: &JsonState, origin: [f64; 3], motors: [f64; 4]) -> Option<PlantState> {
    let q = match js.attitude {
        Attitude::Quaternion(q) => q,
        Attitude::Euler(e) => ned_euler_to_quaternion(e),
    };
    let euler = frames::ned_quaternion_to_euler(q)?;
    let p = frames::ned_to_enu(js.position);
    let pos = [p[0] - origin[0], p[1] - origin[1], p[2] - origin[2]];
    let vel = frames::ned_to_enu(js.velocity);
    let body_rates = frames::frd_to_flu(js.gyro);
    let euler_rates = frames::body_to_euler_rates(euler, body_rates);
    let speed = vel.iter().map(|v| v * v).sum::<f64>().sqrt();
    let mut s = PlantState {
        pos,
        vel,
        euler,
        euler_rates,
        body_rates,
        motor_speeds: motors,
        ..Default::default()
    };
    if pos[2] <= GROUND_Z && speed < GROUND_SPEED {
        s.flags |= flags::ON_GROUND;
    }
    Some(s)
}

/// The servo packet of a step: `cmd`'s motor speeds through `[bridge]`; disarmed (every
/// channel `pwm.min_us`) without a command or with one flagged CMD_EXPIRED.
pub fn servo_of(
    bridge: &BridgeConfig,
    af: &Airframe,
    frame_rate: u16,
    frame_count: u32,
    cmd: Option<&MotorCmd>,
) -> ServoPacket {
    let armed = cmd.filter(|c| c.flags & flags::CMD_EXPIRED == 0);
    let mut pwm = [bridge.pwm_of(0.0, false); CHANNELS];
    if let Some(c) = armed {
        let u = bridge.outputs(af, &c.omega);
        let used = bridge.channels;
        for (ch, p) in pwm.iter_mut().enumerate() {
            if used.contains(&ch) {
                *p = bridge.pwm_of(u[ch], true);
            }
        }
    }
    ServoPacket {
        frame_rate,
        frame_count,
        pwm,
    }
}

/// What a reply is, against the newest timestamp used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Freshness {
    /// Newer: use it.
    Fresh,
    /// The same timestamp again.
    Duplicate,
    /// A little older: a late reply to an old frame.
    OutOfOrder,
    /// Much older: the physics restarted its time.
    Reset,
}

/// Classifies a reply's timestamp `t` against the newest used `last` (`None` before any),
/// with the loop period `period` (s).
pub fn classify(t: f64, last: Option<f64>, period: f64) -> Freshness {
    match last {
        None => Freshness::Fresh,
        Some(l) if t > l => Freshness::Fresh,
        Some(l) if t == l => Freshness::Duplicate,
        Some(l) if l - t <= LATE_WINDOW_PERIODS * period => Freshness::OutOfOrder,
        Some(_) => Freshness::Reset,
    }
}

/// The plant behind ArduPilot's JSON interface.
pub struct ArdupilotBridge {
    sock: UdpSocket,
    addr: String,
    bridge: BridgeConfig,
    airframe: Airframe,
    frame_rate: u16,
    period: f64,
    opts: BridgeOptions,
    step_timeout: Duration,
    link_timeout: Duration,
    flight: Flight,
    frame_count: u32,
    last_ts: Option<f64>,
    setup: SetupRtt,
    first_state_us: u64,
    /// Steps the physics flew without the rig's packet (its timestamps skipping).
    unanswered: u64,
    origin: Option<[f64; 3]>,
    initial: Option<PlantState>,
    watch: LinkWatch,
    buf: Vec<u8>,
}

impl ArdupilotBridge {
    /// Sets up the link to the physics at `addr` (`HOST:PORT`) and waits, at most the
    /// connect timeout, for its first reply (the initial state).
    pub fn connect(
        addr: &str,
        cfg: &RunConfig,
        opts: &BridgeOptions,
    ) -> Result<Self, BridgeSetupError> {
        check_config(cfg, "ardupilot-json")?;
        let remote = resolve(addr, addr)?;
        let sock = udp_to(addr, remote)?;
        let rate = cfg.sim.rate_hz.round().clamp(1.0, f64::from(u16::MAX)) as u16;
        let mut b = ArdupilotBridge {
            sock,
            addr: format!("{}:{}", remote.ip(), remote.port()),
            bridge: cfg.bridge,
            airframe: cfg.airframe.clone(),
            frame_rate: rate,
            period: cfg.sim.period(),
            opts: *opts,
            step_timeout: opts.step_timeout,
            link_timeout: opts.link_timeout,
            flight: Flight::lockstep((cfg.sim.period() * 1e9).round() as u64),
            frame_count: 0,
            last_ts: None,
            setup: SetupRtt::default(),
            first_state_us: 0,
            unanswered: 0,
            origin: None,
            initial: None,
            watch: LinkWatch::new(opts.link_timeout),
            buf: vec![0; 65_536],
        };
        b.handshake(opts.connect_timeout)?;
        Ok(b)
    }

    fn handshake(&mut self, timeout: Duration) -> Result<(), BridgeSetupError> {
        let start = now_ns();
        let end = start.saturating_add(dur_ns(timeout));
        self.frame_count = 1;
        let pkt = self.disarmed_packet();
        let no_peer = |addr: &str| BridgeSetupError::NoPeer {
            backend: "ardupilot-json",
            addr: addr.into(),
            secs: timeout.as_secs_f64(),
        };
        while now_ns() < end && !termination_requested() {
            // A refused send (nothing bound yet) is retried like a lost one.
            if self.sock.send(&pkt).is_ok() {
                self.watch.stats.sent += 1;
            }
            let until = now_ns().saturating_add(dur_ns(HANDSHAKE_RESEND)).min(end);
            while let Some(n) =
                self.recv_until(until)
                    .map_err(|source| BridgeSetupError::Socket {
                        addr: self.addr.clone(),
                        source,
                    })?
            {
                if let Some(s) = self.accept(n, None) {
                    self.initial = Some(s);
                    self.first_state_us = now_ns().saturating_sub(start) / 1000;
                    return Ok(());
                }
            }
        }
        Err(no_peer(&self.addr))
    }

    /// The servo packet of frame `frame_count` with no command: every channel at its
    /// disarmed output.
    fn disarmed_packet(&self) -> [u8; SERVO_LEN] {
        encode_servo(&servo_of(
            &self.bridge,
            &self.airframe,
            self.frame_rate,
            self.frame_count,
            None,
        ))
    }

    /// Waits until `until_ns` for one datagram; `Ok(None)` on timeout. A refused
    /// datagram (ICMP port unreachable: the physics is not up) counts as silence.
    fn recv_until(&mut self, until_ns: u64) -> std::io::Result<Option<usize>> {
        poll::recv_until(&self.sock, &mut self.buf, until_ns)
    }

    /// Judges the datagram of `n` bytes in the buffer: the state if it is a fresh reply
    /// (or one after a reset), counting it in the stats either way.
    fn accept(&mut self, n: usize, motors: Option<[f64; 4]>) -> Option<PlantState> {
        self.watch.stats.received += 1;
        let js = match decode_state(&self.buf[..n.min(self.buf.len())]) {
            Ok(js) => js,
            Err(_) => {
                self.watch.stats.bad += 1;
                return None;
            }
        };
        match classify(js.timestamp, self.last_ts, self.period) {
            Freshness::Fresh => {}
            Freshness::Duplicate => {
                self.watch.stats.duplicate += 1;
                return None;
            }
            Freshness::OutOfOrder => {
                self.watch.stats.out_of_order += 1;
                return None;
            }
            Freshness::Reset => {
                self.watch.stats.resets += 1;
                if self.bridge.origin == Origin::FirstFix {
                    self.origin = None;
                }
            }
        }
        let origin = match (self.origin, self.bridge.origin) {
            (Some(o), _) => o,
            (None, Origin::FirstFix) => frames::ned_to_enu(js.position),
            (None, Origin::Home) => [0.0; 3],
        };
        let Some(s) = to_plant_state(&js, origin, motors.unwrap_or_default()) else {
            self.watch.stats.bad += 1;
            return None;
        };
        self.origin = Some(origin);
        self.last_ts = Some(js.timestamp);
        Some(s)
    }

    /// The motor speeds a command drives (what the physics is told), rad/s.
    fn motors_of(&self, cmd: Option<&MotorCmd>) -> [f64; 4] {
        let Some(c) = cmd.filter(|c| c.flags & flags::CMD_EXPIRED == 0) else {
            return [0.0; 4];
        };
        let u = self.bridge.outputs(&self.airframe, &c.omega);
        let mut w = [0.0; 4];
        for (i, ch) in self.bridge.channels.iter().enumerate() {
            w[i] = self.bridge.speed_of(&self.airframe, u[*ch]);
        }
        w
    }
}

fn dur_ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

impl PlantBackend for ArdupilotBridge {
    /// Times [`SETUP_EXCHANGES`] round trips of a disarmed packet (each a new frame: the
    /// physics steps, its motors off); in realtime a round trip (p90) longer than the
    /// plant's slot is refused unless stale steps are accepted.
    fn begin(
        &mut self,
        flight: &Flight,
        keepalive: &mut dyn FnMut() -> bool,
    ) -> Result<(), BackendError> {
        self.flight = *flight;
        let link = |e: std::io::Error| BackendError::Link(e.to_string());
        for _ in 0..SETUP_EXCHANGES {
            if !keepalive() {
                return Err(BackendError::Stopped);
            }
            self.frame_count = self.frame_count.wrapping_add(1);
            let pkt = self.disarmed_packet();
            let sent = now_ns();
            if self.sock.send(&pkt).is_ok() {
                self.watch.stats.sent += 1;
            }
            let until = sent.saturating_add(dur_ns(self.link_timeout));
            let mut got = None;
            while let Some(n) = self.recv_until(until).map_err(link)? {
                if let Some(s) = self.accept(n, None) {
                    got = Some(s);
                    break;
                }
            }
            let Some(s) = got else { break };
            self.setup
                .push((now_ns().saturating_sub(sent) / 1000).max(1));
            self.initial = Some(s);
        }
        self.setup
            .judge("ardupilot-json", flight, self.opts.accept_stale)
    }

    fn step(&mut self, cmd: Option<&MotorCmd>) -> Result<PlantState, BackendError> {
        let link = |e: std::io::Error| BackendError::Link(e.to_string());
        let start = now_ns();
        let Some(cmd) = cmd else {
            if let Some(s) = self.initial.take() {
                return Ok(self.watch.fresh(start, s));
            }
            return Ok(self.watch.missing(start, start));
        };
        let lockstep = self.flight.lockstep;
        self.frame_count = self.frame_count.wrapping_add(1);
        let motors = self.motors_of(Some(cmd));
        let pkt = encode_servo(&servo_of(
            &self.bridge,
            &self.airframe,
            self.frame_rate,
            self.frame_count,
            Some(cmd),
        ));
        let send = |b: &mut Self| -> Result<(), BackendError> {
            match b.sock.send(&pkt) {
                Ok(_) => Ok(()),
                // The physics went away: silence, for LinkWatch to judge.
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => Ok(()),
                Err(e) => Err(link(e)),
            }
        };
        send(self)?;
        if lockstep {
            // Timed round trips: in lockstep the next fresh state answers this command.
            self.watch.sent(now_ns());
        } else {
            self.watch.stats.sent += 1;
        }
        let step_ns = dur_ns(self.step_timeout);
        if !lockstep {
            let until = self.opts.step_until(&self.flight, now_ns(), false);
            let mut got = None;
            while let Some(n) = self.recv_until(until).map_err(link)? {
                if let Some(s) = self.accept(n, Some(motors)) {
                    got = Some(s);
                    break;
                }
            }
            // Take anything newer already queued, without waiting (the socket is
            // non-blocking), at most DRAIN_MAX datagrams: a flood stays queued for the
            // next step, whose receive reads it first.
            if got.is_some() {
                for _ in 0..DRAIN_MAX {
                    let Ok(n) = self.sock.recv(&mut self.buf) else {
                        break;
                    };
                    if let Some(s) = self.accept(n, Some(motors)) {
                        got = Some(s);
                    }
                }
            }
            return Ok(match got {
                Some(s) => self.watch.fresh(now_ns(), s),
                None => self.watch.missing(now_ns(), start),
            });
        }
        let give_up = start.saturating_add(dur_ns(self.link_timeout));
        let mut resend_at = start.saturating_add(step_ns);
        loop {
            let until = resend_at.min(give_up);
            match self.recv_until(until).map_err(link)? {
                Some(n) => {
                    let before = self.last_ts;
                    if let Some(s) = self.accept(n, Some(motors)) {
                        if let (Some(a), Some(b)) = (before, self.last_ts) {
                            let steps = ((b - a) / self.period).round();
                            if steps > 1.0 && steps.is_finite() {
                                self.unanswered += steps as u64 - 1;
                            }
                        }
                        return Ok(self.watch.fresh(now_ns(), s));
                    }
                }
                None => {
                    let now = now_ns();
                    if now >= give_up || termination_requested() {
                        return Ok(self.watch.missing(now, start));
                    }
                    send(self)?;
                    self.watch.stats.sent += 1;
                    self.watch.stats.resent += 1;
                    resend_at = now.saturating_add(step_ns);
                }
            }
        }
    }

    fn end(&mut self) {
        self.frame_count = self.frame_count.wrapping_add(1);
        let pkt = self.disarmed_packet();
        if self.sock.send(&pkt).is_ok() {
            self.watch.stats.sent += 1;
        }
    }

    fn link(&self) -> Option<LinkStats> {
        let mut s = self.watch.report();
        s.unanswered = self.unanswered;
        s.first_state_us = self.first_state_us;
        self.setup.report(&mut s);
        Some(s)
    }

    fn describe(&self) -> String {
        format!("ardupilot-json udp:{}", self.addr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn servo_packet_layout() {
        let mut pwm = [1000u16; CHANNELS];
        pwm[0] = 0x1234;
        pwm[15] = 2000;
        let b = encode_servo(&ServoPacket {
            frame_rate: 250,
            frame_count: 0x0102_0304,
            pwm,
        });
        assert_eq!(b.len(), 40);
        assert_eq!(&b[0..2], &18458u16.to_le_bytes());
        assert_eq!(&b[2..4], &[250, 0]);
        assert_eq!(&b[4..8], &[4, 3, 2, 1]);
        assert_eq!(&b[8..10], &[0x34, 0x12]);
        assert_eq!(&b[38..40], &2000u16.to_le_bytes());
        assert_eq!(decode_servo(&b).map(|p| p.frame_count), Some(0x0102_0304));
        assert_eq!(decode_servo(&b[..39]), None);
    }

    #[test]
    fn replies_decode_and_convert() {
        let t =
            b"\n{\"timestamp\":2.0,\"imu\":{\"gyro\":[0.1,0.2,0.3],\"accel_body\":[0,0,-9.81]},\
                  \"position\":[1,2,-3],\"attitude\":[0,0,1.5707963267948966],\
                  \"velocity\":[0.5,0,0],\"rng_1\":3.0,\"battery\":{\"voltage\":12}}\n";
        let js = decode_state(t).expect("decodes");
        assert_eq!(js.timestamp, 2.0);
        let s = to_plant_state(&js, [0.0; 3], [1.0; 4]).expect("converts");
        assert_eq!(s.pos, [2.0, 1.0, 3.0]);
        assert_eq!(s.vel, [0.0, 0.5, 0.0]);
        assert_eq!(s.body_rates, [0.1, -0.2, -0.3]);
        // Yaw 90 degrees in NED (facing east) is 0 in ENU (facing east).
        assert!(s.euler.iter().all(|e| e.abs() < 1e-12), "{:?}", s.euler);
        let q = decode_state(
            br#"{"timestamp":1,"imu":{"gyro":[0,0,0],"accel_body":[0,0,0]},"position":[0,0,0],"velocity":[0,0,0],"quaternion":[1,0,0,0]}"#,
        )
        .expect("quaternion form");
        let s = to_plant_state(&q, [0.0; 3], [0.0; 4]).expect("converts");
        assert!((s.euler[2] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_ne!(s.flags & flags::ON_GROUND, 0);
        assert_eq!(decode_state(b"{}"), Err(DecodeError::Missing("imu")));
        assert!(matches!(
            decode_state(br#"{"timestamp":"x","imu":{"gyro":[0,0,0],"accel_body":[0,0,0]},"position":[0,0,0],"velocity":[0,0,0],"attitude":[0,0,0]}"#),
            Err(DecodeError::Type("timestamp"))
        ));
        // 1e999 is out of f64's range: refused, never infinity.
        assert!(decode_state(
            br#"{"timestamp":1,"imu":{"gyro":[0,0,0],"accel_body":[0,0,0]},"position":[0,0,1e999],"velocity":[0,0,0],"attitude":[0,0,0]}"#
        )
        .is_err());
    }

    #[test]
    fn freshness_classes() {
        let p = 0.004;
        assert_eq!(classify(0.0, None, p), Freshness::Fresh);
        assert_eq!(classify(1.004, Some(1.0), p), Freshness::Fresh);
        assert_eq!(classify(1.0, Some(1.0), p), Freshness::Duplicate);
        assert_eq!(classify(0.996, Some(1.0), p), Freshness::OutOfOrder);
        assert_eq!(classify(0.0, Some(1.0), p), Freshness::Reset);
    }

    #[test]
    fn disarmed_without_or_with_an_expired_command() {
        let af = Airframe::hummingbird();
        let b = BridgeConfig::default();
        let mut c = MotorCmd {
            omega: [838.0; 4],
            ..Default::default()
        };
        let p = servo_of(&b, &af, 250, 7, Some(&c));
        assert_eq!(&p.pwm[..5], &[2000, 2000, 2000, 2000, 1000]);
        c.flags |= flags::CMD_EXPIRED;
        assert!(servo_of(&b, &af, 250, 7, Some(&c))
            .pwm
            .iter()
            .all(|p| *p == 1000));
        assert!(servo_of(&b, &af, 250, 7, None)
            .pwm
            .iter()
            .all(|p| *p == 1000));
    }
}
