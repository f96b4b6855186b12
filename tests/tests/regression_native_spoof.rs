//! Issue 17: during a realtime flight through `plant-native-sim`, about 20 HELLO frames per
//! second of a made-up session with a correct CRC made the vehicle switch sessions; the
//! plant lost its link 1.7 s later, the failsafe engaged and the run ended. Now frames
//! carry a MAC and the vehicle stays bound to its session: the same flood is dropped and
//! counted (`unauthenticated` in the vehicle's report) and the flight flies to its end.

use quadrig_bridge::native::wire::{self, Frame, Header, Hello, MAX_FRAME};
use quadrig_e2e::{bin, link_key_file, listening_address, rig, scratch, serial, u};
use std::io::Read;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(120);

#[test]
fn spoofed_hellos_in_a_realtime_flight_are_dropped_counted_and_the_flight_ends_well() {
    let _g = serial();
    let dir = scratch("native-spoof");
    let key = link_key_file(&dir).display().to_string();
    let flight = ["--rate", "250", "--duration", "6"];
    let cfg = dir.join("cfg.toml");
    let mut a = vec!["run", "--print-config"];
    a.extend(flight);
    std::fs::write(&cfg, rig(&a, T).stdout).expect("write config");
    let mut sim = Command::new(bin("plant-native-sim"))
        .args(["--listen", "127.0.0.1:0", "--idle-timeout", "20"])
        .args(["--link-key-file", &key, "--config"])
        .arg(&cfg)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start plant-native-sim");
    let mut err = sim.stderr.take().expect("stderr");
    let stderr = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let addr = listening_address(&mut sim, "plant-native-sim");

    // The spoofer: HELLO of a made-up session, CRC right, no key (a zero tag), 20 per
    // second from its own socket, until told to stop (at most 100 s).
    let stop = Arc::new(AtomicBool::new(false));
    let spoofer = {
        let stop = stop.clone();
        let addr = addr.clone();
        std::thread::spawn(move || {
            let s = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
            let start = Instant::now();
            let mut sent = 0u64;
            while !stop.load(Ordering::Relaxed) && start.elapsed() < Duration::from_secs(100) {
                let h = Header {
                    session: 0x5eed_0bad,
                    seq: sent + 1,
                    timestamp_us: start.elapsed().as_micros() as u64,
                };
                let hello = Frame::Hello(Hello {
                    period_ns: 4_000_000,
                    motors: 4,
                    flags: 0,
                    w_min: 0.0,
                    w_max: 1000.0,
                });
                let mut b = [0u8; MAX_FRAME];
                let n = wire::encode(&h, &hello, None, 0, &mut b);
                assert!(
                    wire::decode(&b[..n]).is_ok(),
                    "the forged frame is well formed"
                );
                s.send_to(&b[..n], &addr).expect("send");
                sent += 1;
                std::thread::sleep(Duration::from_millis(50));
            }
            sent
        })
    };
    // Spoofed frames from before the rig's HELLO on: the vehicle must bind to the rig's
    // session, not to the forger's.
    std::thread::sleep(Duration::from_millis(300));
    let o = dir.display().to_string();
    let mut a = vec!["run", "--mode", "realtime", "--plant", "native"];
    a.extend(["--plant-addr", &addr, "--link-key-file", &key]);
    a.extend(flight);
    a.extend(["--json", "--out", &o]);
    let run = rig(&a, T);
    stop.store(true, Ordering::Relaxed);
    let sent = spoofer.join().expect("spoofer");
    // SAFETY: a signal to our own child.
    unsafe { libc::kill(sim.id() as i32, libc::SIGTERM) };
    let start = Instant::now();
    while sim.try_wait().expect("wait").is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "plant-native-sim ignored SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let text = stderr.join().expect("stderr reader");
    let r = run.ok_json("rig run --plant native under a HELLO flood");
    let link = &r["timing"]["plant"]["link"];
    eprintln!("rig link: {link}");
    eprintln!("plant-native-sim: {}", text.trim());
    assert_eq!(r["complete"], true, "{r}");
    assert_eq!(u(&link["lost"]), 0, "the link was lost: {link}");
    assert_eq!(u(&link["unauthenticated"]), 0, "{link}");
    let report: serde_json::Value = text
        .lines()
        .find_map(|l| l.strip_prefix("plant-native-sim: report "))
        .map(|j| serde_json::from_str(j).expect("report JSON"))
        .unwrap_or_else(|| panic!("no report line in plant-native-sim's stderr:\n{text}"));
    let dropped = u(&report["unauthenticated"]);
    eprintln!("spoofed HELLOs sent {sent}, counted unauthenticated {dropped}; {report}");
    // 6 s of flight and its setup at 20 per second; loopback loses none unless a socket
    // buffer overflows (a frame or two on a starved host).
    assert!(sent >= 100, "only {sent} spoofed frames sent");
    assert!(
        dropped <= sent && dropped + 2 >= sent,
        "{dropped} of {sent} spoofed frames counted: {report}"
    );
    assert_eq!(u(&report["sessions"]), 1, "{report}");
    assert_eq!(u(&report["ignored_hellos"]), 0, "{report}");
    // 6 s at 250 Hz: 1501 commands (cycle 0 and 1500 steps), all applied.
    assert!(u(&report["commands"]) >= 1400, "{report}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A key file open to others, no key at all, an unauthenticated vehicle on a
/// non-loopback address, and an unknown `--link-auth` are refused before anything is
/// served, naming the path and mode, the variables, or the option and its values.
#[test]
fn bad_link_keys_and_options_are_refused_naming_them() {
    use std::os::unix::fs::PermissionsExt;
    let dir = scratch("native-key-refused");
    let cfg = dir.join("cfg.toml");
    std::fs::write(&cfg, rig(&["run", "--print-config"], T).stdout).expect("write config");
    let open_key = link_key_file(&dir);
    std::fs::set_permissions(&open_key, std::fs::Permissions::from_mode(0o644)).expect("chmod");
    let k = open_key.display().to_string();
    let cases: [(&[&str], &[&str]); 4] = [
        (&["--link-key-file", &k], &[&k, "mode 0644", "chmod 600"]),
        (
            &[],
            &["QUADRIG_LINK_KEY", "--link-key-file", "--link-auth none"],
        ),
        (
            &["--link-auth", "none", "--listen", "0.0.0.0:0"],
            &["--link-auth none", "loopback"],
        ),
        (&["--link-auth", "hmac"], &["--link-auth", "key", "none"]),
    ];
    for (args, words) in cases {
        let o = Command::new(bin("plant-native-sim"))
            .args([
                "--config",
                &cfg.display().to_string(),
                "--idle-timeout",
                "1",
            ])
            .args(args)
            .env_remove("QUADRIG_LINK_KEY")
            .env_remove("QUADRIG_LINK_KEY_FILE")
            .stdin(Stdio::null())
            .output()
            .expect("run plant-native-sim");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} was accepted:\n{err}");
        assert!(
            !String::from_utf8_lossy(&o.stdout).contains("listening"),
            "{args:?}"
        );
        for w in words {
            assert!(
                err.contains(w),
                "{args:?}: the error does not name `{w}`:\n{err}"
            );
        }
    }
    // The rig refuses a native run without a key before it starts anything.
    let o = rig(
        &["run", "--plant", "native", "--plant-addr", "127.0.0.1:9"],
        T,
    );
    assert_ne!(o.code, Some(0));
    assert!(o.stderr.contains("QUADRIG_LINK_KEY"), "{}", o.stderr);
    let _ = std::fs::remove_dir_all(&dir);
}
