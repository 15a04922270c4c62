//! Model updates into the inactive slot (issue 26): every refusal leaves the old model
//! active and names its reason; a good update is confirmed by its golden trace only; an
//! update cut off mid-stream resumes where the controller says.

mod common;
#[path = "update_rig/mod.rs"]
mod rig;

use firmware_bridge::slots::record::{self, UpdateState};
use firmware_bridge::slots::Storage;
use firmware_bridge::update::golden::{InputKind, TraceFailure, TraceWriter};
use firmware_bridge::update::{self, Refusal, Updater};
use policy_core::{Model, Odometry, PolarGoal};
use proptest::prelude::*;
use rig::*;
use sha2::{Digest, Sha256};

const CHUNK: usize = 1000;

/// The factory model (counter 5) on a fresh board, signed by key 1.
fn board() -> (SimFlash, record::Stored, Bundle, [u8; 32]) {
    let k = key(1);
    let factory = bundle(1, 5, &k);
    let (flash, stored) = provisioned(&factory);
    (flash, stored, factory, k.verifying_key().to_bytes())
}

/// The factory model is still the one that runs, confirmed, with its counter, also after a
/// reboot, and it loads from its slot.
fn assert_old_model_runs(flash: &mut SimFlash, factory: &Bundle) {
    let stored = record::read(flash).unwrap();
    assert_eq!(stored.record.active, image_of(factory, 0));
    assert_eq!(stored.record.installed_counter, 5);
    assert_eq!(stored.record.state, UpdateState::Confirmed);
    let boot = reboot(flash);
    assert_eq!(boot.active(), image_of(factory, 0));
    let slot = flash.mapped(0).unwrap();
    Model::from_bytes(&slot[..factory.image.len()]).expect("the old model loads");
}

#[test]
fn a_good_update_is_confirmed_and_runs_after_a_reboot() {
    let (mut flash, mut stored, _, public) = board();
    let new = bundle(2, 6, &key(1));
    let mut up = Updater::new();
    let image = install(&mut flash, &mut stored, &mut up, &new, &public, CHUNK).unwrap();
    assert_eq!(image, image_of(&new, 1));
    assert_eq!(stored.record.active, image);
    assert_eq!(stored.record.installed_counter, 6);
    let boot = reboot(&mut flash);
    assert_eq!(boot.active(), image);
    assert_eq!(boot.reverted, None);
    // And the next update goes to the slot the factory model left.
    let newer = bundle(3, 6, &key(1));
    let mut stored = boot.stored;
    let image = install(&mut flash, &mut stored, &mut up, &newer, &public, 777).unwrap();
    assert_eq!(image, image_of(&newer, 0));
}

#[test]
fn a_rollback_with_a_valid_signature_is_refused_before_anything_is_written() {
    let (mut flash, mut stored, factory, public) = board();
    let old = bundle(2, 4, &key(1));
    let mut up = Updater::new();
    let got = install(&mut flash, &mut stored, &mut up, &old, &public, CHUNK);
    assert_eq!(
        got,
        Err(Refusal::Rollback {
            counter: 4,
            installed: 5
        })
    );
    assert_eq!(got.unwrap_err().code(), (3, 4));
    assert!(
        flash.mapped(1).unwrap().iter().all(|&b| b == 0xFF),
        "slot 1 touched"
    );
    assert_old_model_runs(&mut flash, &factory);
}

#[test]
fn another_key_is_refused() {
    let (mut flash, mut stored, factory, public) = board();
    let forged = bundle(2, 9, &key(2));
    let mut up = Updater::new();
    let got = install(&mut flash, &mut stored, &mut up, &forged, &public, CHUNK);
    assert_eq!(got, Err(Refusal::BadSignature));
    assert!(
        flash.mapped(1).unwrap().iter().all(|&b| b == 0xFF),
        "slot 1 touched"
    );
    assert_old_model_runs(&mut flash, &factory);
}

#[test]
fn every_bit_of_the_metadata_and_a_truncated_signature_are_refused() {
    let (mut flash, stored, factory, public) = board();
    let new = bundle(2, 6, &key(1));
    let mut up = Updater::new();
    let meta = new.metadata();
    for bit in 0..meta.len() * 8 {
        let mut m = meta;
        m[bit / 8] ^= 1 << (bit % 8);
        let got = up.begin(&mut flash, &stored, &m, &new.signature, &public);
        assert_eq!(got, Err(Refusal::BadSignature), "bit {bit}");
    }
    for n in 0..64 {
        let got = up.begin(&mut flash, &stored, &meta, &new.signature[..n], &public);
        assert_eq!(got, Err(Refusal::BadSignature), "{n}-byte signature");
    }
    let got = up.begin(&mut flash, &stored, &meta[..75], &new.signature, &public);
    assert_eq!(got, Err(Refusal::BadMetadata));
    assert_old_model_runs(&mut flash, &factory);
}

