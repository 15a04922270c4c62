//! Power lost at any byte of an update (issue 26): the flash stops writing at byte N of the
//! update's writes (the slot's chunks, its erase, the record copies), the board boots again,
//! and it runs either the old model or the new one confirmed, never a half-written one; a
//! boot cut in its own record write boots again the same way.

mod common;
#[path = "update_rig/mod.rs"]
mod rig;

use firmware_bridge::slots::record::{self, UpdateState};
use firmware_bridge::update::{self, Updater};
use rig::*;

/// The bytes a whole update writes (erase counted as one), measured on a clean run.
fn update_cost(factory: &Bundle, new: &Bundle, public: &[u8; 32], chunk: usize) -> usize {
    let (mut flash, mut stored) = provisioned(factory);
    flash.spent = 0;
    install(
        &mut flash,
        &mut stored,
        &mut Updater::new(),
        new,
        public,
        chunk,
    )
    .unwrap();
    flash.spent
}

#[test]
fn fifty_power_cuts_brick_nothing_and_install_nothing_half() {
    let k = key(1);
    let public = k.verifying_key().to_bytes();
    let factory = bundle(1, 5, &k);
    let new = bundle(2, 6, &k);
    let chunk = 1500;
    let total = update_cost(&factory, &new, &public, chunk);
    let mut rng = common::Rng::new(0x26);
    let (mut old, mut confirmed, mut bricked, mut half) = (0, 0, 0, 0);
    // The scenario is the update and then one boot (with its record write), cut at byte N
    // of their writes: 40 random points in the update, 6 in the boot after it, and the
    // last bytes of the two record writes that decide the update (pending, then
    // confirmed), where a cut matters most.
    let record_len = record::RECORD_LEN + 1;
    let mut cuts: Vec<usize> = (0..40).map(|_| rng.below(total)).collect();
    cuts.extend((0..6).map(|_| total + rng.below(record_len)));
    cuts.extend([
        total - 1,
        total - record_len,
        total - record_len - 1,
        total - record_len - 2,
    ]);
    for (i, &cut) in cuts.iter().enumerate() {
        let (mut flash, mut stored) = provisioned(&factory);
        flash.cut_after(cut);
        let got = install(
            &mut flash,
            &mut stored,
            &mut Updater::new(),
            &new,
            &public,
            chunk,
        );
        assert_eq!(got.is_ok(), cut >= total, "cut {cut} of {total}");
        if got.is_ok() {
            // The cut falls in the boot after the update.
            assert!(
                update::boot(&mut flash).is_err(),
                "cut {cut}: the boot finished"
            );
        } else if i % 2 == 1 {
            // Half the time, the first boot after the cut is cut too, in its record write.
            flash.power_on();
            flash.cut_after(rng.below(record_len));
            assert!(
                update::boot(&mut flash).is_err(),
                "cut {cut}: the boot finished"
            );
        }
        flash.power_on();
        let Ok(boot) = update::boot(&mut flash) else {
            bricked += 1;
            continue;
        };
        let r = boot.stored.record;
        if !update::holds(&flash, &r.active) || r.state != UpdateState::Confirmed {
            half += 1;
        } else if r.active == image_of(&factory, 0) && r.installed_counter == 5 {
            old += 1;
        } else if r.active == image_of(&new, 1) && r.installed_counter == 6 {
            confirmed += 1;
        } else {
            half += 1;
        }
        // Whatever runs, the next update still works.
        let mut stored = boot.stored;
        let newer = bundle(3, 7, &k);
        install(
            &mut flash,
            &mut stored,
            &mut Updater::new(),
            &newer,
            &public,
            chunk,
        )
        .unwrap_or_else(|e| panic!("cut {cut}: the next update failed: {e:?}"));
    }
    eprintln!(
        "{} cuts over {total} bytes: {old} old, {confirmed} new confirmed, {bricked} bricked, {half} half-installed",
        cuts.len()
    );
    assert_eq!((bricked, half), (0, 0));
    assert_eq!(old + confirmed, 50);
    // Every cut in the update leaves the old model (its last byte is the confirming
    // record's CRC), every cut after it the new one.
    assert_eq!((old, confirmed), (44, 6));
}

#[test]
fn a_cut_after_the_confirmation_runs_the_new_model_and_a_pending_one_is_reverted() {
    let k = key(1);
    let public = k.verifying_key().to_bytes();
    let factory = bundle(1, 5, &k);
    let new = bundle(2, 6, &k);
    // Confirmed, then the power goes: the new model runs after the boot.
    let (mut flash, mut stored) = provisioned(&factory);
    install(
        &mut flash,
        &mut stored,
        &mut Updater::new(),
        &new,
        &public,
        999,
    )
    .unwrap();
    let boot = reboot(&mut flash);
    assert_eq!(boot.active(), image_of(&new, 1));
    assert_eq!(boot.stored.record.installed_counter, 6);

    // Written and hashed but cut before its golden trace: pending, so the boot reverts it.
    let (mut flash, mut stored) = provisioned(&factory);
    let mut up = Updater::new();
    let payload = new.payload();
    rig::stream(
        &mut flash,
        &stored,
        &mut up,
        &new,
        &payload,
        &public,
        999,
        |_| {},
    )
    .unwrap();
    let pending = up.finish(&mut flash, &mut stored).unwrap();
    assert!(matches!(stored.record.state, UpdateState::Pending { .. }));
    // A second update is refused while one is pending.
    assert_eq!(
        up.begin(
            &mut flash,
            &stored,
            &new.metadata(),
            &new.signature,
            &public
        ),
        Err(update::Refusal::Pending)
    );
    let boot = reboot(&mut flash);
    assert_eq!(boot.reverted, Some(pending.image));
    assert_eq!(boot.active(), image_of(&factory, 0));
    assert_eq!(boot.stored.record.installed_counter, 5);
    assert_eq!(boot.stored.record.state, UpdateState::Confirmed);
}

#[test]
fn every_boot_counts_and_a_cut_boot_does_not() {
    let k = key(1);
    let factory = bundle(1, 5, &k);
    let (mut flash, _) = provisioned(&factory);
    let mut rng = common::Rng::new(7);
    let mut last = 0;
    for _ in 0..20 {
        if rng.chance(0.5) {
            flash.cut_after(rng.below(record::RECORD_LEN));
            assert!(update::boot(&mut flash).is_err());
            flash.power_on();
            assert_eq!(
                record::read(&flash).unwrap().record.boot,
                last,
                "a cut boot counted"
            );
        }
        let boot = update::boot(&mut flash).unwrap();
        assert_eq!(boot.boot_counter(), last + 1);
        last = boot.boot_counter();
    }
}
