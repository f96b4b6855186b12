//! `flight.mcap`: every flight as an MCAP recording (JSON messages, JSON Schema schemas
//! embedded), written by the launcher after the flight from the merged telemetry and, for
//! `rig run`, the three processes' own cycle logs. Nothing here runs in a cycle.
//!
//! Log time of every message is the rig's clock: tick x period, in ns. Publish time is the
//! same in the simulator; in `rig run` it is the sending process's own CLOCK_MONOTONIC
//! publish stamp. Chunks are uncompressed (the `mcap` crate is built without zstd and lz4,
//! which bring C libraries). The writer takes no wall-clock time, so two identical flights
//! give byte-identical files.

use anyhow::{bail, Context};
use quadrig::config::RunConfig;
use quadrig::msg::{flags, Header};
use quadrig::telemetry::TelemetryRow;
use quadrig_runtime::log::CycleRecord;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::Path;

/// The recording's file name inside a run directory.
pub const FILE: &str = "flight.mcap";

/// Topics.
pub mod topic {
    /// `quadrig.PlantState`.
    pub const STATE: &str = "/plant/state";
    /// `quadrig.ControlCmd`.
    pub const CONTROL: &str = "/control/command";
    /// `quadrig.MotorCmd`.
    pub const MOTOR: &str = "/motor/command";
    /// `quadrig.Reference`.
    pub const REFERENCE: &str = "/reference";
    /// `quadrig.Event`.
    pub const EVENTS: &str = "/events";
    /// `foxglove.FrameTransform`, world to body.
    pub const TF: &str = "/tf";
    /// `foxglove.PoseInFrame` of the body in the world frame.
    pub const POSE: &str = "/pose";
    /// `foxglove.SceneUpdate`: the reference path as a line strip.
    pub const PATH: &str = "/reference/path";
}

/// Every `POSE_EVERY`-th cycle carries a `/tf` and a `/pose` message (the 3D view needs no
/// more; the full-rate state is on `/plant/state`).
pub const POSE_EVERY: u64 = 10;

