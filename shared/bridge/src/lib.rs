//! Plant backends that bridge to a far end: an external simulator or a real vehicle
//! (docs/bridges.md).
//!
//! - [`native`]: the rig's own protocol over UDP, for custom hardware;
//! - [`px4`]: PX4's simulator MAVLink interface, with the rig in PX4's place;
//! - [`ardupilot`]: ArduPilot's JSON interface, with the rig in ArduPilot's place.
//!
//! Each is a [`PlantBackend`]: the plant process steps it exactly as it steps the built-in
//! simulator, so the controller and the mixer cannot tell which one flies. Silence from
//! the far end is never an error of a step: [`LinkWatch`] holds the newest state, flags it
//! STALE, and after the link timeout LINK_LOST.

pub mod ardupilot;
pub mod key;
pub mod native;
mod poll;
pub mod px4;
pub mod px4_signing;

pub use key::{KeyError, LinkKey};

use quadrig::config::RunConfig;
use quadrig::node::{Flight, LinkStats, PlantBackend, PlantNode};
use quadrig_msg::{flags, PlantState};
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::time::Duration;

/// Which plant the plant process flies: `--backend`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BackendKind {
    /// The built-in RK4 simulator.
    Sim,
    /// PX4's simulator MAVLink interface (HIL_* messages), TCP client to port 4560.
    Px4Mavlink,
    /// ArduPilot's JSON interface: servo packets to UDP 9002, JSON state back.
    ArdupilotJson,
    /// The rig's native protocol over UDP.
    Native,
}

impl BackendKind {
    /// Every backend's name, as `--backend` takes it.
    pub const NAMES: &'static [&'static str] = &["sim", "px4-mavlink", "ardupilot-json", "native"];

    /// The backend called `name`.
    pub fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "sim" => BackendKind::Sim,
            "px4-mavlink" => BackendKind::Px4Mavlink,
            "ardupilot-json" => BackendKind::ArdupilotJson,
            "native" => BackendKind::Native,
            _ => return None,
        })
    }

    /// The name `--backend` takes.
    pub fn as_str(self) -> &'static str {
        match self {
            BackendKind::Sim => "sim",
            BackendKind::Px4Mavlink => "px4-mavlink",
            BackendKind::ArdupilotJson => "ardupilot-json",
            BackendKind::Native => "native",
        }
    }

    /// The far end's address when none is given (`None` for the simulator).
    pub fn default_peer(self) -> Option<&'static str> {
        match self {
            BackendKind::Sim => None,
            BackendKind::Px4Mavlink => Some("tcp:127.0.0.1:4560"),
            BackendKind::ArdupilotJson => Some("127.0.0.1:9002"),
            BackendKind::Native => Some("127.0.0.1:9100"),
        }
    }

    /// The link's authentication when `--link-auth` is not given: a key for native, none
    /// for the simulators' protocols (simulators do not sign).
    pub fn default_auth(self) -> LinkAuth {
        match self {
            BackendKind::Native => LinkAuth::Key,
            _ => LinkAuth::None,
        }
    }

    /// The link key the bridge uses under `auth` (the backend's default when `None`):
    /// with [`LinkAuth::Key`], the one of `file` (`--link-key-file`) or the environment
    /// ([`LinkKey::load`]), which must be there; with [`LinkAuth::None`], none.
    pub fn link_key(
        self,
        auth: Option<LinkAuth>,
        file: Option<&std::path::Path>,
    ) -> Result<Option<LinkKey>, KeyError> {
        let backend = self.as_str();
        match auth.unwrap_or(self.default_auth()) {
            LinkAuth::Key if matches!(self, BackendKind::Sim | BackendKind::ArdupilotJson) => {
                Err(KeyError::Unsupported { backend })
            }
            LinkAuth::Key => LinkKey::load(file)?.map(Some).ok_or(KeyError::Missing {
                backend,
                default: if auth.is_none() { " (the default)" } else { "" },
            }),
            LinkAuth::None if file.is_some() => Err(KeyError::Unused),
            LinkAuth::None => Ok(None),
        }
    }
}

/// How a bridge authenticates its link: `--link-auth`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkAuth {
    /// With the link key: the native protocol's MAC, PX4's MAVLink 2 signing.
    Key,
    /// Unauthenticated (the native protocol: loopback only).
    None,
}

impl LinkAuth {
    /// Every value's name, as `--link-auth` takes it.
    pub const NAMES: &'static [&'static str] = &["key", "none"];

    /// The value called `name`.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "key" => Some(LinkAuth::Key),
            "none" => Some(LinkAuth::None),
            _ => None,
        }
    }

    /// The name `--link-auth` takes.
    pub fn as_str(self) -> &'static str {
        match self {
            LinkAuth::Key => "key",
            LinkAuth::None => "none",
        }
    }
}

