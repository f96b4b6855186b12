//! The topic types as bytes and as log columns: digests of what crossed iceoryx2, and the
//! exact (round-trip) text form used by the per-process logs.

use crate::log::Logged;
use bytemuck::Pod;
use iceoryx2::prelude::ZeroCopySend;
use quadrig::msg::{ControlCmd, Header, MotorCmd, PlantState};

/// A topic type of the rig: `#[repr(C)]`, `Copy` and [`bytemuck::Pod`] (no padding, every
/// bit pattern valid; checked at compile time by the derive in [`quadrig::msg`]), so its
/// bytes are well defined and the byte view below is safe. It is also [`Logged`], so its
/// cycle record is a plain byte record too.
pub trait Wire: Pod + Default + core::fmt::Debug + ZeroCopySend + Logged + 'static {
    /// Short topic name (`plant_state`, `control_cmd`, `motor_cmd`).
    const TOPIC: &'static str;
    /// Comma-separated names of [`Wire::floats`].
    const FLOAT_NAMES: &'static str;
    /// The header.
    fn header(&self) -> &Header;
    /// The header, mutable (the shell stamps `t_ns`).
    fn header_mut(&mut self) -> &mut Header;
    /// The message's own flag word, mutable.
    fn flags_mut(&mut self) -> &mut u32;
    /// The message's flag word.
    fn flags(&self) -> u32;
    /// The payload floats in a fixed order.
    fn floats(&self) -> Vec<f64>;
    /// Rebuilds a message from its header, floats and flags (the inverse of the above).
    fn from_parts(header: Header, floats: &[f64], flags: u32) -> Option<Self>;
    /// A message from exactly `size_of::<Self>()` bytes at any alignment (as sent by
    /// [`Wire::bytes`]); `None` for any other length.
    fn from_bytes(b: &[u8]) -> Option<Self> {
        bytemuck::try_pod_read_unaligned(b).ok()
    }
    /// The message's bytes.
    #[inline]
    fn bytes(&self) -> &[u8] {
        bytemuck::bytes_of(self)
    }
}

fn take<const N: usize>(f: &[f64], at: &mut usize) -> Option<[f64; N]> {
    let s = f.get(*at..*at + N)?;
    *at += N;
    s.try_into().ok()
}

impl Wire for PlantState {
    const TOPIC: &'static str = "plant_state";
    const FLOAT_NAMES: &'static str =
        "x,y,z,vx,vy,vz,phi,theta,psi,dphi,dtheta,dpsi,p,q,r,w1,w2,w3,w4";
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn flags_mut(&mut self) -> &mut u32 {
        &mut self.flags
    }
    fn flags(&self) -> u32 {
        self.flags
    }
    fn floats(&self) -> Vec<f64> {
        [
            &self.pos[..],
            &self.vel,
            &self.euler,
            &self.euler_rates,
            &self.body_rates,
            &self.motor_speeds,
        ]
        .concat()
    }
    fn from_parts(header: Header, f: &[f64], flags: u32) -> Option<Self> {
        let mut i = 0;
        let s = PlantState {
            header,
            pos: take(f, &mut i)?,
            vel: take(f, &mut i)?,
            euler: take(f, &mut i)?,
            euler_rates: take(f, &mut i)?,
            body_rates: take(f, &mut i)?,
            motor_speeds: take(f, &mut i)?,
            flags,
            _pad: 0,
        };
        (i == f.len()).then_some(s)
    }
}

impl Wire for ControlCmd {
    const TOPIC: &'static str = "control_cmd";
    const FLOAT_NAMES: &'static str = "U1,U2,U3,U4,phi_ref,theta_ref,psi_ref,x_ref,y_ref,z_ref";
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn flags_mut(&mut self) -> &mut u32 {
        &mut self.flags
    }
    fn flags(&self) -> u32 {
        self.flags
    }
    fn floats(&self) -> Vec<f64> {
        [&self.wrench[..], &self.euler_ref, &self.pos_ref].concat()
    }
    fn from_parts(header: Header, f: &[f64], flags: u32) -> Option<Self> {
        let mut i = 0;
        let c = ControlCmd {
            header,
            wrench: take(f, &mut i)?,
            euler_ref: take(f, &mut i)?,
            pos_ref: take(f, &mut i)?,
            flags,
            _pad: 0,
        };
        (i == f.len()).then_some(c)
    }
}

impl Wire for MotorCmd {
    const TOPIC: &'static str = "motor_cmd";
    const FLOAT_NAMES: &'static str =
        "w1_cmd,w2_cmd,w3_cmd,w4_cmd,U1_applied,U2_applied,U3_applied,U4_applied,clamp_depth";
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn flags_mut(&mut self) -> &mut u32 {
        &mut self.flags
    }
    fn flags(&self) -> u32 {
        self.flags
    }
    fn floats(&self) -> Vec<f64> {
        let mut v = [&self.omega[..], &self.wrench_applied].concat();
        v.push(self.clamp_depth);
        v
    }
    fn from_parts(header: Header, f: &[f64], flags: u32) -> Option<Self> {
        let mut i = 0;
        let m = MotorCmd {
            header,
            omega: take(f, &mut i)?,
            wrench_applied: take(f, &mut i)?,
            clamp_depth: *f.get(i)?,
            flags,
            _pad: 0,
        };
        (i + 1 == f.len()).then_some(m)
    }
}

/// FNV-1a 64 over one message's bytes: what identifies a sample on both sides of a link.
#[inline]
pub fn fnv<M: Wire>(m: &M) -> u64 {
    fnv_fold(FNV_OFFSET, m.bytes())
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

#[inline]
fn fnv_fold(mut state: u64, bytes: &[u8]) -> u64 {
    for b in bytes {
        state ^= u64::from(*b);
        state = state.wrapping_mul(0x0000_0100_0000_01b3);
    }
    state
}

/// FNV-1a 64 over a stream of messages' own hashes ([`fnv`]), in order: the digest of what
/// a sender sent or a receiver got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Digest {
    state: u64,
    count: u64,
}

impl Default for Digest {
    fn default() -> Self {
        Digest {
            state: FNV_OFFSET,
            count: 0,
        }
    }
}

impl Digest {
    /// Folds one message in.
    #[inline]
    pub fn add<M: Wire>(&mut self, m: &M) {
        self.add_hash(fnv(m));
    }

    /// Folds in one message by its [`fnv`] hash (for a caller that keeps the hash too).
    #[inline]
    pub fn add_hash(&mut self, h: u64) {
        self.state = fnv_fold(self.state, &h.to_le_bytes());
        self.count += 1;
    }

    /// The digest value.
    pub fn value(&self) -> u64 {
        self.state
    }

    /// Messages folded in.
    pub fn count(&self) -> u64 {
        self.count
    }
}