/// `quadrig.PlantState`: the state x_k of cycle k.
#[derive(Debug, Serialize, Deserialize)]
pub struct StateMsg {
    /// Cycle index k.
    pub tick: u64,
    /// Simulated time k T, s.
    pub t: f64,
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

/// `quadrig.ControlCmd`: the wrench u_k.
#[derive(Debug, Serialize, Deserialize)]
pub struct ControlMsg {
    /// Cycle index k.
    pub tick: u64,
    /// U1 (N), U2..U4 (N m).
    pub wrench: [f64; 4],
}

/// `quadrig.MotorCmd`: the motor command m_k.
#[derive(Debug, Serialize, Deserialize)]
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

/// `quadrig.Reference`: r(kT) and the filtered attitude reference.
#[derive(Debug, Serialize, Deserialize)]
pub struct ReferenceMsg {
    /// Cycle index k.
    pub tick: u64,
    /// Position reference, m.
    pub pos: [f64; 3],
    /// Attitude reference phi_d, theta_d (filtered), psi_d, rad.
    pub euler: [f64; 3],
}

/// `quadrig.CycleTiming`: what one process did in one cycle (`rig run` only).
#[derive(Debug, Serialize, Deserialize)]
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

/// `quadrig.Event`.
#[derive(Debug, Serialize, Deserialize)]
pub struct EventMsg {
    /// Cycle index k.
    pub tick: u64,
    /// stale, lost, missed, saturated, on_ground, crashed, not_run, host_verdict.
    pub kind: String,
    /// plant, ctrl, mixer, or rig (the merged telemetry).
    pub process: String,
    /// Entering (true) or leaving (false) the condition.
    pub active: bool,
    /// Free text (the host verdict).
    pub detail: String,
}

const NUM: &str = r#"{"type":"number"}"#;
const TICK: &str = r#"{"type":"integer","minimum":0}"#;

fn vec_schema(n: usize) -> String {
    format!(r#"{{"type":"array","items":{NUM},"minItems":{n},"maxItems":{n}}}"#)
}

fn object_schema(title: &str, fields: &[(&str, String)]) -> String {
    let props: Vec<String> = fields
        .iter()
        .map(|(k, v)| format!(r#""{k}":{v}"#))
        .collect();
    let req: Vec<String> = fields.iter().map(|(k, _)| format!(r#""{k}""#)).collect();
    format!(
        r#"{{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"{title}","type":"object","properties":{{{}}},"required":[{}],"additionalProperties":false}}"#,
        props.join(","),
        req.join(",")
    )
}

fn s(x: &str) -> String {
    x.to_string()
}

fn quadrig_schemas() -> [(&'static str, String); 6] {
    let u32s = s(r#"{"type":"integer","minimum":0,"maximum":4294967295}"#);
    let int = s(r#"{"type":"integer"}"#);
    let boolean = s(r#"{"type":"boolean"}"#);
    let string = s(r#"{"type":"string"}"#);
    [
        (
            "quadrig.PlantState",
            object_schema(
                "quadrig.PlantState",
                &[
                    ("tick", s(TICK)),
                    ("t", s(NUM)),
                    ("pos", vec_schema(3)),
                    ("vel", vec_schema(3)),
                    ("euler", vec_schema(3)),
                    ("rates", vec_schema(3)),
                    ("motor_speeds", vec_schema(4)),
                    ("flags", u32s.clone()),
                ],
            ),
        ),
        (
            "quadrig.ControlCmd",
            object_schema(
                "quadrig.ControlCmd",
                &[("tick", s(TICK)), ("wrench", vec_schema(4))],
            ),
        ),
        (
            "quadrig.MotorCmd",
            object_schema(
                "quadrig.MotorCmd",
                &[
                    ("tick", s(TICK)),
                    ("omega", vec_schema(4)),
                    ("wrench_applied", vec_schema(4)),
                    ("clamp_depth", s(NUM)),
                ],
            ),
        ),
        (
            "quadrig.Reference",
            object_schema(
                "quadrig.Reference",
                &[
                    ("tick", s(TICK)),
                    ("pos", vec_schema(3)),
                    ("euler", vec_schema(3)),
                ],
            ),
        ),
        (
            "quadrig.CycleTiming",
            object_schema(
                "quadrig.CycleTiming",
                &[
                    ("tick", s(TICK)),
                    ("present", boolean.clone()),
                    ("published", boolean.clone()),
                    ("flags", u32s.clone()),
                    ("overrun", boolean.clone()),
                    ("deadline_ns", s(TICK)),
                    ("wake_ns", s(TICK)),
                    ("end_ns", s(TICK)),
                    ("wake_latency_ns", int),
                    ("publish_t_ns", s(TICK)),
                    ("input_t_ns", s(TICK)),
                    ("input_seq", s(TICK)),
                    ("publish_cost_ns", u32s.clone()),
                    ("receive_cost_ns", u32s),
                ],
            ),
        ),
        (
            "quadrig.Event",
            object_schema(
                "quadrig.Event",
                &[
                    ("tick", s(TICK)),
                    ("kind", string.clone()),
                    ("process", string.clone()),
                    ("active", boolean),
                    ("detail", string),
                ],
            ),
        ),
    ]
}

/// The JSON Schema forms of the Foxglove schemas used here (their field names and types).
fn foxglove_schemas() -> [(&'static str, String); 3] {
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
    pub plant: &'a [CycleRecord<quadrig::msg::PlantState>],
    /// ctrl-proc.
    pub ctrl: &'a [CycleRecord<quadrig::msg::ControlCmd>],
    /// mixer-proc.
    pub mixer: &'a [CycleRecord<quadrig::msg::MotorCmd>],
    /// The host verdict, when the host was probed.
    pub verdict: Option<String>,
}

struct Out<W: Write + std::io::Seek> {
    w: mcap::Writer<W>,
    seq: BTreeMap<u16, u32>,
    buf: Vec<u8>,
}

impl<W: Write + std::io::Seek> Out<W> {
    fn put<T: Serialize>(&mut self, ch: u16, log: u64, publ: u64, msg: &T) -> anyhow::Result<()> {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg)?;
        let seq = self.seq.entry(ch).or_insert(0);
        self.w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: *seq,
                log_time: log,
                publish_time: publ,
            },
            &self.buf,
        )?;
        *seq += 1;
        Ok(())
    }
}

fn period_ns(cfg: &RunConfig) -> u64 {
    (1e9 / cfg.sim.rate_hz).round() as u64
}

fn stamp(ns: u64) -> serde_json::Value {
    serde_json::json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

const FLAG_NAMES: [(u32, &str); 6] = [
    (flags::STALE, "stale"),
    (flags::LOST, "lost"),
    (flags::MISSED, "missed"),
    (flags::SATURATED, "saturated"),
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

fn timing_msg<M>(k: u64, r: &CycleRecord<M>, header: &Header) -> TimingMsg {
    TimingMsg {
        tick: k,
        present: r.present,
        published: r.published,
        flags: r.flags,
        overrun: r.overrun,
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

/// Writes `dir/flight.mcap` for one flight.
pub fn write(
    dir: &Path,
    cfg: &RunConfig,
    rows: &[TelemetryRow],
    procs: Option<&ProcLogs>,
) -> anyhow::Result<()> {
    let path = dir.join(FILE);
    let tmp = path.with_extension("mcap.tmp");
    let f = std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let opts = mcap::WriteOptions::new()
        .compression(None)
        .profile("")
        .library(concat!("quadrig-rig ", env!("CARGO_PKG_VERSION")))
        .chunk_size(Some(4 << 20));
    let mut w = opts.create(BufWriter::with_capacity(1 << 20, f))?;
    let mut ids = BTreeMap::new();
    for (name, schema) in quadrig_schemas().into_iter().chain(foxglove_schemas()) {
        ids.insert(name, w.add_schema(name, "jsonschema", schema.as_bytes())?);
    }
    let none = BTreeMap::new();
    let mut chan = |topic: &str, schema: &str| -> anyhow::Result<u16> {
        Ok(w.add_channel(ids[schema], topic, "json", &none)?)
    };
    let c_state = chan(topic::STATE, "quadrig.PlantState")?;
    let c_ctrl = chan(topic::CONTROL, "quadrig.ControlCmd")?;
    let c_motor = chan(topic::MOTOR, "quadrig.MotorCmd")?;
    let c_ref = chan(topic::REFERENCE, "quadrig.Reference")?;
    let c_ev = chan(topic::EVENTS, "quadrig.Event")?;
    let c_tf = chan(topic::TF, "foxglove.FrameTransform")?;
    let c_pose = chan(topic::POSE, "foxglove.PoseInFrame")?;
    let c_path = chan(topic::PATH, "foxglove.SceneUpdate")?;
    let c_timing = if procs.is_some() {
        Some([
            chan("/timing/plant", "quadrig.CycleTiming")?,
            chan("/timing/ctrl", "quadrig.CycleTiming")?,
            chan("/timing/mixer", "quadrig.CycleTiming")?,
        ])
    } else {
        None
    };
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
    w.write_metadata(&mcap::records::Metadata {
        name: "quadrig".into(),
        metadata: meta,
    })?;
    let mut o = Out {
        w,
        seq: BTreeMap::new(),
        buf: Vec::with_capacity(1024),
    };
    let pn = period_ns(cfg);

    // Events, by tick: edges of the merged flags, and of each process's own.
    let mut events = Vec::new();
    edges("rig", rows.iter().map(|r| (r.tick, r.flags)), &mut events);
    if let Some(p) = procs {
        let n = rows.len();
        let own = |log: &[(bool, u32)]| -> Vec<(u64, u32)> {
            log.iter()
                .take(n)
                .enumerate()
                .map(|(k, &(present, f))| (k as u64, if present { f } else { flags::MISSED }))
                .collect()
        };
        let pf: Vec<(bool, u32)> = p.plant.iter().map(|r| (r.present, r.flags)).collect();
        let cf: Vec<(bool, u32)> = p.ctrl.iter().map(|r| (r.present, r.flags)).collect();
        let mf: Vec<(bool, u32)> = p.mixer.iter().map(|r| (r.present, r.flags)).collect();
        edges("plant", own(&pf).into_iter(), &mut events);
        edges("ctrl", own(&cf).into_iter(), &mut events);
        edges("mixer", own(&mf).into_iter(), &mut events);
        if let Some(v) = &p.verdict {
            events.push((
                rows.last().map_or(0, |r| r.tick),
                EventMsg {
                    tick: rows.last().map_or(0, |r| r.tick),
                    kind: "host_verdict".into(),
                    process: "rig".into(),
                    active: true,
                    detail: v.clone(),
                },
            ));
        }
    }
    events.sort_by_key(|e| e.0);
    let mut ev = events.into_iter().peekable();

    // The reference path, once, at the first tick.
    let t0 = rows.first().map_or(0, |r| r.tick) * pn;
    let step = (rows.len() / 2000).max(1);
    let points: Vec<serde_json::Value> = rows
        .iter()
        .step_by(step)
        .chain(rows.last())
        .map(|r| serde_json::json!({"x": r.pos_ref[0], "y": r.pos_ref[1], "z": r.pos_ref[2]}))
        .collect();
    let scene = serde_json::json!({
        "deletions": [],
        "entities": [{
            "timestamp": stamp(t0), "frame_id": "world", "id": "reference",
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
    });
    o.put(c_path, t0, t0, &scene)?;

    for (i, r) in rows.iter().enumerate() {
        let k = r.tick;
        let log = k * pn;
        let (pp, cp, mp) = match procs {
            Some(p) => {
                let t = |h: Option<&Header>| h.map_or(log, |h| h.t_ns);
                (
                    t(p.plant.get(i).map(|x| &x.msg.header)),
                    t(p.ctrl.get(i).map(|x| &x.msg.header)),
                    t(p.mixer.get(i).map(|x| &x.msg.header)),
                )
            }
            None => (log, log, log),
        };
        o.put(
            c_state,
            log,
            pp,
            &StateMsg {
                tick: k,
                t: r.t,
                pos: r.pos,
                vel: r.vel,
                euler: r.euler,
                rates: r.rates,
                motor_speeds: r.motor_speeds,
                flags: r.flags,
            },
        )?;
        o.put(
            c_ref,
            log,
            cp,
            &ReferenceMsg {
                tick: k,
                pos: r.pos_ref,
                euler: r.euler_ref,
            },
        )?;
        o.put(
            c_ctrl,
            log,
            cp,
            &ControlMsg {
                tick: k,
                wrench: r.wrench,
            },
        )?;
        o.put(
            c_motor,
            log,
            mp,
            &MotorMsg {
                tick: k,
                omega: r.omega_cmd,
                wrench_applied: r.wrench_applied,
                clamp_depth: r.clamp_depth,
            },
        )?;
        if let (Some(p), Some(ch)) = (procs, c_timing) {
            if let Some(x) = p.plant.get(i) {
                o.put(ch[0], log, pp, &timing_msg(k, x, &x.msg.header))?;
            }
            if let Some(x) = p.ctrl.get(i) {
                o.put(ch[1], log, cp, &timing_msg(k, x, &x.msg.header))?;
            }
            if let Some(x) = p.mixer.get(i) {
                o.put(ch[2], log, mp, &timing_msg(k, x, &x.msg.header))?;
            }
        }
        if k % POSE_EVERY == 0 || i + 1 == rows.len() {
            let q = quaternion(&r.euler);
            let ts = stamp(log);
            let p = serde_json::json!({"x": r.pos[0], "y": r.pos[1], "z": r.pos[2]});
            let q = serde_json::json!({"x": q[0], "y": q[1], "z": q[2], "w": q[3]});
            let tf = serde_json::json!({
                "timestamp": ts, "parent_frame_id": "world", "child_frame_id": "body",
                "translation": p, "rotation": q,
            });
            o.put(c_tf, log, pp, &tf)?;
            let pose = serde_json::json!({
                "timestamp": ts, "frame_id": "world",
                "pose": {"position": p, "orientation": q},
            });
            o.put(c_pose, log, pp, &pose)?;
        }
        while ev.peek().is_some_and(|e| e.0 <= k) {
            let (_, e) = ev.next().expect("peeked");
            o.put(c_ev, log, log, &e)?;
        }
    }
    for (k, e) in ev {
        o.put(c_ev, k * pn, k * pn, &e)?;
    }
    o.w.finish()?;
    let mut bw = o.w.into_inner();
    bw.flush()?;
    drop(bw);
    std::fs::rename(&tmp, &path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

/// Reads the telemetry rows back from `dir/flight.mcap` (bit-exact).
pub fn read_rows(dir: &Path) -> anyhow::Result<Vec<TelemetryRow>> {
    let path = dir.join(FILE);
    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut rows: Vec<TelemetryRow> = Vec::new();
    let mut ctrl = Vec::new();
    let mut motor = Vec::new();
    let mut refs = Vec::new();
    for m in mcap::MessageStream::new(&bytes)? {
        let m = m.with_context(|| format!("reading {}", path.display()))?;
        let bad = || format!("{}: bad message on {}", path.display(), m.channel.topic);
        match m.channel.topic.as_str() {
            topic::STATE => {
                let s: StateMsg = serde_json::from_slice(&m.data).with_context(bad)?;
                rows.push(TelemetryRow {
                    tick: s.tick,
                    t: s.t,
                    pos: s.pos,
                    vel: s.vel,
                    euler: s.euler,
                    rates: s.rates,
                    motor_speeds: s.motor_speeds,
                    flags: s.flags,
                    ..TelemetryRow::default()
                });
            }
            topic::CONTROL => {
                ctrl.push(serde_json::from_slice::<ControlMsg>(&m.data).with_context(bad)?)
            }
            topic::MOTOR => {
                motor.push(serde_json::from_slice::<MotorMsg>(&m.data).with_context(bad)?)
            }
            topic::REFERENCE => {
                refs.push(serde_json::from_slice::<ReferenceMsg>(&m.data).with_context(bad)?)
            }
            _ => {}
        }
    }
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
        r.wrench = c.wrench;
        r.omega_cmd = m.omega;
        r.wrench_applied = m.wrench_applied;
        r.clamp_depth = m.clamp_depth;
        r.pos_ref = x.pos;
        r.euler_ref = x.euler;
    }
    Ok(rows)
}
