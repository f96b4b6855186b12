//! The process side of the [`crate::handshake`]: announce READY, take START (checking the
//! configuration hash), watch for STOP/ABORT during the flight, report DONE/FAILED and
//! linger until STOP. Commands that carry another run's nonce are ignored and counted
//! (reported once on stderr, and in the timing summary).

use super::error::ShellError;
use crate::clock::{now_ns, sleep_for};
use crate::handshake::{command, state, Command, Status, HEARTBEAT_NS};
use crate::ipc::{self as svc, Qos};
use crate::nonce::RunNonce;
use crate::signals::termination_requested;
use crate::Role;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::cell::Cell;
use std::time::Duration;

/// The handshake side of a process.
pub(super) struct Handshake {
    status: Publisher<ipc::Service, Status, ()>,
    commands: Subscriber<ipc::Service, Command, ()>,
    pub(super) me: Status,
    /// When the next heartbeat is due, CLOCK_MONOTONIC ns.
    next_beat: u64,
    nonce: RunNonce,
    role: Role,
    command_service: String,
    /// Commands ignored for carrying another run's nonce.
    foreign: Cell<u64>,
    warned: Cell<bool>,
}

impl Handshake {
    pub(super) fn open(
        node: &Node<ipc::Service>,
        prefix: &str,
        role: Role,
        cfg_hash: u64,
        nonce: RunNonce,
    ) -> Result<Self, ShellError> {
        Ok(Handshake {
            status: svc::publisher::<Status>(node, prefix, "status", Qos::Status)?,
            commands: svc::subscriber::<Command>(node, prefix, "command", Qos::Command)?,
            me: Status {
                role: role as u32,
                pid: std::process::id(),
                cpu: -1,
                config_hash: cfg_hash,
                run_tag: nonce.status_tag(),
                abi: quadrig_msg::ABI_VERSION,
                ..Status::default()
            },
            next_beat: 0,
            nonce,
            role,
            command_service: svc::service_name(prefix, "command"),
            foreign: Cell::new(0),
            warned: Cell::new(false),
        })
    }

    /// Commands ignored so far for carrying another run's nonce.
    pub(super) fn foreign_commands(&self) -> u64 {
        self.foreign.get()
    }

    /// Says once on stderr that commands of another run were ignored (never in the loop:
    /// the flight only counts them).
    pub(super) fn warn_foreign(&self) {
        let n = self.foreign.get();
        if n > 0 && !self.warned.replace(true) {
            eprintln!(
                "{}-proc: warning: ignored {n} command(s) on `{}` that carry another run's nonce (is {} the same for this process and its starter?); they are counted (foreign_commands in the timing summary)",
                self.role.name(),
                self.command_service,
                crate::nonce::ENV
            );
        }
    }

    /// Publishes our status with state `st` and `cycles` done.
    pub(super) fn send(&mut self, st: u32, cycles: u64) {
        self.me.state = st;
        self.me.cycles = cycles;
        self.me.seq += 1;
        let me = self.me;
        let _ = crate::hygiene::in_ipc(|| self.status.send_copy(me));
    }

    /// The in-flight heartbeat: publishes `FLYING` with `cycles` when the last one is at
    /// least [`HEARTBEAT_NS`] old at `now` (one comparison otherwise; no allocation).
    #[inline]
    pub(super) fn heartbeat(&mut self, now: u64, cycles: u64, misses: u64) {
        if now >= self.next_beat {
            self.me.misses = misses;
            self.send(state::FLYING, cycles);
            self.next_beat = now + HEARTBEAT_NS;
        }
    }

    /// The heartbeat outside the cycle loop (a backend waiting for its far end before
    /// cycle 0): publishes the current state again when the last status is at least
    /// [`HEARTBEAT_NS`] old at `now`.
    pub(super) fn keepalive(&mut self, now: u64) {
        if now >= self.next_beat {
            self.send(self.me.state, self.me.cycles);
            self.next_beat = now + HEARTBEAT_NS;
        }
    }

    /// The newest command of our run, if any arrived; commands with another nonce are
    /// counted and dropped.
    pub(super) fn poll(&self) -> Option<Command> {
        let mut last = None;
        while let Ok(Some(c)) =
            crate::hygiene::in_ipc(|| self.commands.receive().map(|s| s.map(|s| *s.payload())))
        {
            if c.nonce == self.nonce.wire() {
                last = Some(c);
            } else {
                self.foreign.set(self.foreign.get() + 1);
            }
        }
        last
    }

    /// Announces READY until START (or ABORT, timeout, termination).
    pub(super) fn wait_start(&mut self, timeout: Duration) -> Result<Option<Command>, ShellError> {
        let end = now_ns() + timeout.as_nanos() as u64;
        let mut next = 0;
        loop {
            if termination_requested() {
                return Ok(None);
            }
            let got = self.poll();
            self.warn_foreign();
            if let Some(c) = got {
                match c.kind {
                    command::START => {
                        if c.config_hash != self.me.config_hash {
                            return Err(ShellError::HashMismatch {
                                ours: self.me.config_hash,
                                theirs: c.config_hash,
                            });
                        }
                        self.send(state::ARMED, 0);
                        return Ok(Some(c));
                    }
                    command::ABORT | command::STOP => return Err(ShellError::Aborted),
                    _ => {}
                }
            }
            let now = now_ns();
            if now > end {
                return Err(ShellError::StartTimeout {
                    secs: timeout.as_secs(),
                    foreign: self.foreign.get(),
                });
            }
            if now >= next {
                self.send(state::READY, 0);
                next = now + 20_000_000;
            }
            sleep_for(2_000_000);
        }
    }

    /// After the flight: publish the final state until STOP, termination or the timeout.
    pub(super) fn linger(&mut self, st: u32, cycles: u64, timeout: Duration) {
        let end = now_ns() + timeout.as_nanos() as u64;
        let mut next = 0;
        while !termination_requested() && now_ns() < end {
            let got = self.poll();
            self.warn_foreign();
            if let Some(c) = got {
                if c.kind == command::STOP || c.kind == command::ABORT {
                    return;
                }
            }
            let now = now_ns();
            if now >= next {
                self.send(st, cycles);
                next = now + 50_000_000;
            }
            sleep_for(5_000_000);
        }
    }

    /// Whether the starter asked to stop, or termination was requested (checked once per
    /// cycle; one empty receive).
    #[inline]
    pub(super) fn stop_requested(&self) -> bool {
        if termination_requested() {
            return true;
        }
        matches!(self.poll(), Some(c) if c.kind == command::STOP || c.kind == command::ABORT)
    }
}
