//! The authenticated link (feature `auth-link`): packets tagged with a pre-shared key; a bad
//! tag is dropped and counted, never acted on; replays within and across sessions are
//! refused. Mutations are re-sealed (CRC recomputed), so only the tag can catch them.

mod common;

use common::*;
use firmware_bridge::auth::{LinkKey, TAG_LEN};
use firmware_bridge::host::LinkHost;
use firmware_bridge::link::{LinkError, Received, Receiver};
use firmware_bridge::wire::{Downlink, Packet, WireError};
use firmware_bridge::{Instant, Mode, Workspace};
use proptest::prelude::*;

const KEY: LinkKey = LinkKey::new([7; 32]);

fn model_id() -> ModelId {
    ModelId::of(b"the model")
}

fn keyed_rx() -> Receiver {
    let mut rx = Receiver::new(model_id());
    rx.set_link_key(KEY, None);
    rx
}

fn keyed_host(key: LinkKey) -> LinkHost {
    let mut host = LinkHost::new();
    host.set_link_key(key);
    host
}

/// A session's packets, each framed: Hello, goal, odometry, heartbeats.
fn session(host: &mut LinkHost, session: u32) -> Vec<Vec<u8>> {
    let mut p = vec![
        host.hello(session, model_id()).unwrap(),
        host.goal(1, 4.0, 0.5).unwrap(),
    ];
    for i in 0..4 {
        p.push(host.odometry([0.1 * i as f32, 0.0, 0.0, 0.2, 0.0]).unwrap());
        p.push(host.heartbeat(i).unwrap());
    }
    p
}

fn outcomes(rx: &mut Receiver, packets: &[Vec<u8>]) -> Vec<Result<u32, LinkError>> {
    let mut out = Vec::new();
    for packet in packets {
        let mut rest: &[u8] = packet;
        while !rest.is_empty() {
            let (n, r) = rx.poll(rest);
            rest = &rest[n..];
            match r {
                Received::Nothing => {}
                Received::Message { seq, .. } => out.push(Ok(seq)),
                Received::Refused(e) => out.push(Err(e)),
            }
        }
    }
    out
}

#[test]
fn a_keyed_session_is_accepted_and_packets_carry_a_tag() {
    let mut host = keyed_host(KEY);
    let packets = session(&mut host, 1);
    let mut rx = keyed_rx();
    let got = outcomes(&mut rx, &packets);
    assert_eq!(got, (0..packets.len() as u32).map(Ok).collect::<Vec<_>>());
    assert_eq!(rx.last_session(), Some(1));
    // The same message without a key is TAG_LEN bytes shorter.
    let plain = LinkHost::new().heartbeat(0).unwrap();
    let tagged = keyed_host(KEY).heartbeat(0).unwrap();
    assert_eq!(unframe(&tagged).len(), unframe(&plain).len() + TAG_LEN);
}

/// A host holding the key could tag two spellings of one message (an over-long varint) under
/// one seq: only the canonical one is accepted, so a message has one byte string and one tag
/// (what a replay check or a dedup by bytes compares).
#[test]
fn a_tagged_over_long_encoding_is_refused_and_the_canonical_one_accepted() {
    let mut host = keyed_host(KEY);
    let mut rx = keyed_rx();
    assert_eq!(
        outcomes(&mut rx, &[host.hello(3, model_id()).unwrap()]),
        vec![Ok(0)]
    );
    let seq = host.next_seq();
    let tagged = |message: &[u8]| {
        let mut packet = vec![0u8; 64];
        let n = Packet::emit_sealed(
            seq,
            &mut packet,
            |out| {
                out[..message.len()].copy_from_slice(message);
                Ok(message.len())
            },
            |body| KEY.tag(3, body),
        )
        .unwrap();
        let mut framed = vec![0u8; 128];
        let m = firmware_bridge::framing::encode(&packet[..n], &mut framed).unwrap();
        framed[..m].to_vec()
    };
    // Heartbeat (variant 6) at host time 5, its time spelled in two bytes.
    assert_eq!(
        outcomes(&mut rx, &[tagged(&[6, 0x85, 0x00])]),
        vec![Err(LinkError::Wire(WireError::NonCanonical { offset: 1 }))]
    );
    assert_eq!(rx.counters().malformed, 1);
    assert_eq!(outcomes(&mut rx, &[tagged(&[6, 5])]), vec![Ok(seq)]);
}

