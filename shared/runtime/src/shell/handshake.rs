//! The process side of the [`crate::handshake`]: announce READY, take START (checking the
//! configuration hash), watch for STOP/ABORT during the flight, report DONE/FAILED and
//! linger until STOP.

use super::error::ShellError;
use crate::clock::{now_ns, sleep_for};
use crate::handshake::{command, state, Command, Status, HEARTBEAT_NS};
use crate::ipc::{self as svc, Qos};
use crate::signals::termination_requested;
use crate::Role;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::time::Duration;

/// The handshake side of a process.
pub(super) struct Handshake {
    status: Publisher<ipc::Service, Status, ()>,
    commands: Subscriber<ipc::Service, Command, ()>,
    pub(super) me: Status,
    /// When the next heartbeat is due, CLOCK_MONOTONIC ns.
    next_beat: u64,
}

impl Handshake {
    pub(super) fn open(
        node: &Node<ipc::Service>,
        prefix: &str,
        role: Role,
        cfg_hash: u64,
    ) -> Result<Self, ShellError> {
        Ok(Handshake {
            status: svc::publisher::<Status>(node, prefix, "status", Qos::Status)?,
            commands: svc::subscriber::<Command>(node, prefix, "command", Qos::Command)?,
            me: Status {
                role: role as u32,
                pid: std::process::id(),
                cpu: -1,
                config_hash: cfg_hash,
                ..Status::default()
            },
            next_beat: 0,
        })
    }

    /// Publishes our status with state `st` and `cycles` done.
    pub(super) fn send(&mut self, st: u32, cycles: u64) {
        self.me.state = st;
        self.me.cycles = cycles;
        self.me.seq += 1;
        let _ = self.status.send_copy(self.me);
    }

    /// The in-flight heartbeat: publishes `FLYING` with `cycles` when the last one is at
    /// least [`HEARTBEAT_NS`] old at `now` (one comparison otherwise; no allocation).
    #[inline]
    pub(super) fn heartbeat(&mut self, now: u64, cycles: u64) {
        if now >= self.next_beat {
            self.send(state::FLYING, cycles);
            self.next_beat = now + HEARTBEAT_NS;
        }
    }

    /// The newest command, if any arrived.
    pub(super) fn poll(&self) -> Option<Command> {
        let mut last = None;
        while let Ok(Some(c)) = self.commands.receive() {
            last = Some(*c.payload());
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
            if let Some(c) = self.poll() {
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
                return Err(ShellError::StartTimeout(timeout.as_secs()));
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
            if let Some(c) = self.poll() {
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
