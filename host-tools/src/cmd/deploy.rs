//! `policy-tools deploy --board B NEW.blob --key KEY --old OLD.blob`: a model update over the
//! link to the firmware under QEMU (issue 26; wire schema 8). The signed bundle is built here:
//! a golden trace of NEW (a few steps of random bottlenecks and odometry through policy-core
//! on the host: the outputs the target must reproduce before it may drive), the metadata
//! (both SHA-256s, the lengths, the security counter) and its Ed25519 signature with `sign`'s
//! key. The firmware (built with `signed-blobs` and the key's public half) boots OLD (signed:
//! OLD.sig beside it) from QEMU's loader; the update streams while it runs and each stage the
//! controller reports is printed. Exit 0: confirmed (and the controller then speaks for NEW,
//! refusing OLD); 2: refused, with the reason (the old model keeps driving), or bad input.

use std::path::{Path, PathBuf};
use std::time::Duration;

use blob_files::read::{load_model, read_blob};
use blob_files::signing::{read_secret_key, sig_path, sign_message};
use clap::Args;
use firmware_bridge::host::UpdateOutcome;
use firmware_bridge::update::golden::{InputKind, TraceWriter};
use firmware_bridge::update::Metadata;
use firmware_bridge::wire::{UpdateReport, UpdateStage};
use firmware_bridge::ModelId;
use hil::deploy::{deploy, Bundle};
use hil::{Board, QemuConfig, Transport};
use policy_core::{Episode, Model, Odometry, PolarGoal};
use seeded::Rng;

#[derive(Args, Debug)]
pub struct DeployArgs {
    /// The QEMU board: mps2-an500 (Cortex-M7) or mps3-an547 (Cortex-M55).
    #[arg(long, value_enum)]
    pub board: Board,
    /// The new model's blob; several are installed one after the other in the same run
    /// (each confirmed before the next is sent).
    #[arg(required = true)]
    pub blobs: Vec<PathBuf>,
    /// The secret key the bundle is signed with (`policy-tools keygen`).
    #[arg(long)]
    pub key: PathBuf,
    /// The model the firmware boots with (its signature at OLD.sig, by the same key).
    #[arg(long)]
    pub old: PathBuf,
    /// Each bundle's security counter, in the blobs' order (default: 1, 2, ...): one below
    /// the installed one is refused (the firmware provisions its first model at 0).
    #[arg(long)]
    pub counter: Vec<u32>,
    /// Steps of the golden trace.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u16).range(1..))]
    pub golden_steps: u16,
    /// How far a logit on the target may be from the host's.
    #[arg(long, default_value_t = 1e-3)]
    pub logit_tol: f32,
    /// The golden trace of this blob instead of NEW's (a test of the refusal: the trace of
    /// another export).
    #[arg(long, hide = true)]
    pub golden_from: Option<PathBuf>,
    /// The signed firmware ELF (default: firmware/target/signed/<triple>/release/navpolicy-firmware).
    #[arg(long)]
    pub firmware: Option<PathBuf>,
    /// The QEMU executable to start.
    #[arg(long, default_value = "qemu-system-arm")]
    pub qemu: PathBuf,
    /// The link: uart (TCP) or lockstep (the firmware's time).
    #[arg(long, value_enum, default_value = "uart")]
    pub link: Transport,
    /// Seconds before the update is given up.
    #[arg(long, default_value_t = 300)]
    pub timeout: u64,
}

fn signed_firmware(board: Board) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../firmware/target/signed")
        .join(board.target_triple())
        .join("release/navpolicy-firmware")
}

/// `steps` steps of `model` on random bottlenecks and odometry, from the goal, as the
/// firmware's `update::golden` checks them.
pub fn golden_trace(model: &Model<'_>, steps: u16, logit_tol: f32) -> Result<Vec<u8>, String> {
    let config = model.config();
    let mut rng = Rng::new(26);
    let goal = PolarGoal { r: 3.0, phi: 0.4 };
    let n = config.bottleneck();
    let mut w = TraceWriter::new(
        InputKind::Bottleneck,
        n,
        config.num_actions,
        logit_tol,
        goal,
    );
    let req = model.requirements();
    let (mut scratch, mut hidden) = (vec![0.0; req.scratch_f32], vec![0.0; req.hidden_f32]);
    let mut episode = Episode::new(config, &mut hidden).map_err(|e| e.to_string())?;
    episode.start(goal).map_err(|e| e.to_string())?;
    for s in 0..steps {
        let input: Vec<f32> = (0..n).map(|_| rng.symmetric(1.0)).collect();
        let odom = Odometry {
            x: 0.1 * f32::from(s),
            y: rng.symmetric(0.2),
            theta: rng.symmetric(0.3),
            v: 0.3,
            w: rng.symmetric(0.5),
        };
        let out = model
            .step_bottleneck(&mut scratch, &mut episode, &input, &odom)
            .map_err(|e| e.to_string())?;
        w.step(&odom, &input, out.action as u16, out.logits())
            .map_err(|e| format!("{e:?}"))?;
    }
    Ok(w.finish())
}

