//! The messages of the full-rate channels (`/plant/state`, `/control/command`,
//! `/motor/command`, `/reference`, `/timing/*`) and their CDR encoding: plain little-endian
//! CDR in the field order of their ros2msg schemas (`crate::schema`), every field naturally
//! aligned, so there is no padding and every f64 is its 8 bytes, bit-exact. The same
//! structs serialize to the JSON forms the live view sends.

use serde::Serialize;

/// The CDR encapsulation header: plain CDR, little endian.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// `quadrig/msg/PlantState`: the state x_k of cycle k.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StateMsg {
    /// Cycle index k (its time, k T, is the message's log time).
    pub tick: u64,
    /// Position (world, z up), m.
    pub pos: [f64; 3],
    /// Velocity, m/s.
    pub vel: [f64; 3],
    /// Euler angles phi, theta, psi (ZYX), rad.
    pub euler: [f64; 3],
    /// Body rates p, q, r, rad/s.
    pub rates: [f64; 3],
    /// Motor speeds, rad/s.
    pub motor_speeds: [f64; 4],
    /// Union of the cycle's flags over the three processes (the telemetry's `flags`).
    pub flags: u32,
}

/// `quadrig/msg/ControlCmd`: the wrench u_k.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ControlMsg {
    /// Cycle index k.
    pub tick: u64,
    /// U1 (N), U2..U4 (N m).
    pub wrench: [f64; 4],
}

/// `quadrig/msg/MotorCmd`: the motor command m_k.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MotorMsg {
    /// Cycle index k.
    pub tick: u64,
    /// Commanded motor speeds, rad/s.
    pub omega: [f64; 4],
    /// The wrench after the limiter.
    pub wrench_applied: [f64; 4],
    /// Largest clamp, fraction of the w^2 range.
    pub clamp_depth: f64,
}

/// `quadrig/msg/Reference`: r(kT) and the filtered attitude reference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ReferenceMsg {
    /// Cycle index k.
    pub tick: u64,
    /// Position reference, m.
    pub pos: [f64; 3],
    /// Attitude reference phi_d, theta_d (filtered), psi_d, rad.
    pub euler: [f64; 3],
}

/// `quadrig/msg/CycleTiming`: what one process did in one cycle (`rig run` only).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TimingMsg {
    /// Cycle index k.
    pub tick: u64,
    /// The process ran this cycle.
    pub present: bool,
    /// It published a new message.
    pub published: bool,
    /// Its shell flags (STALE, LOST, MISSED) and its message's flags.
    pub flags: u32,
    /// Its work ended after the next period's start.
    pub overrun: bool,
    /// When the cycle should have started, CLOCK_MONOTONIC ns.
    pub deadline_ns: u64,
    /// When it woke, ns.
    pub wake_ns: u64,
    /// When its work ended, ns.
    pub end_ns: u64,
    /// Wake-up latency, wake minus deadline, ns.
    pub wake_latency_ns: i64,
    /// Its own publish stamp of its message, ns (the header's t_ns).
    pub publish_t_ns: u64,
    /// The publish stamp of the input it received, ns.
    pub input_t_ns: u64,
    /// The input's sequence number.
    pub input_seq: u64,
    /// iceoryx2 publish cost, ns.
    pub publish_cost_ns: u32,
    /// iceoryx2 receive cost, ns.
    pub receive_cost_ns: u32,
}

/// A CDR message that does not have the layout of its schema.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// It does not start with the encapsulation header of plain little-endian CDR.
    #[error("not a little-endian plain CDR message")]
    NotCdr,
    /// It ends before its last field.
    #[error("CDR message too short")]
    TooShort,
    /// A `bool` field holds a byte other than 0 and 1 (the byte).
    #[error("CDR bool {0}")]
    Bool(u8),
    /// Bytes follow its last field (how many).
    #[error("CDR message has {0} bytes left over")]
    LeftOver(usize),
}

fn put_f64s(b: &mut Vec<u8>, xs: &[f64]) {
    for x in xs {
        b.extend_from_slice(&x.to_le_bytes());
    }
}

impl StateMsg {
    /// Appends the CDR message (its encapsulation header first) to `b`.
    pub(crate) fn encode(&self, b: &mut Vec<u8>) {
        b.extend_from_slice(&CDR_LE);
        b.extend_from_slice(&self.tick.to_le_bytes());
        put_f64s(b, &self.pos);
        put_f64s(b, &self.vel);
        put_f64s(b, &self.euler);
        put_f64s(b, &self.rates);
        put_f64s(b, &self.motor_speeds);
        b.extend_from_slice(&self.flags.to_le_bytes());
    }

