//! PX4's simulator MAVLink interface, with the rig in the autopilot's place
//! (docs/bridges.md).
//!
//! The simulator is the server (`tcp:HOST:PORT`, PX4's port 4560) or a UDP peer
//! (`udp:HOST:PORT`); the rig connects as PX4 does. At the start of the flight it sends a
//! HEARTBEAT (quadrotor, PX4) and `MAV_CMD_SET_MESSAGE_INTERVAL` for HIL_STATE_QUATERNION
//! at the rig's rate, then a HEARTBEAT every second. Each step sends HIL_ACTUATOR_CONTROLS
//! and waits (at most the step timeout) for a state newer than the one it answered:
//! HIL_STATE_QUATERNION (ground truth) with, by default, the body rates of the HIL_SENSOR
//! of the same time (`[bridge] rates_from`).
//!
//! A step reads the link at most [`DRAIN_READS`] times (a flooding simulator cannot hold
//! a step past its deadline; what is left is read by the next step) and waits between
//! reads in one `ppoll` on the non-blocking socket.
//!
//! The pure parts are public for the tests: [`Framer`] (bytes to messages, counting what
//! it drops, in time linear in the bytes), [`Assembler`] (messages to complete samples,
//! counting repeats, reordering and resets) and [`to_plant_state`] (a sample to the
//! rig's [`PlantState`]).

mod framer;

pub use framer::{crc_x25, Framer};

use super::{
    check_config, poll, resolve, socket_error, udp_to, BridgeOptions, BridgeSetupError, LinkWatch,
    SetupRtt, SETUP_EXCHANGES,
};
use mavlink::dialects::common::{
    HilActuatorControlsFlags, MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavState, MavType,
    COMMAND_LONG_DATA, HEARTBEAT_DATA, HIL_ACTUATOR_CONTROLS_DATA, HIL_STATE_QUATERNION_DATA,
};
use mavlink::MavHeader;
use quadrig::bridge::{BridgeConfig, Origin, RatesFrom};
use quadrig::config::RunConfig;
use quadrig::frames::{self, Geodetic};
use quadrig::model::Airframe;
use quadrig::node::{BackendError, Flight, LinkStats, PlantBackend};
use quadrig_msg::{flags, MotorCmd, PlantState};
use quadrig_runtime::clock::now_ns;
use quadrig_runtime::signals::termination_requested;
use std::io::{Read, Write};
use std::net::{TcpStream, UdpSocket};
use std::os::fd::{AsRawFd, RawFd};
use std::time::{Duration, Instant};

/// HIL_STATE_QUATERNION's message id.
pub const HIL_STATE_QUATERNION_ID: u32 = 115;
/// Largest buffered input before the framer gives up on it (a peer sending garbage).
const MAX_BUFFER: usize = 1 << 16;
/// Bytes one read from the link takes at most.
const READ_CHUNK: usize = 4096;
/// Reads from the link one step makes at most (datagrams, or chunks of at most
/// [`READ_CHUNK`] bytes over TCP: 64 KiB a step).
pub const DRAIN_READS: u32 = 16;
/// A state whose time goes back by more than this is a simulator reset, us; less is a
/// reordered state and is dropped.
pub const RESET_BACKWARDS_US: u64 = 1_000_000;

/// One complete sample from the simulator: the ground-truth state and the FRD gyro that
/// goes with it (`None` when the body rates come from the state message).
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The state message.
    pub state: HIL_STATE_QUATERNION_DATA,
    /// HIL_SENSOR's gyro of the same time (FRD, rad/s), or the newest one held.
    pub gyro_frd: Option<[f64; 3]>,
}

/// What the assembler counted besides the link counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Px4Counts {
    /// HIL_STATE_QUATERNION messages received.
    pub hil_state: u64,
    /// HIL_SENSOR messages received.
    pub hil_sensor: u64,
    /// HIL_GPS messages received (logged only).
    pub hil_gps: u64,
    /// HEARTBEATs received.
    pub heartbeats: u64,
    /// Other messages received (ignored).
    pub other: u64,
    /// Accepted states whose time step differs from the rig's period by more than 10 %.
    pub off_period: u64,
    /// Samples completed without the HIL_SENSOR of their time (the newest gyro held).
    pub gyro_held: u64,
    /// Steps that used up their reads ([`DRAIN_READS`]) before a sample came: the
    /// simulator sent faster than the rig reads; the rest was read the step after.
    pub read_capped: u64,
}

