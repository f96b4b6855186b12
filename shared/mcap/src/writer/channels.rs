//! The recording's schemas and channels: their ids, their records.

use crate::foxglove::foxglove_schemas;
use crate::records::{op, Put};
use crate::schema::{topic, EVENT_SCHEMA, ROS2_SCHEMAS};

/// A schema record: its id, name, encoding and data.
pub(crate) struct SchemaRec {
    id: u16,
    name: &'static str,
    encoding: &'static str,
    data: Vec<u8>,
}

/// A channel record: its id, its schema's, its topic and message encoding.
pub(crate) struct ChannelRec {
    id: u16,
    schema_id: u16,
    topic: &'static str,
    encoding: &'static str,
}

/// Appends a schema record.
pub(crate) fn schema_record(b: &mut Vec<u8>, s: &SchemaRec) {
    let at = b.open(op::SCHEMA);
    b.u16(s.id);
    b.string(s.name);
    b.string(s.encoding);
    b.u32(s.data.len() as u32);
    b.extend_from_slice(&s.data);
    b.close(at);
}

/// Appends a channel record.
pub(crate) fn channel_record(b: &mut Vec<u8>, c: &ChannelRec) {
    let at = b.open(op::CHANNEL);
    b.u16(c.id);
    b.u16(c.schema_id);
    b.string(c.topic);
    b.string(c.encoding);
    b.u32(0); // no channel metadata
    b.close(at);
}

/// Channel ids. Schemas 1..=5 are [`ROS2_SCHEMAS`], 6 `quadrig.Event`, 7..=9 Foxglove's.
pub(crate) mod id {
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

/// The schema records, by id.
pub(crate) fn schemas() -> Vec<SchemaRec> {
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
        data: EVENT_SCHEMA.as_bytes().to_vec(),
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

/// The channel records; the `/timing/*` channels with `timing` (`rig run`).
pub(crate) fn channels(timing: bool) -> Vec<ChannelRec> {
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