#[test]
fn a_byte_changed_in_the_image_or_the_trace_on_the_way_is_refused_at_finish() {
    let (mut flash, mut stored, factory, public) = board();
    let new = bundle(2, 6, &key(1));
    let payload = new.payload();
    let mut rng = common::Rng::new(26);
    let image_len = new.image.len();
    for round in 0..16 {
        // Half in the image, half in the trace.
        let at = if round % 2 == 0 {
            rng.below(image_len)
        } else {
            image_len + rng.below(new.trace.len())
        };
        let mut tampered = payload.clone();
        tampered[at] ^= 1 << rng.below(8);
        let mut up = Updater::new();
        rig::stream(
            &mut flash,
            &stored,
            &mut up,
            &new,
            &tampered,
            &public,
            CHUNK,
            |_| {},
        )
        .unwrap();
        let want = if at < image_len {
            Refusal::ImageHash
        } else {
            Refusal::TraceHash
        };
        assert_eq!(up.finish(&mut flash, &mut stored), Err(want), "byte {at}");
        assert_eq!(up.next_offset(), None, "a refused stream is dropped");
    }
    assert_old_model_runs(&mut flash, &factory);
}

/// `new` with `trace` as its golden trace, signed again by key 1.
fn with_trace(new: Bundle, trace: Vec<u8>) -> Bundle {
    rig::with_trace(new, trace, &key(1))
}

#[test]
fn a_golden_trace_that_fails_keeps_the_old_model_and_says_why() {
    let (mut flash, mut stored, factory, public) = board();
    let new = bundle(2, 6, &key(1));
    let model_bytes = policy_core::AlignedBuf::from_bytes(&new.image);
    let model = Model::from_bytes(model_bytes.as_bytes()).unwrap();
    let mut up = Updater::new();

    // The trace of another model (a blob exported from the wrong checkpoint, say).
    let other = policy_core::AlignedBuf::from_bytes(&bundle(3, 6, &key(1)).image);
    let other_trace = golden_trace(&Model::from_bytes(other.as_bytes()).unwrap(), 9, 4, 1e-4);
    let wrong = with_trace(new.clone(), other_trace);
    let got = install(&mut flash, &mut stored, &mut up, &wrong, &public, CHUNK);
    assert!(
        matches!(
            got,
            Err(Refusal::Golden(
                TraceFailure::ActionDiffers { .. } | TraceFailure::LogitOutside { .. }
            ))
        ),
        "{got:?}"
    );
    assert_old_model_runs(&mut flash, &factory);
    let mut stored = record::read(&flash).unwrap();

    // The model's own trace with step 2's logit 5 moved past the tolerance (a quantisation
    // that drifted): the same action, one logit outside.
    let mut drifted = golden_trace(&model, 0x5EED ^ 2, 4, 1e-4);
    let step_len = update::golden::Trace::step_len(64, 28).unwrap();
    let at = update::golden::HEADER_LEN + 2 * step_len + 4 * (5 + 64) + 2 + 4 * 5;
    let l = f32::from_le_bytes(drifted[at..at + 4].try_into().unwrap()) + 1e-3;
    drifted[at..at + 4].copy_from_slice(&l.to_le_bytes());
    let got = install(
        &mut flash,
        &mut stored,
        &mut up,
        &with_trace(new.clone(), drifted),
        &public,
        CHUNK,
    );
    assert_eq!(
        got,
        Err(Refusal::Golden(TraceFailure::LogitOutside {
            step: 2,
            index: 5
        }))
    );
    assert_eq!(got.unwrap_err().code(), (18, 2));
    assert_old_model_runs(&mut flash, &factory);
    let mut stored = record::read(&flash).unwrap();

    // A trace for a lidar agent's observation (another shape), and one that is not a trace.
    let mut w = TraceWriter::new(
        InputKind::Observation,
        36,
        28,
        1e-4,
        PolarGoal { r: 1.0, phi: 0.0 },
    );
    w.step(&Odometry::default(), &[0.5; 36], 0, &[0.0; 28])
        .unwrap();
    assert_eq!(
        w.step(&Odometry::default(), &[0.5; 35], 0, &[0.0; 28]),
        Err(TraceFailure::WrongShape)
    );
    for (trace, why) in [
        (w.finish(), TraceFailure::WrongShape),
        (b"not a trace".to_vec(), TraceFailure::Malformed),
    ] {
        let got = install(
            &mut flash,
            &mut stored,
            &mut up,
            &with_trace(new.clone(), trace),
            &public,
            CHUNK,
        );
        assert_eq!(got, Err(Refusal::Golden(why)));
        assert_old_model_runs(&mut flash, &factory);
        stored = record::read(&flash).unwrap();
    }

    // The model's own trace passes.
    let image = install(&mut flash, &mut stored, &mut up, &new, &public, CHUNK).unwrap();
    assert_eq!(image, image_of(&new, 1));
}