    /// The CDR size of a message, and of one written before `t` left the schema (its
    /// `float64 t` after the tick, equal to tick x period, is skipped when read).
    const SIZE: usize = 4 + 8 + 16 * 8 + 4;
    const SIZE_WITH_T: usize = Self::SIZE + 8;

    /// Decodes a CDR message of `quadrig/msg/PlantState`.
    pub(crate) fn decode(data: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Cdr::new(data)?;
        let tick = r.u64()?;
        if data.len() == Self::SIZE_WITH_T {
            r.f64()?;
        }
        let m = Self {
            tick,
            pos: r.f64s()?,
            vel: r.f64s()?,
            euler: r.f64s()?,
            rates: r.f64s()?,
            motor_speeds: r.f64s()?,
            flags: r.u32()?,
        };
        r.end()?;
        Ok(m)
    }
}

impl ControlMsg {
    /// Appends the CDR message (its encapsulation header first) to `b`.
    pub(crate) fn encode(&self, b: &mut Vec<u8>) {
        b.extend_from_slice(&CDR_LE);
        b.extend_from_slice(&self.tick.to_le_bytes());
        put_f64s(b, &self.wrench);
    }

    /// Decodes a CDR message of `quadrig/msg/ControlCmd`.
    pub(crate) fn decode(data: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Cdr::new(data)?;
        let m = Self {
            tick: r.u64()?,
            wrench: r.f64s()?,
        };
        r.end()?;
        Ok(m)
    }
}

impl MotorMsg {
    /// Appends the CDR message (its encapsulation header first) to `b`.
    pub(crate) fn encode(&self, b: &mut Vec<u8>) {
        b.extend_from_slice(&CDR_LE);
        b.extend_from_slice(&self.tick.to_le_bytes());
        put_f64s(b, &self.omega);
        put_f64s(b, &self.wrench_applied);
        put_f64s(b, &[self.clamp_depth]);
    }

    /// Decodes a CDR message of `quadrig/msg/MotorCmd`.
    pub(crate) fn decode(data: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Cdr::new(data)?;
        let m = Self {
            tick: r.u64()?,
            omega: r.f64s()?,
            wrench_applied: r.f64s()?,
            clamp_depth: r.f64()?,
        };
        r.end()?;
        Ok(m)
    }
}

impl ReferenceMsg {
    /// Appends the CDR message (its encapsulation header first) to `b`.
    pub(crate) fn encode(&self, b: &mut Vec<u8>) {
        b.extend_from_slice(&CDR_LE);
        b.extend_from_slice(&self.tick.to_le_bytes());
        put_f64s(b, &self.pos);
        put_f64s(b, &self.euler);
    }

    /// Decodes a CDR message of `quadrig/msg/Reference`.
    pub(crate) fn decode(data: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Cdr::new(data)?;
        let m = Self {
            tick: r.u64()?,
            pos: r.f64s()?,
            euler: r.f64s()?,
        };
        r.end()?;
        Ok(m)
    }
}

impl TimingMsg {
    /// Appends the CDR message (its encapsulation header first) to `b`.
    pub(crate) fn encode(&self, b: &mut Vec<u8>) {
        b.extend_from_slice(&CDR_LE);
        for x in [
            self.tick,
            self.deadline_ns,
            self.wake_ns,
            self.end_ns,
            self.wake_latency_ns as u64,
            self.publish_t_ns,
            self.input_t_ns,
            self.input_seq,
        ] {
            b.extend_from_slice(&x.to_le_bytes());
        }
        for x in [self.flags, self.publish_cost_ns, self.receive_cost_ns] {
            b.extend_from_slice(&x.to_le_bytes());
        }
        b.extend_from_slice(&[self.present as u8, self.published as u8, self.overrun as u8]);
    }

    /// Decodes a CDR message of `quadrig/msg/CycleTiming`.
    pub(crate) fn decode(data: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Cdr::new(data)?;
        let tick = r.u64()?;
        let deadline_ns = r.u64()?;
        let wake_ns = r.u64()?;
        let end_ns = r.u64()?;
        let wake_latency_ns = r.u64()? as i64;
        let publish_t_ns = r.u64()?;
        let input_t_ns = r.u64()?;
        let input_seq = r.u64()?;
        let flags = r.u32()?;
        let publish_cost_ns = r.u32()?;
        let receive_cost_ns = r.u32()?;
        let m = Self {
            tick,
            deadline_ns,
            wake_ns,
            end_ns,
            wake_latency_ns,
            publish_t_ns,
            input_t_ns,
            input_seq,
            flags,
            publish_cost_ns,
            receive_cost_ns,
            present: r.bool()?,
            published: r.bool()?,
            overrun: r.bool()?,
        };
        r.end()?;
        Ok(m)
    }
}