fn print_report(i: usize, total: usize, ms: u32, r: &UpdateReport, last_pct: &mut usize) {
    let Ok((stage, refusal)) = r.decoded() else {
        return;
    };
    match stage {
        UpdateStage::Receiving => {
            let pct = (r.next as usize * 100) / total.max(1);
            if r.next == 0 || pct >= *last_pct + 10 || r.next as usize == total {
                println!(
                    "{ms:>7} ms  receiving: {} of {total} bytes ({pct} %)",
                    r.next
                );
                *last_pct = pct;
            }
        }
        UpdateStage::Refused => {
            if let Some(why) = refusal {
                println!(
                    "update {i} {ms:>7} ms  refused: {why} (detail {})",
                    r.detail
                );
            }
        }
        UpdateStage::Confirmed => {
            println!(
                "update {i} {ms:>7} ms  {stage}: security counter {}",
                r.detail
            )
        }
        _ => println!("update {i} {ms:>7} ms  {stage}"),
    }
}

/// A signed bundle: metadata, signature, image then golden trace.
struct Signed {
    id: ModelId,
    metadata: [u8; firmware_bridge::update::METADATA_LEN],
    signature: [u8; 64],
    payload: Vec<u8>,
    counter: u32,
    trace_len: usize,
}

fn bundle(a: &DeployArgs, blob: &Path, counter: u32) -> Result<Signed, String> {
    let new_buf = read_blob(blob).map_err(|e| e.to_string())?;
    let new_model = load_model(&new_buf, blob).map_err(|e| e.to_string())?;
    let trace = match &a.golden_from {
        Some(p) => {
            let buf = read_blob(p).map_err(|e| e.to_string())?;
            let m = load_model(&buf, p).map_err(|e| e.to_string())?;
            golden_trace(&m, a.golden_steps, a.logit_tol)?
        }
        None => golden_trace(&new_model, a.golden_steps, a.logit_tol)?,
    };
    let image = new_buf.as_bytes();
    let meta = Metadata {
        // ModelId is the SHA-256 of the bytes (identity.rs): the digest the metadata signs.
        image_sha256: *ModelId::of(image).as_bytes(),
        image_len: u32::try_from(image.len()).map_err(|_| "the blob is over 4 GiB")?,
        security_counter: counter,
        trace_sha256: *ModelId::of(&trace).as_bytes(),
        trace_len: trace.len() as u32,
    };
    let key = read_secret_key(&a.key).map_err(|e| e.to_string())?;
    Ok(Signed {
        id: ModelId::of(image),
        metadata: meta.encode(),
        signature: sign_message(&meta.signed_message(), &key),
        payload: [image, &trace].concat(),
        counter,
        trace_len: trace.len(),
    })
}

pub fn run(a: &DeployArgs) -> Result<(), String> {
    let mut signed = Vec::new();
    for (i, blob) in a.blobs.iter().enumerate() {
        let counter = a.counter.get(i).copied().unwrap_or(i as u32 + 1);
        signed.push(bundle(a, blob, counter)?);
    }
    let old_buf = read_blob(&a.old).map_err(|e| e.to_string())?;
    let old_sig =
        host_files::read_input("signature", &sig_path(&a.old)).map_err(|e| e.to_string())?;
    let old_payload = [old_buf.as_bytes(), &old_sig].concat();
    let firmware = a
        .firmware
        .clone()
        .unwrap_or_else(|| signed_firmware(a.board));
    let cfg = QemuConfig {
        qemu: &a.qemu,
        board: a.board,
        firmware: &firmware,
        slot_blob: Some(&old_payload),
        icount: false,
        transport: a.link,
        bench_steps: 0,
        baud: hil::SERIAL_BAUD,
        zones: None,
    };
    let old = ModelId::of(old_buf.as_bytes());
    println!("deploy: {} boots {old}", a.board.machine());
    for (i, b) in signed.iter().enumerate() {
        println!(
            "update {i}: {} ({} bytes with a {}-step golden trace of {} bytes), security counter {}",
            b.id,
            b.payload.len(),
            a.golden_steps,
            b.trace_len,
            b.counter
        );
    }
    let updates: Vec<(ModelId, Bundle<'_>)> = signed
        .iter()
        .map(|b| {
            (
                b.id,
                Bundle {
                    metadata: &b.metadata,
                    signature: &b.signature,
                    payload: &b.payload,
                },
            )
        })
        .collect();
    let mut last_pct = vec![0; signed.len()];
    let runs = deploy(
        &cfg,
        old,
        &updates,
        Duration::from_secs(a.timeout),
        |i, ms, r| {
            let total = signed.get(i).map_or(0, |b| b.payload.len());
            if let Some(pct) = last_pct.get_mut(i) {
                print_report(i, total, ms, r, pct);
            }
        },
    )
    .map_err(|e| e.to_string())?;
    let mut running = old;
    for (i, d) in runs.iter().enumerate() {
        let new = signed.get(i).map(|b| b.id).unwrap_or(running);
        match d.outcome {
            Some(UpdateOutcome::Confirmed { counter }) => {
                println!(
                    "update {i} confirmed: security counter {counter}; the controller now speaks for {new} ({}) and refuses {running} ({})",
                    if d.new_model_accepted { "session opened" } else { "NO SESSION" },
                    if d.old_model_refused { "model mismatch" } else { "NOT REFUSED" },
                );
                if !(d.new_model_accepted && d.old_model_refused) {
                    return Err(format!(
                        "update {i} confirmed, but the link does not show the swap:\n{}",
                        d.console
                    ));
                }
                running = new;
            }
            Some(UpdateOutcome::Refused { reason, detail }) => {
                return Err(format!(
                "update {i} refused: {reason} (detail {detail}); the running model {running} {}",
                if d.old_model_drives {
                    "keeps driving (a goal started its episode)"
                } else {
                    "did NOT start an episode"
                }
            ))
            }
            None => return Err(format!("update {i} had no outcome")),
        }
    }
    Ok(())
}
