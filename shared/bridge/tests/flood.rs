//! A far end that floods the link cannot hold a bridge's step: each step reads a bounded
//! number of datagrams and leaves the rest queued for the next step, which reads on.

mod common;

use common::{ardupilot_physics, command, config, options, px4_simulator};
use quadrig::node::PlantBackend;
use quadrig_bridge::ardupilot::{ArdupilotBridge, DRAIN_MAX};
use quadrig_bridge::px4::{Px4Bridge, DRAIN_READS};
use quadrig_msg::flags;
use std::time::Duration;

/// Each reply sent 100 times: a realtime step takes the fresh one and reads at most
/// [`DRAIN_MAX`] of its copies; the rest are read (and counted duplicate) by the steps
/// after.
#[test]
fn ardupilot_realtime_drain_is_bounded() {
    let (_peer, port) = ardupilot_physics(100);
    let mut b = ArdupilotBridge::connect(
        &format!("127.0.0.1:{port}"),
        &config(),
        &options(Duration::from_millis(20)),
    )
    .expect("the physics answers");
    common::begin(&mut b, false);
    b.step(None).expect("cycle 0");
    let dup = |b: &ArdupilotBridge| b.link().expect("link").duplicate;
    let before = dup(&b);
    b.step(Some(&command(0))).expect("step");
    // (One more if the handshake re-sent its packet and got two answers.)
    let first = dup(&b) - before;
    assert!(
        first <= DRAIN_MAX as u64 + 1,
        "one step read {first} queued duplicates (bound {DRAIN_MAX})"
    );
    for k in 1..50 {
        b.step(Some(&command(k))).expect("step");
    }
    let link = b.link().expect("link");
    assert!(
        link.duplicate > first + DRAIN_MAX as u64,
        "the copies left queued were read by the later steps: {link:?}"
    );
    assert!(link.fresh >= 2, "{link:?}");
}

/// 100 HEARTBEAT datagrams ahead of the first answer: the step reads [`DRAIN_READS`] of
/// them, ends without a fresh state (counted `read_capped`), and the steps after read the
/// rest and get the state.
#[test]
fn px4_reads_per_step_are_bounded() {
    let (_peer, port) = px4_simulator(100);
    // A long step timeout: only the bound on reads can end the flooded step early.
    let mut b = Px4Bridge::connect(
        &format!("udp:127.0.0.1:{port}"),
        &config(),
        &options(Duration::from_secs(5)),
    )
    .expect("connect");
    common::begin(&mut b, true);
    let s = b.step(None).expect("cycle 0");
    assert_eq!(s.flags & flags::STALE, 0, "the first state came");
    let t0 = std::time::Instant::now();
    let s = b.step(Some(&command(0))).expect("flooded step");
    let c = b.counts();
    assert_ne!(
        s.flags & flags::STALE,
        0,
        "the flooded step ends without a state"
    );
    assert_eq!(c.read_capped, 1, "{c:?}");
    assert!(
        c.heartbeats <= u64::from(DRAIN_READS),
        "one step read {} datagrams (bound {DRAIN_READS})",
        c.heartbeats
    );
    assert!(t0.elapsed() < Duration::from_secs(4), "{:?}", t0.elapsed());
    let mut fresh_after = None;
    for k in 1..20 {
        let s = b.step(Some(&command(k))).expect("step");
        if s.flags & flags::STALE == 0 {
            fresh_after = Some(k);
            break;
        }
    }
    let c = b.counts();
    assert!(
        fresh_after.is_some(),
        "no fresh state after the flood: {c:?}"
    );
    assert_eq!(
        c.heartbeats, 100,
        "every datagram of the flood was read: {c:?}"
    );
}