#[test]
fn an_image_that_is_not_a_blob_is_refused_by_the_loader() {
    let (mut flash, mut stored, factory, public) = board();
    let mut new = bundle(2, 6, &key(1));
    new.image[0] ^= 0xFF; // the blob's magic
    new.meta.image_sha256 = Sha256::digest(&new.image).into();
    new.resign(&key(1));
    let mut up = Updater::new();
    let got = install(&mut flash, &mut stored, &mut up, &new, &public, CHUNK);
    assert_eq!(got, Err(Refusal::BadModel { code: 2 }));
    assert_old_model_runs(&mut flash, &factory);
}

#[test]
fn chunks_out_of_place_change_nothing_and_name_the_offset_wanted() {
    let (mut flash, stored, _, public) = board();
    let new = bundle(2, 6, &key(1));
    let payload = new.payload();
    let mut up = Updater::new();
    assert_eq!(
        up.chunk(&mut flash, 0, &payload[..10]),
        Err(Refusal::NotStarted)
    );
    up.begin(
        &mut flash,
        &stored,
        &new.metadata(),
        &new.signature,
        &public,
    )
    .unwrap();
    assert_eq!(up.chunk(&mut flash, 0, &payload[..100]), Ok(100));
    // A repeat, a gap, an overrun.
    assert_eq!(
        up.chunk(&mut flash, 0, &payload[..100]),
        Err(Refusal::WrongOffset { expected: 100 })
    );
    assert_eq!(
        up.chunk(&mut flash, 200, &payload[200..300]),
        Err(Refusal::WrongOffset { expected: 100 })
    );
    let too_long = vec![0u8; payload.len()];
    assert_eq!(up.chunk(&mut flash, 100, &too_long), Err(Refusal::Overrun));
    assert_eq!(up.next_offset(), Some(100));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20))]

    /// An update cut off at a random point (the session lost, the host gone): nothing
    /// switches, `finish` says how far it got, the old model keeps running, and the same
    /// bundle sent again resumes at the offset the controller reports.
    #[test]
    fn an_update_cut_off_anywhere_resumes_where_the_controller_says(
        cut in any::<prop::sample::Index>(),
        chunk in 64usize..4096,
    ) {
        let (mut flash, mut stored, factory, public) = board();
        let new = bundle(2, 6, &key(1));
        let payload = new.payload();
        let cut = cut.index(payload.len());
        let mut up = Updater::new();
        let next = rig::stream(
            &mut flash, &stored, &mut up, &new, &payload[..cut], &public, chunk, |_| {},
        )
        .unwrap();
        prop_assert_eq!(up.finish(&mut flash, &mut stored), Err(Refusal::Incomplete { next }));
        // The old model is what runs meanwhile.
        let now = record::read(&flash).unwrap();
        prop_assert_eq!(now.record.active, image_of(&factory, 0));
        prop_assert!(update::holds(&flash, &now.record.active));
        // A new session: the host sends the bundle again and is told where to resume.
        let resume = up
            .begin(&mut flash, &stored, &new.metadata(), &new.signature, &public)
            .unwrap();
        prop_assert_eq!(resume as usize, cut);
        let image = install(&mut flash, &mut stored, &mut up, &new, &public, chunk).unwrap();
        prop_assert_eq!(image, image_of(&new, 1));
        prop_assert_eq!(reboot(&mut flash).active(), image);
    }
}

/// A hostile header's sizes never wrap the step length (on a 32-bit target `input_len` near
/// `u32::MAX` did): the length is `None` and the trace is malformed, not mis-sliced.
#[test]
fn a_step_length_that_overflows_is_none_and_the_trace_malformed() {
    use update::golden::{Trace, HEADER_LEN};
    assert_eq!(Trace::step_len(usize::MAX / 4, 0), None);
    assert_eq!(Trace::step_len(usize::MAX - 4, 0), None);
    assert_eq!(Trace::step_len(0, usize::MAX), None);
    assert_eq!(Trace::step_len(64, 28), Some(4 * (5 + 64 + 28) + 2));
    let model_blob = common::random_blob(&config(), 1, 0.0);
    let model = Model::from_bytes(model_blob.as_bytes()).unwrap();
    let mut trace = golden_trace(&model, 3, 2, 1e-4);
    // input_len = u32::MAX, one step.
    trace[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
    trace[6..8].copy_from_slice(&1u16.to_le_bytes());
    assert!(trace.len() > HEADER_LEN);
    assert_eq!(Trace::parse(&trace).err(), Some(TraceFailure::Malformed));
}