/// Messages to samples: keeps the newest state and gyro, drops repeated and reordered
/// states, and notes resets (time going back by more than [`RESET_BACKWARDS_US`]).
#[derive(Debug, Clone)]
pub struct Assembler {
    rates_from: RatesFrom,
    period_us: f64,
    /// Time of the newest accepted state, us.
    last_state_us: Option<u64>,
    /// The newest accepted state not yet completed with its gyro.
    pending: Option<HIL_STATE_QUATERNION_DATA>,
    /// The newest gyro: (time, FRD rates).
    gyro: Option<(u64, [f64; 3])>,
    /// The newest complete sample not yet taken.
    ready: Option<Sample>,
    /// Repeats, reordering, resets (LinkStats fields).
    pub link: LinkStats,
    /// The other counts.
    pub counts: Px4Counts,
}

impl Assembler {
    /// An assembler for a rig of period `period_s`, body rates from `rates_from`.
    pub fn new(rates_from: RatesFrom, period_s: f64) -> Self {
        Assembler {
            rates_from,
            period_us: period_s * 1e6,
            last_state_us: None,
            pending: None,
            gyro: None,
            ready: None,
            link: LinkStats::default(),
            counts: Px4Counts::default(),
        }
    }

    /// Takes one message in.
    pub fn push(&mut self, m: &MavMessage) {
        match m {
            MavMessage::HIL_STATE_QUATERNION(s) => {
                self.counts.hil_state += 1;
                self.state(s.clone());
            }
            MavMessage::HIL_SENSOR(s) => {
                self.counts.hil_sensor += 1;
                let g = [f64::from(s.xgyro), f64::from(s.ygyro), f64::from(s.zgyro)];
                self.gyro = Some((s.time_usec, g));
                self.complete(false);
            }
            MavMessage::HIL_GPS(_) => self.counts.hil_gps += 1,
            MavMessage::HEARTBEAT(_) => self.counts.heartbeats += 1,
            _ => self.counts.other += 1,
        }
    }

    fn state(&mut self, s: HIL_STATE_QUATERNION_DATA) {
        let t = s.time_usec;
        if let Some(last) = self.last_state_us {
            if t == last {
                self.link.duplicate += 1;
                return;
            }
            if t < last {
                if last - t <= RESET_BACKWARDS_US {
                    self.link.out_of_order += 1;
                    return;
                }
                self.link.resets += 1;
                self.gyro = None;
            } else {
                let dt = (t - last) as f64;
                if (dt - self.period_us).abs() > 0.1 * self.period_us {
                    self.counts.off_period += 1;
                }
            }
        }
        self.last_state_us = Some(t);
        self.pending = Some(s);
        self.complete(false);
    }

    /// Completes the pending state: with its gyro of the same time, or (`force`) with the
    /// newest gyro held.
    fn complete(&mut self, force: bool) {
        let Some(t_state) = self.pending.as_ref().map(|s| s.time_usec) else {
            return;
        };
        let gyro = match (self.rates_from, self.gyro) {
            (RatesFrom::HilState, _) => None,
            (RatesFrom::HilSensor, Some((t, g))) if t == t_state => Some(g),
            (RatesFrom::HilSensor, held) if force => {
                self.counts.gyro_held += 1;
                held.map(|(_, g)| g)
            }
            _ => return,
        };
        if let Some(state) = self.pending.take() {
            self.ready = Some(Sample {
                state,
                gyro_frd: gyro,
            });
        }
    }

    /// Time of the newest accepted state (complete or not), us.
    pub fn newest_us(&self) -> Option<u64> {
        self.last_state_us
    }

    /// The newest complete sample, taken (with `force`, a pending state is completed with
    /// the newest gyro held).
    pub fn take(&mut self, force: bool) -> Option<Sample> {
        if force {
            self.complete(true);
        }
        self.ready.take()
    }
}

