//! The vehicle's end of the native protocol around any [`PlantBackend`] (the built-in
//! simulator in `plant-native-sim`).

use super::euler_to_enu_quaternion;
use super::wire::{
    self, cmd_flags, mask, Frame, Header, HelloAck, Receiver, State, Verdict, MAX_FRAME,
};
use quadrig::node::PlantBackend;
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

/// Serves the vehicle `make` builds (a fresh one per session) on `sock` until the
/// termination flag is set or nothing arrives for `idle`. A HELLO of a new session resets
/// the vehicle; each new COMMAND steps it one period (an INITIAL one only reports it) and
/// is answered with a STATE; a repeated COMMAND or HELLO is answered again with the last
/// reply, without stepping. Returns the number of commands applied.
pub fn serve<B: PlantBackend>(
    sock: &UdpSocket,
    mut make: impl FnMut() -> B,
    idle: Duration,
) -> std::io::Result<u64> {
    let mut rx: Option<Receiver> = None;
    let mut peer: Option<SocketAddr> = None;
    let mut backend: Option<B> = None;
    let mut seq: u64 = 0;
    let mut buf = [0u8; MAX_FRAME + 64];
    let mut reply = [0u8; MAX_FRAME];
    let mut reply_len = 0;
    let mut served = 0;
    let mut last = Instant::now();
    sock.set_read_timeout(Some(Duration::from_millis(100)))?;
    while !termination_requested() && last.elapsed() < idle {
        let (n, from) = match sock.recv_from(&mut buf) {
            Ok(x) => x,
            Err(e) if crate::recv_timed_out(&e) => continue,
            Err(e) => return Err(e),
        };
        last = Instant::now();
        let d = &buf[..n.min(buf.len())];
        if let Ok((h, Frame::Hello(_))) = wire::decode(d) {
            if rx.as_ref().is_none_or(|r| r.session != h.session) {
                rx = Some(Receiver::new(h.session));
                backend = Some(make());
                peer = Some(from);
            }
        }
        let (Some(r), Some(b)) = (rx.as_mut(), backend.as_mut()) else {
            continue;
        };
        if peer != Some(from) {
            continue;
        }
        let answer = match r.offer(d) {
            Verdict::Accepted(_, Frame::Hello(_)) => Some(Frame::HelloAck(HelloAck {
                motors: 4,
                provides: PROVIDES,
            })),
            Verdict::Accepted(h, Frame::Command(c)) => {
                let x = if c.flags & cmd_flags::INITIAL != 0 {
                    b.step(None)
                } else {
                    let omega = if c.flags & cmd_flags::ARMED != 0 {
                        c.omega
                    } else {
                        [0.0; 4]
                    };
                    b.step(Some(&MotorCmd {
                        omega,
                        ..Default::default()
                    }))
                };
                match x {
                    Ok(x) => {
                        served += 1;
                        Some(Frame::State(state_frame(h.seq, &x)))
                    }
                    Err(_) => None,
                }
            }
            Verdict::Accepted(_, Frame::Bye) => {
                rx = None;
                backend = None;
                peer = None;
                None
            }
            Verdict::Duplicate if reply_len > 0 => {
                sock.send_to(&reply[..reply_len], from)?;
                None
            }
            _ => None,
        };
        if let (Some(f), Some(r)) = (answer, rx.as_ref()) {
            seq += 1;
            let h = Header {
                session: r.session,
                seq,
                timestamp_us: now_ns() / 1000,
            };
            reply_len = wire::encode(&h, &f, &mut reply);
            sock.send_to(&reply[..reply_len], from)?;
        }
    }
    Ok(served)
}
