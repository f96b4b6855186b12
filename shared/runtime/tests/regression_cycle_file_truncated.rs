//! Regression: a cycle file cut short under its reader raised SIGBUS in the reader (the
//! launcher, the live view), which mapped it. Readers now copy with `pread`: a file cut
//! short is an error or an absent record, never a signal.

use quadrig_msg::{ControlCmd, CycleRecord};
use quadrig_runtime::cycle_file::{run_id, CycleFile, CycleFileSpec, CycleFileView};
use quadrig_runtime::Role;
use std::path::PathBuf;

#[test]
fn a_file_cut_short_under_its_readers_is_an_error_not_a_signal() {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("regression-truncated-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let path = d.join("ctrl.cycles");
    let spec = CycleFileSpec {
        role: Role::Ctrl,
        capacity: 100_000,
        planned: 100_000,
        config_hash: 1,
        period_ns: 1_000_000,
        run_id: run_id("r-trunc"),
    };
    let mut w = CycleFile::<ControlCmd>::create(&path, &spec).unwrap();
    for k in 0..10 {
        let r = CycleRecord::<ControlCmd> {
            deadline_ns: k as u64,
            present: 1,
            ..Default::default()
        };
        w.write(k, &r);
    }
    let view = CycleFileView::<ControlCmd>::open(&path).unwrap();
    assert!(view.get(5).is_some());
    // Cut the file to its first few slots. The writer's own mapping would fault past the
    // cut, so it is dropped first: what is under test is the readers.
    drop(w);
    let keep = CycleFile::<ControlCmd>::slot_offset(20);
    std::fs::OpenOptions::new()
        .write(true)
        .open(&path)
        .unwrap()
        .set_len(keep)
        .unwrap();
    // The view opened before the cut: slots past it are absent, those before still read.
    assert!(view.get(5).is_some());
    assert!(view.get(50_000).is_none());
    // A reader opened after the cut refuses the file, naming it.
    let e = CycleFile::<ControlCmd>::recover(&path).unwrap_err();
    assert!(e.to_string().contains("ctrl.cycles"), "{e}");
    let _ = std::fs::remove_dir_all(&d);
}
