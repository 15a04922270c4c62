//! `policy-tools soak` (issue 26 item 6; `scripts/soak.sh MINUTES`): the signed firmware
//! under QEMU for MINUTES of repeated sessions over a faulty downlink, with two model updates
//! streamed over the same link while the old model drives (see `hil::soak`): the first, of
//! `--update`, is signed with security counter 1 and must be confirmed; the second, of the
//! boot blob with counter 2, carries a golden trace whose action the model does not take and
//! must be refused, the model the first installed driving on. Exit 0 every check held, 1 a
//! check failed, 2 bad input.

use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Args;
use ed25519_dalek::{Signer, SigningKey};
use firmware_bridge::host::{LinkHost, UpdateOutcome};
use firmware_bridge::update::golden::{InputKind, TraceWriter};
use firmware_bridge::update::Metadata;
use firmware_bridge::wire::UpdateRefusal;
use firmware_bridge::ModelId;
use link_model::{FaultRates, LineSpec};
use policy_core::{AlignedBuf, Episode, Model, Odometry, PolarGoal};
use seeded::Rng;
use sha2::{Digest, Sha256};

use blob_files::signing::read_secret_key;
use hil::soak::{soak, SoakOptions, UpdatePlan};
use hil::{Board, QemuConfig, Transport};
use host_files::write_atomic;

#[derive(Args, Debug)]
pub struct SoakArgs {
    /// How long to run, in minutes of the host's time (the run goes on until both updates
    /// have an outcome and the session under way has ended, 10 minutes more at most).
    #[arg(long, default_value_t = 2.0)]
    pub minutes: f64,
    /// The QEMU board (the signed firmware is built for mps2-an500).
    #[arg(long, value_enum, default_value = "mps2-an500")]
    pub board: Board,
    /// The signed firmware ELF (default: firmware/target/signed/<triple>/release/navpolicy-firmware,
    /// scripts/test.sh's `signed firmware` build).
    #[arg(long)]
    pub firmware: Option<PathBuf>,
    /// The blob the firmware boots with, placed in slot 0 with its signature.
    #[arg(long, default_value = "target/demo/demo.blob")]
    pub blob: PathBuf,
    /// The boot blob's detached signature (`policy-tools sign`).
    #[arg(long, default_value = "target/signed/demo.blob.sig")]
    pub signature: PathBuf,
    /// The secret key the firmware's public key belongs to: signs the updates.
    #[arg(long, default_value = "target/signed/test.key")]
    pub key: PathBuf,
    /// The model the first update installs.
    #[arg(long, default_value = "target/demo/demo-int8.blob")]
    pub update: PathBuf,
    /// Per-packet faults on the downlink (link-model's spec: drop, corrupt, duplicate,
    /// reorder, delay, garbage).
    #[arg(
        long,
        default_value = "drop=0.01,corrupt=0.01,duplicate=0.01,reorder=0.01,delay=0.005,garbage=0.01"
    )]
    pub faults: String,
    /// The downlink's line (link-model's spec: ber, burst and gap in packets, Gilbert-Elliott).
    #[arg(long, default_value = "ber=1e-6,burst=4,gap=400")]
    pub line: String,
    /// Frames per session (an episode; the policy's stop action may end it sooner).
    #[arg(long, default_value_t = 12)]
    pub frames_per_session: usize,
    /// Sessions before the first update, and between an update's outcome and the next.
    #[arg(long, default_value_t = 1)]
    pub sessions_between_updates: usize,
    /// The seed of the faults and the frames.
    #[arg(long, default_value_t = 26)]
    pub seed: u64,
    /// The QEMU executable.
    #[arg(long, default_value = "qemu-system-arm")]
    pub qemu: PathBuf,
    /// Also write the report as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Steps of a golden trace, and the logit tolerance (the host's kernels against the
/// target's: the hil tests see them agree far closer).
const GOLDEN_STEPS: usize = 4;
const GOLDEN_TOL: f32 = 0.05;
/// A golden step whose best two logits are closer than this could flip its action on
/// rounding: the trace is drawn again from the next seed.
const GOLDEN_MARGIN: f32 = 0.5;

/// A golden trace of `model` on random bottlenecks, every step's action clear of the next
/// best by [`GOLDEN_MARGIN`]; with `wrong`, step 1's action is one the model does not take.
fn golden(model: &Model<'_>, wrong: bool) -> Result<Vec<u8>, String> {
    let c = model.config();
    let goal = PolarGoal { r: 3.0, phi: 0.3 };
    let req = model.requirements();
    for seed in 0..200u64 {
        let mut rng = Rng::new(0x601D_0000 + seed);
        let mut w = TraceWriter::new(
            InputKind::Bottleneck,
            c.bottleneck(),
            c.num_actions,
            GOLDEN_TOL,
            goal,
        );
        let (mut scratch, mut hidden) = (vec![0.0; req.scratch_f32], vec![0.0; req.hidden_f32]);
        let mut episode = Episode::new(c, &mut hidden).map_err(|e| e.to_string())?;
        episode.start(goal).map_err(|e| e.to_string())?;
        let mut clear = true;
        for s in 0..GOLDEN_STEPS {
            let input: Vec<f32> = (0..c.bottleneck()).map(|_| rng.symmetric(1.0)).collect();
            let odom = Odometry {
                x: 0.1 * s as f32,
                y: 0.0,
                theta: 0.0,
                v: 0.2,
                w: 0.0,
            };
            let out = model
                .step_bottleneck(&mut scratch, &mut episode, &input, &odom)
                .map_err(|e| e.to_string())?;
            let mut l = out.logits().to_vec();
            l.sort_by(|a, b| b.total_cmp(a));
            clear &= l.len() < 2 || l[0] - l[1] > GOLDEN_MARGIN;
            let mut action = out.action as u16;
            if wrong && s == 1 {
                action = (action + 1) % c.num_actions as u16;
            }
            w.step(&odom, &input, action, out.logits())
                .map_err(|e| format!("golden trace: {e:?}"))?;
        }
        if clear || wrong {
            return Ok(w.finish());
        }
    }
    Err("no golden trace with clear actions in 200 seeds".to_string())
}

