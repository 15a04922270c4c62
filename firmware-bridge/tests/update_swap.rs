//! The swap after a confirmed update (issue 26): the old model's controller keeps its session
//! and episode while the update streams and is confirmed; the new model then runs in a new
//! controller, at a step boundary: hidden state zero, no episode until a goal, and the link
//! closed until a Hello names the new model's id (a host still speaking for the old model is
//! refused with a model mismatch).

mod common;
#[path = "update_rig/mod.rs"]
mod rig;

use common::*;
use firmware_bridge::host::LinkHost;
use firmware_bridge::slots::Storage;
use firmware_bridge::update::Updater;
use firmware_bridge::{Instant, Mode, Workspace};
use policy_core::{AlignedBuf, Model};

fn feed(
    ctl: &mut firmware_bridge::Controller<'_, '_, '_>,
    scratch: &mut [f32],
    bytes: &[u8],
    ms: u64,
) {
    let mut ws = Workspace::new(scratch);
    let mut rest = bytes;
    while !rest.is_empty() {
        let poll = ctl.poll_and_decide(&mut ws, rest, Instant::from_millis(ms));
        rest = &rest[poll.consumed..];
    }
}

#[test]
fn the_old_model_drives_through_the_update_and_the_new_one_starts_fresh() {
    let k = rig::key(1);
    let public = k.verifying_key().to_bytes();
    let factory = rig::bundle(1, 5, &k);
    let new = rig::bundle(2, 6, &k);
    let (mut flash, mut stored) = rig::provisioned(&factory);

    // The old model runs (a copy: the simulated flash cannot lend slot 0 while the update
    // writes slot 1; `holds` below checks slot 0 was never written).
    let old_blob = AlignedBuf::from_bytes(&factory.image);
    let old = Model::from_bytes(old_blob.as_bytes()).unwrap();
    let (mut scratch, mut hidden) = buffers(&old);
    let mut ctl = controller(&old, &mut hidden);
    let mut host = LinkHost::new();
    let mut bytes = host.hello(1, ModelId::of_model(&old)).unwrap();
    bytes.extend(host.goal(1, 3.0, 0.0).unwrap());
    feed(&mut ctl, &mut scratch, &bytes, 0);
    assert_eq!(ctl.mode(), Mode::Running);

    // The update streams between the controller's polls.
    let mut up = Updater::new();
    let payload = new.payload();
    let mut ms = 10;
    rig::stream(
        &mut flash,
        &stored,
        &mut up,
        &new,
        &payload,
        &public,
        2048,
        |next| {
            feed(
                &mut ctl,
                &mut scratch,
                &host.heartbeat(ms as u32).unwrap(),
                ms,
            );
            assert_eq!(ctl.mode(), Mode::Running, "the old model stopped at {next}");
            ms += 10;
        },
    )
    .unwrap();
    let pending = up.finish(&mut flash, &mut stored).unwrap();
    let image = firmware_bridge::update::confirm(
        &mut flash,
        &mut stored,
        &pending,
        rig::Buffers::new().lend(),
    )
    .unwrap();
    assert_eq!(ctl.mode(), Mode::Running);
    assert_eq!(ctl.status().episode, 1);
    assert!(firmware_bridge::update::holds(
        &flash,
        &rig::image_of(&factory, 0)
    ));
    drop(ctl);

    // The step boundary: a new controller over the new slot.
    let slot = flash.mapped(image.slot).unwrap();
    let model = Model::from_bytes(&slot[..image.len as usize]).unwrap();
    let (mut scratch, mut hidden) = buffers(&model);
    hidden.fill(1.0); // whatever the buffer held before
    let mut ctl = controller(&model, &mut hidden);
    assert_eq!(ctl.mode(), Mode::AwaitingGoal);
    // The old host's Hello names the old model: refused, the link stays closed.
    feed(
        &mut ctl,
        &mut scratch,
        &host.hello(2, ModelId::of_model(&old)).unwrap(),
        ms,
    );
    assert_eq!(ctl.counters().refused_before_hello, 1);
    let mut host = LinkHost::new();
    let mut bytes = host.hello(3, ModelId::of(&new.image)).unwrap();
    feed(&mut ctl, &mut scratch, &bytes, ms + 10);
    assert_eq!(
        ctl.mode(),
        Mode::AwaitingGoal,
        "an episode ran on without a goal"
    );
    bytes = host.goal(1, 3.0, 0.0).unwrap();
    feed(&mut ctl, &mut scratch, &bytes, ms + 20);
    assert_eq!(ctl.mode(), Mode::Running);
    drop(ctl);
    // The episode started from a zero hidden state (Episode::start zeroes it).
    assert!(hidden.iter().all(|&h| h == 0.0));
}