/// The rig's state of a sample: position the ENU offset from `origin`, velocity NED cm/s
/// to ENU m/s, Euler angles from the FRD-to-NED quaternion, body rates FRD to FLU (from
/// the gyro, else the state's rates), `motor_speeds` as given. ON_GROUND when the height
/// is at most 1 cm and the speed under 0.1 m/s. `None` for a quaternion that is not a
/// rotation or a non-finite rate.
pub fn to_plant_state(
    sample: &Sample,
    origin: &Geodetic,
    motor_speeds: [f64; 4],
) -> Option<PlantState> {
    let s = &sample.state;
    let q = s.attitude_quaternion.map(f64::from);
    let euler = frames::ned_quaternion_to_euler(q)?;
    let pos = Geodetic::from_mavlink(s.lat, s.lon, s.alt).enu_from(origin);
    let vel = frames::ned_to_enu([
        f64::from(s.vx) * 0.01,
        f64::from(s.vy) * 0.01,
        f64::from(s.vz) * 0.01,
    ]);
    let rates_frd = sample.gyro_frd.unwrap_or([
        f64::from(s.rollspeed),
        f64::from(s.pitchspeed),
        f64::from(s.yawspeed),
    ]);
    if !rates_frd.iter().all(|r| r.is_finite()) {
        return None;
    }
    let body_rates = frames::frd_to_flu(rates_frd);
    let speed = vel.iter().map(|v| v * v).sum::<f64>().sqrt();
    let mut f = 0;
    if pos[2] <= 0.01 && speed < 0.1 {
        f |= flags::ON_GROUND;
    }
    Some(PlantState {
        pos,
        vel,
        euler,
        euler_rates: frames::body_to_euler_rates(euler, body_rates),
        body_rates,
        motor_speeds,
        flags: f,
        ..Default::default()
    })
}

/// The position origin of a flight: `[bridge] home`, or the first fix received.
pub fn origin_of(cfg: &BridgeConfig, first: &HIL_STATE_QUATERNION_DATA) -> Geodetic {
    match cfg.origin {
        Origin::Home => Geodetic {
            lat_deg: cfg.home.lat_deg,
            lon_deg: cfg.home.lon_deg,
            alt_m: cfg.home.alt_m,
        },
        Origin::FirstFix => Geodetic::from_mavlink(first.lat, first.lon, first.alt),
    }
}

/// The HIL_ACTUATOR_CONTROLS answering the state of `time_usec`: armed with the motor
/// command's channel fractions, or disarmed and all zero (`cmd` `None` or CMD_EXPIRED).
pub fn actuator_controls(
    bridge: &BridgeConfig,
    af: &Airframe,
    cmd: Option<&MotorCmd>,
    time_usec: u64,
    lockstep: bool,
) -> HIL_ACTUATOR_CONTROLS_DATA {
    let armed = cmd.filter(|c| c.flags & flags::CMD_EXPIRED == 0);
    let mut controls = [0.0f32; 16];
    if let Some(c) = armed {
        for (o, u) in controls.iter_mut().zip(bridge.outputs(af, &c.omega)) {
            *o = u as f32;
        }
    }
    HIL_ACTUATOR_CONTROLS_DATA {
        time_usec,
        flags: if lockstep {
            HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
        } else {
            HilActuatorControlsFlags::empty()
        },
        controls,
        mode: if armed.is_some() {
            MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
        } else {
            MavModeFlag::empty()
        },
    }
}

/// The motor speeds a command reports: clamped to the airframe's limits, zero when
/// disarmed.
fn commanded_speeds(af: &Airframe, cmd: Option<&MotorCmd>) -> [f64; 4] {
    match cmd {
        Some(c) if c.flags & flags::CMD_EXPIRED == 0 => c.omega.map(|w| {
            if w.is_finite() {
                w.clamp(af.motor.w_min.max(0.0), af.motor.w_max)
            } else {
                0.0
            }
        }),
        _ => [0.0; 4],
    }
}

/// Steps the far end flew between the state of `from_us` and the next one, `to_us`, beyond
/// the one the rig's command answered: the whole periods skipped (a state one period on
/// skips none; rounding, so a jittery time step is not a skip).
pub fn skipped_steps(from_us: u64, to_us: u64, period_ns: u64) -> u64 {
    let p = period_ns.max(1) as f64 / 1e3;
    let steps = (to_us.saturating_sub(from_us) as f64 / p).round() as u64;
    steps.saturating_sub(1)
}

/// Writes `msg` as one MAVLink 2 frame from system 1, component 1 (the autopilot).
pub fn encode(buf: &mut Vec<u8>, seq: u8, msg: &MavMessage) {
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: seq,
    };
    // Writing into a Vec cannot fail.
    let _ = mavlink::write_v2_msg(buf, header, msg);
}

