//! No replay after a restart (issue 26): a controller keyed at boot binds every tag to its
//! boot counter from the trusted record, so a recorded authenticated session is refused
//! after the controller restarts, even though the restarted controller forgot which
//! sessions it had opened. Without it (tag v1 and a forgotten last session) the same replay
//! drives, which is what this closes.

mod common;
#[path = "update_rig/mod.rs"]
mod rig;

use common::*;
use firmware_bridge::auth::LinkKey;
use firmware_bridge::host::{LinkHost, UplinkReader};
use firmware_bridge::update;
use firmware_bridge::wire::Uplink;
use firmware_bridge::{Controller, Instant, Mode, Workspace};

const KEY: LinkKey = LinkKey::new([7; 32]);

/// What the host reads of the controller's challenge: its boot counter, through the uplink.
fn read_challenge(ctl: &mut Controller<'_, '_, '_>) -> u32 {
    let challenge = ctl.challenge().expect("keyed at boot");
    let mut out = [0u8; 64];
    let n = ctl
        .encode_uplink(&Uplink::Challenge(challenge), &mut out)
        .unwrap();
    match UplinkReader::new().read(&out[..n]).as_slice() {
        [Ok((_, Uplink::Challenge(c)))] => c.boot,
        other => panic!("{other:?}"),
    }
}

/// A session's bytes: Hello, a goal, odometry and heartbeats.
fn session(host: &mut LinkHost, session: u32, id: ModelId) -> Vec<u8> {
    let mut bytes = host.hello(session, id).unwrap();
    bytes.extend(host.goal(1, 3.0, 0.0).unwrap());
    for i in 0..4 {
        bytes.extend(host.odometry([0.1 * i as f32, 0.0, 0.0, 0.2, 0.0]).unwrap());
        bytes.extend(host.heartbeat(i).unwrap());
    }
    bytes
}

fn feed(ctl: &mut Controller<'_, '_, '_>, scratch: &mut [f32], bytes: &[u8], at_ms: u64) {
    let mut ws = Workspace::new(scratch);
    let mut rest = bytes;
    while !rest.is_empty() {
        let poll = ctl.poll_and_decide(&mut ws, rest, Instant::from_millis(at_ms));
        rest = &rest[poll.consumed..];
    }
}

#[test]
fn a_recorded_session_does_not_authenticate_after_a_restart() {
    // The board's trusted record counts the boots.
    let factory = rig::bundle(1, 5, &rig::key(1));
    let (mut flash, _) = rig::provisioned(&factory);
    let first_boot = update::boot(&mut flash).unwrap().boot_counter();

    let (recording, id) = with_controller(&cap(), 8, 0.0, |ctl, scratch, id| {
        ctl.set_link_key_at_boot(KEY, first_boot);
        let mut host = LinkHost::new();
        host.set_link_key(KEY);
        host.set_link_boot(read_challenge(ctl));
        let bytes = session(&mut host, 1, id);
        feed(ctl, scratch, &bytes, 0);
        assert_eq!(ctl.mode(), Mode::Running);
        assert_eq!(ctl.counters().packets_ok, 10);
        assert_eq!(ctl.counters().bad_tags, 0);
        (bytes, id)
    });

    // The controller restarts: it has forgotten its sessions; the boot counts.
    let second_boot = update::boot(&mut flash).unwrap().boot_counter();
    assert_eq!(second_boot, first_boot + 1);
    with_controller(&cap(), 8, 0.0, |ctl, scratch, _| {
        ctl.set_link_key_at_boot(KEY, second_boot);
        feed(ctl, scratch, &recording, 100);
        assert_eq!(
            ctl.mode(),
            Mode::AwaitingGoal,
            "the replay started an episode"
        );
        assert_eq!(ctl.counters().packets_ok, 0);
        // The Hello fails its tag; the rest is refused before any Hello (no session yet).
        assert_eq!(ctl.counters().bad_tags, 1);
        assert_eq!(ctl.counters().refused_before_hello, 9);
        // A host that reads this boot's challenge opens a session, even under the same
        // session number as the recording.
        let mut host = LinkHost::new();
        host.set_link_key(KEY);
        host.set_link_boot(read_challenge(ctl));
        feed(ctl, scratch, &session(&mut host, 1, id), 200);
        assert_eq!(ctl.mode(), Mode::Running);
        assert_eq!(ctl.counters().packets_ok, 10);
    });
}

/// What tag v2 closes: with tag v1 a restarted controller that forgot its last session
/// (`set_link_key(key, None)`) accepts the replay and drives.
#[test]
fn without_the_boot_counter_the_same_replay_drives() {
    let (recording, _) = with_controller(&cap(), 8, 0.0, |ctl, scratch, id| {
        ctl.set_link_key(KEY, None);
        let mut host = LinkHost::new();
        host.set_link_key(KEY);
        let bytes = session(&mut host, 1, id);
        feed(ctl, scratch, &bytes, 0);
        assert_eq!(ctl.mode(), Mode::Running);
        (bytes, id)
    });
    with_controller(&cap(), 8, 0.0, |ctl, scratch, _| {
        ctl.set_link_key(KEY, None);
        feed(ctl, scratch, &recording, 100);
        assert_eq!(ctl.mode(), Mode::Running);
        assert_eq!(ctl.counters().packets_ok, 10);
    });
}

/// Within one boot the session rules hold as before: the recorded session replayed to the
/// same (not restarted) controller, after a newer session, is refused.
#[test]
fn within_a_boot_an_older_session_is_refused() {
    with_controller(&cap(), 8, 0.0, |ctl, scratch, id| {
        ctl.set_link_key_at_boot(KEY, 41);
        let mut host = LinkHost::new();
        host.set_link_key(KEY);
        host.set_link_boot(read_challenge(ctl));
        let first = session(&mut host, 1, id);
        let second = session(&mut host, 2, id);
        feed(ctl, scratch, &first, 0);
        feed(ctl, scratch, &second, 10);
        assert_eq!(ctl.status().session, 2);
        let ok = ctl.counters().packets_ok;
        feed(ctl, scratch, &first, 20);
        assert_eq!(
            ctl.counters().packets_ok,
            ok,
            "a packet of the older session passed"
        );
        assert_eq!(ctl.status().session, 2);
    });
}
