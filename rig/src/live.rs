//! `rig run --live [ADDR]`: the flight as it happens, over the Foxglove WebSocket protocol
//! (subprotocol `foxglove.websocket.v1`), so Foxglove's "Open connection" shows it live.
//!
//! One launcher thread, at SCHED_OTHER and kept off the rig's CPUs when another CPU is
//! allowed, reads the running processes' topics through its own iceoryx2 subscribers
//! (one more reader per topic; the processes do not know it is there) every 20 ms, and
//! sends the newest sample of each topic to the subscribed clients: 50 messages per second
//! per channel whatever the rig's rate, with the rig's clock (cycle x period) as the
//! timestamp. The recording, not the live view, keeps every cycle.
//!
//! The channels carry the recording's topics with the same fields (JSON here, CDR in
//! `flight.mcap`), so one layout plots both:
//!
//! | channel            | schema (JSON)                            | from            |
//! |--------------------|------------------------------------------|-----------------|
//! | `/tf`              | `foxglove.FrameTransform`, world to body | plant state     |
//! | `/pose`            | `foxglove.PoseInFrame`                   | plant state     |
//! | `/plant/state`     | `quadrig/msg/PlantState` (its own flags) | plant state     |
//! | `/reference`       | `quadrig/msg/Reference`                  | control command |
//! | `/control/command` | `quadrig/msg/ControlCmd`                 | control command |
//! | `/motor/command`   | `quadrig/msg/MotorCmd`                   | motor command   |
//! | `/timing/plant`, `/timing/ctrl`, `/timing/mixer` | `quadrig/msg/CycleTiming` | each process's cycle file |
//!
//! The timing comes from the processes' memory-mapped cycle files (`<role>.cycles` in
//! the run directory), read one complete slot at a time: the cycle of the newest state.

use anyhow::Context;
use quadrig_mcap::cdr::{ControlMsg, MotorMsg, ReferenceMsg, StateMsg};
use quadrig_mcap::foxglove::{body_pose, foxglove_schemas};
use quadrig_mcap::logs::timing_msg;
use quadrig_mcap::schema::{json_schema_of, topic};
use quadrig_msg::Topic;
use quadrig_msg::{ControlCmd, MotorCmd, PlantState};
use quadrig_runtime::cycle_file::CycleFileView;
use quadrig_runtime::ipc::{self as svc, Qos};
use quadrig_runtime::Role;
use serde_json::{json, Value};
use std::collections::HashMap;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;
use tungstenite::handshake::server::{Request, Response};
use tungstenite::{Message, WebSocket};

/// The WebSocket subprotocol of the Foxglove WebSocket protocol, version 1.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// The default address of `--live`.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";
/// How often the live thread reads the topics and sends.
const TICK: Duration = Duration::from_millis(20);
/// Per-client write buffer: a client that falls this far behind loses messages.
const MAX_BUFFER: usize = 4 << 20;

/// What the live view did, for the report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LiveStats {
    /// Clients that connected.
    pub clients: u64,
    /// Message Data frames sent, all clients together.
    pub messages: u64,
    /// Samples read from the topics.
    pub samples: u64,
}

/// The running live view; [`Live::stop`] ends it.
pub struct Live {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<LiveStats>>,
}

impl Live {
    /// Binds `addr` and starts the live thread on run `prefix` (cycle period `period_ns`),
    /// off the CPUs in `avoid` when another one is allowed.
    pub fn start(
        addr: &str,
        prefix: &str,
        dir: &Path,
        period_ns: u64,
        avoid: &[usize],
    ) -> anyhow::Result<Self> {
        let listener =
            TcpListener::bind(addr).with_context(|| format!("--live: cannot listen on {addr}"))?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let prefix = prefix.to_string();
        let dir = dir.to_path_buf();
        let avoid = avoid.to_vec();
        let thread = std::thread::Builder::new()
            .name("live".into())
            .spawn(move || {
                keep_off(&avoid);
                serve(&listener, &prefix, &dir, period_ns, &flag)
            })?;
        Ok(Live {
            addr,
            stop,
            thread: Some(thread),
        })
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Stops the thread (it closes every connection) and returns what it did.
    pub fn stop(mut self) -> LiveStats {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default()
    }
}

/// Moves the calling thread off `avoid` if any other allowed CPU remains.
pub(crate) fn keep_off(avoid: &[usize]) {
    if avoid.is_empty() {
        return;
    }
    // SAFETY: cpu_set_t is plain data; the calls only read and write it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return;
        }
        for &c in avoid {
            libc::CPU_CLR(c, &mut set);
        }
        if libc::CPU_COUNT(&set) > 0 {
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
        }
    }
}

