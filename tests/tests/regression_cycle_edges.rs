//! Regression: the first and the last cycle of a realtime flight used to miss their
//! deadlines in every run. Cycle 0 paid for connecting the ports and warming the caches
//! inside its slot (wake 40-325 us late, 100-250 us of work); the mixer's last cycle woke
//! 80-120 ms late because the controller, finished first, wrote its log at SCHED_FIFO on
//! the same CPU. Fixed by a 20 ms warm-up on the cycle grid before cycle 0 and by each
//! process dropping to SCHED_OTHER before writing its outputs.

use quadrig_e2e::*;
use quadrig_msg::flags;
use std::time::Duration;

#[test]
fn first_and_last_cycles_meet_their_deadlines() {
    let _g = serial();
    let dir = scratch("cycle-edges");
    let d = dir.display().to_string();
    // Three short flights: the bug hit every edge of every run; a host stall hits a given
    // cycle with about the probability it hits any cycle, measured here in the same runs
    // (interior cycles missed) and by the host probe beside them.
    let mut edge_misses = 0;
    let (mut interior, mut interior_missed) = (0usize, 0usize);
    let mut host_late = 0.0f64;
    for _ in 0..3 {
        let r = rig_json(
            &[
                "run",
                "--duration",
                "1",
                "--no-plots",
                "--csv",
                "--json",
                "--out",
                &d,
            ],
            Duration::from_secs(60),
        );
        assert_gone(&pids_of(&r), Duration::from_secs(2));
        let run_dir = std::path::PathBuf::from(r["run_dir"].as_str().expect("run_dir"));
        let text =
            std::fs::read_to_string(run_dir.join("cycle_timing.csv")).expect("cycle_timing.csv");
        let rows: Vec<&str> = text.lines().skip(1).collect();
        assert_eq!(rows.len(), 1000);
        let missed = |row: &str| {
            let f: u32 = row
                .split(',')
                .nth(1)
                .and_then(|v| v.parse().ok())
                .expect("flags column");
            f & flags::MISSED != 0
        };
        for row in [rows[0], rows[rows.len() - 1]] {
            if missed(row) {
                edge_misses += 1;
                eprintln!("missed edge cycle: {row}");
            }
        }
        interior += rows.len() - 2;
        interior_missed += rows[1..rows.len() - 1].iter().filter(|r| missed(r)).count();
        host_late = host_late.max(r["host"]["late_fraction"].as_f64().expect("host probe"));
    }
    // One edge miss is always allowed; beyond it, three times the expected count at the
    // worse of the interior miss rate and the probe's late fraction. The bug (6 of 6)
    // still fails unless more than a quarter of all cycles miss.
    let p = (interior_missed as f64 / interior as f64).max(host_late);
    let allowed = 1 + (6.0 * 3.0 * p).ceil() as usize;
    eprintln!(
        "edge cycles missed: {edge_misses} of 6 (allowed {allowed}); interior {interior_missed} of {interior}, host late {:.3} %",
        100.0 * host_late
    );
    assert!(
        edge_misses <= allowed,
        "{edge_misses} of 6 first/last cycles missed their deadline (allowed {allowed})"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