enum Link {
    Tcp(TcpStream),
    Udp(UdpSocket),
}

impl Link {
    fn fd(&self) -> RawFd {
        match self {
            Link::Tcp(s) => s.as_raw_fd(),
            Link::Udp(s) => s.as_raw_fd(),
        }
    }
}

/// The plant behind PX4's simulator MAVLink interface.
pub struct Px4Bridge {
    addr: String,
    link: Link,
    closed: bool,
    cfg: BridgeConfig,
    af: Airframe,
    rate_hz: f64,
    opts: BridgeOptions,
    flight: Flight,
    begun: bool,
    /// The far end's first state (or the newest of the start-up exchanges), for cycle 0.
    first: Option<Sample>,
    /// The state time the newest command answered, us: a state gets one command at most.
    cmd_for_us: Option<u64>,
    setup: SetupRtt,
    first_state_us: u64,
    /// Steps the far end flew without the rig's command.
    unanswered: u64,
    /// Commands dropped because a newer state had come first, or too late for the far
    /// end's command wait.
    late_dropped: u64,
    /// When the newest fresh state arrived, ns.
    fresh_at_ns: u64,
    watch: LinkWatch,
    framer: Framer,
    asm: Assembler,
    origin: Option<Geodetic>,
    /// Time of the state last returned, us (the time the next command answers).
    answered_us: u64,
    seq: u8,
    out: Vec<u8>,
    last_heartbeat: Option<Instant>,
    /// MAVLink 2 signing of what the rig sends (`--link-auth key`).
    signing: Option<crate::px4_signing::Signing>,
    /// Reads left in this step's budget ([`DRAIN_READS`]).
    reads_left: u32,
}

impl Px4Bridge {
    /// Connects to the simulator at `addr` (`tcp:HOST:PORT`, `udp:HOST:PORT`, or
    /// `HOST:PORT` for TCP), retrying a refused TCP connection until the connect timeout.
    pub fn connect(
        addr: &str,
        cfg: &RunConfig,
        opts: &BridgeOptions,
    ) -> Result<Self, BridgeSetupError> {
        check_config(cfg, "px4-mavlink")?;
        let (udp, hostport) = match addr.split_once(':') {
            Some(("tcp", rest)) => (false, rest),
            Some(("udp", rest)) => (true, rest),
            _ => (false, addr),
        };
        let remote = resolve(addr, hostport)?;
        let sock_err = socket_error(addr);
        let link = if udp {
            Link::Udp(udp_to(addr, remote)?)
        } else {
            let start = Instant::now();
            let stream = loop {
                match TcpStream::connect_timeout(&remote, Duration::from_secs(1)) {
                    Ok(s) => break s,
                    Err(_)
                        if start.elapsed() < opts.connect_timeout && !termination_requested() =>
                    {
                        std::thread::sleep(Duration::from_millis(50));
                    }
                    Err(_) => {
                        return Err(BridgeSetupError::NoPeer {
                            backend: "px4-mavlink",
                            addr: addr.into(),
                            secs: opts.connect_timeout.as_secs_f64(),
                        })
                    }
                }
            };
            stream.set_nodelay(true).map_err(&sock_err)?;
            stream.set_nonblocking(true).map_err(&sock_err)?;
            Link::Tcp(stream)
        };
        Ok(Px4Bridge {
            addr: format!("{}:{hostport}", if udp { "udp" } else { "tcp" }),
            link,
            closed: false,
            cfg: cfg.bridge,
            af: cfg.airframe.clone(),
            rate_hz: cfg.sim.rate_hz,
            opts: *opts,
            flight: Flight::realtime(0, (cfg.sim.period() * 1e9).round() as u64),
            begun: false,
            first: None,
            cmd_for_us: None,
            setup: SetupRtt::default(),
            first_state_us: 0,
            unanswered: 0,
            late_dropped: 0,
            fresh_at_ns: 0,
            watch: LinkWatch::new(opts.link_timeout),
            framer: Framer::signed(opts.key.as_ref().map(crate::px4_signing::Signing::new)),
            asm: Assembler::new(cfg.bridge.rates_from, cfg.sim.period()),
            origin: None,
            answered_us: 0,
            seq: 0,
            out: Vec::with_capacity(512),
            last_heartbeat: None,
            signing: opts.key.as_ref().map(crate::px4_signing::Signing::new),
            reads_left: DRAIN_READS,
        })
    }

