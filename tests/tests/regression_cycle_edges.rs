//! Regression: the first and the last cycle of a realtime flight used to miss their
//! deadlines in every run. Cycle 0 paid for connecting the ports and warming the caches
//! inside its slot (wake 40-325 us late, 100-250 us of work); the mixer's last cycle woke
//! 80-120 ms late because the controller, finished first, wrote its log at SCHED_FIFO on
//! the same CPU. Fixed by a 20 ms warm-up on the cycle grid before cycle 0 and by each
//! process dropping to SCHED_OTHER before writing its outputs.

use quadrig::msg::flags;
use quadrig_e2e::*;
use std::time::Duration;

#[test]
fn first_and_last_cycles_meet_their_deadlines() {
    let _g = serial();
    let dir = scratch("cycle-edges");
    let d = dir.display().to_string();
    // Three short flights: the bug hit every run, a host stall hits a given cycle rarely.
    let mut edge_misses = 0;
    for _ in 0..3 {
        let r = rig_json(
            &[
                "run",
                "--duration",
                "1",
                "--no-plots",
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
        for row in [rows[0], rows[rows.len() - 1]] {
            let f: u32 = row
                .split(',')
                .nth(1)
                .and_then(|v| v.parse().ok())
                .expect("flags column");
            if f & flags::MISSED != 0 {
                edge_misses += 1;
                eprintln!("missed edge cycle: {row}");
            }
        }
    }
    assert!(
        edge_misses <= 1,
        "{edge_misses} of 6 first/last cycles missed their deadline"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