/// How a bridge treats its link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BridgeOptions {
    /// How long a realtime step waits for a fresh state at most (besides the end of the
    /// plant's slot); in lockstep, how long ArduPilot's and the native bridge wait before
    /// they re-send.
    pub step_timeout: Duration,
    /// Silence after which the link is lost (LINK_LOST).
    pub link_timeout: Duration,
    /// How long setup waits for the far end to connect or answer, and the flight's start
    /// for its first state.
    pub connect_timeout: Duration,
    /// The link key (native: the frame MAC; px4-mavlink: MAVLink 2 signing); `None`
    /// leaves the link unauthenticated (native: loopback only).
    pub key: Option<LinkKey>,
    /// Fly in realtime even when the far end's round trip, measured before cycle 0, does
    /// not fit the plant's slot (its states then come a period late: stale steps).
    pub accept_stale: bool,
    /// How long the far end waits for a command before it flies the step without one
    /// (RotorPy's PX4 vehicle: 10 ms), when known. In lockstep a PX4 command later than
    /// [`LATE_FRACTION`] of it is dropped (counted): it could reach the far end after it
    /// flew on, queued behind, and every step after would fly the command before.
    pub peer_wait: Option<Duration>,
}

/// The part of the far end's command wait after which a lockstep PX4 command is late.
pub const LATE_FRACTION: f64 = 0.5;

/// The round trips timed before cycle 0 (the start-up check against the plant's slot).
pub const SETUP_EXCHANGES: usize = 8;

/// The time kept at the end of the plant's slot for its publish, ns: a quarter of the
/// slot, at most 100 us.
pub fn publish_margin_ns(slot_ns: u64) -> u64 {
    (slot_ns / 4).min(100_000)
}

impl BridgeOptions {
    /// When a step that sent its command at `sent_ns` stops waiting for its fresh state.
    /// In realtime: after the step timeout or at the end of the plant's slot less
    /// [`publish_margin_ns`], whichever comes first, so that a late state costs the step
    /// its freshness and never the plant its deadline. In lockstep a step is never
    /// answered twice: it waits on until the link timeout (`lost`: the link is lost
    /// already, the step timeout), and the failsafe takes over after that.
    pub fn step_until(&self, flight: &Flight, sent_ns: u64, lost: bool) -> u64 {
        let ns = |d: Duration| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        if flight.lockstep {
            let wait = if lost {
                self.step_timeout
            } else {
                self.link_timeout
            };
            return sent_ns.saturating_add(ns(wait));
        }
        let slot_end = flight
            .slot_end(sent_ns)
            .saturating_sub(publish_margin_ns(flight.phase_c_ns));
        sent_ns.saturating_add(ns(self.step_timeout)).min(slot_end)
    }
}

impl Default for BridgeOptions {
    fn default() -> Self {
        BridgeOptions {
            step_timeout: Duration::from_millis(20),
            link_timeout: Duration::from_millis(250),
            connect_timeout: Duration::from_secs(30),
            key: None,
            accept_stale: false,
            peer_wait: None,
        }
    }
}

/// The round trips timed before cycle 0, us.
#[derive(Debug, Clone, Default)]
pub struct SetupRtt {
    us: Vec<u64>,
}

impl SetupRtt {
    /// One round trip of `us`.
    pub fn push(&mut self, us: u64) {
        self.us.push(us);
    }

    /// The count, median and 90th percentile (nearest rank), us; zeros with none.
    pub fn summary(&self) -> (u64, u64, u64) {
        let mut v = self.us.clone();
        v.sort_unstable();
        let at = |q: f64| {
            if v.is_empty() {
                0
            } else {
                v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1]
            }
        };
        (v.len() as u64, at(0.5), at(0.9))
    }

    /// Whether no round trip was timed yet.
    pub fn is_empty(&self) -> bool {
        self.us.is_empty()
    }

    /// The start-up verdict of `backend` ([`check_round_trip`] on these round trips): a
    /// far end too slow for the plant's slot is refused, unless `accept_stale`, when it is
    /// only warned about.
    pub fn judge(
        &self,
        backend: &str,
        flight: &Flight,
        accept_stale: bool,
    ) -> Result<(), quadrig::node::BackendError> {
        let (_, p50, p90) = self.summary();
        match check_round_trip(backend, flight, p50, p90) {
            Err(msg) if !accept_stale => Err(quadrig::node::BackendError::TooSlow(msg)),
            Err(msg) => {
                eprintln!("plant-proc: warning: {msg} (accepted)");
                Ok(())
            }
            Ok(()) => Ok(()),
        }
    }

    /// Writes the summary into `stats`.
    pub fn report(&self, stats: &mut LinkStats) {
        let (n, p50, p90) = self.summary();
        stats.setup_rtt_count = n;
        stats.setup_rtt_p50_us = p50;
        stats.setup_rtt_p90_us = p90;
    }
}

