//! The supervisor keeps its period during a paper-size step (issue 25): under QEMU, on the
//! lockstep link, an obstacle enters the lidar's stop zone at a known millisecond while a
//! paper-size policy step runs in thread mode; the rounds above it (PendSV, every
//! millisecond) see it at once, and the wheels brake before the step is even handed back.
//! Every frame sent steps, and every step and supervised output equals the host's replay.
//!
//! On the M55 the f16 LPR D=4 agent in its DDR (28 MB, ~86 M emulated instructions a step);
//! on the M7 the int8 PAP K=4 agent in its 16 MiB `mps.ram` (the f16 blobs fit no memory of
//! the AN500). Needs QEMU and both firmwares (`scripts/test.sh`).

mod common;

use common::assert_on_target_equals_host;
use common::cli::{text, tools};
use common::firmware::firmware;
use firmware_bridge::supervisor::Limits;
use serde_json::Value;

/// Whether QEMU and the firmware for `triple` are there (`common::ready`: a skip outside
/// `scripts/test.sh`, a failure under it).
fn ready(test: &str, triple: &str) -> bool {
    let hint = "run scripts/test.sh, which installs QEMU and builds the firmware";
    common::ready(test, &[firmware(triple)], hint)
}

/// Frames sent; the obstacle comes a board's delay after frame `ZONE_FRAME` went out (its step
/// begins at the decision clock's next due time after its bottleneck arrived).
const FRAMES: usize = 6;
const ZONE_FRAME: usize = 2;

fn paper_session(board: &str, paper: &[&str], delay_ms: u32) -> (Value, String) {
    let name = format!("supervisor-{board}");
    let json = common::tmp("policy-tools-hil-supervisor", &format!("{name}.json"));
    let out = tools()
        .args(["hil", "--board", board, "--paper"])
        .args(paper)
        .args(["--bottleneck", "--steps", &FRAMES.to_string()])
        .args(["--stop-zone-frame", &ZONE_FRAME.to_string()])
        .args(["--stop-zone-delay", &delay_ms.to_string()])
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    let stdout = text(&out);
    assert_eq!(out.status.code(), Some(0), "{stdout}");
    let report = std::fs::read_to_string(&json)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    (report, stdout)
}

/// What the floor asks, from the report.
fn assert_supervisor_kept_its_period(report: &Value, out: &str) {
    // Every frame sent stepped (the floor: at least 95 %; the lockstep link makes it exact).
    assert_eq!(report["frames_sent"].as_u64(), Some(FRAMES as u64), "{out}");
    assert_on_target_equals_host(report, out, FRAMES as u64);
    // No round started late: the step never held the supervisor up.
    assert_eq!(report["late_rounds"], 0, "{out}");
    let z = &report["stop_zone"];
    let entered = z["entered_ms"].as_u64().expect("the obstacle was sent");
    let step = &z["step_out"];
    let begun = step["begun_ms"]
        .as_u64()
        .expect("a step was out when it came");
    let back = step["handed_back_ms"].as_u64().unwrap_or(u64::MAX);
    assert!(begun <= entered && entered < back, "{z}\n{out}");
    // The scan's 40-odd bytes take under a millisecond of the line; the next round (one
    // supervisor period) holds forward motion, long before the step is back.
    let stop = z["first_stop_zone_ms"].as_u64().expect("the zone was seen");
    assert!(stop <= entered + 2, "{z}\n{out}");
    assert!(stop < back, "{z}\n{out}");
    // Then the limiter brakes at its deceleration limit, to exactly zero.
    let v = z["v_before"].as_f64().unwrap_or(0.0);
    let zero = z["v_zero_ms"].as_u64().expect("the wheels stopped");
    let braking_ms = (1000.0 * v / f64::from(Limits::default().v_decel)).ceil() as u64;
    assert!(
        zero <= stop + braking_ms + 1,
        "{z}, braking {braking_ms} ms\n{out}"
    );
    assert_eq!(z["late_rounds_until_stopped"], 0, "{out}");
}

#[test]
fn a_stop_zone_entered_mid_step_stops_the_wheels_within_a_supervisor_period_on_the_m55() {
    if !ready("stop_zone_mid_step_m55", "thumbv8m.main-none-eabihf") {
        return;
    }
    // The step is ~86 ms, begun at the decision clock's due time: on the lockstep link every
    // time here is exact, and 60 ms after the third frame went out lands inside its step.
    let (report, out) = paper_session("mps3-an547", &["lpr_d4"], 60);
    assert_supervisor_kept_its_period(&report, &out);
    assert!(
        report["longest_step_out_ms"].as_u64().unwrap_or(0) >= 50,
        "{out}"
    );
}

#[test]
fn a_stop_zone_entered_mid_step_stops_the_wheels_within_a_supervisor_period_on_the_m7() {
    if !ready("stop_zone_mid_step_m7", "thumbv7em-none-eabihf") {
        return;
    }
    // The int8 step is ~21.5 M instructions (22 ms), begun at the decision clock's due time
    // (1380 ms for the third frame, sent at 1272 ms): 120 ms after it lands inside the step.
    let (report, out) = paper_session("mps2-an500", &["pap_k4", "--precision", "int8q"], 120);
    assert_supervisor_kept_its_period(&report, &out);
}
