//! The fuzz targets. Each takes any bytes; each panics only on a bug.

use std::path::PathBuf;
use std::sync::OnceLock;

use firmware_bridge::control::UPLINK_FRAMED;
use firmware_bridge::framing::decode_in_place;
use firmware_bridge::parts::Parts;
use firmware_bridge::supervisor::Limits;
use firmware_bridge::wire::{
    Downlink, Uplink, MAX_UPDATE_CHUNK_BYTES, UPDATE_METADATA_LEN, UPDATE_SIGNATURE_LEN,
};
use firmware_bridge::{
    Controller, Decision, Instant, ModelId, SupervisorConfig, UpdateMsg, Workspace,
};
use policy_core::blob::{
    align_up, entry_offset, header_size, Dtype, CHECKSUM_START, FORMAT_VERSION, MAGIC,
};
use policy_core::checksum::crc32;
use policy_core::{AlignedBuf, Episode, Features, Model, Odometry, PolarGoal};

/// Models whose buffers would exceed this many f32 are loaded but not stepped.
const MAX_STEP_F32: usize = 1 << 22;

/// `bytes` with the header's size and CRC made to match, so that a mutation reaches the
/// config and tensor checks instead of stopping at the checksum.
pub fn resealed_blob(bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    if b.len() >= CHECKSUM_START && b.len() <= u32::MAX as usize {
        b[..8].copy_from_slice(&MAGIC);
        b[8..10].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
        let len = b.len() as u32;
        b[12..16].copy_from_slice(&len.to_le_bytes());
        let crc = crc32(&b[CHECKSUM_START..]);
        b[16..20].copy_from_slice(&crc.to_le_bytes());
    }
    b
}

/// Loads `data` as a blob, as given and re-sealed; steps any model that loads, after checking
/// that it is in the spec's one canonical layout.
pub fn blob(data: &[u8]) {
    for bytes in [data.to_vec(), resealed_blob(data)] {
        let aligned = AlignedBuf::from_bytes(&bytes);
        if let Ok(model) = Model::from_bytes(aligned.as_bytes()) {
            assert_canonical(&model);
            step_model(&model, data);
        }
    }
}

/// The spec's layout rules (weights/README.md, "One canonical byte string per model"),
/// checked from the bytes alone: entries in the config's order, each tensor at the previous
/// end rounded up to 64, zero padding (int8's and int8q's before their scales too), int8 codes
/// in -127..=127, each dtype in a version that has it, nothing after the last tensor's padding.
fn assert_canonical(model: &Model<'_>) {
    let b = model.bytes();
    let specs = model.tensor_table();
    let word = |at: usize| u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]]) as usize;
    let mut end = header_size(specs.as_slice().len());
    for (i, spec) in specs.as_slice().iter().enumerate() {
        let at = entry_offset(i);
        assert_eq!(
            u16::from_le_bytes([b[at], b[at + 1]]),
            spec.id.0,
            "entry {i}"
        );
        let (offset, len) = (word(at + 12), word(at + 16));
        assert_eq!(offset, align_up(end), "{} starts off the layout", spec.id);
        assert!(
            b[end..offset].iter().all(|&x| x == 0),
            "padding before {}",
            spec.id
        );
        assert!(
            model.format_version() >= spec.dtype.since_version(),
            "{} is {} in a version-{} blob",
            spec.id,
            spec.dtype,
            model.format_version()
        );
        if spec.dtype.is_int8() {
            let n = spec.rows * spec.cols;
            let pad = &b[offset + n..offset + Dtype::i8_scales_at(n)];
            assert!(pad.iter().all(|&x| x == 0), "int8 padding of {}", spec.id);
            let codes = &b[offset..offset + n];
            assert!(!codes.contains(&0x80), "int8 code -128 in {}", spec.id);
        }
        end = offset + len;
    }
    assert_eq!(b.len(), align_up(end), "the blob's end");
    assert!(b[end..].iter().all(|&x| x == 0), "final padding");
}

