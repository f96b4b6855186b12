//! `flight.mcap`: every flight as an MCAP recording. For `rig run` the launcher writes it
//! after the flight from the merged telemetry and the three processes' own cycle logs;
//! for the in-process simulator a thread ([`Streamer`]) writes each chunk while the flight
//! goes on and the launcher finishes the file. Nothing here runs in a real-time cycle.
//!
//! The full-rate channels (state, commands, reference, per-process timing) are **CDR**
//! messages with **ros2msg** schemas embedded (plain little-endian CDR, fixed-size arrays,
//! every field naturally aligned so there is no padding): 8 bytes per f64, bit-exact. The
//! Foxglove channels and the events are JSON with JSON Schema. Chunks are LZ4 frames
//! (`lz4_flex`, pure Rust), compressed in parallel with rayon; the records are written
//! here, since the `mcap` crate's writer takes no compressor other than its C-backed zstd
//! and lz4 (its record parser reads the file back). The summary has schemas, channels,
//! statistics and the metadata index, but no chunk or message indexes (optional in MCAP;
//! see [`FileWriter::finish`]). The writer reads no clock and the chunks are cut at fixed
//! cycle counts, so two identical flights give byte-identical files whatever the number
//! of threads.
//!
//! Log time of every message is the rig's clock: tick x period, in ns. Publish time is the
//! same in the simulator; in `rig run` it is the sending process's own CLOCK_MONOTONIC
//! publish stamp.

use anyhow::{bail, ensure, Context};
use quadrig::config::RunConfig;
use quadrig::telemetry::TelemetryRow;
use quadrig_msg::CycleRecord;
use quadrig_msg::{flags, Header};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::{BufWriter, Read, Write};
use std::path::Path;

/// The recording's file name inside a run directory.
pub const FILE: &str = "flight.mcap";

/// Topics.
pub mod topic {
    /// `quadrig/msg/PlantState`.
    pub const STATE: &str = "/plant/state";
    /// `quadrig/msg/ControlCmd`.
    pub const CONTROL: &str = "/control/command";
    /// `quadrig/msg/MotorCmd`.
    pub const MOTOR: &str = "/motor/command";
    /// `quadrig/msg/Reference`.
    pub const REFERENCE: &str = "/reference";
    /// `quadrig.Event` (JSON).
    pub const EVENTS: &str = "/events";
    /// `foxglove.FrameTransform`, world to body (JSON).
    pub const TF: &str = "/tf";
    /// `foxglove.PoseInFrame` of the body in the world frame (JSON).
    pub const POSE: &str = "/pose";
    /// `foxglove.SceneUpdate`: the reference path as a line strip (JSON).
    pub const PATH: &str = "/reference/path";
    /// `quadrig/msg/CycleTiming` of each process (`rig run`).
    pub const TIMING: [&str; 3] = ["/timing/plant", "/timing/ctrl", "/timing/mixer"];
}

/// The `/tf` and `/pose` messages come every `POSE_PERIOD_NS` of sim time (50 Hz; every
/// cycle below 50 Hz): the 3D view needs no more, and the full-rate state is on
/// `/plant/state`.
pub const POSE_PERIOD_NS: u64 = 20_000_000;

/// The cycles between two poses at a period of `pn` ns: 20 at 1 kHz.
pub fn pose_every(pn: u64) -> u64 {
    (POSE_PERIOD_NS / pn.max(1)).max(1)
}

/// Cycles per chunk: about 1.9 MB of messages in `rig sim`, 3.3 MB in `rig run`, before
/// compression. Fixed, so the file does not depend on the number of threads. Larger
/// chunks would compress no better: LZ4 looks back 64 KiB at most.
pub const CYCLES_PER_CHUNK: usize = 4096;

/// How the chunks are compressed (`--compression`). Both are MCAP's own names, which
/// every MCAP reader decodes (PyPI `mcap` with its `lz4` and `zstandard` dependencies,
/// Foxglove), and both are pure Rust here.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// LZ4 frames (`lz4_flex`): fast enough to keep up with the simulator; the default.
    #[default]
    Lz4,
    /// Zstandard at a level in [`Compression::ZSTD_LEVELS`] (`structured-zstd`). From
    /// level 16 (an optimal parser) the 100 s spiral at 1 kHz is under a third of its CSV,
    /// at about 65 ms of CPU per second of flight.
    Zstd(i32),
}

impl Compression {
    /// The zstd levels accepted, C zstd's positive range.
    pub const ZSTD_LEVELS: std::ops::RangeInclusive<i32> = 1..=22;
    /// The level of a bare `zstd`.
    pub const ZSTD_DEFAULT_LEVEL: i32 = 16;

    /// Parses `lz4`, `zstd` (level [`Compression::ZSTD_DEFAULT_LEVEL`]) or `zstd-N`.
    pub fn parse(s: &str) -> Result<Self, String> {
        let levels = Self::ZSTD_LEVELS;
        let allowed = format!(
            "lz4, zstd (level {}) or zstd-N, N in {}..={}",
            Self::ZSTD_DEFAULT_LEVEL,
            levels.start(),
            levels.end()
        );
        match s {
            "lz4" => Ok(Self::Lz4),
            "zstd" => Ok(Self::Zstd(Self::ZSTD_DEFAULT_LEVEL)),
            _ => match s.strip_prefix("zstd-").map(str::parse::<i32>) {
                Some(Ok(n)) if levels.contains(&n) => Ok(Self::Zstd(n)),
                _ => Err(format!("`{s}` (allowed: {allowed})")),
            },
        }
    }

    /// The chunk record's `compression` field.
    fn mcap_name(self) -> &'static str {
        match self {
            Self::Lz4 => "lz4",
            Self::Zstd(_) => "zstd",
        }
    }

    /// One chunk's records, compressed.
    fn compress(self, raw: &[u8]) -> anyhow::Result<Vec<u8>> {
        match self {
            Self::Lz4 => lz4(raw),
            Self::Zstd(level) => Ok(structured_zstd::encoding::compress_to_vec(
                raw,
                structured_zstd::encoding::CompressionLevel::Level(level),
            )),
        }
    }
}

impl std::fmt::Display for Compression {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Lz4 => f.write_str("lz4"),
            Self::Zstd(n) => write!(f, "zstd-{n}"),
        }
    }
}

/// The CDR encapsulation header: plain CDR, little endian.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// The ros2msg schemas of the full-rate channels: (name, definition). The field order is
/// the order on the wire.
pub const ROS2_SCHEMAS: [(&str, &str); 5] = [
    (
        "quadrig/msg/PlantState",
        "# The state x_k of cycle k.\n\
         uint64 tick # cycle index k (its time k T is the log time)\n\
         float64[3] pos # position (world, z up), m\n\
         float64[3] vel # velocity, m/s\n\
         float64[3] euler # phi, theta, psi (ZYX), rad\n\
         float64[3] rates # body rates p, q, r, rad/s\n\
         float64[4] motor_speeds # rad/s\n\
         uint32 flags # union of the cycle's flags over the three processes\n",
    ),
    (
        "quadrig/msg/ControlCmd",
        "# The wrench u_k.\n\
         uint64 tick\n\
         float64[4] wrench # U1 (N), U2..U4 (N m)\n",
    ),
    (
        "quadrig/msg/MotorCmd",
        "# The motor command m_k.\n\
         uint64 tick\n\
         float64[4] omega # commanded motor speeds, rad/s\n\
         float64[4] wrench_applied # the wrench after the limiter\n\
         float64 clamp_depth # largest clamp, fraction of the w^2 range\n",
    ),
    (
        "quadrig/msg/Reference",
        "# r(kT) and the filtered attitude reference.\n\
         uint64 tick\n\
         float64[3] pos # position reference, m\n\
         float64[3] euler # phi_d, theta_d (filtered), psi_d, rad\n",
    ),
    (
        "quadrig/msg/CycleTiming",
        "# What one process did in one cycle (rig run).\n\
         uint64 tick\n\
         uint64 deadline_ns # when the cycle should have started, CLOCK_MONOTONIC\n\
         uint64 wake_ns # when it woke\n\
         uint64 end_ns # when its work ended\n\
         int64 wake_latency_ns # wake minus deadline\n\
         uint64 publish_t_ns # its own publish stamp of its message (the header's t_ns)\n\
         uint64 input_t_ns # the publish stamp of the input it received\n\
         uint64 input_seq # the input's sequence number\n\
         uint32 flags # its shell flags (STALE, LOST, MISSED) and its message's flags\n\
         uint32 publish_cost_ns # iceoryx2 publish cost\n\
         uint32 receive_cost_ns # iceoryx2 receive cost\n\
         bool present # the process ran this cycle\n\
         bool published # it published a new message\n\
         bool overrun # its work ended after the next period's start\n",
    ),
];