    /// What the simulator's messages counted (besides [`PlantBackend::link`]).
    pub fn counts(&self) -> Px4Counts {
        self.asm.counts
    }

    /// Sends one message; a command (`is_cmd`) starts a round trip.
    fn send_as(&mut self, msg: &MavMessage, is_cmd: bool) -> Result<(), BackendError> {
        self.out.clear();
        crate::px4_signing::encode(&mut self.out, self.seq, msg, self.signing.as_ref());
        self.seq = self.seq.wrapping_add(1);
        if self.closed {
            return Ok(());
        }
        let r = match &mut self.link {
            Link::Tcp(s) => s.write_all(&self.out),
            Link::Udp(s) => s.send(&self.out).map(|_| ()),
        };
        match r {
            // Round trips are timed in lockstep, where the next state answers this command
            // (in realtime it usually answers the previous period's).
            Ok(()) if is_cmd && self.flight.lockstep => {
                self.watch.sent(now_ns());
                Ok(())
            }
            Ok(()) => {
                self.watch.stats.sent += 1;
                Ok(())
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::BrokenPipe
                        | std::io::ErrorKind::ConnectionReset
                        | std::io::ErrorKind::ConnectionRefused
                ) =>
            {
                self.close();
                Ok(())
            }
            Err(e) => Err(BackendError::Link(format!("{}: {e}", self.addr))),
        }
    }

    fn send(&mut self, msg: &MavMessage) -> Result<(), BackendError> {
        self.send_as(msg, false)
    }

    fn close(&mut self) {
        self.closed = true;
        self.watch.close();
    }

    fn heartbeat(&mut self) -> Result<(), BackendError> {
        self.last_heartbeat = Some(Instant::now());
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_HIL_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }))
    }

    fn start(&mut self) -> Result<(), BackendError> {
        if self.begun {
            return Ok(());
        }
        self.begun = true;
        self.heartbeat()?;
        let interval_us = (1e6 / self.rate_hz) as f32;
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: HIL_STATE_QUATERNION_ID as f32,
            param2: interval_us,
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            target_system: 0,
            target_component: 0,
            confirmation: 0,
        }))
    }

    /// Reads what the socket holds into the framer and the assembler, without blocking,
    /// at most the reads left in this step's budget (`reads_left`): what a flooding peer
    /// sends beyond it stays in the socket for the next step.
    fn drain(&mut self) -> Result<(), BackendError> {
        let mut buf = [0u8; READ_CHUNK];
        while !self.closed && self.reads_left > 0 {
            let r = match &mut self.link {
                Link::Tcp(s) => s.read(&mut buf),
                Link::Udp(s) => s.recv(&mut buf),
            };
            match r {
                Ok(0) if matches!(self.link, Link::Tcp(_)) => self.close(),
                Ok(n) => {
                    self.reads_left -= 1;
                    self.framer.push(&buf[..n]);
                    self.frames_in();
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::ConnectionReset | std::io::ErrorKind::ConnectionRefused
                    ) =>
                {
                    self.close()
                }
                Err(e) => return Err(BackendError::Link(format!("{}: {e}", self.addr))),
            }
        }
        Ok(())
    }

    /// Every complete message in the framer, into the assembler.
    fn frames_in(&mut self) {
        while let Some(m) = self.framer.next_message() {
            self.watch.stats.received += 1;
            self.asm.push(&m);
        }
    }

    /// The next sample newer than the one answered, waiting at most until `until_ns`. A
    /// step reads at most [`DRAIN_READS`] times: a peer that floods the link ends the wait
    /// early, the step takes what it has and the next one reads on (counted in
    /// `read_capped`). The wait for the first state (`first`) reads on in batches of
    /// [`DRAIN_READS`], checking its deadline between them.
    fn await_sample(&mut self, until_ns: u64, first: bool) -> Result<Option<Sample>, BackendError> {
        self.reads_left = DRAIN_READS;
        loop {
            self.drain()?;
            if let Some(s) = self.asm.take(false) {
                return Ok(Some(s));
            }
            if self.reads_left == 0 && !first {
                self.asm.counts.read_capped += 1;
                return Ok(self.asm.take(true));
            }
            if now_ns() >= until_ns || self.closed || termination_requested() {
                return Ok(self.asm.take(true));
            }
            if self.reads_left == 0 {
                self.reads_left = DRAIN_READS;
            } else {
                poll::wait_readable(self.link.fd(), until_ns);
            }
        }
    }

    /// The heartbeat to the simulator, once a second.
    fn heartbeat_due(&mut self) -> Result<(), BackendError> {
        if self
            .last_heartbeat
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            self.heartbeat()?;
        }
        Ok(())
    }

    /// The far end's first state, awaited up to the connect timeout in slices of at most
    /// 5 ms with `keepalive` between them.
    fn first_sample(
        &mut self,
        keepalive: &mut dyn FnMut() -> bool,
    ) -> Result<Sample, BackendError> {
        let start = now_ns();
        let end = start.saturating_add(self.opts.connect_timeout.as_nanos() as u64);
        loop {
            self.heartbeat_due()?;
            let until = now_ns().saturating_add(5_000_000).min(end);
            if let Some(s) = self.await_sample(until, true)? {
                self.first_state_us = now_ns().saturating_sub(start) / 1000;
                return Ok(s);
            }
            if !keepalive() || termination_requested() {
                return Err(BackendError::Stopped);
            }
            if self.closed || now_ns() >= end {
                return Err(BackendError::Link(format!(
                    "{}: no state within {:.1} s of the flight's start (--connect-timeout){}",
                    self.addr,
                    self.opts.connect_timeout.as_secs_f64(),
                    if self.closed {
                        "; the simulator closed the link"
                    } else {
                        ""
                    }
                )));
            }
        }
    }
}