/// A few steps with features and odometry drawn from `data`: streamed frames, and the
/// bottleneck path. Every error is fine; a panic or a non-finite output is not.
fn step_model(model: &Model<'_>, data: &[u8]) {
    let c = *model.config();
    let req = model.requirements();
    let frame_len = c.tokens.saturating_mul(c.embed_dim);
    if req.scratch_f32.max(req.hidden_f32).max(frame_len) > MAX_STEP_F32 {
        return;
    }
    let _ = ModelId::of_model(model);
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let Ok(mut episode) = Episode::new(&c, &mut hidden) else {
        return;
    };
    let _ = episode.start(PolarGoal { r: 3.0, phi: 0.5 });
    let value = |i: usize| {
        let b = data.get(i % data.len().max(1)).copied().unwrap_or(0);
        (b as f32 - 128.0) / 32.0
    };
    let frame: Vec<f32> = (0..frame_len).map(value).collect();
    for t in 0..3 {
        let odom = Odometry {
            x: 0.3 * t as f32,
            y: value(t),
            theta: 0.1,
            v: 0.4,
            w: value(t + 1),
        };
        let Ok(mut f) = model.begin_frame(&mut scratch) else {
            return;
        };
        let mut ok = true;
        for token in frame.chunks(c.embed_dim.max(1)) {
            ok &= f.push(Features::F32(token)).is_ok();
        }
        if ok {
            if let Ok(out) = f.step(&mut episode, &odom) {
                assert!(out.velocity.0.is_finite() && out.velocity.1.is_finite());
                assert!(out.action < c.num_actions, "action {}", out.action);
            }
        }
        let bottleneck: Vec<f32> = (0..c.bottleneck().min(MAX_STEP_F32)).map(value).collect();
        let _ = model.step_bottleneck(&mut scratch, &mut episode, &bottleneck, &odom);
    }
}

/// A real session: the bytes a host sends for a small model, one framed packet each.
struct Session {
    blob: AlignedBuf,
    packets: Vec<Vec<u8>>,
}

fn session() -> &'static Session {
    static SESSION: OnceLock<Session> = OnceLock::new();
    SESSION.get_or_init(|| {
        let config = crate::seeds::link_config();
        let blob = AlignedBuf::from_bytes(&seeded::random_blob(&config, 21, &seeded::Init::FAN_IN));
        let model = Model::from_bytes(blob.as_bytes()).expect("the session's model loads");
        let packets = crate::seeds::record_session(&model, 22);
        Session { blob, packets }
    })
}

/// Applies the edit script `data` to a recorded session (byte edits re-seal the CRC unless
/// the op says not to; packets dropped, duplicated, swapped, truncated) and feeds the result
/// to a controller, polling at the control rate, through the split API (`poll`, then
/// `decide` on what it says is due, after a forged decision it must refuse) or the
/// synchronous one, as the script's first byte picks. The command must stay finite and
/// within the limits whatever arrives, no observation id steps twice or out of order, and the
/// status it reports must decode on the host as it was.
pub fn link(data: &[u8]) {
    let split = data.first().is_some_and(|b| b & 1 == 1);
    let mut last_stepped: Option<u32> = None;
    let mut last_session = 0;
    let mut out = vec![0u8; UPLINK_FRAMED];
    let s = session();
    let model = Model::from_bytes(s.blob.as_bytes()).expect("the session's model loads");
    let stream = crate::mutate::edit_session(&s.packets, data);
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let config = SupervisorConfig::default();
    let limits: Limits = config.limits;
    let mut ctl = Controller::new(&model, &mut hidden, config).expect("controller");
    let mut now = 0u64;
    for packet in &stream {
        let mut rest: &[u8] = packet;
        let mut idle = 0;
        while idle < 4 {
            let mut ws = Workspace::new(&mut scratch);
            let at = Instant::from_millis(now);
            let (p, stepped) = if split {
                let p = ctl.poll(&mut ws, rest, at);
                let stepped = p.due.and_then(|d| {
                    // A decision for another observation than the one held never steps.
                    let forged = Decision {
                        observation: d.observation.wrapping_add(1),
                        ..d
                    };
                    assert!(
                        ctl.decide(&mut ws, &forged, at).is_none(),
                        "forged decision"
                    );
                    ctl.decide(&mut ws, &d, at).map(|_| d.observation)
                });
                (p, stepped)
            } else {
                let p = ctl.poll_and_decide(&mut ws, rest, at);
                (p, p.decided.map(|d| d.observation))
            };
            // A new session restarts the observation ids.
            let session = ctl.status().session;
            if session != last_session {
                (last_session, last_stepped) = (session, None);
            }
            if let Some(id) = stepped {
                if let Some(last) = last_stepped {
                    assert!(
                        (id.wrapping_sub(last) as i32) > 0,
                        "stepped {id} after {last}"
                    );
                }
                last_stepped = Some(id);
            }
            now += 5;
            let (v, w) = (p.command.v, p.command.w);
            assert!(v.is_finite() && w.is_finite(), "command {v} {w}");
            assert!(v <= limits.v_max && v >= -limits.v_reverse_max, "v {v}");
            assert!(w.abs() <= limits.w_max, "w {w}");
            rest = rest.get(p.consumed..).unwrap_or(&[]);
            if rest.is_empty() {
                break;
            }
            if p.consumed == 0 {
                idle += 1;
            }
            while ctl.take_fault().is_some() {}
            // Update messages (schema 8) wait until taken: take them, as the firmware does,
            // and they are whole and within their sizes.
            match ctl.take_update() {
                Some(UpdateMsg::Begin {
                    metadata,
                    signature,
                }) => assert_eq!(
                    (metadata.len(), signature.len()),
                    (UPDATE_METADATA_LEN, UPDATE_SIGNATURE_LEN)
                ),
                Some(UpdateMsg::Chunk { data, .. }) => {
                    assert!(!data.is_empty() && data.len() <= MAX_UPDATE_CHUNK_BYTES)
                }
                Some(UpdateMsg::Finish) | None => {}
            }
        }
        let status = ctl.status();
        let n = ctl
            .encode_uplink(&Uplink::Status(status), &mut out)
            .expect("a status encodes");
        let mut framed = out[..n.saturating_sub(1)].to_vec();
        let len = decode_in_place(&mut framed).expect("the uplink unframes");
        let (_, back) = firmware_bridge::encoder::parse_uplink(&framed[..len]).expect("decodes");
        assert_eq!(back, Uplink::Status(status));
    }
}