/// The JSON Schema of one of [`ROS2_SCHEMAS`]' messages in its JSON form (the same field
/// names, a float array per fixed-size array), as the live view sends it: so the same
/// message paths (`/plant/state.pos[0]`) plot a recording and a live flight.
pub fn json_schema_of(ros2_name: &str) -> Option<String> {
    let (_, def) = ROS2_SCHEMAS.iter().find(|(n, _)| *n == ros2_name)?;
    let props: Vec<String> = def
        .lines()
        .filter_map(|l| {
            let mut w = l.split('#').next()?.split_whitespace();
            let (ty, field) = (w.next()?, w.next()?);
            let one = |t: &str| match t {
                "float64" => r#"{"type":"number"}"#,
                "bool" => r#"{"type":"boolean"}"#,
                _ => r#"{"type":"integer"}"#,
            };
            Some(match ty.split_once('[') {
                Some((t, n)) => {
                    let n = n.trim_end_matches(']');
                    format!(
                        r#""{field}":{{"type":"array","items":{},"minItems":{n},"maxItems":{n}}}"#,
                        one(t)
                    )
                }
                None => format!(r#""{field}":{}"#, one(ty)),
            })
        })
        .collect();
    Some(format!(
        r#"{{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"{ros2_name}","type":"object","properties":{{{}}}}}"#,
        props.join(",")
    ))
}

impl StateMsg {
    /// The message of a plant state as it comes off the bus (its own flags).
    pub fn of(s: &quadrig_msg::PlantState) -> Self {
        Self {
            tick: s.header.tick,
            pos: s.pos,
            vel: s.vel,
            euler: s.euler,
            rates: s.body_rates,
            motor_speeds: s.motor_speeds,
            flags: s.flags,
        }
    }
}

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

/// `quadrig.Event` (JSON).
#[derive(Debug, Serialize, Deserialize)]
pub struct EventMsg {
    /// Cycle index k.
    pub tick: u64,
    /// stale, lost, missed, saturated, rejected, on_ground, crashed, not_run, failsafe,
    /// host_verdict.
    pub kind: String,
    /// plant, ctrl, mixer, or rig (the merged telemetry).
    pub process: String,
    /// Entering (true) or leaving (false) the condition.
    pub active: bool,
    /// Free text (the host verdict; for failsafe: `<action>, <reason>`).
    pub detail: String,
}

// ---- CDR -------------------------------------------------------------------------------

fn put_f64s(b: &mut Vec<u8>, xs: &[f64]) {
    for x in xs {
        b.extend_from_slice(&x.to_le_bytes());
    }
}

impl StateMsg {
    fn encode(&self, b: &mut Vec<u8>) {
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
    pub fn decode(data: &[u8]) -> anyhow::Result<Self> {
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
    fn encode(&self, b: &mut Vec<u8>) {
        b.extend_from_slice(&CDR_LE);
        b.extend_from_slice(&self.tick.to_le_bytes());
        put_f64s(b, &self.wrench);
    }

    /// Decodes a CDR message of `quadrig/msg/ControlCmd`.
    pub fn decode(data: &[u8]) -> anyhow::Result<Self> {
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
    fn encode(&self, b: &mut Vec<u8>) {
        b.extend_from_slice(&CDR_LE);
        b.extend_from_slice(&self.tick.to_le_bytes());
        put_f64s(b, &self.omega);
        put_f64s(b, &self.wrench_applied);
        put_f64s(b, &[self.clamp_depth]);
    }

    /// Decodes a CDR message of `quadrig/msg/MotorCmd`.
    pub fn decode(data: &[u8]) -> anyhow::Result<Self> {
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
    fn encode(&self, b: &mut Vec<u8>) {
        b.extend_from_slice(&CDR_LE);
        b.extend_from_slice(&self.tick.to_le_bytes());
        put_f64s(b, &self.pos);
        put_f64s(b, &self.euler);
    }

    /// Decodes a CDR message of `quadrig/msg/Reference`.
    pub fn decode(data: &[u8]) -> anyhow::Result<Self> {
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
    fn encode(&self, b: &mut Vec<u8>) {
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
    pub fn decode(data: &[u8]) -> anyhow::Result<Self> {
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
    fn new(b: &'a [u8]) -> anyhow::Result<Self> {
        ensure!(
            b.len() >= 4 && b[..4] == CDR_LE,
            "not a little-endian plain CDR message"
        );
        Ok(Self { b, p: 4 })
    }

    fn take<const N: usize>(&mut self) -> anyhow::Result<[u8; N]> {
        let s = self
            .b
            .get(self.p..self.p + N)
            .context("CDR message too short")?;
        self.p += N;
        Ok(s.try_into().expect("N bytes"))
    }

    fn u64(&mut self) -> anyhow::Result<u64> {
        Ok(u64::from_le_bytes(self.take()?))
    }

    fn u32(&mut self) -> anyhow::Result<u32> {
        Ok(u32::from_le_bytes(self.take()?))
    }

    fn f64(&mut self) -> anyhow::Result<f64> {
        Ok(f64::from_le_bytes(self.take()?))
    }

    fn bool(&mut self) -> anyhow::Result<bool> {
        match self.take::<1>()?[0] {
            0 => Ok(false),
            1 => Ok(true),
            x => bail!("CDR bool {x}"),
        }
    }

    fn f64s<const N: usize>(&mut self) -> anyhow::Result<[f64; N]> {
        let mut a = [0.0; N];
        for x in &mut a {
            *x = self.f64()?;
        }
        Ok(a)
    }

    fn end(&self) -> anyhow::Result<()> {
        ensure!(
            self.p == self.b.len(),
            "CDR message has {} bytes left over",
            self.b.len() - self.p
        );
        Ok(())
    }
}

// ---- JSON schemas of the low-rate channels ---------------------------------------------

fn event_schema() -> String {
    r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"quadrig.Event","type":"object","properties":{"tick":{"type":"integer","minimum":0},"kind":{"type":"string"},"process":{"type":"string"},"active":{"type":"boolean"},"detail":{"type":"string"}},"required":["tick","kind","process","active","detail"],"additionalProperties":false}"#.to_string()
}

/// The JSON Schema forms of the Foxglove schemas used here (their field names and types).
pub(crate) fn foxglove_schemas() -> [(&'static str, String); 3] {
    const DEF: &str = r#""$schema":"https://json-schema.org/draft/2020-12/schema""#;
    let time = r#"{"type":"object","title":"time","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"required":["sec","nsec"]}"#;
    let vec3 = r#"{"type":"object","title":"foxglove.Vector3","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}},"required":["x","y","z"]}"#;
    let point3 = r#"{"type":"object","title":"foxglove.Point3","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}},"required":["x","y","z"]}"#;
    let quat = r#"{"type":"object","title":"foxglove.Quaternion","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}},"required":["x","y","z","w"]}"#;
    let pose = format!(
        r#"{{"type":"object","title":"foxglove.Pose","properties":{{"position":{vec3},"orientation":{quat}}},"required":["position","orientation"]}}"#
    );
    let color = r#"{"type":"object","title":"foxglove.Color","properties":{"r":{"type":"number"},"g":{"type":"number"},"b":{"type":"number"},"a":{"type":"number"}},"required":["r","g","b","a"]}"#;
    let duration = r#"{"type":"object","title":"duration","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"required":["sec","nsec"]}"#;
    let line = format!(
        r#"{{"type":"object","title":"foxglove.LinePrimitive","properties":{{"type":{{"type":"integer","enum":[0,1,2],"description":"0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"}},"pose":{pose},"thickness":{{"type":"number"}},"scale_invariant":{{"type":"boolean"}},"points":{{"type":"array","items":{point3}}},"color":{color},"colors":{{"type":"array","items":{color}}},"indices":{{"type":"array","items":{{"type":"integer","minimum":0}}}}}},"required":["type","pose","thickness","scale_invariant","points","color","colors","indices"]}}"#
    );
    let array = r#"{"type":"array"}"#;
    let entity = format!(
        r#"{{"type":"object","title":"foxglove.SceneEntity","properties":{{"timestamp":{time},"frame_id":{{"type":"string"}},"id":{{"type":"string"}},"lifetime":{duration},"frame_locked":{{"type":"boolean"}},"metadata":{array},"arrows":{array},"cubes":{array},"spheres":{array},"cylinders":{array},"lines":{{"type":"array","items":{line}}},"triangles":{array},"texts":{array},"models":{array}}},"required":["timestamp","frame_id","id","lifetime","frame_locked","metadata","arrows","cubes","spheres","cylinders","lines","triangles","texts","models"]}}"#
    );
    [
        (
            "foxglove.FrameTransform",
            format!(
                r#"{{{DEF},"title":"foxglove.FrameTransform","type":"object","properties":{{"timestamp":{time},"parent_frame_id":{{"type":"string"}},"child_frame_id":{{"type":"string"}},"translation":{vec3},"rotation":{quat}}},"required":["timestamp","parent_frame_id","child_frame_id","translation","rotation"]}}"#
            ),
        ),
        (
            "foxglove.PoseInFrame",
            format!(
                r#"{{{DEF},"title":"foxglove.PoseInFrame","type":"object","properties":{{"timestamp":{time},"frame_id":{{"type":"string"}},"pose":{pose}}},"required":["timestamp","frame_id","pose"]}}"#
            ),
        ),
        (
            "foxglove.SceneUpdate",
            format!(
                r#"{{{DEF},"title":"foxglove.SceneUpdate","type":"object","properties":{{"deletions":{array},"entities":{{"type":"array","items":{entity}}}}},"required":["deletions","entities"]}}"#
            ),
        ),
    ]
}

/// The quaternion (x, y, z, w) of ZYX Euler angles (world from body).
pub fn quaternion(euler: &[f64; 3]) -> [f64; 4] {
    let (sr, cr) = (0.5 * euler[0]).sin_cos();
    let (sp, cp) = (0.5 * euler[1]).sin_cos();
    let (sy, cy) = (0.5 * euler[2]).sin_cos();
    [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]
}

/// The three processes' own cycle logs (`rig run`).
pub struct ProcLogs<'a> {
    /// plant-proc.
    pub plant: &'a [CycleRecord<quadrig_msg::PlantState>],
    /// ctrl-proc.
    pub ctrl: &'a [CycleRecord<quadrig_msg::ControlCmd>],
    /// mixer-proc.
    pub mixer: &'a [CycleRecord<quadrig_msg::MotorCmd>],
    /// The host verdict, when the host was probed.
    pub verdict: Option<String>,
}

/// The failsafe's entries and exits in the mixer's own log (the cycles it ran).
pub fn failsafe_events(
    cfg: &RunConfig,
    mixer: &[CycleRecord<quadrig_msg::MotorCmd>],
) -> Vec<quadrig::failsafe::FailsafeEvent> {
    quadrig::failsafe::events(
        (0u64..)
            .zip(mixer)
            .filter(|(_, r)| r.is_present())
            .map(|(k, r)| (k, r.msg.flags)),
        cfg.failsafe.action,
        cfg.sim.period(),
    )
}

fn period_ns(cfg: &RunConfig) -> u64 {
    (1e9 / cfg.sim.rate_hz).round() as u64
}

const FLAG_NAMES: [(u32, &str); 7] = [
    (flags::STALE, "stale"),
    (flags::LOST, "lost"),
    (flags::MISSED, "missed"),
    (flags::SATURATED, "saturated"),
    (flags::REJECTED, "rejected"),
    (flags::ON_GROUND, "on_ground"),
    (flags::CRASHED, "crashed"),
];

/// Edge events of a flag sequence: one on entering and one on leaving each condition.
fn edges(process: &str, seq: impl Iterator<Item = (u64, u32)>, out: &mut Vec<(u64, EventMsg)>) {
    let mut prev = 0u32;
    for (tick, f) in seq {
        for (bit, name) in FLAG_NAMES {
            if (f ^ prev) & bit != 0 {
                out.push((
                    tick,
                    EventMsg {
                        tick,
                        kind: name.into(),
                        process: process.into(),
                        active: f & bit != 0,
                        detail: String::new(),
                    },
                ));
            }
        }
        prev = f;
    }
}

pub(crate) fn timing_msg<M>(k: u64, r: &CycleRecord<M>, header: &Header) -> TimingMsg {
    TimingMsg {
        tick: k,
        present: r.is_present(),
        published: r.is_published(),
        flags: r.flags,
        overrun: r.is_overrun(),
        deadline_ns: r.deadline_ns,
        wake_ns: r.wake_ns,
        end_ns: r.end_ns,
        wake_latency_ns: r.wake_ns as i64 - r.deadline_ns as i64,
        publish_t_ns: header.t_ns,
        input_t_ns: r.input.t_ns,
        input_seq: r.input.seq,
        publish_cost_ns: r.publish_ns,
        receive_cost_ns: r.receive_ns,
    }
}

// ---- JSON messages of the Foxglove channels -------------------------------------------

#[derive(Serialize)]
struct Time {
    sec: u64,
    nsec: u64,
}

impl Time {
    fn of(ns: u64) -> Self {
        Self {
            sec: ns / 1_000_000_000,
            nsec: ns % 1_000_000_000,
        }
    }
}

#[derive(Serialize, Clone, Copy)]
struct Xyz {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Serialize, Clone, Copy)]
struct Quat {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Serialize)]
struct FrameTransform {
    timestamp: Time,
    parent_frame_id: &'static str,
    child_frame_id: &'static str,
    translation: Xyz,
    rotation: Quat,
}

#[derive(Serialize)]
struct Pose {
    position: Xyz,
    orientation: Quat,
}

#[derive(Serialize)]
struct PoseInFrame {
    timestamp: Time,
    frame_id: &'static str,
    pose: Pose,
}

// ---- MCAP records ------------------------------------------------------------------------

/// MCAP opcodes (<https://mcap.dev/spec>).
mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const SUMMARY_OFFSET: u8 = 0x0E;
    pub const DATA_END: u8 = 0x0F;
}

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Little-endian MCAP primitives appended to a byte buffer.
trait Put {
    fn u16(&mut self, x: u16);
    fn u32(&mut self, x: u32);
    fn u64(&mut self, x: u64);
    fn string(&mut self, s: &str);
    /// Opens a record: the opcode and a length to be patched by [`Put::close`].
    fn open(&mut self, op: u8) -> usize;
    /// Patches the length of the record opened at `at`.
    fn close(&mut self, at: usize);
}

impl Put for Vec<u8> {
    fn u16(&mut self, x: u16) {
        self.extend_from_slice(&x.to_le_bytes());
    }
    fn u32(&mut self, x: u32) {
        self.extend_from_slice(&x.to_le_bytes());
    }
    fn u64(&mut self, x: u64) {
        self.extend_from_slice(&x.to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32);
        self.extend_from_slice(s.as_bytes());
    }
    fn open(&mut self, op: u8) -> usize {
        let at = self.len();
        self.push(op);
        self.u64(0);
        at
    }
    fn close(&mut self, at: usize) {
        let len = (self.len() - at - 9) as u64;
        self[at + 1..at + 9].copy_from_slice(&len.to_le_bytes());
    }
}

fn string_map(b: &mut Vec<u8>, m: &BTreeMap<String, String>) {
    let at = b.len();
    b.u32(0);
    for (k, v) in m {
        b.string(k);
        b.string(v);
    }
    let n = (b.len() - at - 4) as u32;
    b[at..at + 4].copy_from_slice(&n.to_le_bytes());
}

struct SchemaRec {
    id: u16,
    name: &'static str,
    encoding: &'static str,
    data: Vec<u8>,
}

struct ChannelRec {
    id: u16,
    schema_id: u16,
    topic: &'static str,
    encoding: &'static str,
}

fn schema_record(b: &mut Vec<u8>, s: &SchemaRec) {
    let at = b.open(op::SCHEMA);
    b.u16(s.id);
    b.string(s.name);
    b.string(s.encoding);
    b.u32(s.data.len() as u32);
    b.extend_from_slice(&s.data);
    b.close(at);
}

fn channel_record(b: &mut Vec<u8>, c: &ChannelRec) {
    let at = b.open(op::CHANNEL);
    b.u16(c.id);
    b.u16(c.schema_id);
    b.string(c.topic);
    b.string(c.encoding);
    b.u32(0); // no channel metadata
    b.close(at);
}

/// The messages of one chunk being built.
struct ChunkBuf {
    raw: Vec<u8>,
    /// Messages per channel id.
    counts: [u64; id::COUNT + 1],
    start: u64,
    end: u64,
}

impl ChunkBuf {
    /// A chunk built into `raw` (cleared; its capacity is reused).
    fn new(mut raw: Vec<u8>) -> Self {
        raw.clear();
        Self {
            raw,
            counts: [0; id::COUNT + 1],
            start: u64::MAX,
            end: 0,
        }
    }

    /// Appends one message record; `data` writes the payload.
    fn put(&mut self, ch: u16, seq: u32, log: u64, publ: u64, data: impl FnOnce(&mut Vec<u8>)) {
        let at = self.raw.open(op::MESSAGE);
        self.raw.u16(ch);
        self.raw.u32(seq);
        self.raw.u64(log);
        self.raw.u64(publ);
        data(&mut self.raw);
        self.raw.close(at);
        self.counts[ch as usize] += 1;
        self.start = self.start.min(log);
        self.end = self.end.max(log);
    }

    fn json<T: Serialize>(&mut self, ch: u16, seq: u32, log: u64, publ: u64, msg: &T) {
        self.put(ch, seq, log, publ, |b| {
            serde_json::to_writer(b, msg).expect("JSON into a Vec cannot fail")
        });
    }
}

/// A compressed chunk, ready to be written.
struct BuiltChunk {
    start: u64,
    end: u64,
    uncompressed_size: u64,
    uncompressed_crc: u32,
    compression: Compression,
    compressed: Vec<u8>,
    /// Messages per channel id.
    counts: [u64; id::COUNT + 1],
}

/// The largest LZ4 block of the frames written (the frame header's block maximum).
const LZ4_BLOCK: usize = 4 << 20;

/// The LZ4 frame header of every chunk: independent blocks of at most 4 MiB, no checksums,
/// no content size (the chunk record has it). Taken from `lz4_flex`'s own frame encoder (an
/// empty frame is the header and the 4-byte end mark), so its header checksum is right.
fn lz4_header() -> &'static [u8] {
    static HEADER: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    HEADER.get_or_init(|| {
        use lz4_flex::frame::{BlockMode, BlockSize, FrameEncoder, FrameInfo};
        let info = FrameInfo::new()
            .block_size(BlockSize::Max4MB)
            .block_mode(BlockMode::Independent);
        let mut empty = FrameEncoder::with_frame_info(info, Vec::new())
            .finish()
            .expect("an empty LZ4 frame into a Vec");
        empty.truncate(empty.len() - 4);
        empty
    })
}

/// The chunk compression: one LZ4 frame ("lz4" in MCAP: the LZ4 frame format) of
/// independent blocks, each compressed straight into the output with `lz4_flex`'s block
/// compressor (a block that would not shrink is stored as it is, as the format allows).
fn lz4(raw: &[u8]) -> anyhow::Result<Vec<u8>> {
    let header = lz4_header();
    let blocks = raw.len().div_ceil(LZ4_BLOCK).max(1);
    let bound = header.len()
        + blocks * 4
        + 4
        + lz4_flex::block::get_maximum_output_size(raw.len())
        + blocks * 16;
    let mut out = vec![0u8; bound];
    out[..header.len()].copy_from_slice(header);
    let mut pos = header.len();
    for src in raw.chunks(LZ4_BLOCK) {
        let n = lz4_flex::block::compress_into(src, &mut out[pos + 4..])
            .map_err(|e| anyhow::anyhow!("LZ4 compression: {e}"))?;
        if n < src.len() {
            out[pos..pos + 4].copy_from_slice(&(n as u32).to_le_bytes());
            pos += 4 + n;
        } else {
            // Stored: the high bit of the size marks an uncompressed block.
            out[pos..pos + 4].copy_from_slice(&(src.len() as u32 | 0x8000_0000).to_le_bytes());
            out[pos + 4..pos + 4 + src.len()].copy_from_slice(src);
            pos += 4 + src.len();
        }
    }
    out[pos..pos + 4].copy_from_slice(&0u32.to_le_bytes()); // end mark
    out.truncate(pos + 4);
    Ok(out)
}

impl ChunkBuf {
    /// Compresses the chunk; gives back the raw buffer.
    fn finish(self, compression: Compression) -> anyhow::Result<(BuiltChunk, Vec<u8>)> {
        let compressed = compression.compress(&self.raw)?;
        let built = BuiltChunk {
            start: if self.start == u64::MAX {
                0
            } else {
                self.start
            },
            end: self.end,
            uncompressed_size: self.raw.len() as u64,
            uncompressed_crc: crc32fast::hash(&self.raw),
            compression,
            compressed,
            counts: self.counts,
        };
        Ok((built, self.raw))
    }
}

/// A byte sink that knows its position.
struct Sink<W: Write> {
    w: W,
    pos: u64,
}

impl<W: Write> Sink<W> {
    fn put(&mut self, b: &[u8]) -> std::io::Result<()> {
        self.pos += b.len() as u64;
        self.w.write_all(b)
    }
}

/// Channel ids. Schemas 1..=5 are [`ROS2_SCHEMAS`], 6 `quadrig.Event`, 7..=9 Foxglove's.
mod id {
    pub const STATE: u16 = 1;
    pub const CTRL: u16 = 2;
    pub const MOTOR: u16 = 3;
    pub const REF: u16 = 4;
    pub const EVENTS: u16 = 5;
    pub const TF: u16 = 6;
    pub const POSE: u16 = 7;
    pub const PATH: u16 = 8;
    pub const TIMING: [u16; 3] = [9, 10, 11];
    pub const COUNT: usize = 11;
}

fn schemas() -> Vec<SchemaRec> {
    let mut v: Vec<SchemaRec> = ROS2_SCHEMAS
        .iter()
        .enumerate()
        .map(|(i, (name, def))| SchemaRec {
            id: i as u16 + 1,
            name,
            encoding: "ros2msg",
            data: def.as_bytes().to_vec(),
        })
        .collect();
    v.push(SchemaRec {
        id: 6,
        name: "quadrig.Event",
        encoding: "jsonschema",
        data: event_schema().into_bytes(),
    });
    for (i, (name, s)) in foxglove_schemas().into_iter().enumerate() {
        v.push(SchemaRec {
            id: 7 + i as u16,
            name,
            encoding: "jsonschema",
            data: s.into_bytes(),
        });
    }
    v
}

fn channels(timing: bool) -> Vec<ChannelRec> {
    let c = |id, schema_id, topic, encoding| ChannelRec {
        id,
        schema_id,
        topic,
        encoding,
    };
    let mut v = vec![
        c(id::STATE, 1, topic::STATE, "cdr"),
        c(id::CTRL, 2, topic::CONTROL, "cdr"),
        c(id::MOTOR, 3, topic::MOTOR, "cdr"),
        c(id::REF, 4, topic::REFERENCE, "cdr"),
        c(id::EVENTS, 6, topic::EVENTS, "json"),
        c(id::TF, 7, topic::TF, "json"),
        c(id::POSE, 8, topic::POSE, "json"),
        c(id::PATH, 9, topic::PATH, "json"),
    ];
    if timing {
        for (i, t) in topic::TIMING.iter().enumerate() {
            v.push(c(id::TIMING[i], 5, t, "cdr"));
        }
    }
    v
}

/// The reference path as a `foxglove.SceneUpdate` line strip (at most about 2000 points).
fn path_scene(rows: &[TelemetryRow], t0: u64) -> serde_json::Value {
    let step = (rows.len() / 2000).max(1);
    let points: Vec<serde_json::Value> = rows
        .iter()
        .step_by(step)
        .chain(rows.last())
        .map(|r| serde_json::json!({"x": r.pos_ref[0], "y": r.pos_ref[1], "z": r.pos_ref[2]}))
        .collect();
    serde_json::json!({
        "deletions": [],
        "entities": [{
            "timestamp": {"sec": t0 / 1_000_000_000, "nsec": t0 % 1_000_000_000},
            "frame_id": "world", "id": "reference",
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "metadata": [],
            "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
            "lines": [{
                "type": 0,
                "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                         "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                "thickness": 0.02, "scale_invariant": false, "points": points,
                "color": {"r": 0.2, "g": 0.6, "b": 1.0, "a": 1.0}, "colors": [], "indices": []
            }],
            "triangles": [], "texts": [], "models": []
        }]
    })
}

/// Events, by tick: edges of the merged flags, and of each process's own; the failsafe's
/// entries and exits (from the mixer's own log in a rig run, else from the rows); the host
/// verdict last.
fn events(
    cfg: &RunConfig,
    rows: &[TelemetryRow],
    procs: Option<&ProcLogs>,
) -> Vec<(u64, EventMsg)> {
    let mut events = Vec::new();
    edges("rig", rows.iter().map(|r| (r.tick, r.flags)), &mut events);
    let failsafe = match procs {
        Some(p) => failsafe_events(cfg, p.mixer),
        None => quadrig::failsafe::events(
            rows.iter().map(|r| (r.tick, r.flags)),
            cfg.failsafe.action,
            cfg.sim.period(),
        ),
    };
    for e in failsafe {
        events.push((
            e.tick,
            EventMsg {
                tick: e.tick,
                kind: "failsafe".into(),
                process: "mixer".into(),
                active: e.kind == "enter",
                detail: format!("{}, {}", e.action, e.reason),
            },
        ));
    }
    if let Some(p) = procs {
        let n = rows.len();
        let own = |log: Vec<(bool, u32)>| -> Vec<(u64, u32)> {
            log.into_iter()
                .take(n)
                .enumerate()
                .map(|(k, (present, f))| (k as u64, if present { f } else { flags::MISSED }))
                .collect()
        };
        let pf = own(p.plant.iter().map(|r| (r.is_present(), r.flags)).collect());
        let cf = own(p.ctrl.iter().map(|r| (r.is_present(), r.flags)).collect());
        let mf = own(p.mixer.iter().map(|r| (r.is_present(), r.flags)).collect());
        edges("plant", pf.into_iter(), &mut events);
        edges("ctrl", cf.into_iter(), &mut events);
        edges("mixer", mf.into_iter(), &mut events);
        if let Some(v) = &p.verdict {
            let tick = rows.last().map_or(0, |r| r.tick);
            events.push((
                tick,
                EventMsg {
                    tick,
                    kind: "host_verdict".into(),
                    process: "rig".into(),
                    active: true,
                    detail: v.clone(),
                },
            ));
        }
    }
    events.sort_by_key(|e| e.0);
    events
}

/// The `/tf` and `/pose` messages of row `r`.
fn put_pose(b: &mut ChunkBuf, r: &TelemetryRow, seq: u32, log: u64, publ: u64) {
    let q = quaternion(&r.euler);
    let p = Xyz {
        x: r.pos[0],
        y: r.pos[1],
        z: r.pos[2],
    };
    let q = Quat {
        x: q[0],
        y: q[1],
        z: q[2],
        w: q[3],
    };
    let tf = FrameTransform {
        timestamp: Time::of(log),
        parent_frame_id: "world",
        child_frame_id: "body",
        translation: p,
        rotation: q,
    };
    b.json(id::TF, seq, log, publ, &tf);
    let pose = PoseInFrame {
        timestamp: Time::of(log),
        frame_id: "world",
        pose: Pose {
            position: p,
            orientation: q,
        },
    };
    b.json(id::POSE, seq, log, publ, &pose);
}

/// A row carries a `/tf` and `/pose` message in its row chunk when its tick is a multiple
/// of [`pose_every`] (the last row also gets one, in the last chunk, if it is not).
fn pose_due(r: &TelemetryRow, pn: u64) -> bool {
    r.tick.is_multiple_of(pose_every(pn))
}

/// The publish stamps of row `i`: plant, ctrl, mixer (the log time in the simulator).
fn publish_times(procs: Option<&ProcLogs>, i: usize, log: u64) -> (u64, u64, u64) {
    match procs {
        Some(p) => {
            let t = |h: Option<&Header>| h.map_or(log, |h| h.t_ns);
            (
                t(p.plant.get(i).map(|x| &x.msg.header)),
                t(p.ctrl.get(i).map(|x| &x.msg.header)),
                t(p.mixer.get(i).map(|x| &x.msg.header)),
            )
        }
        None => (log, log, log),
    }
}

/// The chunk of `rows` (row `r0` of the flight first): the full-rate messages and the
/// tick-due poses, the first of which has sequence number `pose_seq`. `raw` is a buffer
/// to build in; it comes back with the chunk.
fn row_chunk(
    rows: &[TelemetryRow],
    r0: usize,
    procs: Option<&ProcLogs>,
    (pn, compression): (u64, Compression),
    mut pose_seq: u32,
    raw: Vec<u8>,
) -> anyhow::Result<(BuiltChunk, Vec<u8>)> {
    let mut b = ChunkBuf::new(raw);
    let per_cycle = if procs.is_some() { 900 } else { 520 };
    b.raw.reserve(rows.len() * per_cycle);
    for (j, r) in rows.iter().enumerate() {
        let i = r0 + j;
        let k = r.tick;
        let log = k * pn;
        let seq = i as u32;
        let (pp, cp, mp) = publish_times(procs, i, log);
        let state = StateMsg {
            tick: k,
            pos: r.pos,
            vel: r.vel,
            euler: r.euler,
            rates: r.rates,
            motor_speeds: r.motor_speeds,
            flags: r.flags,
        };
        b.put(id::STATE, seq, log, pp, |w| state.encode(w));
        let reference = ReferenceMsg {
            tick: k,
            pos: r.pos_ref,
            euler: r.euler_ref,
        };
        b.put(id::REF, seq, log, cp, |w| reference.encode(w));
        let control = ControlMsg {
            tick: k,
            wrench: r.wrench,
        };
        b.put(id::CTRL, seq, log, cp, |w| control.encode(w));
        let motor = MotorMsg {
            tick: k,
            omega: r.omega_cmd,
            wrench_applied: r.wrench_applied,
            clamp_depth: r.clamp_depth,
        };
        b.put(id::MOTOR, seq, log, mp, |w| motor.encode(w));
        if let Some(p) = procs {
            if let Some(x) = p.plant.get(i) {
                let m = timing_msg(k, x, &x.msg.header);
                b.put(id::TIMING[0], seq, log, pp, |w| m.encode(w));
            }
            if let Some(x) = p.ctrl.get(i) {
                let m = timing_msg(k, x, &x.msg.header);
                b.put(id::TIMING[1], seq, log, cp, |w| m.encode(w));
            }
            if let Some(x) = p.mixer.get(i) {
                let m = timing_msg(k, x, &x.msg.header);
                b.put(id::TIMING[2], seq, log, mp, |w| m.encode(w));
            }
        }
        if pose_due(r, pn) {
            put_pose(&mut b, r, pose_seq, log, pp);
            pose_seq += 1;
        }
    }
    b.finish(compression)
}

/// The last chunk: the reference path (at the first tick), the events (each at the first
/// row at or after its tick), and the last row's pose if its tick was not due. Its time
/// range overlaps the row chunks', which MCAP allows.
fn final_chunk(
    cfg: &RunConfig,
    rows: &[TelemetryRow],
    procs: Option<&ProcLogs>,
    (pn, compression): (u64, Compression),
) -> anyhow::Result<BuiltChunk> {
    let mut b = ChunkBuf::new(Vec::with_capacity(64 << 10));
    let t0 = rows.first().map_or(0, |r| r.tick) * pn;
    b.json(id::PATH, 0, t0, t0, &path_scene(rows, t0));
    let events = events(cfg, rows, procs);
    let n = rows.len();
    let mut last_pose = rows.last().filter(|r| !pose_due(r, pn)).map(|r| {
        let log = r.tick * pn;
        (r, log, publish_times(procs, n - 1, log).0)
    });
    let poses = rows.iter().filter(|r| pose_due(r, pn)).count() as u32;
    for (seq, (tick, e)) in events.iter().enumerate() {
        let i = rows.partition_point(|r| r.tick < *tick);
        let log = rows.get(i).map_or(tick * pn, |r| r.tick * pn);
        if let Some((r, plog, publ)) = last_pose.filter(|x| x.1 < log) {
            put_pose(&mut b, r, poses, plog, publ);
            last_pose = None;
        }
        b.json(id::EVENTS, seq as u32, log, log, e);
    }
    if let Some((r, plog, publ)) = last_pose {
        put_pose(&mut b, r, poses, plog, publ);
    }
    Ok(b.finish(compression)?.0)
}

/// `flight.mcap.tmp` being written: the data section as chunks come, then the summary.
struct FileWriter {
    tmp: std::path::PathBuf,
    path: std::path::PathBuf,
    s: Sink<BufWriter<std::fs::File>>,
    schemas: Vec<SchemaRec>,
    channels: Vec<ChannelRec>,
    meta_offset: u64,
    meta_len: u64,
    chunks: u32,
    /// Earliest and latest log time of the messages written.
    times: Option<(u64, u64)>,
    /// Messages per channel id.
    counts: [u64; id::COUNT + 1],
}

impl FileWriter {
    /// Creates `dir/flight.mcap.tmp` and writes the magic, the header, the schemas, the
    /// channels and the `quadrig` metadata record.
    fn create(dir: &Path, cfg: &RunConfig, timing: bool) -> anyhow::Result<Self> {
        let path = dir.join(FILE);
        let tmp = path.with_extension("mcap.tmp");
        let f =
            std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let mut s = Sink {
            w: BufWriter::with_capacity(64 << 10, f),
            pos: 0,
        };
        let schemas = schemas();
        let channels = channels(timing);
        s.put(MAGIC)?;
        let mut b = Vec::with_capacity(64 << 10);
        let at = b.open(op::HEADER);
        b.string("");
        b.string(concat!("quadrig-rig ", env!("CARGO_PKG_VERSION")));
        b.close(at);
        for x in &schemas {
            schema_record(&mut b, x);
        }
        for c in &channels {
            channel_record(&mut b, c);
        }
        let mut meta = BTreeMap::new();
        meta.insert("rate_hz".to_string(), format!("{:?}", cfg.sim.rate_hz));
        meta.insert("period_s".to_string(), format!("{:?}", cfg.sim.period()));
        meta.insert("scenario".to_string(), cfg.scenario.name.clone());
        meta.insert(
            "controller".to_string(),
            cfg.controller.kind.as_str().into(),
        );
        meta.insert("airframe".to_string(), cfg.airframe.preset.clone());
        meta.insert("config.toml".to_string(), cfg.to_toml());
        let meta_at = b.len();
        let at = b.open(op::METADATA);
        b.string("quadrig");
        string_map(&mut b, &meta);
        b.close(at);
        let meta_offset = s.pos + meta_at as u64;
        let meta_len = (b.len() - meta_at) as u64;
        s.put(&b)?;
        Ok(Self {
            tmp,
            path,
            s,
            schemas,
            channels,
            meta_offset,
            meta_len,
            chunks: 0,
            times: None,
            counts: [0; id::COUNT + 1],
        })
    }

    /// Writes one chunk record (no message indexes: see [`FileWriter::finish`]).
    fn chunk(&mut self, c: &BuiltChunk) -> anyhow::Result<()> {
        let s = &mut self.s;
        let mut h = Vec::with_capacity(64);
        let at = h.open(op::CHUNK);
        h.u64(c.start);
        h.u64(c.end);
        h.u64(c.uncompressed_size);
        h.u32(c.uncompressed_crc);
        h.string(c.compression.mcap_name());
        h.u64(c.compressed.len() as u64);
        let len = (h.len() - at - 9 + c.compressed.len()) as u64;
        h[at + 1..at + 9].copy_from_slice(&len.to_le_bytes());
        s.put(&h)?;
        s.put(&c.compressed)?;
        for (n, k) in self.counts.iter_mut().zip(&c.counts) {
            *n += k;
        }
        if c.counts.iter().any(|&k| k > 0) {
            let (a, b) = self.times.unwrap_or((c.start, c.end));
            self.times = Some((a.min(c.start), b.max(c.end)));
        }
        self.chunks += 1;
        Ok(())
    }

    /// Ends the data section, writes the summary (schemas, channels, statistics, metadata
    /// index), the summary offsets and the footer, and renames the file into place.
    ///
    /// There are no message indexes and no chunk indexes (both optional in MCAP): they
    /// would be 16 uncompressed bytes per message, a fifth of the file. Readers then read
    /// the chunks in order: PyPI `mcap`'s seeking reader falls back to its stream reader
    /// when the summary has no chunk index, Foxglove to its unindexed loader. (Chunk
    /// indexes without message indexes would not do: Foxglove's indexed reader refuses
    /// them, and PyPI `mcap` before 1.4 yields no message from them.)
    fn finish(mut self) -> anyhow::Result<()> {
        let mut b = Vec::new();
        let at = b.open(op::DATA_END);
        b.u32(0); // the data section's CRC is not computed (each chunk has its own)
        b.close(at);
        self.s.put(&b)?;
        let summary_start = self.s.pos;
        let mut sm = Vec::with_capacity(64 << 10);
        let mut groups = Vec::new();
        let mut group = |sm: &Vec<u8>, opcode: u8, from: usize| {
            groups.push((
                opcode,
                summary_start + from as u64,
                (sm.len() - from) as u64,
            ));
        };
        let from = sm.len();
        for x in &self.schemas {
            schema_record(&mut sm, x);
        }
        group(&sm, op::SCHEMA, from);
        let from = sm.len();
        for c in &self.channels {
            channel_record(&mut sm, c);
        }
        group(&sm, op::CHANNEL, from);
        let from = sm.len();
        let at = sm.open(op::STATISTICS);
        sm.u64(self.counts.iter().sum());
        sm.u16(self.schemas.len() as u16);
        sm.u32(self.channels.len() as u32);
        sm.u32(0); // attachments
        sm.u32(1); // metadata
        sm.u32(self.chunks);
        let (t0, t1) = self.times.unwrap_or((0, 0));
        sm.u64(t0);
        sm.u64(t1);
        let used = || (0u16..).zip(self.counts).filter(|&(_, k)| k > 0);
        sm.u32((used().count() * 10) as u32);
        for (ch, k) in used() {
            sm.u16(ch);
            sm.u64(k);
        }
        sm.close(at);
        group(&sm, op::STATISTICS, from);
        let from = sm.len();
        let at = sm.open(op::METADATA_INDEX);
        sm.u64(self.meta_offset);
        sm.u64(self.meta_len);
        sm.string("quadrig");
        sm.close(at);
        group(&sm, op::METADATA_INDEX, from);
        let summary_offset_start = summary_start + sm.len() as u64;
        for (opcode, start, length) in groups {
            let at = sm.open(op::SUMMARY_OFFSET);
            sm.push(opcode);
            sm.u64(start);
            sm.u64(length);
            sm.close(at);
        }
        // The footer's CRC covers the summary through the footer's own summary offset
        // field, its opcode and length included, so the length goes in first (it is fixed).
        sm.push(op::FOOTER);
        sm.u64(8 + 8 + 4);
        sm.u64(summary_start);
        sm.u64(summary_offset_start);
        let crc = crc32fast::hash(&sm);
        sm.u32(crc);
        sm.extend_from_slice(MAGIC);
        self.s.put(&sm)?;
        let mut w = self.s.w;
        w.flush()?;
        drop(w);
        std::fs::rename(&self.tmp, &self.path)
            .with_context(|| format!("renaming to {}", self.path.display()))?;
        Ok(())
    }
}

/// Records a simulator flight while it flies: a thread builds, compresses and writes each
/// completed block of [`CYCLES_PER_CHUNK`] rows ([`Streamer::push`]) to the run
/// directory's `flight.mcap.tmp`, so that only the last, partial chunk and the summary are
/// left for [`write_with`]. The file is byte for byte the one [`write`] makes.
pub struct Streamer {
    compression: Compression,
    tx: Option<std::sync::mpsc::Sender<Vec<TelemetryRow>>>,
    back: std::sync::mpsc::Receiver<Vec<TelemetryRow>>,
    worker: Option<std::thread::JoinHandle<anyhow::Result<FileWriter>>>,
    rows: usize,
}

impl Streamer {
    /// Starts recording a flight of `cfg` (the simulator: no process logs) into `dir`.
    pub fn start(dir: &Path, cfg: &RunConfig, compression: Compression) -> anyhow::Result<Self> {
        let pn = period_ns(cfg);
        let mut file = FileWriter::create(dir, cfg, false)?;
        let (tx, rx) = std::sync::mpsc::channel::<Vec<TelemetryRow>>();
        let (back_tx, back) = std::sync::mpsc::channel();
        let worker = std::thread::Builder::new()
            .name("mcap-chunks".into())
            .spawn(move || -> anyhow::Result<FileWriter> {
                let (mut r0, mut pose_seq) = (0, 0u32);
                let mut raws: Vec<Vec<u8>> = Vec::new();
                // The blocks waiting are built at once, in parallel (zstd's optimal parser
                // is slower than the flight), and written in order.
                while let Ok(first) = rx.recv() {
                    let blocks: Vec<_> = std::iter::once(first).chain(rx.try_iter()).collect();
                    let starts: Vec<(usize, u32)> = blocks
                        .iter()
                        .map(|b| {
                            let at = (r0, pose_seq);
                            r0 += b.len();
                            pose_seq += b.iter().filter(|r| pose_due(r, pn)).count() as u32;
                            at
                        })
                        .collect();
                    if raws.len() < blocks.len() {
                        raws.resize_with(blocks.len(), Vec::new);
                    }
                    let built = blocks
                        .par_iter()
                        .zip(&starts)
                        .zip(&mut raws[..blocks.len()])
                        .map(|((b, &(r0, seq)), raw)| {
                            let (c, r) = row_chunk(
                                b,
                                r0,
                                None,
                                (pn, compression),
                                seq,
                                std::mem::take(raw),
                            )?;
                            *raw = r;
                            Ok(c)
                        })
                        .collect::<anyhow::Result<Vec<BuiltChunk>>>()?;
                    for c in &built {
                        file.chunk(c)?;
                    }
                    for b in blocks {
                        let _ = back_tx.send(b);
                    }
                }
                Ok(file)
            })
            .context("starting the recording thread")?;
        Ok(Self {
            compression,
            tx: Some(tx),
            back,
            worker: Some(worker),
            rows: 0,
        })
    }

    /// Hands over the next block of exactly [`CYCLES_PER_CHUNK`] rows (copied; the copies'
    /// buffers are recycled).
    pub fn push(&mut self, block: &[TelemetryRow]) {
        debug_assert_eq!(block.len(), CYCLES_PER_CHUNK);
        let Some(tx) = &self.tx else { return };
        let mut v = self
            .back
            .try_recv()
            .unwrap_or_else(|_| Vec::with_capacity(CYCLES_PER_CHUNK));
        v.clear();
        v.extend_from_slice(block);
        if tx.send(v).is_ok() {
            self.rows += block.len();
        } else {
            // The thread stopped on an error; join reports it.
            self.tx = None;
        }
    }

    /// Stops the thread and takes the file, with the chunks of the first `rows` rows in it.
    fn join(mut self) -> anyhow::Result<(FileWriter, usize)> {
        drop(self.tx.take());
        let w = self.worker.take().expect("joined once");
        let file = w
            .join()
            .map_err(|_| anyhow::anyhow!("the recording thread panicked"))??;
        Ok((file, self.rows))
    }
}

/// Writes `dir/flight.mcap` for one flight.
pub fn write(
    dir: &Path,
    cfg: &RunConfig,
    rows: &[TelemetryRow],
    procs: Option<&ProcLogs>,
    compression: Compression,
) -> anyhow::Result<()> {
    write_with(dir, cfg, rows, procs, Err(compression))
}

/// Writes `dir/flight.mcap` for one flight, continuing the file a [`Streamer`] started in
/// `dir` for these `rows` (it has the chunks of the blocks it was given, compressed as
/// it was told), or (`Err`) writes it whole, compressed so.
pub fn write_with(
    dir: &Path,
    cfg: &RunConfig,
    rows: &[TelemetryRow],
    procs: Option<&ProcLogs>,
    streamed: Result<Streamer, Compression>,
) -> anyhow::Result<()> {
    let compression = match &streamed {
        Ok(s) => s.compression,
        Err(c) => *c,
    };
    let streamed = streamed.ok();
    ensure!(
        streamed.is_none() || procs.is_none(),
        "a streamed recording has no process logs"
    );
    let pn = period_ns(cfg);
    // The row chunks not streamed (CYCLES_PER_CHUNK rows each, from row 0, so the cuts do
    // not depend on how they were built), in parallel and in order; then the last chunk.
    // The streamer's thread finishes its backlog meanwhile.
    let done = streamed.as_ref().map_or(0, |s| s.rows.min(rows.len()));
    let mut starts = Vec::new();
    let mut seen = 0u32;
    for (i, r) in rows.iter().enumerate() {
        if i >= done && (i - done).is_multiple_of(CYCLES_PER_CHUNK) {
            starts.push((i, seen));
        }
        seen += pose_due(r, pn) as u32;
    }
    let (tail, last) = rayon::join(
        || {
            starts
                .par_iter()
                .map_init(Vec::new, |raw, &(r0, pose_seq)| {
                    let r1 = (r0 + CYCLES_PER_CHUNK).min(rows.len());
                    let (c, r) = row_chunk(
                        &rows[r0..r1],
                        r0,
                        procs,
                        (pn, compression),
                        pose_seq,
                        std::mem::take(raw),
                    )?;
                    *raw = r;
                    Ok(c)
                })
                .collect::<anyhow::Result<Vec<BuiltChunk>>>()
        },
        || final_chunk(cfg, rows, procs, (pn, compression)),
    );
    let mut file = match streamed {
        Some(s) => s.join()?.0,
        None => FileWriter::create(dir, cfg, procs.is_some())?,
    };
    for c in tail? {
        file.chunk(&c)?;
    }
    file.chunk(&last?)?;
    file.finish()
}

/// The records of an MCAP byte range: (opcode, body).
fn records(mut b: &[u8]) -> impl Iterator<Item = anyhow::Result<(u8, &[u8])>> {
    std::iter::from_fn(move || {
        if b.is_empty() {
            return None;
        }
        if b.len() < 9 {
            b = &[];
            return Some(Err(anyhow::anyhow!("truncated record")));
        }
        let opcode = b[0];
        let len = u64::from_le_bytes(b[1..9].try_into().expect("8 bytes")) as usize;
        if b.len() - 9 < len {
            b = &[];
            return Some(Err(anyhow::anyhow!(
                "record 0x{opcode:02x} runs past the end"
            )));
        }
        let body = &b[9..9 + len];
        b = &b[9 + len..];
        Some(Ok((opcode, body)))
    })
}

/// The telemetry columns read back from the recording.
#[derive(Default)]
struct Reader {
    topics: BTreeMap<u16, String>,
    /// The period from the `quadrig` metadata: t = tick x period, as the telemetry's.
    period_s: Option<f64>,
    rows: Vec<TelemetryRow>,
    ctrl: Vec<ControlMsg>,
    motor: Vec<MotorMsg>,
    refs: Vec<ReferenceMsg>,
}

impl Reader {
    fn record(&mut self, opcode: u8, body: &[u8]) -> anyhow::Result<()> {
        match opcode {
            op::CHANNEL | op::CHUNK | op::MESSAGE | op::METADATA => {}
            _ => return Ok(()),
        }
        match mcap::parse_record(opcode, body)? {
            mcap::records::Record::Channel(c) => {
                self.topics.insert(c.id, c.topic);
            }
            mcap::records::Record::Metadata(m) if m.name == "quadrig" => {
                let p = m
                    .metadata
                    .get("period_s")
                    .context("no period_s in its metadata")?;
                let h: f64 = p
                    .parse()
                    .ok()
                    .filter(|h: &f64| h.is_finite() && *h > 0.0)
                    .with_context(|| format!("period_s {p:?} in its metadata"))?;
                self.period_s = Some(h);
            }
            mcap::records::Record::Chunk { header, data } => {
                let raw: Cow<[u8]> = match header.compression.as_str() {
                    "" => data,
                    "lz4" => Cow::Owned(inflate(
                        lz4_flex::frame::FrameDecoder::new(&data[..]),
                        header.uncompressed_size,
                    )?),
                    "zstd" => Cow::Owned(inflate(
                        structured_zstd::decoding::StreamingDecoder::new(&data[..]),
                        header.uncompressed_size,
                    )?),
                    c => bail!("chunk compression {c:?} not supported (lz4, zstd or none)"),
                };
                ensure!(
                    raw.len() as u64 == header.uncompressed_size,
                    "chunk of {} bytes, its header says {}",
                    raw.len(),
                    header.uncompressed_size
                );
                ensure!(
                    header.uncompressed_crc == 0
                        || crc32fast::hash(&raw) == header.uncompressed_crc,
                    "chunk CRC mismatch"
                );
                for r in records(&raw) {
                    let (o, b) = r?;
                    ensure!(o != op::CHUNK, "a chunk inside a chunk");
                    self.record(o, b)?;
                }
            }
            mcap::records::Record::Message { header, data } => {
                let t = self
                    .topics
                    .get(&header.channel_id)
                    .map(String::as_str)
                    .unwrap_or("");
                let bad = || format!("bad message on {t}");
                match t {
                    topic::STATE => {
                        let s = StateMsg::decode(&data).with_context(bad)?;
                        self.rows.push(TelemetryRow {
                            tick: s.tick,
                            pos: s.pos,
                            vel: s.vel,
                            euler: s.euler,
                            rates: s.rates,
                            motor_speeds: s.motor_speeds,
                            flags: s.flags,
                            ..TelemetryRow::default()
                        });
                    }
                    topic::CONTROL => self.ctrl.push(ControlMsg::decode(&data).with_context(bad)?),
                    topic::MOTOR => self.motor.push(MotorMsg::decode(&data).with_context(bad)?),
                    topic::REFERENCE => self
                        .refs
                        .push(ReferenceMsg::decode(&data).with_context(bad)?),
                    t if topic::TIMING.contains(&t) => {
                        // Not part of the telemetry, but checked against its layout.
                        TimingMsg::decode(&data).with_context(bad)?;
                    }
                    _ => {}
                }
            }
            _ => {}
        }
        Ok(())
    }
}

/// A chunk's records from its decompressor. The header's size comes from the file: it
/// bounds what is read (one byte more shows a lie) but is never trusted to allocate.
fn inflate(decoder: impl Read, want: u64) -> anyhow::Result<Vec<u8>> {
    let mut out = Vec::with_capacity(want.min(MAX_CHUNK_PREALLOC) as usize);
    decoder
        .take(want.saturating_add(1))
        .read_to_end(&mut out)
        .context("decompressing a chunk")?;
    Ok(out)
}

/// The most a chunk's decompression preallocates, bytes (a chunk of 4096 rows is far
/// smaller; the buffer grows if a chunk really is larger).
const MAX_CHUNK_PREALLOC: u64 = 64 << 20;

/// Reads the telemetry rows back from `dir/flight.mcap` (bit-exact).
pub fn read_rows(dir: &Path) -> anyhow::Result<Vec<TelemetryRow>> {
    let path = dir.join(FILE);
    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    rows_from_bytes(&bytes, &path)
}

/// [`read_rows`] on the bytes of a recording (`path` names it in errors). Any bytes give
/// rows or an error, never a panic.
fn rows_from_bytes(bytes: &[u8], path: &Path) -> anyhow::Result<Vec<TelemetryRow>> {
    ensure!(
        bytes.len() >= 16 && bytes.starts_with(MAGIC),
        "{}: not an MCAP file",
        path.display()
    );
    let mut rd = Reader::default();
    for r in records(&bytes[8..]) {
        let (opcode, body) = r.with_context(|| format!("reading {}", path.display()))?;
        if opcode == op::DATA_END || opcode == op::FOOTER {
            break;
        }
        rd.record(opcode, body)
            .with_context(|| format!("reading {}", path.display()))?;
    }
    let Reader {
        mut rows,
        ctrl,
        motor,
        refs,
        period_s,
        ..
    } = rd;
    let h =
        period_s.with_context(|| format!("{}: no `quadrig` metadata record", path.display()))?;
    if ctrl.len() != rows.len() || motor.len() != rows.len() || refs.len() != rows.len() {
        bail!(
            "{}: {} states but {} control, {} motor and {} reference messages",
            path.display(),
            rows.len(),
            ctrl.len(),
            motor.len(),
            refs.len()
        );
    }
    for (((r, c), m), x) in rows.iter_mut().zip(ctrl).zip(motor).zip(refs) {
        if c.tick != r.tick || m.tick != r.tick || x.tick != r.tick {
            bail!(
                "{}: messages of tick {} out of step",
                path.display(),
                r.tick
            );
        }
        r.t = r.tick as f64 * h;
        r.wrench = c.wrench;
        r.omega_cmd = m.omega;
        r.wrench_applied = m.wrench_applied;
        r.clamp_depth = m.clamp_depth;
        r.pos_ref = x.pos;
        r.euler_ref = x.euler;
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unlz4(b: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        lz4_flex::frame::FrameDecoder::new(b)
            .read_to_end(&mut out)
            .unwrap();
        out
    }

    #[test]
    fn lz4_frames_decode_with_the_frame_decoder() {
        // Empty, short, incompressible, and several blocks (one of them stored).
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let mut noise = |n: usize| -> Vec<u8> {
            (0..n)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    x as u8
                })
                .collect()
        };
        let mut big: Vec<u8> = (0..LZ4_BLOCK + 12345).map(|i| (i % 251) as u8).collect();
        big.extend(noise(LZ4_BLOCK));
        for data in [Vec::new(), b"abcabcabcabcabcabc".to_vec(), noise(1000), big] {
            let c = lz4(&data).unwrap();
            assert_eq!(&c[..lz4_header().len()], lz4_header());
            assert_eq!(unlz4(&c), data);
        }
    }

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

    /// The live view's JSON form of each message has exactly the fields of its JSON Schema,
    /// which are the ros2msg schema's, arrays of its sizes.
    #[test]
    fn json_forms_match_the_json_schemas_made_from_the_ros2msg_ones() {
        let keys = |v: &serde_json::Value| -> Vec<String> {
            v.as_object().unwrap().keys().cloned().collect()
        };
        let s = StateMsg::of(&quadrig_msg::PlantState::default());
        let t = TimingMsg {
            tick: 0,
            present: true,
            published: true,
            flags: 0,
            overrun: false,
            deadline_ns: 0,
            wake_ns: 0,
            end_ns: 0,
            wake_latency_ns: 0,
            publish_t_ns: 0,
            input_t_ns: 0,
            input_seq: 0,
            publish_cost_ns: 0,
            receive_cost_ns: 0,
        };
        let forms = [
            ("quadrig/msg/PlantState", serde_json::to_value(s).unwrap()),
            (
                "quadrig/msg/ControlCmd",
                serde_json::to_value(ControlMsg {
                    tick: 0,
                    wrench: [0.0; 4],
                })
                .unwrap(),
            ),
            ("quadrig/msg/CycleTiming", serde_json::to_value(t).unwrap()),
        ];
        for (name, msg) in forms {
            let schema: serde_json::Value =
                serde_json::from_str(&json_schema_of(name).unwrap()).unwrap();
            let props = &schema["properties"];
            let mut a = keys(&msg);
            let mut b = keys(props);
            a.sort();
            b.sort();
            assert_eq!(a, b, "{name}");
            for k in a {
                if let Some(arr) = msg[&k].as_array() {
                    assert_eq!(props[&k]["maxItems"], arr.len(), "{name}.{k}");
                }
            }
        }
        assert_eq!(json_schema_of("quadrig/msg/Nothing"), None);
    }

    #[test]
    fn every_channel_has_a_schema_of_its_encoding() {
        let s = schemas();
        let c = channels(true);
        for ch in &c {
            let x = s.iter().find(|x| x.id == ch.schema_id).expect(ch.topic);
            assert_eq!(
                x.encoding == "ros2msg",
                ch.encoding == "cdr",
                "{}",
                ch.topic
            );
        }
        assert_eq!(c.len(), id::COUNT);
    }

    #[test]
    fn streamed_and_whole_writes_give_the_same_file_and_read_back_bit_exact() {
        use quadrig::config::Overrides;
        // Two full blocks and a tail; exactly two blocks (the last row's pose in the last
        // chunk).
        let codecs = [
            Compression::Lz4,
            Compression::Zstd(Compression::ZSTD_DEFAULT_LEVEL),
        ];
        for (duration, codec) in [9.0, 8.192]
            .into_iter()
            .flat_map(|d| codecs.map(|c| (d, c)))
        {
            let ov = Overrides {
                duration_s: Some(duration),
                ..Overrides::default()
            };
            let cfg = RunConfig::resolve(None, &ov).unwrap();
            let base = std::env::temp_dir().join(format!(
                "quadrig-recording-test-{}-{duration}-{codec}",
                std::process::id()
            ));
            let (a, b) = (base.join("a"), base.join("b"));
            std::fs::create_dir_all(&a).unwrap();
            std::fs::create_dir_all(&b).unwrap();
            let mut rec = Streamer::start(&a, &cfg, codec).unwrap();
            let flight =
                quadrig::sim::simulate_blocks(&cfg, CYCLES_PER_CHUNK, &mut |b| rec.push(b));
            assert!(rec.rows >= 2 * CYCLES_PER_CHUNK);
            write_with(&a, &cfg, &flight.rows, None, Ok(rec)).unwrap();
            write(&b, &cfg, &flight.rows, None, codec).unwrap();
            let fa = std::fs::read(a.join(FILE)).unwrap();
            assert!(
                fa == std::fs::read(b.join(FILE)).unwrap(),
                "{duration} s, {codec}"
            );
            let back = read_rows(&a).unwrap();
            assert_eq!(format!("{back:?}"), format!("{:?}", flight.rows));
            check_layout(&fa, flight.rows.len(), codec);
            std::fs::remove_dir_all(&base).unwrap();
        }
    }

    /// The top-level records: no message or chunk index; the statistics count the messages
    /// in the chunks (four per cycle, a pose pair every 20 cycles and the last, the path).
    fn check_layout(file: &[u8], cycles: usize, codec: Compression) {
        use mcap::records::Record;
        let mut ops = Vec::new();
        let (mut in_chunks, mut chunks, mut stats) = (0u64, 0u32, None);
        for r in records(&file[8..file.len() - 8]) {
            let (o, body) = r.unwrap();
            ops.push(o);
            match mcap::parse_record(o, body).unwrap() {
                Record::Chunk { header, data } => {
                    chunks += 1;
                    assert_eq!(header.compression, codec.mcap_name());
                    let raw = match codec {
                        Compression::Lz4 => unlz4(&data),
                        Compression::Zstd(_) => {
                            let mut out = Vec::new();
                            structured_zstd::decoding::StreamingDecoder::new(&data[..])
                                .read_to_end(&mut out)
                                .unwrap();
                            out
                        }
                    };
                    assert_eq!(raw.len() as u64, header.uncompressed_size);
                    for m in records(&raw) {
                        assert_eq!(m.unwrap().0, op::MESSAGE);
                        in_chunks += 1;
                    }
                }
                Record::Statistics(s) => stats = Some(s),
                _ => {}
            }
        }
        assert!(!ops.contains(&0x07) && !ops.contains(&0x08), "{ops:?}");
        // The footer's summary CRC, computed here from the spec: the bytes from the start
        // of the summary through the footer's summary offset field (Foxglove's indexed
        // reader refused the files when it covered a zero footer length instead).
        let end = file.len() - 8;
        let footer = &file[end - 29..end];
        assert_eq!(footer[0], op::FOOTER);
        assert_eq!(u64::from_le_bytes(footer[1..9].try_into().unwrap()), 20);
        let summary_start = u64::from_le_bytes(footer[9..17].try_into().unwrap()) as usize;
        let crc = u32::from_le_bytes(footer[25..29].try_into().unwrap());
        assert_eq!(
            crc,
            crc32fast::hash(&file[summary_start..end - 4]),
            "summary CRC"
        );
        let s = stats.expect("statistics");
        let poses = cycles.div_ceil(20) + usize::from(!(cycles - 1).is_multiple_of(20));
        assert_eq!(in_chunks, (4 * cycles + 2 * poses + 1) as u64);
        assert_eq!(s.message_count, in_chunks);
        assert_eq!(s.chunk_count, chunks);
        assert_eq!(s.message_end_time, (cycles as u64 - 1) * 1_000_000);
        let summary: Vec<u8> = ops
            .iter()
            .copied()
            .skip_while(|&o| o != op::DATA_END)
            .collect();
        let mut want = vec![op::DATA_END];
        want.extend([op::SCHEMA; 9]);
        want.extend([op::CHANNEL; 8]);
        want.extend([op::STATISTICS, op::METADATA_INDEX]);
        want.extend([op::SUMMARY_OFFSET; 4]);
        want.push(op::FOOTER);
        assert_eq!(summary, want);
    }

    #[test]
    fn poses_come_at_50_hz() {
        assert_eq!(pose_every(1_000_000), 20);
        assert_eq!(pose_every(250_000), 80);
        assert_eq!(pose_every(4_000_000), 5);
        assert_eq!(pose_every(100_000_000), 1);
    }

    /// A small recording's bytes in each codec, written once.
    fn small_recordings() -> &'static [Vec<u8>; 2] {
        static BYTES: std::sync::OnceLock<[Vec<u8>; 2]> = std::sync::OnceLock::new();
        BYTES.get_or_init(|| [Compression::Lz4, Compression::Zstd(3)].map(small_recording))
    }

    fn small_recording(codec: Compression) -> Vec<u8> {
        let ov = quadrig::config::Overrides {
            duration_s: Some(0.5),
            ..Default::default()
        };
        let cfg = RunConfig::resolve(None, &ov).unwrap();
        let dir =
            std::env::temp_dir().join(format!("quadrig-rec-prop-{}-{codec}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let flight = quadrig::sim::simulate(&cfg);
        write(&dir, &cfg, &flight.rows, None, codec).unwrap();
        let b = std::fs::read(dir.join(FILE)).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(rows_from_bytes(&b, Path::new("ok")).unwrap().len(), 500);
        b
    }

    /// Found by the property test below: a chunk header claiming a huge uncompressed size
    /// made the reader preallocate it (capacity overflow).
    #[test]
    fn a_chunk_header_lying_about_its_size_is_an_error_not_an_abort() {
        let mut chunk = Vec::new();
        let empty_zstd = structured_zstd::encoding::compress_to_vec(
            &[][..],
            structured_zstd::encoding::CompressionLevel::Level(3),
        );
        let frames: [(&[u8], &[u8]); 2] = [(b"lz4", lz4_header()), (b"zstd", &empty_zstd)];
        for (v, (name, frame)) in [0u64, u64::MAX / 2, u64::MAX, 1 << 40]
            .into_iter()
            .flat_map(|v| frames.map(|f| (v, f)))
        {
            chunk.clear();
            chunk.extend(0u64.to_le_bytes()); // message_start_time
            chunk.extend(0u64.to_le_bytes()); // message_end_time
            chunk.extend(v.to_le_bytes()); // uncompressed_size
            chunk.extend(0u32.to_le_bytes()); // uncompressed_crc
            chunk.extend((name.len() as u32).to_le_bytes());
            chunk.extend(name);
            chunk.extend((frame.len() as u64).to_le_bytes());
            chunk.extend(frame);
            let mut file = MAGIC.to_vec();
            file.push(op::CHUNK);
            file.extend((chunk.len() as u64).to_le_bytes());
            file.extend(&chunk);
            file.extend([0u8; 16]);
            assert!(rows_from_bytes(&file, Path::new("lie")).is_err(), "{v}");
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]

        /// Any bytes after the magic, and any damage to a real recording, give rows or an
        /// error, never a panic.
        #[test]
        fn recordings_from_any_bytes_never_panic(
            tail in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..600),
            at in proptest::prelude::any::<usize>(),
            byte in proptest::prelude::any::<u8>(),
            cut in proptest::prelude::any::<usize>(),
        ) {
            let mut junk = MAGIC.to_vec();
            junk.extend(&tail);
            let _ = rows_from_bytes(&junk, Path::new("junk"));
            for good in small_recordings() {
                let mut bad = good.to_vec();
                let i = at % bad.len();
                bad[i] ^= byte | 1;
                let _ = rows_from_bytes(&bad, Path::new("flipped"));
                let _ = rows_from_bytes(&good[..cut % good.len()], Path::new("cut"));
            }
            for decode in [
                |d: &[u8]| StateMsg::decode(d).is_ok(),
                |d: &[u8]| ControlMsg::decode(d).is_ok(),
                |d: &[u8]| MotorMsg::decode(d).is_ok(),
                |d: &[u8]| ReferenceMsg::decode(d).is_ok(),
                |d: &[u8]| TimingMsg::decode(d).is_ok(),
            ] {
                let _ = decode(&tail);
            }
        }
    }
}