/// `image`'s update with security counter `counter`, its golden trace (`wrong`: one that
/// must fail), signed with `key`.
fn plan(
    name: &str,
    image: &[u8],
    counter: u32,
    wrong: bool,
    key: &SigningKey,
    expect: UpdateOutcome,
) -> Result<UpdatePlan, String> {
    let buf = AlignedBuf::from_bytes(image);
    let model = Model::from_bytes(buf.as_bytes()).map_err(|e| format!("{name}: {e}"))?;
    let trace = golden(&model, wrong)?;
    let meta = Metadata {
        image_sha256: Sha256::digest(image).into(),
        image_len: image.len() as u32,
        security_counter: counter,
        trace_sha256: Sha256::digest(&trace).into(),
        trace_len: trace.len() as u32,
    };
    Ok(UpdatePlan {
        name: name.to_string(),
        metadata: meta.encode().to_vec(),
        signature: key.sign(&meta.signed_message()).to_bytes().to_vec(),
        payload: [image, &trace].concat(),
        model_id: ModelId::of(image),
        expect,
    })
}

fn read(path: &Path) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))
}

pub fn run(a: &SoakArgs) -> Result<bool, String> {
    let rates = FaultRates::parse(&a.faults).map_err(|e| e.to_string())?;
    let line = LineSpec::parse(&a.line).map_err(|e| e.to_string())?;
    let firmware = a.firmware.clone().unwrap_or_else(|| {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../firmware/target/signed")
            .join(a.board.target_triple())
            .join("release/navpolicy-firmware")
    });
    let blob = read(&a.blob)?;
    let sig = read(&a.signature)?;
    let new = read(&a.update)?;
    let key = read_secret_key(&a.key).map_err(|e| e.to_string())?;
    let boot = AlignedBuf::from_bytes(&blob);
    let model =
        Model::from_bytes(boot.as_bytes()).map_err(|e| format!("{}: {e}", a.blob.display()))?;
    let updates = vec![
        plan(
            "install (counter 1)",
            &new,
            1,
            false,
            &key,
            UpdateOutcome::Confirmed { counter: 1 },
        )?,
        plan(
            "failing golden trace (counter 2)",
            &blob,
            2,
            true,
            &key,
            UpdateOutcome::Refused {
                reason: UpdateRefusal::TraceActionDiffers,
                detail: 0,
            },
        )?,
    ];
    let payload = [blob.as_slice(), &sig].concat();
    let cfg = QemuConfig {
        qemu: &a.qemu,
        board: a.board,
        firmware: &firmware,
        slot_blob: Some(&payload),
        icount: true,
        transport: Transport::Lockstep,
        bench_steps: 0,
        baud: hil::SERIAL_BAUD,
        zones: None,
    };
    let opts = SoakOptions {
        duration: Duration::from_secs_f64(a.minutes.max(0.0) * 60.0),
        overtime: Duration::from_secs(600),
        frames_per_session: a.frames_per_session,
        tokens_per_chunk: LinkHost::max_tokens_per_chunk(model.config().embed_dim),
        rates,
        line,
        seed: a.seed,
        updates,
        sessions_before_update: a.sessions_between_updates,
        step_timeout_ms: 3000,
        progress: Some(Duration::from_secs(10)),
    };
    eprintln!(
        "soak: {} on {} for {} min, faults {}, line {}",
        firmware.display(),
        a.board.machine(),
        a.minutes,
        a.faults,
        a.line
    );
    let report = soak(&cfg, &model, &opts).map_err(|e| e.to_string())?;
    let j = report.json();
    println!(
        "{}",
        serde_json::to_string_pretty(&j).map_err(|e| e.to_string())?
    );
    if let Some(path) = &a.json {
        let text = serde_json::to_string_pretty(&j).map_err(|e| e.to_string())?;
        write_atomic(path, text.as_bytes()).map_err(|e| e.to_string())?;
    }
    let failures = report.failures();
    for f in &failures {
        eprintln!("soak FAILED: {f}");
    }
    if failures.is_empty() {
        eprintln!("soak passed");
    } else {
        eprintln!("console:\n{}", report.console);
    }
    Ok(failures.is_empty())
}
