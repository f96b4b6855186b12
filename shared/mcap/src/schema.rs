//! The recording's vocabulary: its topic names, the ros2msg definitions of the full-rate
//! channels with the JSON Schemas of their JSON forms (the live view's), and the schema of
//! the `/events` channel. The writer embeds these in every file; the live view advertises
//! the JSON Schemas, so the same message paths plot a recording and a live flight.

/// The topic of each channel, with the schema of its messages.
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

/// The ros2msg schemas of the full-rate channels: (name, definition). The field order is
/// the order on the wire.
pub(crate) const ROS2_SCHEMAS: [(&str, &str); 5] = [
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

/// The JSON Schema of the full-rate message `ros2_name` (`quadrig/msg/PlantState`, ...)
/// in its JSON form (the same field names, a float array per fixed-size array), as the
/// live view sends it: so the same message paths (`/plant/state.pos[0]`) plot a recording
/// and a live flight. None for a name that is not one of them.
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

/// The JSON Schema of `quadrig.Event`, the messages of [`topic::EVENTS`].
pub(crate) const EVENT_SCHEMA: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"quadrig.Event","type":"object","properties":{"tick":{"type":"integer","minimum":0},"kind":{"type":"string"},"process":{"type":"string"},"active":{"type":"boolean"},"detail":{"type":"string"}},"required":["tick","kind","process","active","detail"],"additionalProperties":false}"#;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cdr::{ControlMsg, StateMsg, TimingMsg};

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
}
