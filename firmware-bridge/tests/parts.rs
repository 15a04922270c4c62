//! Bottlenecks in several packets (schema 6): a bottleneck larger than one packet goes
//! through in parts, any loss within the parity's reach changes no bit of what is stepped,
//! more is dropped and counted, and no sequence of parts, however garbled, duplicated or
//! reordered, completes an observation twice or one older than the last.

mod common;

use common::*;
use firmware_bridge::fec;
use firmware_bridge::host::LinkHost;
use firmware_bridge::parts::{Completed, Parts};
use firmware_bridge::reassembly::DropReason;
use firmware_bridge::wire::{
    BottleneckFrame, BottleneckPart, Downlink, FaultCode, WireError, MAX_BOTTLENECK_BYTES,
    MAX_PARTED_BYTES, PARTS_CAPACITY,
};
use firmware_bridge::{Controller, Instant, Workspace};
use policy_core::{AttentionScore, Config, Model, Projector, StepOutput};
use proptest::prelude::*;

/// PAP K=8 over 261 tokens (a ViT/14 with registers): 2,088 values, 8,352 bytes.
fn pap_k8_registers() -> Config {
    test_support::small_agent(
        Projector::PureAttention {
            queries: 8,
            score: AttentionScore::Dot,
        },
        261,
        32,
    )
}

/// What a controller did over one run: every step's output and observation, the counters.
struct Run {
    steps: Vec<(u32, StepOutput)>,
    faults: Vec<FaultCode>,
    recovered: u32,
    dropped: u32,
    missed: u32,
}

/// Drives `ctl` for `frames` observations, one every 333 ms (the decision rate, so each
/// decision has exactly one observation to step on), each as `k` + `m` parts of which those
/// `lost(frame)` names (a bit per part) never arrive; odometry, heartbeat and lidar every
/// 33 ms keep the supervisor content.
fn drive(
    ctl: &mut Controller<'_, '_, '_>,
    scratch: &mut [f32],
    id: ModelId,
    values_of: &dyn Fn(u32) -> Vec<f32>,
    (k, m): (u8, u8),
    frames: u32,
    lost: &dyn Fn(u32) -> u32,
) -> Run {
    let mut host = LinkHost::new();
    let mut wire = host.hello(1, id).unwrap();
    wire.extend(host.goal(1, 4.0, 0.3).unwrap());
    let mut run = Run {
        steps: Vec::new(),
        faults: Vec::new(),
        recovered: 0,
        dropped: 0,
        missed: 0,
    };
    // Up to just after the last frame: decision `frames` is then still in its window.
    for t in 0..=u64::from(frames) * 333 + 60 {
        if t % 33 == 0 {
            wire.extend(host.odometry([0.0; 5]).unwrap());
            wire.extend(host.heartbeat(t as u32).unwrap());
            wire.extend(host.lidar(clear_scan()).unwrap());
        }
        // Frame f leaves the host 50 ms into decision period f.
        if t % 333 == 50 && (t / 333) < u64::from(frames) {
            let f = (t / 333) as u32 + 1;
            let parts = host.bottleneck_parts(f, &values_of(f), k, m).unwrap();
            for (r, p) in parts.iter().enumerate() {
                if lost(f) & (1 << r) == 0 {
                    wire.extend(p);
                }
            }
        }
        let now = Instant::from_millis(t);
        let mut cursor = 0;
        loop {
            let mut ws = Workspace::new(scratch);
            let p = ctl.poll_and_decide(&mut ws, &wire[cursor..], now);
            cursor += p.consumed;
            if let (Some(out), Some(d)) = (p.stepped, p.decided) {
                run.steps.push((d.observation, out));
            }
            if cursor == wire.len() || p.consumed == 0 && !ws.is_spent() {
                break;
            }
        }
        wire.drain(..cursor);
        while let Some(f) = ctl.take_fault() {
            run.faults.push(f);
        }
    }
    let c = ctl.counters();
    (run.recovered, run.dropped, run.missed) = (
        c.observations_recovered,
        c.frames_dropped,
        c.decisions_missed,
    );
    run
}

fn values(config: &Config) -> impl Fn(u32) -> Vec<f32> {
    let n = config.bottleneck();
    move |f| {
        let mut rng = common::Rng::new(u64::from(f) * 7919);
        (0..n).map(|_| rng.symmetric(2.0)).collect()
    }
}

