//! The relay to an outside controller: a [`ControlLaw`] whose steps are computed by another
//! program, in any language, over iceoryx2 ([`quadrig_msg::foreign`], docs/abi.md).
//!
//! The controller process starts the program with the run's prefix in its environment
//! (`QUADRIG_FOREIGN_PREFIX`, and `QUADRIG_ABI`), waits for its hello and checks its ABI
//! version, then in every step sends one request and waits for the reply that echoes it:
//! in realtime up to three quarters of the controller's slot (the time to the mixer's phase),
//! in event mode up to a period, in lockstep up to [`LOCKSTEP_WAIT_NS`]. A reply that misses
//! its wait is no answer: nothing is published that cycle (the mixer's stale-command
//! failsafe takes over after its periods), and the late reply is dropped and counted, never
//! used for a later state. Everything else a law gets from the node holds for it too: a
//! non-finite reply is refused and the last valid command goes out.
//!
//! The program's own stamps (when it took a request, when it answered) time it: its
//! wake-up, its execution and the round trip go into HDR histograms, written at the end as
//! `foreign.timing.json`. If it exits, or answers nothing for [`HANG_NS`] in realtime
//! and event mode (one lockstep wait in lockstep), the controller process fails naming it.

use crate::clock::now_ns;
use crate::ipc::{self as svc, IpcSetupError, Qos};
use crate::timing::{Hist, Summary};
use crate::Mode;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use quadrig::control::law::ControlLaw;
use quadrig::control::{Command, ControlModel, Measured, Reference};
use quadrig_msg::foreign::{ForeignHello, ForeignReply, ForeignRequest};
use quadrig_msg::ABI_VERSION;
use serde::{Deserialize, Serialize};
use std::os::unix::process::CommandExt;
use std::process::{Child, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The environment variable that gives the outside program the run's service prefix.
pub const ENV_PREFIX: &str = "QUADRIG_FOREIGN_PREFIX";
/// The environment variable that gives it the rig's ABI version.
pub const ENV_ABI: &str = "QUADRIG_ABI";
/// Longest wait for one reply in lockstep, ns (half the launcher's lockstep hang bound).
pub const LOCKSTEP_WAIT_NS: u64 = 500_000_000;
/// Realtime and event mode: no answer for this long and the program is declared hung, ns
/// (1 s). The vehicle does not wait for it: the mixer's failsafe has engaged after its
/// stale periods. This only names the program and ends its part; it is longer than the
/// launcher's 100 ms for its own processes because an outside program is usually not
/// real-time scheduled, and a loaded host can hold it off the CPU for tens of ms.
pub const HANG_NS: u64 = 1_000_000_000;
/// A reply wait shorter than this polls on the clock in [`POLL_NS`] steps, ns.
const POLL_BELOW_NS: u64 = 20_000_000;
/// Step of that poll, ns.
const POLL_NS: u64 = 20_000;
/// Requests whose send time is kept to time a late reply.
const SENT_RING: usize = 16;
/// How long to wait for the program's hello, s (under the launcher's 20 s default for
/// READY, so that a program that never says hello is named as such).
pub const HELLO_TIMEOUT_S: u64 = 15;

/// Why the relay could not start, or stopped.
#[derive(Debug, thiserror::Error)]
pub enum ForeignError {
    /// Its services or ports could not be set up.
    #[error(transparent)]
    Ipc(#[from] IpcSetupError),
    /// The program could not be started.
    #[error("starting the outside controller `{command}`: {source}")]
    Spawn {
        /// The command.
        command: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// It exited (before its hello, or in flight).
    #[error("the outside controller `{command}` exited ({status}) {when}")]
    Exited {
        /// The command.
        command: String,
        /// Its exit status.
        status: String,
        /// When.
        when: String,
    },
    /// It sent no hello in time.
    #[error("the outside controller `{command}` sent no hello on `{service}` within {HELLO_TIMEOUT_S} s (docs/abi.md, foreign controllers)")]
    NoHello {
        /// The command.
        command: String,
        /// The hello service.
        service: String,
    },
    /// It speaks another ABI version.
    #[error("the outside controller `{command}` speaks quadrig ABI v{theirs}; this rig speaks v{ours}: refusing to fly it (update it to v{ours}; docs/abi.md)")]
    AbiMismatch {
        /// The command.
        command: String,
        /// Its version.
        theirs: u32,
        /// Ours.
        ours: u32,
    },
    /// It stopped answering.
    #[error("the outside controller `{command}` hung: no answer for {ms} ms (its last answer {last_tick} periods into the flight)")]
    Hung {
        /// The command.
        command: String,
        /// How long it gave no answer, ms.
        ms: u64,
        /// The tick of its last answer.
        last_tick: u64,
    },
    /// An iceoryx2 operation failed in flight.
    #[error("iceoryx2 {op} on the relay to `{command}` failed: {reason}")]
    Io {
        /// The operation.
        op: &'static str,
        /// The command.
        command: String,
        /// Why.
        reason: String,
    },
}

/// What the relay measured, written as `foreign.timing.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ForeignTiming {
    /// The command that was flown.
    pub command: String,
    /// Its ABI version (from its hello).
    pub abi: u32,
    /// Requests sent.
    pub requests: u64,
    /// Requests answered in time.
    pub answered: u64,
    /// Requests that got no answer in time (nothing published those cycles).
    pub unanswered: u64,
    /// Replies that came after their wait and were dropped.
    pub late: u64,
    /// Request sent to the program taking it, ns (its wake-up).
    pub wake_ns: Summary,
    /// Taking the request to sending the reply, ns (its execution).
    pub exec_ns: Summary,
    /// Request sent to reply received, ns.
    pub round_trip_ns: Summary,
    /// Late replies: their request sent to their arrival, ns (how long the program really
    /// took when it missed its wait).
    pub late_round_trip_ns: Summary,
}

/// What the relay shares with the shell around the node: the wait the mode allows, and how
/// it is going.
pub struct RelayHandle {
    wait_ns: AtomicU64,
    hang_ns: AtomicU64,
    state: Mutex<RelayState>,
}

struct RelayState {
    failure: Option<ForeignError>,
    child: Child,
    timing: ForeignTiming,
    wake: Hist,
    exec: Hist,
    rtt: Hist,
    late_rtt: Hist,
}

impl RelayHandle {
    /// Sets the waits for the flight's mode and schedule (ns): realtime three quarters of
    /// the time from the controller's phase to the mixer's, event one period, lockstep
    /// [`LOCKSTEP_WAIT_NS`].
    pub fn arm(&self, mode: Mode, period: u64, phase_c: u64, phase_m: u64) {
        let (wait, hang) = match mode {
            Mode::Realtime => (phase_m.saturating_sub(phase_c) * 3 / 4, HANG_NS),
            Mode::Event => (period, HANG_NS),
            Mode::Lockstep => (LOCKSTEP_WAIT_NS, LOCKSTEP_WAIT_NS),
        };
        self.wait_ns.store(wait.max(1), Ordering::Relaxed);
        self.hang_ns.store(hang, Ordering::Relaxed);
    }

    /// Why the relay stopped, if it did (taken once).
    pub fn failure(&self) -> Option<ForeignError> {
        self.lock().failure.take()
    }

    /// The timing so far.
    pub fn timing(&self) -> ForeignTiming {
        let s = self.lock();
        let mut t = s.timing.clone();
        t.wake_ns = s.wake.summary();
        t.exec_ns = s.exec.summary();
        t.round_trip_ns = s.rtt.summary();
        t.late_round_trip_ns = s.late_rtt.summary();
        t
    }

    /// Stops the program (SIGTERM, then SIGKILL after a second) and reaps it.
    pub fn stop(&self) {
        let mut s = self.lock();
        if let Ok(None) = s.child.try_wait() {
            // SAFETY: kill(2) on our own child, which we have not reaped.
            unsafe { libc::kill(s.child.id() as i32, libc::SIGTERM) };
            let until = now_ns() + 1_000_000_000;
            while matches!(s.child.try_wait(), Ok(None)) && now_ns() < until {
                std::thread::sleep(Duration::from_millis(5));
            }
            let _ = s.child.kill();
            let _ = s.child.wait();
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, RelayState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The relay as a law: each step is one request and its reply.
pub struct ForeignLaw {
    // Ports before the node: they are dropped first.
    request: Publisher<ipc::Service, ForeignRequest, ()>,
    request_event: Notifier<ipc::Service>,
    reply: Subscriber<ipc::Service, ForeignReply, ()>,
    reply_event: Listener<ipc::Service>,
    _node: Node<ipc::Service>,
    shared: Arc<RelayHandle>,
    command: String,
    model: ControlModel,
    h: f64,
    seq: u64,
    /// Send times of the newest requests, by `seq % SENT_RING` (to time late replies).
    sent: [u64; SENT_RING],
    /// Control periods since the first request.
    periods: u64,
    reset: bool,
    /// When the program last answered in time (or the flight started), ns.
    last_answer_ns: u64,
    last_answer_periods: u64,
}

fn io(op: &'static str, command: &str, e: impl core::fmt::Debug) -> ForeignError {
    ForeignError::Io {
        op,
        command: command.into(),
        reason: format!("{e:?}"),
    }
}

impl ForeignLaw {
    /// Opens the relay's services under `prefix`, starts `command` and waits for its
    /// hello; refuses it if it speaks another ABI version.
    pub fn start(
        prefix: &str,
        command: &[String],
        model: ControlModel,
        h: f64,
    ) -> Result<(ForeignLaw, Arc<RelayHandle>), ForeignError> {
        let label = command.join(" ");
        let node = svc::node(&format!("quadrig-relay-{}", std::process::id()))?;
        let hello_leaf = "foreign/hello";
        let request_leaf = "foreign/request";
        let reply_leaf = "foreign/reply";
        let hello = svc::subscriber::<ForeignHello>(&node, prefix, hello_leaf, Qos::Command)?;
        let request = svc::publisher::<ForeignRequest>(&node, prefix, request_leaf, Qos::Data)?;
        let request_event = svc::notifier(&node, prefix, request_leaf)?;
        let reply = svc::subscriber::<ForeignReply>(&node, prefix, reply_leaf, Qos::Data)?;
        let reply_event = svc::listener(&node, prefix, reply_leaf)?;
        let mut cmd = std::process::Command::new(&command[0]);
        cmd.args(&command[1..])
            .env(ENV_PREFIX, prefix)
            .env(ENV_ABI, ABI_VERSION.to_string())
            .env_remove(crate::nonce::ENV)
            .env_remove(crate::nonce::ENV_FILE)
            .stdin(Stdio::null())
            .stdout(Stdio::null());
        // SAFETY: prctl is async-signal-safe; the child dies with this process.
        unsafe {
            cmd.pre_exec(|| {
                if libc::prctl(
                    libc::PR_SET_PDEATHSIG,
                    libc::SIGKILL as libc::c_ulong,
                    0,
                    0,
                    0,
                ) != 0
                {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let mut child = cmd.spawn().map_err(|source| ForeignError::Spawn {
            command: label.clone(),
            source,
        })?;
        let end = now_ns() + HELLO_TIMEOUT_S * 1_000_000_000;
        let theirs = loop {
            if let Ok(Some(s)) = hello.receive() {
                break s.payload().abi;
            }
            if let Ok(Some(st)) = child.try_wait() {
                return Err(ForeignError::Exited {
                    command: label,
                    status: st.to_string(),
                    when: "before its hello".into(),
                });
            }
            if now_ns() > end || crate::signals::termination_requested() {
                let _ = child.kill();
                let _ = child.wait();
                return Err(ForeignError::NoHello {
                    command: label,
                    service: svc::service_name(prefix, hello_leaf),
                });
            }
            std::thread::sleep(Duration::from_millis(2));
        };
        if theirs != ABI_VERSION {
            let _ = child.kill();
            let _ = child.wait();
            return Err(ForeignError::AbiMismatch {
                command: label,
                theirs,
                ours: ABI_VERSION,
            });
        }
        let timing = ForeignTiming {
            command: label.clone(),
            abi: theirs,
            requests: 0,
            answered: 0,
            unanswered: 0,
            late: 0,
            wake_ns: Summary::default(),
            exec_ns: Summary::default(),
            round_trip_ns: Summary::default(),
            late_round_trip_ns: Summary::default(),
        };
        let hist = || Hist::new().map_err(|e| io("histogram", &label, e));
        let shared = Arc::new(RelayHandle {
            wait_ns: AtomicU64::new(LOCKSTEP_WAIT_NS),
            hang_ns: AtomicU64::new(LOCKSTEP_WAIT_NS),
            state: Mutex::new(RelayState {
                failure: None,
                child,
                timing,
                wake: hist()?,
                exec: hist()?,
                rtt: hist()?,
                late_rtt: hist()?,
            }),
        });
        let law = ForeignLaw {
            request,
            request_event,
            reply,
            reply_event,
            _node: node,
            shared: shared.clone(),
            command: label,
            model,
            h,
            seq: 0,
            sent: [0; SENT_RING],
            periods: 0,
            reset: false,
            last_answer_ns: 0,
            last_answer_periods: 0,
        };
        Ok((law, shared))
    }

    fn request(&self, m: &Measured, r: &Reference, tick: u64, steps: u64) -> ForeignRequest {
        ForeignRequest {
            seq: self.seq,
            periods: tick,
            steps,
            t_ns: now_ns(),
            reset: u32::from(self.reset),
            _pad: 0,
            h: self.h,
            mass: self.model.mass,
            inertia: self.model.inertia,
            g: self.model.g,
            pos: m.pos,
            vel: m.vel,
            euler: m.euler,
            euler_rates: m.euler_rates,
            body_rates: m.body_rates,
            motor_speeds: m.motor_speeds,
            ref_pos: r.pos,
            ref_vel: r.vel,
            ref_acc: r.acc,
            ref_yaw: [r.psi, r.psi_d, r.psi_dd],
        }
    }

    /// Sends the request and waits for its reply, up to the mode's wait.
    fn ask(&mut self, req: ForeignRequest) -> Result<Option<ForeignReply>, ForeignError> {
        self.request
            .send_copy(req)
            .map_err(|e| io("send", &self.command, e))?;
        self.request_event
            .notify()
            .map_err(|e| io("notify", &self.command, e))?;
        self.sent[req.seq as usize % SENT_RING] = req.t_ns;
        let wait = self.shared.wait_ns.load(Ordering::Relaxed);
        let end = req.t_ns + wait;
        // Late replies seen in this step: counted, and those of the newest requests timed,
        // all recorded under one lock after the wait (none is taken in it).
        let mut late = 0u64;
        let mut late_rtt = [0u64; SENT_RING];
        let mut timed = 0;
        let got = loop {
            let mut found = None;
            while let Some(s) = self
                .reply
                .receive()
                .map_err(|e| io("receive", &self.command, e))?
            {
                let rep = *s.payload();
                if rep.seq == req.seq {
                    found = Some(rep);
                } else {
                    late += 1;
                    let recent = req
                        .seq
                        .checked_sub(rep.seq)
                        .is_some_and(|d| d < SENT_RING as u64);
                    if recent && timed < SENT_RING {
                        let sent = self.sent[rep.seq as usize % SENT_RING];
                        late_rtt[timed] = now_ns().saturating_sub(sent);
                        timed += 1;
                    }
                }
            }
            if found.is_some() {
                break found;
            }
            let now = now_ns();
            if now >= end {
                break None;
            }
            if wait <= POLL_BELOW_NS {
                // A short wait polls on the clock: the event's timed wait is only as fine
                // as the kernel's tick, far coarser than a slot.
                crate::clock::sleep_for(POLL_NS.min(end - now));
            } else {
                // Bounded by the wait; a notification of a stale reply just loops.
                let slice = Duration::from_nanos((end - now).min(10_000_000));
                match self.reply_event.timed_wait(|_| {}, slice) {
                    Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                    Err(e) => return Err(io("wait", &self.command, e)),
                }
            }
        };
        let received = now_ns();
        let mut s = self.shared.lock();
        s.timing.requests += 1;
        s.timing.late += late;
        late_rtt[..timed]
            .iter()
            .for_each(|&ns| s.late_rtt.record(ns));
        match got {
            Some(rep) => {
                s.timing.answered += 1;
                s.wake.record(rep.wake_ns.saturating_sub(req.t_ns));
                s.exec.record(rep.done_ns.saturating_sub(rep.wake_ns));
                s.rtt.record(received - req.t_ns);
            }
            None => s.timing.unanswered += 1,
        }
        Ok(got)
    }

    fn fail(&self, e: ForeignError) {
        let mut s = self.shared.lock();
        if s.failure.is_none() {
            s.failure = Some(e);
        }
    }
}

impl ControlLaw for ForeignLaw {
    fn step(&mut self, m: &Measured, r: &Reference, steps: u64) -> Option<Command> {
        if self.seq > 0 {
            self.periods += steps;
        }
        let tick = self.periods;
        let req = self.request(m, r, tick, steps);
        self.seq += 1;
        self.reset = false;
        if self.last_answer_ns == 0 {
            self.last_answer_ns = req.t_ns;
        }
        let got = match self.ask(req) {
            Ok(g) => g,
            Err(e) => {
                self.fail(e);
                None
            }
        };
        if let Some(rep) = got {
            self.last_answer_ns = now_ns();
            self.last_answer_periods = tick;
            return Some(Command {
                wrench: rep.wrench,
                euler_ref: rep.euler_ref,
            });
        }
        let exited = {
            let mut s = self.shared.lock();
            s.child.try_wait().ok().flatten()
        };
        if let Some(st) = exited {
            self.fail(ForeignError::Exited {
                command: self.command.clone(),
                status: st.to_string(),
                when: format!(
                    "in flight (its last answer {} periods in)",
                    self.last_answer_periods
                ),
            });
        } else {
            let silent = now_ns().saturating_sub(self.last_answer_ns);
            if silent >= self.shared.hang_ns.load(Ordering::Relaxed) {
                self.fail(ForeignError::Hung {
                    command: self.command.clone(),
                    ms: silent / 1_000_000,
                    last_tick: self.last_answer_periods,
                });
            }
        }
        None
    }

    fn reset(&mut self) {
        self.reset = true;
    }
}
