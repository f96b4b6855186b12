//! The end of a run: every process is stopped in order (the STOP or ABORT command, a
//! grace, SIGTERM, a grace, SIGKILL) and reaped.

use super::handshake::Starter;
use super::spawn::Proc;
use quadrig_runtime::clock::{now_ns, sleep_for};
use quadrig_runtime::handshake::{command, Command};

/// The command that ends a run: STOP after a flight that went well, ABORT otherwise.
pub(super) fn command_for(failed: bool) -> u32 {
    if failed {
        command::ABORT
    } else {
        command::STOP
    }
}

fn signal_all(procs: &[Proc], sig: i32) {
    for p in procs.iter().filter(|p| p.child.is_some()) {
        p.signal(sig);
    }
}

/// Stops the processes in order: the command `kind` (STOP or ABORT), grace, SIGTERM,
/// grace, SIGKILL; reaps them.
pub(super) fn stop_all(st: &mut Starter, procs: &mut [Proc], kind: u32) {
    let stop = Command {
        kind,
        ..Command::default()
    };
    let wait = |procs: &mut [Proc], ms: u64| {
        let end = now_ns() + ms * 1_000_000;
        while now_ns() < end {
            if procs.iter_mut().all(|p| p.gone() || p.child.is_none()) {
                return true;
            }
            sleep_for(5_000_000);
        }
        false
    };
    // Repeat the command for at least 500 ms (a process that subscribes late only gets the
    // command service's history on a later send), then until everyone is gone (3 s max).
    let start = now_ns();
    let min_ns = if procs.iter().any(|p| p.child.is_none() || p.state == 0) {
        500_000_000
    } else {
        0
    };
    loop {
        st.send(stop);
        sleep_for(20_000_000);
        st.drain(procs);
        let elapsed = now_ns() - start;
        let all_gone = procs
            .iter_mut()
            .all(|p| p.gone() || (p.child.is_none() && p.pid == 0));
        if (all_gone && elapsed >= min_ns) || elapsed > 3_000_000_000 {
            break;
        }
    }
    if !wait(procs, 0) {
        signal_all(procs, libc::SIGTERM);
        if !wait(procs, 2000) {
            signal_all(procs, libc::SIGKILL);
            wait(procs, 2000);
        }
    }
    for p in procs.iter_mut() {
        if let Some(c) = &mut p.child {
            if p.exit.is_none() {
                if let Ok(s) = c.wait() {
                    p.exit = Some(s);
                }
            }
        }
    }
}
