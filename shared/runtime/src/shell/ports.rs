//! One role's data ports: the input subscriber and its event listener, the output publisher
//! and its notifier, the digests of both, and the sequence bookkeeping of the input
//! ([`crate::cycle::SeqTracker`]); for the mixer also a second, read-only subscriber (the
//! plant state), of which it keeps the newest sample.

use super::error::{io_err, ShellError};
use crate::clock::{now_ns, sleep_until, Wake};
use crate::cycle::{Arrivals, SeqTracker};
use crate::hygiene::in_ipc;
use crate::ipc::{self as svc, Qos};
use crate::signals::termination_requested;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use quadrig_msg::{fnv, Digest, Topic};
use std::time::Duration;

/// How long before its first slot a timer-driven process starts ticking on the cycle grid
/// (without work), ns; see `Io::warm_up`.
pub const PREROLL_NS: u64 = 20_000_000;

/// Everything one role needs: its input and output ports and their bookkeeping, and the
/// optional second input `A` (no digest, no sequence check, no event: only its newest
/// sample counts).
pub(super) struct Io<I: Topic, O: Topic, A: Topic = I> {
    sub: Subscriber<ipc::Service, I, ()>,
    aux: Option<Subscriber<ipc::Service, A, ()>>,
    /// The newest sample of the second input, if any.
    pub(super) aux_newest: Option<A>,
    publ: Publisher<ipc::Service, O, ()>,
    listener: Listener<ipc::Service>,
    notifier: Notifier<ipc::Service>,
    pub(super) received: Digest,
    pub(super) sent: Digest,
    seq: SeqTracker,
    pub(super) newest: Option<I>,
    /// The [`fnv`] hash of `newest` (0 while there is none).
    pub(super) newest_fnv: u64,
}

/// What a drain of the input found.
#[derive(Clone, Copy)]
pub(super) struct Drained {
    /// The messages received and their sequence gaps.
    pub(super) arrivals: Arrivals,
    /// iceoryx2 cost of the drain, ns.
    pub(super) cost_ns: u64,
}

impl<I: Topic, O: Topic, A: Topic> Io<I, O, A> {
    /// Opens the ports, the output publisher first (one per topic: if it is taken, nothing
    /// else of this process has joined the run); the subscriber of the second input only
    /// if `aux`.
    pub(super) fn open(
        node: &Node<ipc::Service>,
        prefix: &str,
        aux: bool,
    ) -> Result<Self, ShellError> {
        let publ = svc::publisher::<O>(node, prefix, O::TOPIC, Qos::Data)?;
        let notifier = svc::notifier(node, prefix, O::TOPIC)?;
        let aux = if aux {
            Some(svc::subscriber::<A>(node, prefix, A::TOPIC, Qos::Data)?)
        } else {
            None
        };
        Ok(Io {
            sub: svc::subscriber::<I>(node, prefix, I::TOPIC, Qos::Data)?,
            aux,
            aux_newest: None,
            publ,
            listener: svc::listener(node, prefix, I::TOPIC)?,
            notifier,
            received: Digest::default(),
            sent: Digest::default(),
            seq: SeqTracker::default(),
            newest: None,
            newest_fnv: 0,
        })
    }

    /// The tick of the newest input held, if any.
    #[inline]
    pub(super) fn newest_tick(&self) -> Option<u64> {
        self.newest.map(|m| m.header().tick)
    }

    /// Receives everything queued; keeps the newest; counts sequence gaps and messages.
    /// `cost_ns` is the iceoryx2 part only: each `receive` (the last one finds the queue
    /// empty), the payload copy and the sample's release; the digest is left out.
    #[inline]
    pub(super) fn drain(&mut self) -> Result<Drained, ShellError> {
        let mut arrivals = Arrivals::default();
        let mut cost_ns = 0u64;
        loop {
            let t = now_ns();
            let got = in_ipc(|| self.sub.receive().map(|s| s.map(|s| *s.payload())))
                .map_err(|e| io_err("receive", I::TOPIC, e))?;
            cost_ns += now_ns() - t;
            let Some(m) = got else { break };
            let h = fnv(&m);
            self.received.add_hash(h);
            arrivals.add(self.seq.observe(m.header().seq));
            self.newest = Some(m);
            self.newest_fnv = h;
        }
        Ok(Drained { arrivals, cost_ns })
    }