#[test]
fn the_controller_acts_only_on_tagged_packets() {
    with_controller(&cap(), 8, 0.0, |ctl, scratch, id| {
        ctl.set_link_key(KEY, None);
        let mut ws = Workspace::new(scratch);
        // Without the key (CRC fine, no tag): nothing opens, no goal starts.
        let mut plain = LinkHost::new();
        let mut input = plain.hello(1, id).unwrap();
        input.extend(plain.goal(1, 3.0, 0.0).unwrap());
        ctl.poll_and_decide(&mut ws, &input, Instant::from_millis(0));
        assert_eq!(ctl.mode(), Mode::AwaitingGoal);
        assert_eq!(ctl.counters().packets_ok, 0);
        // With it: the goal starts an episode.
        let mut host = keyed_host(KEY);
        let mut input = host.hello(1, id).unwrap();
        input.extend(host.goal(1, 3.0, 0.0).unwrap());
        ctl.poll_and_decide(&mut ws, &input, Instant::from_millis(10));
        assert_eq!(ctl.mode(), Mode::Running);
        assert_eq!(ctl.counters().packets_ok, 2);
        // A Stop (schema 7) is authenticated like the rest: untagged, or tagged with another
        // key, it is not acted on; tagged with the key, it stops the episode.
        let mut ws = Workspace::new(scratch);
        let mut input = plain.stop(1).unwrap();
        let mut other = keyed_host(LinkKey::new([8; 32]));
        other.hello(1, id).unwrap();
        other.goal(1, 3.0, 0.0).unwrap();
        input.extend(other.stop(1).unwrap());
        ctl.poll_and_decide(&mut ws, &input, Instant::from_millis(20));
        assert_eq!(ctl.mode(), Mode::Running);
        assert_eq!(ctl.counters().packets_ok, 2);
        let input = host.stop(1).unwrap();
        ctl.poll_and_decide(&mut ws, &input, Instant::from_millis(30));
        assert_eq!(ctl.mode(), Mode::Stopped);
        assert_eq!(ctl.counters().packets_ok, 3);
    })
}

#[test]
fn a_bad_tag_is_dropped_counted_and_never_acted_on() {
    let mut host = keyed_host(KEY);
    let packets = session(&mut host, 1);
    let mut rx = keyed_rx();
    assert!(outcomes(&mut rx, &packets[..1]).iter().all(|r| r.is_ok()));
    let mut bad_tags = 0;
    for framed in &packets[1..] {
        let packet = unframe(framed);
        // Every bit of seq, message and tag, one at a time, CRC re-sealed.
        for bit in 0..8 * (packet.len() - 4) {
            let mut p = packet.clone();
            p[bit / 8] ^= 1 << (bit % 8);
            let got = outcomes(&mut rx, &[reseal(&p)]);
            assert_eq!(got.len(), 1);
            match got[0] {
                Err(LinkError::BadTag { .. }) => bad_tags += 1,
                Err(LinkError::Wire(_)) => {} // no longer parses: refused before the tag
                ref other => panic!("bit {bit}: {other:?}"),
            }
        }
        // The genuine packet still goes through afterwards: nothing was acted on.
        assert!(outcomes(&mut rx, std::slice::from_ref(framed))[0].is_ok());
    }
    assert!(bad_tags > 1000, "{bad_tags}");
    assert_eq!(rx.counters().bad_tags, bad_tags);
    assert_eq!(rx.counters().packets_ok, packets.len() as u32);
}

