//! The Foxglove channels' JSON: `/tf` (`foxglove.FrameTransform`, world to body), `/pose`
//! (`foxglove.PoseInFrame`) and `/reference/path` (`foxglove.SceneUpdate`, the reference
//! path as a line strip), with the JSON Schema forms of those Foxglove schemas. The
//! recording and the live view send the same forms, so one layout draws both.

use serde::Serialize;

/// The JSON Schema forms of the Foxglove schemas used here (their field names and types).
pub fn foxglove_schemas() -> [(&'static str, String); 3] {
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
fn quaternion(euler: &[f64; 3]) -> [f64; 4] {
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

/// `time`: seconds and nanoseconds.
#[derive(Debug, Serialize)]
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

/// `foxglove.Vector3`.
#[derive(Debug, Serialize, Clone, Copy)]
struct Xyz {
    x: f64,
    y: f64,
    z: f64,
}

/// `foxglove.Quaternion`.
#[derive(Debug, Serialize, Clone, Copy)]
struct Quat {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

/// `foxglove.FrameTransform`: the body frame in the world frame at a time (`/tf`).
#[derive(Debug, Serialize)]
pub struct FrameTransform {
    timestamp: Time,
    parent_frame_id: &'static str,
    child_frame_id: &'static str,
    translation: Xyz,
    rotation: Quat,
}

/// `foxglove.Pose`.
#[derive(Debug, Serialize)]
struct Pose {
    position: Xyz,
    orientation: Quat,
}

/// `foxglove.PoseInFrame`: the body's pose in the world frame at a time (`/pose`).
#[derive(Debug, Serialize)]
pub struct PoseInFrame {
    timestamp: Time,
    frame_id: &'static str,
    pose: Pose,
}

/// The `/tf` and `/pose` messages of the body at position `pos` (world, z up, m) and ZYX
/// Euler angles `euler` (rad), stamped `t_ns` (the rig's clock).
pub fn body_pose(pos: &[f64; 3], euler: &[f64; 3], t_ns: u64) -> (FrameTransform, PoseInFrame) {
    let q = quaternion(euler);
    let p = Xyz {
        x: pos[0],
        y: pos[1],
        z: pos[2],
    };
    let q = Quat {
        x: q[0],
        y: q[1],
        z: q[2],
        w: q[3],
    };
    let tf = FrameTransform {
        timestamp: Time::of(t_ns),
        parent_frame_id: "world",
        child_frame_id: "body",
        translation: p,
        rotation: q,
    };
    let pose = PoseInFrame {
        timestamp: Time::of(t_ns),
        frame_id: "world",
        pose: Pose {
            position: p,
            orientation: q,
        },
    };
    (tf, pose)
}

/// The reference path as a `foxglove.SceneUpdate` line strip (at most about 2000 points).
pub(crate) fn path_scene(path: impl Iterator<Item = [f64; 3]>, t0: u64) -> serde_json::Value {
    let points: Vec<serde_json::Value> = path
        .map(|p| serde_json::json!({"x": p[0], "y": p[1], "z": p[2]}))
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

#[cfg(test)]
mod tests {
    use super::*;
    use quadrig::telemetry::TelemetryRow;

    #[test]
    fn quaternions_of_euler_angles_are_unit_and_turn_the_right_way() {
        assert_eq!(quaternion(&[0.0; 3]), [0.0, 0.0, 0.0, 1.0]);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        // A quarter turn about each axis alone.
        let quarter = std::f64::consts::FRAC_PI_2;
        for (axis, euler) in [
            [quarter, 0.0, 0.0],
            [0.0, quarter, 0.0],
            [0.0, 0.0, quarter],
        ]
        .into_iter()
        .enumerate()
        {
            let q = quaternion(&euler);
            for (i, x) in q.iter().enumerate() {
                let want = if i == axis || i == 3 { h } else { 0.0 };
                assert!((x - want).abs() < 1e-15, "{euler:?}: {q:?}");
            }
        }
        let q = quaternion(&[0.3, -1.1, 2.9]);
        assert!((q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-15);
    }

    /// The keys of a JSON object, sorted.
    fn keys(v: &serde_json::Value) -> Vec<String> {
        let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        k.sort();
        k
    }

    /// Each message has exactly the fields its schema requires, at every level.
    fn conforms(msg: &serde_json::Value, schema: &serde_json::Value, at: &str) {
        let mut required: Vec<String> = schema["required"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_str().unwrap().to_string())
            .collect();
        required.sort();
        assert_eq!(keys(msg), required, "{at}");
        for k in required {
            let (m, s) = (&msg[&k], &schema["properties"][&k]);
            match s["type"].as_str().unwrap() {
                "object" => conforms(m, s, &format!("{at}.{k}")),
                "array" => {
                    let items = m.as_array().unwrap();
                    if s["items"]["type"] == "object" {
                        for x in items {
                            conforms(x, &s["items"], &format!("{at}.{k}[]"));
                        }
                    }
                }
                "number" => assert!(m.is_f64(), "{at}.{k}"),
                "integer" => assert!(m.is_u64(), "{at}.{k}"),
                "string" => assert!(m.is_string(), "{at}.{k}"),
                "boolean" => assert!(m.is_boolean(), "{at}.{k}"),
                t => panic!("{at}.{k}: type {t}"),
            }
        }
    }

    #[test]
    fn the_messages_have_the_fields_of_their_foxglove_schemas() {
        let schemas: std::collections::HashMap<&str, serde_json::Value> = foxglove_schemas()
            .into_iter()
            .map(|(n, s)| (n, serde_json::from_str(&s).unwrap()))
            .collect();
        let (tf, pose) = body_pose(&[1.0, -2.0, 3.5], &[0.1, 0.2, -0.3], 2_500_000_001);
        let tf = serde_json::to_value(tf).unwrap();
        assert_eq!(
            tf["timestamp"],
            serde_json::json!({"sec": 2, "nsec": 500_000_001})
        );
        assert_eq!(tf["translation"]["z"], 3.5);
        conforms(&tf, &schemas["foxglove.FrameTransform"], "tf");
        let pose = serde_json::to_value(pose).unwrap();
        assert_eq!(pose["pose"]["orientation"], tf["rotation"]);
        conforms(&pose, &schemas["foxglove.PoseInFrame"], "pose");
        let rows: Vec<TelemetryRow> = (0..4500)
            .map(|k| TelemetryRow {
                tick: k,
                pos_ref: [k as f64, 0.5, 1.0],
                ..TelemetryRow::default()
            })
            .collect();
        let cfg = crate::logs::fixture::config(4.5);
        let mut tail = crate::writer::tail::Tail::new(&cfg, 1_000_000, false);
        rows.iter().for_each(|r| tail.push(r, None, 0));
        let scene = path_scene(tail.path_points(), 0);
        conforms(&scene, &schemas["foxglove.SceneUpdate"], "path");
        // Every second row and the last: at most about 2000 points, ending at the end.
        let points = scene["entities"][0]["lines"][0]["points"]
            .as_array()
            .unwrap();
        assert_eq!(points.len(), 2251);
        assert_eq!(points.last().unwrap()["x"], 4499.0);
    }
}