impl PlantBackend for Px4Bridge {
    /// Sends the HEARTBEAT and the message interval, waits for the first state (up to
    /// the connect timeout, with `keepalive`), then times [`SETUP_EXCHANGES`] round trips
    /// of a disarmed command; in realtime a round trip (p90) longer than the plant's slot
    /// is refused unless stale steps are accepted.
    fn begin(
        &mut self,
        flight: &Flight,
        keepalive: &mut dyn FnMut() -> bool,
    ) -> Result<(), BackendError> {
        self.flight = *flight;
        self.start()?;
        let mut held = self.first_sample(keepalive)?;
        for _ in 0..SETUP_EXCHANGES {
            if !keepalive() {
                return Err(BackendError::Stopped);
            }
            let c = actuator_controls(
                &self.cfg,
                &self.af,
                None,
                held.state.time_usec,
                flight.lockstep,
            );
            self.send(&MavMessage::HIL_ACTUATOR_CONTROLS(c))?;
            let sent = now_ns();
            let until = sent.saturating_add(self.opts.link_timeout.as_nanos() as u64);
            match self.await_sample(until, true)? {
                Some(s) => {
                    self.setup
                        .push((now_ns().saturating_sub(sent) / 1000).max(1));
                    held = s;
                }
                None => break,
            }
        }
        self.first = Some(held);
        self.setup
            .judge("px4-mavlink", flight, self.opts.accept_stale)
    }