#[test]
fn another_key_and_an_unkeyed_hello_for_another_model_change_nothing() {
    let mut rx = keyed_rx();
    let mut host = keyed_host(KEY);
    assert!(outcomes(&mut rx, &session(&mut host, 1))
        .iter()
        .all(|r| r.is_ok()));
    // A host with another key: every packet refused by its tag.
    let mut other = keyed_host(LinkKey::new([8; 32]));
    let got = outcomes(&mut rx, &session(&mut other, 2));
    assert!(
        got.iter()
            .all(|r| matches!(r, Err(LinkError::BadTag { .. }))),
        "{got:?}"
    );
    // Unkeyed, a Hello naming another model would close the link; without a tag it is
    // refused before it is read.
    let mut plain = LinkHost::new();
    let forged = plain.hello(1, ModelId::of(b"another")).unwrap();
    let got = outcomes(&mut rx, &[forged]);
    assert!(matches!(got[..], [Err(_)]), "{got:?}");
    assert!(rx.is_open());
    assert!(outcomes(&mut rx, &[host.heartbeat(99).unwrap()])[0].is_ok());
}

#[test]
fn replays_within_and_across_sessions_are_refused() {
    let mut host = keyed_host(KEY);
    let first = session(&mut host, 1);
    let second = session(&mut host, 2);
    let mut rx = keyed_rx();
    assert!(outcomes(&mut rx, &first).iter().all(|r| r.is_ok()));
    assert!(outcomes(&mut rx, &second).iter().all(|r| r.is_ok()));
    // Session 2 again: stale seqs (its Hello is of the open session, and its seq is old).
    let got = outcomes(&mut rx, &second);
    assert!(
        got.iter()
            .all(|r| matches!(r, Err(LinkError::StaleSeq { .. }))),
        "{got:?}"
    );
    // Session 1 again: its Hello is older than the last opened, the rest fails its tag in
    // session 2.
    let got = outcomes(&mut rx, &first);
    assert_eq!(
        got[0],
        Err(LinkError::StaleSession {
            session: 1,
            last: 2
        })
    );
    assert!(got[1..]
        .iter()
        .all(|r| matches!(r, Err(LinkError::BadTag { .. }))));
    // A restarted controller that kept its last session refuses both recordings whole.
    let mut restarted = Receiver::new(model_id());
    restarted.set_link_key(KEY, Some(2));
    for recording in [&first, &second] {
        assert!(outcomes(&mut restarted, recording)
            .iter()
            .all(|r| r.is_err()));
    }
    let third = session(&mut host, 3);
    assert!(outcomes(&mut restarted, &third).iter().all(|r| r.is_ok()));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// Mutated, duplicated and reordered tagged packets, all re-sealed: whatever is accepted
    /// is a packet the host sent, unchanged, in increasing seq order.
    #[test]
    fn nothing_forged_is_ever_accepted(
        edits in prop::collection::vec((0usize..10, 0usize..200, any::<u8>(), 0u8..4), 1..40),
    ) {
        let mut host = keyed_host(KEY);
        let sent = session(&mut host, 1);
        let originals: Vec<Vec<u8>> = sent.iter().map(|p| unframe(p)).collect();
        let mut stream = vec![sent[0].clone()];
        for (i, at, x, how) in edits {
            let i = 1 + i % (sent.len() - 1);
            let mut p = originals[i].clone();
            match how {
                0 => stream.push(sent[i].clone()), // a duplicate or out of order
                _ => {
                    let at = at % (p.len() - 4);
                    p[at] ^= x.max(1);
                    stream.push(reseal(&p));
                }
            }
        }
        let mut rx = keyed_rx();
        let mut last = None;
        for framed in &stream {
            let mut rest: &[u8] = framed;
            while !rest.is_empty() {
                let (n, r) = rx.poll(rest);
                rest = &rest[n..];
                if let Received::Message { seq, msg } = r {
                    let original = Packet::new_checked(&originals[seq as usize]).unwrap();
                    let (original, _) = original.split_tag().unwrap();
                    prop_assert_eq!(msg, Downlink::parse(original.message()).unwrap());
                    prop_assert!(last.is_none_or(|l| seq > l));
                    last = Some(seq);
                }
            }
        }
    }
}