#[test]
fn an_8352_byte_bottleneck_goes_through_in_parts_and_lost_parts_change_no_bit() {
    let config = pap_k8_registers();
    assert_eq!(config.bottleneck() * 4, 8352);
    let blob = random_blob(&config, 3, -30.0);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let id = ModelId::of_model(&model);
    let values_of = values(&config);
    // One packet cannot carry it (what `hil --bottleneck` refused).
    let data: Vec<u8> = values_of(1).iter().flat_map(|v| v.to_le_bytes()).collect();
    let one = Downlink::Bottleneck(BottleneckFrame {
        frame: 1,
        data: &data,
    });
    assert_eq!(
        one.emit(&mut vec![0; 9000]),
        Err(WireError::PayloadTooLarge {
            field: "bottleneck.data",
            len: 8352,
            max: MAX_BOTTLENECK_BYTES
        })
    );
    let runs: Vec<Run> = [
        |_: u32| 0u32,
        |f: u32| (1 << (f % 6)) | (1 << ((f + 3) % 6)),
    ]
    .iter()
    .map(|lost| {
        let (mut scratch, mut hidden) = buffers(&model);
        let mut ctl = controller(&model, &mut hidden);
        drive(&mut ctl, &mut scratch, id, &values_of, (4, 2), 12, lost)
    })
    .collect();
    let (clean, lossy) = (&runs[0], &runs[1]);
    assert_eq!(clean.steps.len(), 12, "{:?}", clean.faults);
    assert_eq!(
        clean.steps, lossy.steps,
        "two parts of six lost: the same bits"
    );
    assert_eq!((clean.recovered, clean.dropped, clean.missed), (0, 0, 0));
    // Each pair of lost parts, (f % 6, (f + 3) % 6), holds a data part (index < 4).
    assert_eq!((lossy.recovered, lossy.dropped, lossy.missed), (12, 0, 0));
}

#[test]
fn more_lost_than_the_parity_restores_drops_the_observation_and_counts_it() {
    let config = pap_k8_registers();
    let blob = random_blob(&config, 3, -30.0);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let (mut scratch, mut hidden) = buffers(&model);
    let mut ctl = controller(&model, &mut hidden);
    let id = ModelId::of_model(&model);
    // Frame 3 loses three parts of 4 + 2; frame 5 loses all six (no trace at all).
    let lost = |f: u32| match f {
        3 => 0b010_101,
        5 => 0b111_111,
        _ => 0,
    };
    let run = drive(
        &mut ctl,
        &mut scratch,
        id,
        &values(&config),
        (4, 2),
        8,
        &lost,
    );
    let ids: Vec<u32> = run.steps.iter().map(|s| s.0).collect();
    assert_eq!(ids, [1, 2, 4, 6, 7, 8]);
    let too_few = FaultCode::frame_dropped(3, DropReason::TooFewParts);
    assert!(run.faults.contains(&too_few), "{:?}", run.faults);
    assert_eq!((run.dropped, run.missed, run.recovered), (1, 2, 0));
}

/// A host's parts of `data` (its length a multiple of 4) in `k` + `m`.
fn cut(frame: u32, data: &[u8], k: u8, m: u8) -> Vec<(BottleneckPart<'static>, Vec<u8>)> {
    let len = BottleneckPart::part_len(data.len(), usize::from(k));
    let n = usize::from(k + m);
    let mut buf = vec![0u8; n * len];
    buf[..data.len()].copy_from_slice(data);
    fec::encode(usize::from(k), usize::from(m), len, &mut buf).unwrap();
    (0..n)
        .map(|r| {
            let head = BottleneckPart {
                frame,
                index: r as u8,
                data_parts: k,
                parity_parts: m,
                len: data.len() as u16,
                data: &[],
            };
            (head, buf[r * len..(r + 1) * len].to_vec())
        })
        .collect()
}

/// A code and a bottleneck it can carry: `(k, m, bytes)`.
fn shape() -> impl Strategy<Value = (u8, u8, Vec<u8>)> {
    (1u8..=12, 0u8..=4)
        .prop_filter("k + m <= 16", |(k, m)| k + m <= 16)
        .prop_flat_map(|(k, m)| {
            // Lengths whose parts fit the buffer and a packet.
            let max_words = (MAX_PARTED_BYTES / 4)
                .min((PARTS_CAPACITY / usize::from(k + m)) * usize::from(k) / 4);
            let max_words = max_words.min(MAX_BOTTLENECK_BYTES * usize::from(k) / 4);
            (
                Just(k),
                Just(m),
                (1..=max_words).prop_flat_map(|w| proptest::collection::vec(any::<u8>(), w * 4)),
            )
        })
}

/// What completed (with its bytes) and what was dropped.
type Fed = (Vec<(Completed, Vec<u8>)>, Vec<(u32, DropReason)>);