/// Whether a far end whose round trip before cycle 0 was `p50_us` / `p90_us` fits the
/// plant's slot of `flight` (what is left of it after the publish margin). Always in
/// lockstep, where the rig waits for the far end. Else the message names the round trip,
/// the slot, and the rate and phases that would fit.
pub fn check_round_trip(
    backend: &str,
    flight: &Flight,
    p50_us: u64,
    p90_us: u64,
) -> Result<(), String> {
    let slot = flight.phase_c_ns;
    let fits = slot.saturating_sub(publish_margin_ns(slot)) / 1000;
    if flight.lockstep || p90_us <= fits {
        return Ok(());
    }
    let rate = 1e9 / flight.period_ns.max(1) as f64;
    // With the default phases the slot is T/3 and the margin at most 100 us.
    let need_ns = (p90_us + 1) * 1000 + 100_000;
    let max_hz = (1e9 / (3 * need_ns) as f64).floor();
    let mut msg = format!(
        "{backend}: round trip p90 {:.2} ms (p50 {:.2} ms, measured before cycle 0) > the \
         plant's slot {:.2} ms ({:.2} ms after the publish margin) at {rate:.0} Hz: every \
         realtime step would fly a state a period old. Fits at <= {max_hz:.0} Hz with the \
         default phases",
        p90_us as f64 / 1e3,
        p50_us as f64 / 1e3,
        slot as f64 / 1e6,
        fits as f64 / 1e3,
    );
    let period = flight.period_ns;
    let c = need_ns.div_ceil(1000);
    let c_ns = c * 1000;
    // The controller and the mixer keep a slot of at least 10 % of the period each.
    if c_ns + period / 5 <= period {
        let m = (c_ns + (period - c_ns) / 2).div_ceil(1000);
        msg += &format!(", or at {rate:.0} Hz with --phases {c}us,{m}us");
    }
    msg += "; --accept-stale-steps flies it anyway";
    Err(msg)
}
/// Setting up a bridge failed.
#[derive(Debug, thiserror::Error)]
pub enum BridgeSetupError {
    /// The address did not parse or resolve.
    #[error("bad bridge address `{0}` (expected HOST:PORT)")]
    Address(String),
    /// The socket could not be set up.
    #[error("socket for {addr}: {source}")]
    Socket {
        /// The address.
        addr: String,
        /// OS error.
        source: std::io::Error,
    },
    /// The far end did not connect or answer within the connect timeout.
    #[error("{backend} at {addr}: no answer within {secs:.1} s")]
    NoPeer {
        /// The backend's name.
        backend: &'static str,
        /// The address.
        addr: String,
        /// The connect timeout, s.
        secs: f64,
    },
    /// The run's configuration does not fit the backend.
    #[error("{backend}: {what}")]
    Config {
        /// The backend's name.
        backend: &'static str,
        /// What does not fit (names the field and the allowed values).
        what: String,
    },
}

/// Refuses a `[bridge]` section that does not fit the airframe, for `backend`.
pub(crate) fn check_config(cfg: &RunConfig, backend: &'static str) -> Result<(), BridgeSetupError> {
    cfg.bridge
        .validate(&cfg.airframe)
        .map_err(|what| BridgeSetupError::Config { backend, what })
}

/// The first socket address `hostport` resolves to (`addr` names it in the error).
pub(crate) fn resolve(addr: &str, hostport: &str) -> Result<SocketAddr, BridgeSetupError> {
    hostport
        .to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .ok_or_else(|| BridgeSetupError::Address(addr.into()))
}

/// A setup error of the socket for `addr`.
pub(crate) fn socket_error(addr: &str) -> impl Fn(std::io::Error) -> BridgeSetupError + '_ {
    move |source| BridgeSetupError::Socket {
        addr: addr.into(),
        source,
    }
}

/// A receive that timed out or was interrupted: wait on (a datagram socket's read
/// timeout reports as either `WouldBlock` or `TimedOut`).
pub(crate) fn recv_timed_out(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock
            | std::io::ErrorKind::TimedOut
            | std::io::ErrorKind::Interrupted
    )
}