/// The channels: (id, topic, schema name, schema).
fn channels() -> Vec<(u32, &'static str, &'static str, String)> {
    let fox: HashMap<&str, String> = foxglove_schemas().into_iter().collect();
    let quadrig = |name| json_schema_of(name).expect("a schema of the recording");
    let (tf, pose) = ("foxglove.FrameTransform", "foxglove.PoseInFrame");
    let (state, reference) = ("quadrig/msg/PlantState", "quadrig/msg/Reference");
    let (control, motor) = ("quadrig/msg/ControlCmd", "quadrig/msg/MotorCmd");
    let timing = "quadrig/msg/CycleTiming";
    vec![
        (1, topic::TF, tf, fox[tf].clone()),
        (2, topic::POSE, pose, fox[pose].clone()),
        (3, topic::STATE, state, quadrig(state)),
        (4, topic::REFERENCE, reference, quadrig(reference)),
        (5, topic::CONTROL, control, quadrig(control)),
        (6, topic::MOTOR, motor, quadrig(motor)),
        (7, topic::TIMING[0], timing, quadrig(timing)),
        (8, topic::TIMING[1], timing, quadrig(timing)),
        (9, topic::TIMING[2], timing, quadrig(timing)),
    ]
}

/// The three processes' cycle files in the run directory, each mapped once it is there.
struct CycleViews {
    dir: PathBuf,
    plant: Option<CycleFileView<PlantState>>,
    ctrl: Option<CycleFileView<ControlCmd>>,
    mixer: Option<CycleFileView<MotorCmd>>,
}

impl CycleViews {
    fn new(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
            plant: None,
            ctrl: None,
            mixer: None,
        }
    }

    /// The timing of cycle `k` (or, not complete yet, of `k - 1`) of each process: its
    /// channel id, its time (the cycle x `period_ns`) and its JSON.
    fn timing(&mut self, k: u64, period_ns: u64) -> Vec<(u32, u64, Vec<u8>)> {
        fn one<M: Topic>(
            view: &mut Option<CycleFileView<M>>,
            dir: &Path,
            role: Role,
            k: u64,
        ) -> Option<(u64, Vec<u8>)> {
            if view.is_none() {
                *view = CycleFileView::open(&dir.join(format!("{}.cycles", role.name()))).ok();
            }
            let v = view.as_ref()?;
            let (k, r) = [Some(k), k.checked_sub(1)]
                .into_iter()
                .flatten()
                .find_map(|k| v.get(k).map(|r| (k, r)))?;
            Some((k, json_bytes(&timing_msg(k, &r, r.msg.header()))))
        }
        let d = &self.dir;
        [
            (7, one(&mut self.plant, d, Role::Plant, k)),
            (8, one(&mut self.ctrl, d, Role::Ctrl, k)),
            (9, one(&mut self.mixer, d, Role::Mixer, k)),
        ]
        .into_iter()
        .filter_map(|(id, x)| x.map(|(k, json)| (id, k * period_ns, json)))
        .collect()
    }
}

fn json_bytes<T: serde::Serialize>(m: &T) -> Vec<u8> {
    serde_json::to_vec(m).expect("JSON of plain numbers")
}

struct Client {
    ws: WebSocket<TcpStream>,
    /// channel id -> subscription id.
    subs: HashMap<u32, u32>,
}

fn accept(stream: TcpStream, ch: &[(u32, &'static str, &'static str, String)]) -> Option<Client> {
    stream.set_nonblocking(false).ok()?;
    stream.set_read_timeout(Some(Duration::from_secs(2))).ok()?;
    stream.set_nodelay(true).ok()?;
    let pick = |req: &Request, mut resp: Response| {
        let offered = req
            .headers()
            .get_all("Sec-WebSocket-Protocol")
            .iter()
            .filter_map(|v| v.to_str().ok())
            .any(|v| v.split(',').any(|p| p.trim() == SUBPROTOCOL));
        if offered {
            resp.headers_mut().insert(
                "Sec-WebSocket-Protocol",
                SUBPROTOCOL.parse().expect("header value"),
            );
        }
        Ok(resp)
    };
    let cfg = tungstenite::protocol::WebSocketConfig::default()
        .max_write_buffer_size(MAX_BUFFER)
        .max_message_size(Some(1 << 20));
    let mut ws = tungstenite::accept_hdr_with_config(stream, pick, Some(cfg)).ok()?;
    let info = json!({"op": "serverInfo", "name": "quadrig rig run --live", "capabilities": [],
                      "metadata": {"clock": "rig cycle x period"}});
    let adv: Vec<Value> = ch
        .iter()
        .map(|(id, topic, name, schema)| {
            json!({"id": id, "topic": topic, "encoding": "json", "schemaName": name,
                   "schema": schema, "schemaEncoding": "jsonschema"})
        })
        .collect();
    ws.send(Message::text(info.to_string())).ok()?;
    ws.send(Message::text(
        json!({"op": "advertise", "channels": adv}).to_string(),
    ))
    .ok()?;
    ws.get_ref().set_nonblocking(true).ok()?;
    Some(Client {
        ws,
        subs: HashMap::new(),
    })
}