/// The bottleneck-part assembler (schema 6, `firmware_bridge::parts`) and its erasure
/// decoder on a stream of message bodies, each behind a u16 LE length; whatever parses as a
/// `BottleneckPart` goes in. Nothing panics, an observation completes at most once and only
/// one newer than the last completed (so the controller can never step one twice or
/// backwards), and it completes with the length its parts announced.
pub fn parts(data: &[u8]) {
    let mut parts = Box::new(Parts::new());
    let mut last: Option<u32> = None;
    let mut rest = data;
    while let [a, b, tail @ ..] = rest {
        let n = usize::from(u16::from_le_bytes([*a, *b])).min(tail.len());
        let (body, next) = tail.split_at(n);
        rest = next;
        let Ok(Downlink::BottleneckPart(p)) = Downlink::parse(body) else {
            continue;
        };
        if let Some(c) = parts.on_part(&p).completed {
            if let Some(l) = last {
                assert!(
                    (c.frame.wrapping_sub(l) as i32) > 0,
                    "{} after {l}",
                    c.frame
                );
            }
            assert_eq!(c.len, usize::from(p.len), "completed length");
            assert_eq!(parts.bytes(c.len).len(), c.len);
            last = Some(c.frame);
        }
    }
}

fn scratch_file(ext: &str) -> PathBuf {
    let thread = format!("{:?}", std::thread::current().id());
    let thread: String = thread.chars().filter(char::is_ascii_digit).collect();
    // A RAM disk where there is one: each input is written once.
    let shm = std::path::Path::new("/dev/shm");
    let dir = if shm.is_dir() {
        shm.to_path_buf()
    } else {
        std::env::temp_dir()
    };
    dir.join(format!(
        "navpolicy-fuzz-{}-{thread}.{ext}",
        std::process::id()
    ))
}

/// Reads `data[1..]` as a trainer checkpoint (`.safetensors` or, by `data[0]`, a PyTorch
/// `.pt` zip), then checks it against a fixture's layout and quantises it if it fits.
pub fn checkpoint(data: &[u8]) {
    let Some((&kind, bytes)) = data.split_first() else {
        return;
    };
    let ext = if kind & 1 == 0 { "safetensors" } else { "pt" };
    let path = scratch_file(ext);
    if std::fs::write(&path, bytes).is_err() {
        return;
    }
    let loaded = checkpoint_import::trainer_checkpoint::Checkpoint::load(&path);
    let _ = std::fs::remove_file(&path);
    let Ok(ckpt) = loaded else {
        return;
    };
    let specs = crate::seeds::specs();
    let spec = &specs[(kind as usize >> 1) % specs.len()];
    if ckpt.check(spec).is_ok() {
        if let Ok(q) = quantize::quantize(spec, &ckpt) {
            let aligned = AlignedBuf::from_bytes(&q.blob);
            assert!(
                Model::from_bytes(aligned.as_bytes()).is_ok(),
                "quantize wrote a blob policy-core refuses"
            );
        }
    }
}

/// Parses `data[1..]` as a trainer trace for the fixture config `data[0]` picks.
pub fn trace(data: &[u8]) {
    let Some((&kind, bytes)) = data.split_first() else {
        return;
    };
    let specs = crate::seeds::specs();
    let spec = &specs[kind as usize % specs.len()];
    let dims = trace_parity::trace::TraceDims::of(&spec.config);
    let _ = trace_parity::trace::Trace::parse(bytes, &dims);
}