/// A UDP socket on any local port of `remote`'s family, connected to it, non-blocking
/// (every receive waits in [`poll`]).
pub(crate) fn udp_to(addr: &str, remote: SocketAddr) -> Result<UdpSocket, BridgeSetupError> {
    let local = if remote.is_ipv4() {
        "0.0.0.0:0"
    } else {
        "[::]:0"
    };
    let sock = UdpSocket::bind(local).map_err(socket_error(addr))?;
    sock.connect(remote).map_err(socket_error(addr))?;
    sock.set_nonblocking(true).map_err(socket_error(addr))?;
    Ok(sock)
}

/// Builds the plant backend `kind` for the run `cfg`; `peer` is the far end's address
/// (its default when `None`).
pub fn open(
    kind: BackendKind,
    peer: Option<&str>,
    cfg: &RunConfig,
    opts: &BridgeOptions,
) -> Result<Box<dyn PlantBackend>, BridgeSetupError> {
    let peer = peer.or(kind.default_peer()).unwrap_or_default();
    Ok(match kind {
        BackendKind::Sim => Box::new(PlantNode::new(cfg)),
        BackendKind::Px4Mavlink => Box::new(px4::Px4Bridge::connect(peer, cfg, opts)?),
        BackendKind::ArdupilotJson => {
            Box::new(ardupilot::ArdupilotBridge::connect(peer, cfg, opts)?)
        }
        BackendKind::Native => Box::new(native::NativeBridge::connect(peer, cfg, opts)?),
    })
}

/// The newest state from the far end and the age of the link, in the plant's own time
/// (nanoseconds passed in; nothing here reads a clock).
#[derive(Debug, Clone)]
pub struct LinkWatch {
    timeout_ns: u64,
    held: Option<PlantState>,
    last_fresh_ns: Option<u64>,
    /// When the command not yet answered by a fresh state went out.
    pending_ns: Option<u64>,
    rtt_us: hdrhistogram::Histogram<u64>,
    lost: bool,
    /// The counters (the bridge adds its own: sent, bad, ...).
    pub stats: LinkStats,
}