/// A CDR reader of the fixed, padding-free layouts above.
struct Cdr<'a> {
    b: &'a [u8],
    p: usize,
}

impl<'a> Cdr<'a> {
    fn new(b: &'a [u8]) -> Result<Self, DecodeError> {
        if b.len() < 4 || b[..4] != CDR_LE {
            return Err(DecodeError::NotCdr);
        }
        Ok(Self { b, p: 4 })
    }

    fn take<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        let s = self
            .b
            .get(self.p..self.p + N)
            .ok_or(DecodeError::TooShort)?;
        self.p += N;
        Ok(s.try_into().expect("N bytes"))
    }

    fn u64(&mut self) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(self.take()?))
    }

    fn u32(&mut self) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.take()?))
    }

    fn f64(&mut self) -> Result<f64, DecodeError> {
        Ok(f64::from_le_bytes(self.take()?))
    }

    fn bool(&mut self) -> Result<bool, DecodeError> {
        match self.take::<1>()?[0] {
            0 => Ok(false),
            1 => Ok(true),
            x => Err(DecodeError::Bool(x)),
        }
    }

    fn f64s<const N: usize>(&mut self) -> Result<[f64; N], DecodeError> {
        let mut a = [0.0; N];
        for x in &mut a {
            *x = self.f64()?;
        }
        Ok(a)
    }

    fn end(&self) -> Result<(), DecodeError> {
        match self.b.len() - self.p {
            0 => Ok(()),
            n => Err(DecodeError::LeftOver(n)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdr_round_trips_bit_exact_with_the_schema_sizes() {
        let f = |i: u64| f64::from_bits(0x3ff0_0000_0000_0001 + i * 0x1234_5678_9abc);
        let s = StateMsg {
            tick: 7,
            pos: [f(1), -0.0, f64::MIN_POSITIVE],
            vel: [f(2), f(3), f(4)],
            euler: [f(5), f(6), f(7)],
            rates: [f(8), f(9), f(10)],
            motor_speeds: [f(11), f(12), f(13), f(14)],
            flags: 0x8000_0001,
        };
        let c = ControlMsg {
            tick: 7,
            wrench: [f(1), f(2), f(3), f(4)],
        };
        let m = MotorMsg {
            tick: 7,
            omega: [f(5), f(6), f(7), f(8)],
            wrench_applied: [f(1), f(2), f(3), f(4)],
            clamp_depth: f(9),
        };
        let r = ReferenceMsg {
            tick: 7,
            pos: [f(1), f(2), f(3)],
            euler: [f(4), f(5), f(6)],
        };
        let t = TimingMsg {
            tick: 7,
            present: true,
            published: false,
            flags: 3,
            overrun: true,
            deadline_ns: 1,
            wake_ns: 2,
            end_ns: 3,
            wake_latency_ns: -4,
            publish_t_ns: 5,
            input_t_ns: 6,
            input_seq: 7,
            publish_cost_ns: 8,
            receive_cost_ns: 9,
        };
        let mut b = Vec::new();
        s.encode(&mut b);
        assert_eq!(b.len(), 4 + 8 + 12 * 8 + 4 * 8 + 4);
        let d = StateMsg::decode(&b).unwrap();
        assert_eq!(d.pos[1].to_bits(), (-0.0f64).to_bits());
        assert_eq!(d, s);
        // A message written while the schema still had `float64 t` after the tick.
        let mut old = b[..12].to_vec();
        old.extend(0.007f64.to_le_bytes());
        old.extend(&b[12..]);
        assert_eq!(StateMsg::decode(&old).unwrap(), s);
        b.push(0);
        assert!(StateMsg::decode(&b).is_err(), "a byte left over");
        b.clear();
        c.encode(&mut b);
        assert_eq!(b.len(), 4 + 8 + 32);
        assert_eq!(ControlMsg::decode(&b).unwrap(), c);
        b.clear();
        m.encode(&mut b);
        assert_eq!(b.len(), 4 + 8 + 72);
        assert_eq!(MotorMsg::decode(&b).unwrap(), m);
        b.clear();
        r.encode(&mut b);
        assert_eq!(b.len(), 4 + 8 + 48);
        assert_eq!(ReferenceMsg::decode(&b).unwrap(), r);
        b.clear();
        t.encode(&mut b);
        assert_eq!(b.len(), 4 + 64 + 12 + 3);
        assert_eq!(TimingMsg::decode(&b).unwrap(), t);
    }
}
