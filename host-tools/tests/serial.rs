//! `policy-tools hil --link serial`: the firmware's UART0 as QEMU's pseudo-terminal, opened by
//! the host through the serial-port code (host-transport's `Serial`) a board's /dev/ttyACM0
//! takes. A session over it equals the host step for step; the line unplugged mid-session is
//! reported and the controller stops the wheels by its watchdog; the pty gone with its QEMU is
//! named; a rate the port refuses is bad input.
//!
//! Needs `qemu-system-arm` and the M7 firmware (`scripts/test.sh`); skipped loudly without
//! them, failed under `scripts/test.sh` or CI=true (`common::ready`).

mod common;

use std::time::{Duration, Instant};

use common::assert_on_target_equals_host;
use common::cli::{assert_bad_input, assert_contains_all, stderr, tools};
use common::firmware::{demo_blob, firmware, hil, hil_cmd, BOARDS};
use serde_json::Value;
use serialport::SerialPort;

const FOLDER: &str = "policy-tools-serial";
const BOARD: &str = "mps2-an500";

fn ready(test: &str) -> bool {
    common::ready(
        test,
        &[firmware(BOARDS[0].1)],
        "run scripts/test.sh, which installs QEMU and builds the firmware",
    )
}

/// `hil` on the M7 with the demo blob over the pty (`--embedded --link serial`, then `extra`):
/// exit code, JSON report, output; `None` when the test is skipped (`ready`).
fn serial_hil(test: &str, extra: &[&str], name: &str) -> Option<(Option<i32>, Value, String)> {
    if !ready(test) {
        return None;
    }
    let blob = demo_blob(FOLDER);
    let mut args = vec!["--embedded", "--link", "serial"];
    args.extend_from_slice(extra);
    Some(hil(FOLDER, BOARD, &blob, &args, name))
}

/// Over the pty, as over the UART's socket, how many frames arrive in time depends on the
/// host's speed; what does not: every step and supervised output the firmware logged is the
/// host's replay of the same rounds.
#[test]
fn a_session_over_the_firmwares_pty_equals_the_host() {
    let Some((code, report, out)) = serial_hil(
        "a_session_over_the_firmwares_pty_equals_the_host",
        &["--steps", "20"],
        "pty",
    ) else {
        return;
    };
    assert_eq!(code, Some(0), "{out}");
    assert_eq!(report["link"], "serial", "{out}");
    assert_eq!(report["pass"], true, "{out}");
    assert_on_target_equals_host(&report, &out, 1);
}

/// The host closes its end of the pty after 5 answered frames, QEMU runs on: the run says so
/// and exits 2, and the firmware's poll log shows the wheels going from moving to zero with a
/// stale-input fault, the replay of the same bytes on the host agreeing up to the end.
#[test]
fn unplugging_mid_session_is_reported_and_the_watchdog_stops_the_robot() {
    let Some((code, report, out)) = serial_hil(
        "unplugging_mid_session_is_reported_and_the_watchdog_stops_the_robot",
        &["--steps", "40", "--unplug-after", "5"],
        "unplug",
    ) else {
        return;
    };
    assert_eq!(code, Some(2), "{out}");
    assert_contains_all(
        &out,
        &[
            "the link was unplugged after frame 5 (serial /dev/pts/",
            "the controller's watchdog stopped the wheels",
        ],
    );
    let u = &report["unplug"];
    assert_eq!(u["frames_answered"], 5, "{out}");
    assert_eq!(u["stopped_by_watchdog"], true, "{out}");
    // Driven before the line went silent (the output at the last byte itself may already be
    // a stale-input stop when a loaded host starves QEMU, which runs on host time here), and
    // stopped by the watchdog after it.
    assert!(
        u["fastest_before_mps"].as_f64().unwrap_or(0.0) > 0.0,
        "{out}"
    );
    let (last, stopped, until, bound) = (
        u["last_byte_ms"].as_u64().unwrap(),
        u["stopped_ms"].as_u64().unwrap(),
        u["log_until_ms"].as_u64().unwrap(),
        u["watchdog_stop_ms"].as_u64().unwrap(),
    );
    // At zero no later than the supervisor's worst case after the last byte (every deadline
    // out, then a full-speed stop) and to the end of the log (the firmware logs changes only,
    // so the log ends at the last fault bit it raised). A loaded host may starve QEMU, which
    // runs on host time here, into a stop before the last byte: `stopped` may precede `last`.
    assert!(stopped <= last + bound, "{out}");
    assert!(until >= stopped, "{out}");
    assert_on_target_equals_host(&report, &out, 5);
}