/// Reads what a client sent (subscribe, unsubscribe); false when it is gone.
fn read_client(c: &mut Client) -> bool {
    loop {
        match c.ws.read() {
            Ok(Message::Text(t)) => {
                let Ok(v) = serde_json::from_str::<Value>(&t) else {
                    continue;
                };
                match v["op"].as_str() {
                    Some("subscribe") => {
                        for s in v["subscriptions"].as_array().into_iter().flatten() {
                            if let (Some(id), Some(ch)) =
                                (s["id"].as_u64(), s["channelId"].as_u64())
                            {
                                c.subs.insert(ch as u32, id as u32);
                            }
                        }
                    }
                    Some("unsubscribe") => {
                        let ids: Vec<u64> = v["subscriptionIds"]
                            .as_array()
                            .into_iter()
                            .flatten()
                            .filter_map(Value::as_u64)
                            .collect();
                        c.subs.retain(|_, s| !ids.contains(&u64::from(*s)));
                    }
                    _ => {}
                }
            }
            Ok(Message::Close(_)) => return false,
            Ok(_) => {}
            Err(tungstenite::Error::Io(e)) if e.kind() == std::io::ErrorKind::WouldBlock => {
                return true
            }
            Err(_) => return false,
        }
    }
}

/// One Message Data frame: opcode 1, subscription id, timestamp, payload.
fn data_frame(sub: u32, t_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut b = Vec::with_capacity(13 + payload.len());
    b.push(0x01);
    b.extend_from_slice(&sub.to_le_bytes());
    b.extend_from_slice(&t_ns.to_le_bytes());
    b.extend_from_slice(payload);
    b
}

fn serve(
    listener: &TcpListener,
    prefix: &str,
    dir: &Path,
    period_ns: u64,
    stop: &AtomicBool,
) -> LiveStats {
    let mut stats = LiveStats::default();
    let Ok(node) = svc::node(&format!("quadrig-live-{}", std::process::id())) else {
        return stats;
    };
    let subs = (
        svc::subscriber::<PlantState>(&node, prefix, PlantState::TOPIC, Qos::Data),
        svc::subscriber::<ControlCmd>(&node, prefix, ControlCmd::TOPIC, Qos::Data),
        svc::subscriber::<MotorCmd>(&node, prefix, MotorCmd::TOPIC, Qos::Data),
    );
    let (Ok(s_state), Ok(s_ctrl), Ok(s_motor)) = subs else {
        eprintln!("rig run: warning: --live could not subscribe to the run's topics");
        return stats;
    };
    let ch = channels();
    let mut views = CycleViews::new(dir);
    let mut clients: Vec<Client> = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        while let Ok((s, _)) = listener.accept() {
            if let Some(c) = accept(s, &ch) {
                stats.clients += 1;
                clients.push(c);
            }
        }
        clients.retain_mut(read_client);
        let mut newest_state = None;
        while let Ok(Some(s)) = s_state.receive() {
            newest_state = Some(*s.payload());
            stats.samples += 1;
        }
        let mut newest_ctrl = None;
        while let Ok(Some(s)) = s_ctrl.receive() {
            newest_ctrl = Some(*s.payload());
            stats.samples += 1;
        }
        let mut newest_motor = None;
        while let Ok(Some(s)) = s_motor.receive() {
            newest_motor = Some(*s.payload());
            stats.samples += 1;
        }
        let mut out: Vec<(u32, u64, Vec<u8>)> = Vec::new();
        if let Some(s) = newest_state {
            let t = s.header.tick * period_ns;
            let (tf, pose) = body_pose(&s.pos, &s.euler, t);
            out.push((1, t, json_bytes(&tf)));
            out.push((2, t, json_bytes(&pose)));
            out.push((3, t, json_bytes(&StateMsg::of(&s))));
            if clients
                .iter()
                .any(|c| (7..=9).any(|id| c.subs.contains_key(&id)))
            {
                out.extend(views.timing(s.header.tick, period_ns));
            }
        }
        if let Some(c) = newest_ctrl {
            let (tick, t) = (c.header.tick, c.header.tick * period_ns);
            let reference = ReferenceMsg {
                tick,
                pos: c.pos_ref,
                euler: c.euler_ref,
            };
            out.push((4, t, json_bytes(&reference)));
            let control = ControlMsg {
                tick,
                wrench: c.wrench,
            };
            out.push((5, t, json_bytes(&control)));
        }
        if let Some(m) = newest_motor {
            let motor = MotorMsg {
                tick: m.header.tick,
                omega: m.omega,
                wrench_applied: m.wrench_applied,
                clamp_depth: m.clamp_depth,
            };
            out.push((6, m.header.tick * period_ns, json_bytes(&motor)));
        }
        for c in clients.iter_mut() {
            for (chan, t, payload) in &out {
                if let Some(sub) = c.subs.get(chan) {
                    if c.ws
                        .write(Message::binary(data_frame(*sub, *t, payload)))
                        .is_ok()
                    {
                        stats.messages += 1;
                    }
                }
            }
            let _ = c.ws.flush();
        }
        std::thread::sleep(TICK);
    }
    for mut c in clients {
        let _ = c.ws.close(None);
        let _ = c.ws.flush();
    }
    stats
}