    fn step(&mut self, cmd: Option<&MotorCmd>) -> Result<PlantState, BackendError> {
        self.start()?;
        self.heartbeat_due()?;
        let since = now_ns();
        let lockstep = self.flight.lockstep;
        let sample = match cmd {
            // Cycle 0: the first state (a newer one if it came meanwhile, in realtime).
            None => {
                let newer = if lockstep {
                    None
                } else {
                    self.await_sample(since, false)?
                };
                match newer.or(self.first.take()) {
                    Some(s) => Some(s),
                    None => self.await_sample(
                        since.saturating_add(self.opts.connect_timeout.as_nanos() as u64),
                        true,
                    )?,
                }
            }
            Some(_) => {
                let mut send = true;
                if lockstep {
                    // One command per state. A newer state already here means the far
                    // end flew the step without this command: sent now, it would be
                    // flown for the next state instead (one behind from then on).
                    self.reads_left = DRAIN_READS;
                    self.drain()?;
                    let late_after = self
                        .opts
                        .peer_wait
                        .map(|w| (w.as_nanos() as f64 * super::LATE_FRACTION) as u64);
                    let answer_ns = now_ns().saturating_sub(self.fresh_at_ns);
                    let late = late_after.is_some_and(|l| answer_ns >= l)
                        && self.cmd_for_us != Some(self.answered_us);
                    if late || self.asm.newest_us().is_some_and(|t| t > self.answered_us) {
                        self.late_dropped += 1;
                        self.unanswered += 1;
                        self.cmd_for_us = Some(self.answered_us);
                        send = false;
                    } else if self.cmd_for_us == Some(self.answered_us) {
                        // Answered already (the step before timed out): wait on.
                        send = false;
                    }
                }
                if send {
                    let c = actuator_controls(&self.cfg, &self.af, cmd, self.answered_us, lockstep);
                    self.send_as(&MavMessage::HIL_ACTUATOR_CONTROLS(c), true)?;
                    self.cmd_for_us = Some(self.answered_us);
                }
                let until = self
                    .opts
                    .step_until(&self.flight, now_ns(), self.watch.is_lost());
                self.await_sample(until, false)?
            }
        };
        let now = now_ns();
        let got = sample.and_then(|s| {
            let origin = *self
                .origin
                .get_or_insert_with(|| origin_of(&self.cfg, &s.state));
            let x = to_plant_state(&s, &origin, commanded_speeds(&self.af, cmd));
            if x.is_none() {
                self.watch.stats.bad += 1;
            }
            x.map(|x| (s.state.time_usec, x))
        });
        Ok(match got {
            Some((t, x)) => {
                if lockstep && cmd.is_some() {
                    self.unanswered += skipped_steps(self.answered_us, t, self.flight.period_ns);
                }
                self.answered_us = t;
                self.fresh_at_ns = now;
                self.watch.fresh(now, x)
            }
            None => self.watch.missing(now, since),
        })
    }

    fn end(&mut self) {
        // Disarmed, all zero: the simulator's motors stop. A failed send is moot now.
        let c = actuator_controls(
            &self.cfg,
            &self.af,
            None,
            self.answered_us,
            self.flight.lockstep,
        );
        let _ = self.send(&MavMessage::HIL_ACTUATOR_CONTROLS(c));
    }

    fn link(&self) -> Option<LinkStats> {
        let mut s = self.watch.report();
        s.bad += self.framer.bad;
        s.unauthenticated += self.framer.unauthenticated;
        s.duplicate += self.asm.link.duplicate;
        s.out_of_order += self.asm.link.out_of_order;
        s.resets += self.asm.link.resets;
        s.unanswered = self.unanswered;
        s.late_dropped = self.late_dropped;
        s.first_state_us = self.first_state_us;
        self.setup.report(&mut s);
        Some(s)
    }

    fn describe(&self) -> String {
        format!("px4-mavlink {}", self.addr)
    }
}

