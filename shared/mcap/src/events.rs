//! The `/events` channel (`quadrig.Event`, JSON): what changed in a flight, derived from
//! the flags of its logs. One event on entering and one on leaving each flag's condition,
//! in the merged telemetry (`rig`) and in each process's own log (`rig run`); the
//! failsafe's entries and exits with their action and reason; the host verdict last.

use crate::logs::flags;
use crate::writer::tail::Tail;
use quadrig::config::RunConfig;
use serde::Serialize;

/// `quadrig.Event` (JSON).
#[derive(Debug, PartialEq, Serialize)]
pub(crate) struct EventMsg {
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

/// The flags that make edge events, with their event kinds.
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

/// Events, by tick: edges of the merged flags, and of each process's own; the failsafe's
/// entries and exits (from the flags of the motor commands the mixer published in a rig
/// run, else from the rows); the host `verdict` last.
pub(crate) fn events(cfg: &RunConfig, tail: &Tail, verdict: Option<&str>) -> Vec<(u64, EventMsg)> {
    let mut events = Vec::new();
    edges("rig", tail.rig.changes(), &mut events);
    let failsafe = quadrig::failsafe::events(
        tail.mixer_msg.changes(),
        cfg.failsafe.action,
        cfg.sim.period(),
    );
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
    if let Some([pf, cf, mf]) = &tail.own {
        edges("plant", pf.changes(), &mut events);
        edges("ctrl", cf.changes(), &mut events);
        edges("mixer", mf.changes(), &mut events);
        if let Some(v) = verdict {
            let tick = tail.last.as_ref().map_or(0, |l| l.0.tick);
            events.push((
                tick,
                EventMsg {
                    tick,
                    kind: "host_verdict".into(),
                    process: "rig".into(),
                    active: true,
                    detail: v.into(),
                },
            ));
        }
    }
    events.sort_by_key(|e| e.0);
    events
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadrig::telemetry::TelemetryRow;

    fn cfg() -> RunConfig {
        RunConfig::resolve(None, &quadrig::config::Overrides::default()).unwrap()
    }

    /// (tick, kind, process, active) of each event.
    fn brief(ev: &[(u64, EventMsg)]) -> Vec<(u64, &str, &str, bool)> {
        ev.iter()
            .map(|(t, e)| {
                assert_eq!(*t, e.tick);
                (*t, e.kind.as_str(), e.process.as_str(), e.active)
            })
            .collect()
    }

    #[test]
    fn each_flag_gives_an_event_where_it_rises_and_where_it_falls() {
        let mut out = Vec::new();
        let seq = [
            (0, 0),
            (1, flags::STALE),
            (2, flags::STALE | flags::SATURATED),
            (3, flags::SATURATED | flags::FAILSAFE),
            (4, 0),
        ];
        edges("ctrl", seq.into_iter(), &mut out);
        assert_eq!(
            brief(&out),
            [
                (1, "stale", "ctrl", true),
                (2, "saturated", "ctrl", true),
                (3, "stale", "ctrl", false),
                (4, "saturated", "ctrl", false),
            ]
        );
        // A flag set from the first tick on is an entry at that tick.
        out.clear();
        edges("rig", [(5, flags::ON_GROUND)].into_iter(), &mut out);
        assert_eq!(brief(&out), [(5, "on_ground", "rig", true)]);
    }

    #[test]
    fn the_simulator_events_come_from_the_rows_sorted_by_tick() {
        let cfg = cfg();
        let f = |k: u64| match k {
            10..20 => flags::FAILSAFE | flags::FAILSAFE_STALE | flags::STALE,
            30 => flags::CRASHED,
            _ => 0,
        };
        let rows: Vec<TelemetryRow> = (0..40)
            .map(|k| TelemetryRow {
                tick: k,
                flags: f(k),
                ..TelemetryRow::default()
            })
            .collect();
        let mut tail = Tail::new(&cfg, 1_000_000, false);
        rows.iter().for_each(|r| tail.push(r, None, 0));
        let ev = events(&cfg, &tail, None);
        assert_eq!(
            brief(&ev),
            [
                (10, "stale", "rig", true),
                (10, "failsafe", "mixer", true),
                (20, "stale", "rig", false),
                (20, "failsafe", "mixer", false),
                (30, "crashed", "rig", true),
                (31, "crashed", "rig", false),
            ]
        );
        let action = cfg.failsafe.action;
        let enter =
            quadrig::failsafe::events([(0, flags::FAILSAFE_STALE | flags::FAILSAFE)], action, 1.0);
        assert_eq!(
            ev[1].1.detail,
            format!("{}, {}", enter[0].action, enter[0].reason)
        );
        // The JSON form has the fields of its schema, nothing more.
        let schema: serde_json::Value = serde_json::from_str(crate::schema::EVENT_SCHEMA).unwrap();
        let json = serde_json::to_value(&ev[0].1).unwrap();
        let mut a: Vec<_> = json.as_object().unwrap().keys().collect();
        let mut b: Vec<_> = schema["properties"].as_object().unwrap().keys().collect();
        a.sort();
        b.sort();
        assert_eq!(a, b);
    }
}
