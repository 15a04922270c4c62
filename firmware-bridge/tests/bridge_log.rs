//! `host::BridgeLog` replays a recorded downlink through the controller's own receiver and
//! reassembly: the frames it returns are exactly those the controller would have stepped on,
//! and each one it skips is refused or dropped for the controller's reason.

mod common;

use common::*;
use firmware_bridge::host::{BridgeLog, DroppedFrame, LinkHost, LoggedFrame};
use firmware_bridge::link::LinkError;
use firmware_bridge::reassembly::DropReason;
use firmware_bridge::wire::{Downlink, FeatureChunk, Odometry, SCHEMA_VERSION};
use policy_core::{Model, StepError};

fn model_blob() -> policy_core::AlignedBuf {
    random_blob(&pap(), 17, 0.0)
}

#[test]
fn a_log_yields_the_frames_the_controller_would_step_on() {
    let blob = model_blob();
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let c = *model.config();
    let mut rng = Rng::new(5);
    let mut host = LinkHost::new();
    let mut log = Vec::new();
    // Before the Hello: refused, not counted as frames.
    log.extend(host.bottleneck(1, &vec![0.5; c.bottleneck()]).unwrap());
    log.extend(host.hello(3, ModelId::of_model(&model)).unwrap());
    log.extend(host.goal(1, 3.0, 0.2).unwrap());
    log.extend(host.odometry(Odometry::default()).unwrap());
    // Frame 10: whole, in three-token chunks.
    let f10 = random_features(&mut rng, &c);
    log.extend(host.features(10, &f10, c.embed_dim, 3).unwrap());
    // Frame 11: its second chunk lost.
    let f11 = random_features(&mut rng, &c);
    let p11 = host.feature_packets(11, &f11, c.embed_dim, 4).unwrap();
    for (i, p) in p11.iter().enumerate() {
        if i != 1 {
            log.extend(p);
        }
    }
    // Frame 12: a chunk replayed (same seq: stale at the link), then chunk 1 re-sent with a
    // new seq (a duplicate chunk: the frame drops). Chunk 2 was numbered before the re-send:
    // reordered, so stale at the link.
    let f12 = random_features(&mut rng, &c);
    let p12 = host.feature_packets(12, &f12, c.embed_dim, 4).unwrap();
    log.extend(&p12[0]);
    log.extend(&p12[0]);
    log.extend(&p12[1]);
    let e = c.embed_dim * 2;
    let again = Downlink::FeatureChunk(FeatureChunk {
        frame: 12,
        index: 1,
        count: p12.len() as u16,
        data: &f12[4 * e..8 * e],
    });
    log.extend(host.send(&again).unwrap());
    log.extend(&p12[2]);
    // Frame 13: a NaN token (policy-core refuses the chunk).
    let mut f13 = random_features(&mut rng, &c);
    f13[5 * e + 1] = 0x7E;
    log.extend(host.features(13, &f13, c.embed_dim, 4).unwrap());
    // Frame 14: a ragged chunk (a token and a half), then the rest.
    let f14 = random_features(&mut rng, &c);
    let ragged = Downlink::FeatureChunk(FeatureChunk {
        frame: 14,
        index: 0,
        count: 2,
        data: &f14[..e + e / 2],
    });
    let rest = Downlink::FeatureChunk(FeatureChunk {
        frame: 14,
        index: 1,
        count: 2,
        data: &f14[e + e / 2..],
    });
    log.extend(host.send(&ragged).unwrap());
    log.extend(host.send(&rest).unwrap());
    // Frame 15: a bottleneck as sent; 16: one of the wrong length; 17 starts but never ends.
    let b15: Vec<f32> = (0..c.bottleneck()).map(|i| i as f32 * 0.01).collect();
    log.extend(host.bottleneck(15, &b15).unwrap());
    log.extend(host.bottleneck(16, &b15[1..]).unwrap());
    log.extend(&host.feature_packets(17, &f10, c.embed_dim, 4).unwrap()[0]);
    // Line noise, and a Hello for another model (refused; the session stays open).
    log.extend([9, 9, 0]);
    log.extend(host.hello(4, other(ModelId::of_model(&model))).unwrap());

    let read = BridgeLog::read(&log, &model);
    assert_eq!(
        read.frames,
        [
            LoggedFrame::Features {
                frame: 10,
                data: f10
            },
            LoggedFrame::Bottleneck {
                frame: 15,
                values: b15
            },
        ]
    );
    let dropped = |frame, reason, refusal| DroppedFrame {
        frame,
        reason,
        refusal,
    };
    assert_eq!(
        read.dropped,
        [
            dropped(11, DropReason::MissingChunk, None),
            dropped(12, DropReason::DuplicateChunk, None),
            dropped(
                13,
                DropReason::Refused,
                Some(StepError::NonFiniteFeature { token: 5 })
            ),
            dropped(
                14,
                DropReason::Refused,
                Some(StepError::RaggedTokens {
                    len: c.embed_dim + c.embed_dim / 2,
                    embed_dim: c.embed_dim
                })
            ),
            dropped(
                16,
                DropReason::Refused,
                Some(StepError::WrongBottleneck {
                    expected: c.bottleneck(),
                    got: c.bottleneck() - 1
                })
            ),
            dropped(17, DropReason::MissingChunk, None),
        ]
    );
    assert!(matches!(read.refused[0], LinkError::NotOpen));
    assert!(read
        .refused
        .iter()
        .any(|e| matches!(e, LinkError::StaleSeq { .. })));
    assert!(read
        .refused
        .iter()
        .any(|e| matches!(e, LinkError::Framing(_))));
    assert_eq!(
        read.handshake_refusal(),
        Some(LinkError::ModelMismatch {
            got: other(ModelId::of_model(&model)),
            expected: ModelId::of_model(&model)
        })
    );
    assert_eq!(read.counters.refused_before_hello, 2);
    assert_eq!(read.counters.stale_or_duplicate, 2);
    // Hello, goal, odometry.
    assert_eq!(read.other_messages, 3);
}

#[test]
fn a_log_for_another_schema_yields_nothing() {
    let blob = model_blob();
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let mut host = LinkHost::new();
    let hello = Downlink::Hello(firmware_bridge::wire::Hello {
        schema: SCHEMA_VERSION + 1,
        session: 1,
        model_id: ModelId::of_model(&model),
    });
    let mut log = host.send(&hello).unwrap();
    log.extend(
        host.bottleneck(1, &vec![0.0; model.config().bottleneck()])
            .unwrap(),
    );
    let read = BridgeLog::read(&log, &model);
    assert!(read.frames.is_empty());
    assert_eq!(
        read.handshake_refusal(),
        Some(LinkError::SchemaMismatch {
            got: SCHEMA_VERSION + 1,
            expected: SCHEMA_VERSION
        })
    );
    assert_eq!(read.refused[1], LinkError::NotOpen);
}