impl LinkWatch {
    /// A link that is lost after `timeout` of silence.
    pub fn new(timeout: Duration) -> Self {
        LinkWatch {
            timeout_ns: u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX),
            held: None,
            last_fresh_ns: None,
            pending_ns: None,
            // 1 us .. 60 s, 3 significant digits: allocated here, never while recording.
            rtt_us: hdrhistogram::Histogram::new_with_bounds(1, 60_000_000, 3)
                .expect("static histogram bounds"),
            lost: false,
            stats: LinkStats::default(),
        }
    }

    /// A command (not a re-send) went out at `now_ns`: the next fresh state answers it,
    /// and the time between is a round trip. Bridges call it in lockstep only: in
    /// realtime the state a step reads usually answers the previous period's command.
    pub fn sent(&mut self, now_ns: u64) {
        self.stats.sent += 1;
        self.pending_ns = Some(now_ns);
    }

    /// The counters, with the round-trip percentiles filled in.
    pub fn report(&self) -> LinkStats {
        let mut s = self.stats;
        let h = &self.rtt_us;
        s.rtt_count = h.len();
        if !h.is_empty() {
            s.rtt_p50_us = h.value_at_quantile(0.5);
            s.rtt_p99_us = h.value_at_quantile(0.99);
            s.rtt_max_us = h.max();
        }
        s
    }

    /// A fresh state arrived at `now_ns`: it is held and returned.
    pub fn fresh(&mut self, now_ns: u64, s: PlantState) -> PlantState {
        if let Some(t) = self.last_fresh_ns {
            let gap_us = now_ns.saturating_sub(t) / 1000;
            self.stats.max_gap_us = self.stats.max_gap_us.max(gap_us);
        }
        if let Some(t) = self.pending_ns.take() {
            let us = (now_ns.saturating_sub(t) / 1000).clamp(1, 60_000_000);
            // Within the bounds, so recording cannot fail.
            let _ = self.rtt_us.record(us);
        }
        self.stats.fresh += 1;
        self.last_fresh_ns = Some(now_ns);
        self.lost = false;
        self.held = Some(s);
        s
    }

    /// No fresh state came for this step by `now_ns`: the newest held one (a zero state
    /// before any), flagged STALE, and LINK_LOST once the link has been silent for the
    /// timeout (counted once per loss). `since_ns` is when the bridge started waiting for
    /// its first state.
    pub fn missing(&mut self, now_ns: u64, since_ns: u64) -> PlantState {
        self.stats.missing += 1;
        let mut s = self.held.unwrap_or_default();
        s.flags |= flags::STALE;
        let silent = now_ns.saturating_sub(self.last_fresh_ns.unwrap_or(since_ns));
        if silent >= self.timeout_ns {
            if !self.lost {
                self.stats.lost += 1;
            }
            self.lost = true;
            s.flags |= flags::LINK_LOST;
        }
        s
    }

    /// Whether the link is lost now.
    pub fn is_lost(&self) -> bool {
        self.lost
    }

    /// Declares the link lost at once (the far end closed it).
    pub fn close(&mut self) {
        if !self.lost {
            self.stats.lost += 1;
        }
        self.lost = true;
        self.last_fresh_ns = Some(0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn realtime_waits_within_the_plants_slot_and_lockstep_until_the_link_timeout() {
        let o = BridgeOptions::default();
        // 1 kHz from t0 = 10 ms: the plant's slot is [t0 + kT, t0 + kT + 333 us).
        let f = Flight::realtime(10_000_000, 1_000_000);
        let margin = publish_margin_ns(f.phase_c_ns);
        assert_eq!(margin, 83_333);
        // Sent 50 us into cycle 3's slot: waits to its end less the margin.
        let sent = 13_050_000;
        assert_eq!(o.step_until(&f, sent, false), 13_333_333 - margin);
        // Sent past the slot: no wait at all.
        assert!(o.step_until(&f, 13_400_000, false) <= 13_400_000);
        // At 1 Hz the step timeout bounds it.
        let slow = Flight::realtime(0, 1_000_000_000);
        assert_eq!(o.step_until(&slow, 5, false), 5 + 20_000_000);
        let l = Flight::lockstep(1_000_000);
        assert_eq!(o.step_until(&l, 7, false), 7 + 250_000_000);
        assert_eq!(o.step_until(&l, 7, true), 7 + 20_000_000);
    }

    #[test]
    fn a_round_trip_longer_than_the_slot_is_refused_naming_what_fits() {
        let f = Flight::realtime(0, 1_000_000);
        assert!(check_round_trip("px4", &f, 100, 200).is_ok());
        let e = check_round_trip("px4", &f, 1500, 1900).unwrap_err();
        for s in [
            "p90 1.90 ms",
            "slot 0.33 ms",
            "1000 Hz",
            "<= 166 Hz",
            "--accept-stale-steps",
        ] {
            assert!(e.contains(s), "`{s}` not in {e}");
        }
        // 1.9 ms does not leave the others a tenth of a 1 ms period each: no phases offered.
        assert!(!e.contains("--phases"), "{e}");
        let e = check_round_trip("px4", &Flight::realtime(0, 4_000_000), 900, 1500).unwrap_err();
        assert!(e.contains("--phases 1601us,2801us"), "{e}");
        assert!(check_round_trip("px4", &Flight::lockstep(1_000_000), 9000, 9000).is_ok());
        let mut r = SetupRtt::default();
        for us in [5, 1, 4, 2, 3, 9, 8, 7, 6, 10] {
            r.push(us);
        }
        assert_eq!(r.summary(), (10, 5, 9));
    }

    #[test]
    fn names_round_trip() {
        for n in BackendKind::NAMES {
            assert_eq!(BackendKind::parse(n).map(BackendKind::as_str), Some(*n));
        }
        assert_eq!(BackendKind::parse("udp"), None);
    }

    #[test]
    fn silence_is_stale_then_lost_and_a_fresh_state_recovers() {
        let mut w = LinkWatch::new(Duration::from_millis(10));
        let s = PlantState {
            pos: [1.0, 2.0, 3.0],
            ..Default::default()
        };
        w.sent(600_000);
        w.fresh(1_000_000, s);
        assert_eq!(w.report().rtt_max_us, 400);
        let m = w.missing(5_000_000, 0);
        assert_eq!(m.pos, [1.0, 2.0, 3.0]);
        assert_eq!(m.flags & (flags::STALE | flags::LINK_LOST), flags::STALE);
        let m = w.missing(11_000_000, 0);
        assert_ne!(m.flags & flags::LINK_LOST, 0);
        w.missing(12_000_000, 0);
        assert_eq!(w.stats.lost, 1);
        assert!(w.is_lost());
        let f = w.fresh(13_000_000, s);
        assert_eq!(f.flags, 0);
        assert!(!w.is_lost());
        assert_eq!(
            (w.stats.fresh, w.stats.missing, w.stats.max_gap_us),
            (2, 3, 12_000)
        );
    }
}