/// Feeds `parts[order]` to `p`; returns what completed and what was dropped.
fn feed(p: &mut Parts, parts: &[(BottleneckPart<'static>, Vec<u8>)], order: &[usize]) -> Fed {
    let (mut done, mut dropped) = (Vec::new(), Vec::new());
    for &i in order {
        let (head, data) = &parts[i];
        let part = BottleneckPart { data, ..*head };
        let out = p.on_part(&part);
        dropped.extend(out.dropped);
        if let Some(c) = out.completed {
            done.push((c, p.bytes(c.len).to_vec()));
        }
    }
    (done, dropped)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Any `m` or fewer parts lost, the rest in any order and any of them duplicated: the
    /// observation completes once, bit for bit. More lost: it never completes, and the next
    /// observation's first part drops it as `TooFewParts`.
    #[test]
    fn within_the_parity_it_comes_back_bit_exact_beyond_it_is_dropped(
        (k, m, data) in shape(),
        lost in any::<u16>(),
        order_seed in any::<u64>(),
        dups in proptest::collection::vec(any::<prop::sample::Index>(), 0..4),
    ) {
        let n = usize::from(k + m);
        let parts = cut(7, &data, k, m);
        let lost = lost & ((1u32 << n) - 1) as u16;
        let mut order: Vec<usize> = (0..n).filter(|r| lost & (1 << r) == 0).collect();
        for d in &dups {
            if !order.is_empty() {
                order.push(order[d.index(order.len())]);
            }
        }
        let mut rng = common::Rng::new(order_seed);
        for i in (1..order.len()).rev() {
            order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
        }
        let mut p = Parts::new();
        let (done, dropped) = feed(&mut p, &parts, &order);
        prop_assert!(dropped.is_empty());
        if lost.count_ones() <= u32::from(m) {
            prop_assert_eq!(done.len(), 1);
            prop_assert_eq!(done[0].0.frame, 7);
            prop_assert_eq!(&done[0].1, &data);
            let lost_data = (0..k).filter(|j| lost & (1 << j) != 0).count();
            // It completes at its k-th distinct part: those not in by then are rebuilt too.
            let recovered = done[0].0.recovered;
            prop_assert!(lost_data <= recovered && recovered <= usize::from(m.min(k)));
        } else {
            prop_assert!(done.is_empty());
            let next = cut(8, &data, k, m);
            let (done, dropped) = feed(&mut p, &next, &[0]);
            // An observation none of whose parts arrived left no trace to drop.
            let opened = !order.is_empty();
            let want = if opened { vec![(7, DropReason::TooFewParts)] } else { vec![] };
            prop_assert_eq!(dropped, want);
            prop_assert_eq!(done.len(), usize::from(k == 1));
        }
    }

    /// Parts of a few observations, of changing shapes, garbled (any index, any shape the
    /// wire allows), duplicated and reordered: nothing panics, each observation completes at
    /// most once, and each completed one is newer than the last completed.
    #[test]
    fn garbled_duplicated_reordered_parts_never_complete_twice_or_backwards(
        events in proptest::collection::vec(
            (0u32..6, 1u8..=6, 0u8..=3, 1usize..=64, any::<u8>(), any::<u8>()), 0..200),
    ) {
        let mut p = Parts::new();
        let mut last: Option<u32> = None;
        let mut seen = std::collections::HashSet::new();
        for (frame, k, m, words, index, fill) in events {
            let len = words * 4;
            let part_len = BottleneckPart::part_len(len, usize::from(k));
            let data = vec![fill; part_len];
            let part = BottleneckPart {
                frame,
                index: index % (k + m),
                data_parts: k,
                parity_parts: m,
                len: len as u16,
                data: &data,
            };
            // Only what the wire would pass reaches the assembler.
            let mut buf = vec![0u8; 8300];
            let Ok(n) = Downlink::BottleneckPart(part).emit(&mut buf) else { continue };
            let Ok(Downlink::BottleneckPart(part)) = Downlink::parse(&buf[..n]) else {
                panic!("emitted, not parsed")
            };
            let out = p.on_part(&part);
            if let Some(c) = out.completed {
                prop_assert!(seen.insert(c.frame), "{} completed twice", c.frame);
                prop_assert!(last.is_none_or(|l| c.frame > l), "{} after {:?}", c.frame, last);
                prop_assert_eq!(p.bytes(c.len).len(), len);
                last = Some(c.frame);
            }
        }
    }
}

/// `LinkHost::bottleneck` sends what one packet cannot carry as parts without parity (what
/// `hil --bottleneck` sends for PAP K=8 over 261 tokens), and they assemble bit for bit.
#[test]
fn the_host_cuts_a_bottleneck_too_large_for_one_packet() {
    let config = pap_k8_registers();
    let v = values(&config)(3);
    let bytes = LinkHost::new().bottleneck(3, &v).unwrap();
    let mut p = Parts::new();
    let mut done = None;
    let mut parts = 0;
    for framed in bytes.split_inclusive(|b| *b == 0) {
        let packet = unframe(framed);
        let body = &packet[4..packet.len() - 4];
        let Ok(Downlink::BottleneckPart(part)) = Downlink::parse(body) else {
            panic!("not a part")
        };
        assert_eq!((part.data_parts, part.parity_parts), (2, 0));
        parts += 1;
        done = done.or(p.on_part(&part).completed);
    }
    let done = done.expect("completed");
    assert_eq!(parts, 2);
    let want: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    assert_eq!(p.bytes(done.len), &want[..]);
}