    /// Receives everything queued on the second input and keeps the newest; returns the
    /// iceoryx2 cost, ns (0 without a second input).
    #[inline]
    pub(super) fn drain_aux(&mut self) -> Result<u64, ShellError> {
        let Some(sub) = &self.aux else {
            return Ok(0);
        };
        let t = now_ns();
        loop {
            let got = in_ipc(|| sub.receive().map(|s| s.map(|s| *s.payload())))
                .map_err(|e| io_err("receive", A::TOPIC, e))?;
            let Some(m) = got else { break };
            self.aux_newest = Some(m);
        }
        Ok(now_ns() - t)
    }

    /// The tick and publish stamp of the newest sample of the second input.
    #[inline]
    pub(super) fn aux_stamp(&self) -> Option<(u64, u64)> {
        self.aux_newest.map(|m| (m.header().tick, m.header().t_ns))
    }

    /// Stamps and publishes `msg` zero-copy; returns the publish cost (loan, write, send;
    /// the digest is left out).
    #[inline]
    pub(super) fn publish(&mut self, msg: &mut O) -> Result<u64, ShellError> {
        let t = now_ns();
        msg.header_mut().t_ns = t;
        in_ipc(|| {
            let sample = self
                .publ
                .loan_uninit()
                .map_err(|e| io_err("loan", O::TOPIC, e))?;
            let sample = sample.write_payload(*msg);
            sample.send().map_err(|e| io_err("send", O::TOPIC, e))
        })?;
        let cost = now_ns() - t;
        self.sent.add(msg);
        Ok(cost)
    }

    /// Before the first cycle: connects the ports to their peers (the first `receive` and
    /// `send` would otherwise map the peers' segments inside cycle 0), then, if
    /// `first_slot` is given, ticks on the cycle grid for the last [`PREROLL_NS`] before
    /// it, doing nothing but an empty receive, so that the first real cycle neither wakes
    /// from a long sleep nor runs cold.
    pub(super) fn warm_up(&mut self, first_slot: Option<(u64, u64)>) -> Result<(), ShellError> {
        self.sub
            .update_connections()
            .map_err(|e| io_err("connect", I::TOPIC, e))?;
        self.publ
            .update_connections()
            .map_err(|e| io_err("connect", O::TOPIC, e))?;
        if let Some(aux) = &self.aux {
            aux.update_connections()
                .map_err(|e| io_err("connect", A::TOPIC, e))?;
        }
        let Some((first, period)) = first_slot else {
            return Ok(());
        };
        let ticks = PREROLL_NS.div_ceil(period.max(1));
        let mut t = first.saturating_sub(ticks * period);
        while t < first && now_ns() < first && !termination_requested() {
            if t > now_ns() && sleep_until(t) == Wake::Interrupted {
                continue;
            }
            let _ = self.sub.has_samples();
            t += period;
        }
        Ok(())
    }

    /// Signals the output event; returns its cost, ns.
    #[inline]
    pub(super) fn notify(&self) -> Result<u64, ShellError> {
        let t = now_ns();
        self.notifier
            .notify()
            .map_err(|e| io_err("notify", O::TOPIC, e))?;
        Ok(now_ns() - t)
    }

    /// Blocks until an input event or `timeout`. A signal (EINTR) is a wake-up: the
    /// caller checks the termination flag.
    #[inline]
    pub(super) fn wait(&self, timeout: Duration) -> Result<(), ShellError> {
        match self.listener.timed_wait(|_| {}, timeout) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
            Err(e) => Err(io_err("wait", I::TOPIC, e)),
        }
    }
}