impl Drop for Px4Bridge {
    /// One summary line on stderr: the link counters (also in the plant's timing
    /// summary) and the PX4 message counts (only here).
    fn drop(&mut self) {
        let line = serde_json::json!({
            "bridge": self.describe(),
            "link": self.link(),
            "counts": self.asm.counts,
        });
        eprintln!("px4-mavlink summary: {line}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state_at(t: u64) -> HIL_STATE_QUATERNION_DATA {
        HIL_STATE_QUATERNION_DATA {
            time_usec: t,
            attitude_quaternion: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
    }

    #[test]
    fn assembler_pairs_state_and_gyro_and_counts_time() {
        let mut a = Assembler::new(RatesFrom::HilSensor, 0.004);
        let sensor = |t: u64| {
            MavMessage::HIL_SENSOR(mavlink::dialects::common::HIL_SENSOR_DATA {
                time_usec: t,
                xgyro: 0.5,
                ..Default::default()
            })
        };
        a.push(&MavMessage::HIL_STATE_QUATERNION(state_at(0)));
        assert!(a.take(false).is_none(), "waits for the gyro of its time");
        a.push(&sensor(0));
        assert_eq!(
            a.take(false).and_then(|s| s.gyro_frd),
            Some([0.5, 0.0, 0.0])
        );
        a.push(&MavMessage::HIL_STATE_QUATERNION(state_at(0)));
        a.push(&MavMessage::HIL_STATE_QUATERNION(state_at(4000)));
        a.push(&MavMessage::HIL_STATE_QUATERNION(state_at(3000)));
        a.push(&MavMessage::HIL_STATE_QUATERNION(state_at(10000)));
        assert_eq!((a.link.duplicate, a.link.out_of_order), (1, 1));
        assert_eq!(
            a.counts.off_period, 1,
            "10000 - 4000 is not one 4 ms period"
        );
        let s = a.take(true).expect("completed with the held gyro");
        assert_eq!((s.state.time_usec, a.counts.gyro_held), (10000, 1));
        a.push(&MavMessage::HIL_STATE_QUATERNION(state_at(0)));
        assert_eq!(a.link.resets, 0, "10 ms back is reordering, not a reset");
        a.push(&MavMessage::HIL_STATE_QUATERNION(state_at(5_000_000)));
        a.push(&MavMessage::HIL_STATE_QUATERNION(state_at(4)));
        assert_eq!(a.link.resets, 1);
    }

    #[test]
    fn known_poses_convert() {
        let home = Geodetic {
            lat_deg: 40.0,
            lon_deg: -74.3,
            alt_m: 0.0,
        };
        // 1 m east, 2 m north, 3 m up; flying north at 1 m/s, climbing 0.5 m/s; nose east
        // (NED yaw 90 deg), rolling right at 0.1 rad/s (FRD x = FLU x).
        let at = Geodetic::at_enu(&home, [1.0, 2.0, 3.0]);
        let h = std::f32::consts::FRAC_PI_4;
        let s = Sample {
            state: HIL_STATE_QUATERNION_DATA {
                time_usec: 8000,
                attitude_quaternion: [h.cos(), 0.0, 0.0, h.sin()],
                lat: (at.lat_deg * 1e7).round() as i32,
                lon: (at.lon_deg * 1e7).round() as i32,
                alt: (at.alt_m * 1e3).round() as i32,
                vx: 100,
                vy: 0,
                vz: -50,
                ..Default::default()
            },
            gyro_frd: Some([0.1, 0.2, 0.3]),
        };
        let x = to_plant_state(&s, &home, [1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!(close(&x.pos, &[1.0, 2.0, 3.0], 0.02), "{:?}", x.pos);
        assert!(close(&x.vel, &[0.0, 1.0, 0.5], 1e-12), "{:?}", x.vel);
        assert!(close(&x.euler, &[0.0, 0.0, 0.0], 1e-6), "{:?}", x.euler);
        assert!(close(&x.body_rates, &[0.1, -0.2, -0.3], 1e-12));
        assert!(close(&x.euler_rates, &[0.1, -0.2, -0.3], 1e-6));
        assert_eq!(x.flags & flags::ON_GROUND, 0);
        assert_eq!(x.motor_speeds, [1.0, 2.0, 3.0, 4.0]);
        // At rest on the ground, level, nose north: ENU yaw 90 deg, ON_GROUND.
        let rest = Sample {
            state: HIL_STATE_QUATERNION_DATA {
                lat: 400_000_000,
                lon: -743_000_000,
                ..state_at(0)
            },
            gyro_frd: None,
        };
        let x = to_plant_state(&rest, &home, [0.0; 4]).unwrap();
        assert!(close(&x.pos, &[0.0; 3], 1e-9));
        assert!(close(
            &x.euler,
            &[0.0, 0.0, std::f64::consts::FRAC_PI_2],
            1e-6
        ));
        assert_ne!(x.flags & flags::ON_GROUND, 0);
        let zero_q = Sample {
            state: HIL_STATE_QUATERNION_DATA::default(),
            gyro_frd: None,
        };
        assert!(to_plant_state(&zero_q, &home, [0.0; 4]).is_none());
    }

    #[test]
    fn controls_are_armed_fractions_or_disarmed_zero() {
        let af = Airframe::hummingbird();
        let b = BridgeConfig::default();
        let mut cmd = MotorCmd {
            omega: [0.0, 419.0, 838.0, 2000.0],
            ..Default::default()
        };
        let c = actuator_controls(&b, &af, Some(&cmd), 4000, true);
        assert_eq!(&c.controls[..4], &[0.0, 0.5, 1.0, 1.0]);
        assert!(c.mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
        assert_eq!((c.time_usec, c.flags.bits()), (4000, 1));
        cmd.flags = flags::CMD_EXPIRED;
        let c = actuator_controls(&b, &af, Some(&cmd), 4000, false);
        assert!(c.controls.iter().all(|u| *u == 0.0) && c.mode.is_empty());
        assert_eq!(c.flags.bits(), 0);
        assert_eq!(commanded_speeds(&af, Some(&cmd)), [0.0; 4]);
    }
}