/// The children of process `pid` (Linux's /proc/PID/task/PID/children).
fn children(pid: u32) -> Vec<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|p| p.parse().ok())
        .collect()
}

/// Runs `cmd`, kills the QEMU it starts once `after` has passed (SIGKILL: no goodbye on the
/// line, the pty gone at once) and returns what `cmd` said and its status.
fn kill_its_qemu_after(cmd: &mut std::process::Command, after: Duration) -> std::process::Output {
    let child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let started = Instant::now();
    let qemu = loop {
        let kids = children(child.id());
        if let (Some(&q), true) = (kids.first(), started.elapsed() > after) {
            break q;
        }
        assert!(started.elapsed() < Duration::from_secs(60), "no QEMU child");
        std::thread::sleep(Duration::from_millis(50));
    };
    let comm = std::fs::read_to_string(format!("/proc/{qemu}/comm")).unwrap_or_default();
    assert!(
        comm.starts_with("qemu-system-arm"),
        "child {qemu} is {comm}"
    );
    let killed = std::process::Command::new("kill")
        .args(["-KILL", &qemu.to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    child.wait_with_output().unwrap()
}

/// QEMU killed mid-session takes its pty with it, as a USB adapter pulled takes its
/// /dev/ttyACM0: the host names the device gone and exits 2.
#[test]
fn a_pty_gone_with_its_qemu_is_named() {
    if !ready("a_pty_gone_with_its_qemu_is_named") {
        return;
    }
    let blob = demo_blob(FOLDER);
    let mut cmd = hil_cmd(
        FOLDER,
        BOARD,
        &blob,
        &["--embedded", "--link", "serial"],
        "gone",
    );
    let out = kill_its_qemu_after(&mut cmd, Duration::from_secs(4));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_contains_all(
        &err,
        &[
            "the link went down mid-session: serial /dev/pts/",
            "the device went away",
            "QEMU exited",
        ],
    );
}

/// A rate the port refuses is bad input, named with the port, before any session.
#[test]
fn a_baud_rate_the_port_refuses_is_bad_input() {
    let Some((code, report, out)) = serial_hil(
        "a_baud_rate_the_port_refuses_is_bad_input",
        &["--baud", "0"],
        "baud0",
    ) else {
        return;
    };
    assert_eq!(code, Some(2), "{out}");
    assert_eq!(report, Value::Null, "{out}");
    assert_contains_all(&out, &["serial port /dev/pts/", "refuses 0 baud"]);
}

/// A pseudo-terminal pair whose ends a child process does not inherit: `serialport` opens
/// them without close-on-exec, and a `listen` holding the master would never see it close.
/// Its clones are close-on-exec; the originals are dropped.
fn pty_pair() -> (serialport::TTYPort, serialport::TTYPort) {
    let (master, slave) = serialport::TTYPort::pair().unwrap();
    (
        master.try_clone_native().unwrap(),
        slave.try_clone_native().unwrap(),
    )
}

/// `listen` on a pseudo-terminal pair this test holds the other end of: the statuses it writes
/// there, framed as the controller frames them, come out decoded.
#[test]
fn listen_decodes_a_controllers_uplinks_from_a_pty() {
    use firmware_bridge::control::{UPLINK_FRAMED, UPLINK_PACKET};
    use firmware_bridge::wire::{Status, Uplink};
    use firmware_bridge::Encoder;
    use std::io::Write;

    let (mut master, slave) = pty_pair();
    let path = slave.name().unwrap();
    let mut listen = tools()
        .args(["listen", "--port", &path, "--seconds", "2"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Once it has the port open: `listening on ...`.
    let mut stdout = std::io::BufReader::new(listen.stdout.take().unwrap());
    let mut first = String::new();
    std::io::BufRead::read_line(&mut stdout, &mut first).unwrap();
    assert!(first.starts_with("listening on"), "{first}");
    let mut enc: Encoder<UPLINK_PACKET> = Encoder::new();
    let mut out = [0u8; UPLINK_FRAMED];
    let status = Status {
        mode: 0,
        faults: 0,
        session: 7,
        episode: 0,
        counters: Default::default(),
    };
    for _ in 0..10 {
        let n = enc.encode(&Uplink::Status(status), &mut out).unwrap();
        master.write_all(&out[..n]).unwrap();
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = listen.wait_with_output().unwrap();
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stdout, &mut rest).unwrap();
    let text = format!("{first}{rest}{}", stderr(&out));
    assert_eq!(out.status.code(), Some(0), "{text}");
    assert_contains_all(
        &text,
        &[&format!("serial {path} at 921600 baud"), "session: 7"],
    );
    assert!(
        text.contains("10 statuses, 0 commands, 0 faults, 0 packets that did not decode"),
        "{text}"
    );
    drop(slave);
}

/// A device that is not there, and a rate no port takes: bad input, named, exit 2.
#[test]
fn listen_on_no_device_or_at_no_rate_is_bad_input() {
    let o = tools()
        .args(["listen", "--port", "/dev/navpolicy-no-such-tty"])
        .output()
        .unwrap();
    assert_bad_input(&o, "serial port /dev/navpolicy-no-such-tty: no such device");
    let (_master, slave) = pty_pair();
    let path = slave.name().unwrap();
    let o = tools()
        .args(["listen", "--port", &path, "--baud", "0"])
        .output()
        .unwrap();
    assert_bad_input(&o, &format!("serial port {path}: the port refuses 0 baud"));
}

/// The device going away while `listen` reads (the pty's other side closed) is named, exit 2.
#[test]
fn listen_names_a_device_that_goes_away() {
    let (master, slave) = pty_pair();
    let path = slave.name().unwrap();
    let listen = tools()
        .args(["listen", "--port", &path, "--seconds", "30"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    drop(slave);
    drop(master);
    let out = listen.wait_with_output().unwrap();
    assert_bad_input(
        &out,
        &format!("serial {path} at 921600 baud: the device went away"),
    );
}

/// `drive --sim --board --link serial` whose QEMU is killed mid-episode (its pty gone with it,
/// as a USB adapter pulled takes its /dev/ttyACM0): drive does not reopen the port (a new
/// session would be a fresh controller, not the episode's), it names the device gone and the
/// episode, writes no JSON and exits 2.
#[test]
fn drive_over_the_pty_exits_2_naming_the_device_gone_and_the_episode() {
    if !ready("drive_over_the_pty_exits_2_naming_the_device_gone_and_the_episode") {
        return;
    }
    let json = common::tmp(FOLDER, "drive_gone.json");
    let _ = std::fs::remove_file(&json);
    let mut cmd = tools();
    cmd.args([
        "drive", "--sim", "--board", BOARD, "--link", "serial", "--blob",
    ])
    .arg(common::firmware::fixture_blob(FOLDER, "lidar_agent"))
    .args(["--seed", "900000", "--generate", "2", "--episodes", "2"])
    .arg("--json")
    .arg(&json);
    // Episode 0 takes ~17 s of the controller's time; QEMU boots and answers the Hello in 1-2.
    let out = kill_its_qemu_after(&mut cmd, Duration::from_secs(6));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_contains_all(
        &err,
        &[
            "episode 0, ",
            "the link went down mid-session: serial /dev/pts/",
            "the device went away",
            "the episode is not resumed",
            "0 episodes finished, no JSON written",
        ],
    );
    assert!(!json.exists(), "a JSON was written");
}
