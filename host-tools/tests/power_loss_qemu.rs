//! Power loss under QEMU (issue 26): the signed firmware (mps2-an500) takes an update over its
//! UART while the host, at random moments of it, stops QEMU through its monitor, saves the
//! board's whole "mps.ram" (header, both slots, both record copies: what would survive a power
//! cut on a board whose slots are flash) and lets it run on. Each saved image is then booted in
//! a fresh QEMU, loaded back where it was: the firmware must boot the old model (slot 0,
//! counter 0) or the new one confirmed (slot 1, its counter), never anything half-installed
//! (it stops with "does not hold" if the record names an image its slot does not hold). Cuts
//! taken after the controller reported `Confirmed` must boot the new model; cuts taken before
//! `Verified`, the old one. `NAVPOLICY_POWER_CUTS` sets the count (default 50, the issue's
//! floor).

mod common;

use std::io::{BufReader, Read, Write};
use std::net::TcpListener;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use blob_files::signing::{read_secret_key, sign_message};
use common::{ready, root, tmp};
use firmware_bridge::host::{LinkHost, UpdateOutcome, UpdateSender, UplinkReader};
use firmware_bridge::update::golden::{InputKind, TraceWriter};
use firmware_bridge::update::Metadata;
use firmware_bridge::wire::{UpdateStage, Uplink};
use firmware_bridge::ModelId;
use policy_core::{AlignedBuf, Episode, Model, Odometry, PolarGoal};
use test_support::{random_blob, Init, Rng};

const RAM: u64 = 0x6000_0000;
const RAM_BYTES: usize = 16 << 20;

fn firmware() -> PathBuf {
    root().join("firmware/target/signed/thumbv7em-none-eabihf/release/navpolicy-firmware")
}

fn signed(name: &str) -> PathBuf {
    root().join("target/signed").join(name)
}

/// QEMU with its stdout and stderr collected.
struct Qemu {
    child: Child,
    console: Arc<Mutex<String>>,
}

impl Drop for Qemu {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Qemu {
    fn start(image: &Path, extra: &[String]) -> Qemu {
        let mut child = Command::new("qemu-system-arm")
            .args(["-M", "mps2-an500", "-nographic"])
            .args(["-semihosting-config", "enable=on,target=native"])
            .args(extra)
            .arg("-kernel")
            .arg(firmware())
            .arg("-device")
            .arg(format!("loader,file={},addr={RAM:#x}", image.display()))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("qemu starts");
        let console = Arc::new(Mutex::new(String::new()));
        for pipe in [
            child
                .stdout
                .take()
                .map(|p| Box::new(p) as Box<dyn Read + Send>),
            child
                .stderr
                .take()
                .map(|p| Box::new(p) as Box<dyn Read + Send>),
        ]
        .into_iter()
        .flatten()
        {
            let console = Arc::clone(&console);
            std::thread::spawn(move || {
                let mut pipe = pipe;
                let mut buf = [0u8; 4096];
                while let Ok(n) = pipe.read(&mut buf) {
                    if n == 0 {
                        break;
                    }
                    console
                        .lock()
                        .unwrap()
                        .push_str(&String::from_utf8_lossy(&buf[..n]));
                }
            });
        }
        Qemu { child, console }
    }

    fn console(&self) -> String {
        self.console.lock().unwrap().clone()
    }

    /// Waits until the console has a line starting with one of `prefixes`; returns it.
    fn line(&mut self, prefixes: &[&str], timeout: Duration) -> Option<String> {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            let c = self.console();
            if let Some(l) = c
                .lines()
                .find(|l| prefixes.iter().any(|p| l.starts_with(p)))
            {
                return Some(l.to_string());
            }
            if self.child.try_wait().ok().flatten().is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

/// QEMU's human monitor on a Unix socket.
struct Monitor(BufReader<UnixStream>);

impl Monitor {
    fn connect(path: &Path) -> Monitor {
        let until = Instant::now() + Duration::from_secs(10);
        loop {
            if let Ok(s) = UnixStream::connect(path) {
                let mut m = Monitor(BufReader::new(s));
                m.prompt();
                return m;
            }
            assert!(Instant::now() < until, "no monitor at {}", path.display());
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Reads up to the next "(qemu) " prompt.
    fn prompt(&mut self) {
        let mut seen = Vec::new();
        let mut b = [0u8; 1];
        while !seen.ends_with(b"(qemu) ") {
            self.0.read_exact(&mut b).expect("monitor");
            seen.push(b[0]);
        }
    }

    fn cmd(&mut self, c: &str) {
        self.0
            .get_mut()
            .write_all(format!("{c}\n").as_bytes())
            .unwrap();
        self.prompt();
    }
}

/// The golden trace of `model` as deploy builds it: random bottlenecks and odometry.
fn golden(model: &Model<'_>) -> Vec<u8> {
    let c = model.config();
    let goal = PolarGoal { r: 3.0, phi: 0.4 };
    let mut w = TraceWriter::new(
        InputKind::Bottleneck,
        c.bottleneck(),
        c.num_actions,
        1e-3,
        goal,
    );
    let req = model.requirements();
    let (mut scratch, mut hidden) = (vec![0.0; req.scratch_f32], vec![0.0; req.hidden_f32]);
    let mut ep = Episode::new(c, &mut hidden).unwrap();
    ep.start(goal).unwrap();
    let mut rng = Rng::new(5);
    for s in 0..4 {
        let input: Vec<f32> = (0..c.bottleneck()).map(|_| rng.symmetric(1.0)).collect();
        let odom = Odometry {
            x: 0.1 * s as f32,
            ..Odometry::default()
        };
        let out = model
            .step_bottleneck(&mut scratch, &mut ep, &input, &odom)
            .unwrap();
        w.step(&odom, &input, out.action as u16, out.logits())
            .unwrap();
    }
    w.finish()
}

/// A saved image, and what the host had heard when it was taken.
struct Cut {
    path: PathBuf,
    acked: u32,
    stage: Option<UpdateStage>,
}

#[test]
fn power_cuts_at_random_moments_of_an_update_leave_the_old_model_or_the_new_confirmed() {
    let needed = [
        firmware(),
        root().join("target/demo/demo.blob"),
        signed("test.key"),
        signed("demo.blob.sig"),
    ];
    if !ready(
        "power_loss_qemu",
        &needed,
        "scripts/test.sh builds the signed firmware",
    ) {
        return;
    }
    let cuts: usize = std::env::var("NAVPOLICY_POWER_CUTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(50);
    let demo = std::fs::read(root().join("target/demo/demo.blob")).unwrap();
    let sig = std::fs::read(signed("demo.blob.sig")).unwrap();
    let image = tmp("power_loss_qemu", "factory.img");
    std::fs::write(
        &image,
        hil::slot_image(&[demo.as_slice(), &sig].concat(), 0, hil::Transport::Uart),
    )
    .unwrap();
    // The new model: a random blob of the demo's shape, counter 2.
    let demo_buf = AlignedBuf::from_bytes(&demo);
    let config = *Model::from_bytes(demo_buf.as_bytes()).unwrap().config();
    let init = Init {
        f16_gain: 2.0,
        f32_bound: Some(0.5),
        stop_bias: -2.0,
    };
    let new = AlignedBuf::from_bytes(&random_blob(&config, 77, &init));
    let trace = golden(&Model::from_bytes(new.as_bytes()).unwrap());
    let meta = Metadata {
        image_sha256: *ModelId::of(new.as_bytes()).as_bytes(),
        image_len: new.as_bytes().len() as u32,
        security_counter: 2,
        trace_sha256: *ModelId::of(&trace).as_bytes(),
        trace_len: trace.len() as u32,
    };
    let signature = sign_message(
        &meta.signed_message(),
        &read_secret_key(&signed("test.key")).unwrap(),
    );
    let metadata = meta.encode();
    let payload = [new.as_bytes(), &trace].concat();

    // The update, cut (saved) at random moments: random offsets of the stream, and the
    // instants after each stage the controller reports.
    let mut rng = Rng::new(26);
    let random_cuts = cuts.saturating_sub(3).max(1);
    let mut at: Vec<u32> = (0..random_cuts)
        .map(|_| rng.below(payload.len()) as u32)
        .collect();
    at.sort_unstable();
    let monitor = tmp("power_loss_qemu", "monitor.sock");
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let qemu = Qemu::start(
        &image,
        &[
            "-monitor".into(),
            format!("unix:{},server,nowait", monitor.display()),
            "-serial".into(),
            format!("tcp:127.0.0.1:{port}"),
            "-serial".into(),
            "null".into(),
        ],
    );
    let (mut link, _) = listener.accept().unwrap();
    link.set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let mut mon = Monitor::connect(&monitor);
    let mut host = LinkHost::new();
    let old = ModelId::of(&demo);
    link.write_all(&host.hello(1, old).unwrap()).unwrap();
    let mut sender = UpdateSender::new(&metadata, &signature, &payload).with_window(1);
    let mut reader = UplinkReader::new();
    let mut saved: Vec<Cut> = Vec::new();
    let save = |mon: &mut Monitor, acked: u32, stage: Option<UpdateStage>, saved: &mut Vec<Cut>| {
        let path = tmp("power_loss_qemu", &format!("cut{}.bin", saved.len()));
        mon.cmd("stop");
        // Quoted: unquoted, HMP reads "SIZE /tmp/..." as one expression (a division).
        mon.cmd(&format!(
            "pmemsave {RAM:#x} {RAM_BYTES} \"{}\"",
            path.display()
        ));
        mon.cmd("cont");
        saved.push(Cut { path, acked, stage });
    };
    let started = Instant::now();
    let mut heard = Instant::now();
    let mut beat = Instant::now();
    let mut outcome = None;
    let mut buf = [0u8; 4096];
    while outcome.is_none() {
        assert!(
            started.elapsed() < Duration::from_secs(300),
            "the update did not finish ({} of {} bytes acknowledged, {:?}): {}",
            sender.acked(),
            payload.len(),
            sender.stage(),
            qemu.console()
        );
        // A heartbeat every 50 ms keeps the session open (the watchdog closes a silent one).
        if beat.elapsed() > Duration::from_millis(50) {
            let ms = started.elapsed().as_millis() as u32;
            link.write_all(&host.heartbeat(ms).unwrap()).unwrap();
            beat = Instant::now();
        }
        for p in sender.packets(&mut host).unwrap() {
            link.write_all(&p).unwrap();
        }
        let n = link.read(&mut buf).unwrap_or(0);
        for m in reader.read(&buf[..n]) {
            let Ok((_, Uplink::Update(r))) = m else {
                continue;
            };
            heard = Instant::now();
            let (stage, _) = r.decoded().unwrap();
            if let Some(o) = sender.on_report(&r) {
                outcome = Some(o);
            }
            if stage != UpdateStage::Receiving {
                save(&mut mon, sender.acked(), Some(stage), &mut saved);
            }
            while at.first().is_some_and(|&c| c <= sender.acked()) {
                at.remove(0);
                save(&mut mon, sender.acked(), Some(stage), &mut saved);
            }
        }
        if heard.elapsed() > Duration::from_secs(1) {
            // Nothing heard: the Hello may have gone before the firmware listened (its boot
            // hashes the blob twice); the same session again changes nothing once open.
            link.write_all(&host.hello(1, old).unwrap()).unwrap();
            sender.resend();
            heard = Instant::now();
        }
    }
    assert_eq!(
        outcome,
        Some(UpdateOutcome::Confirmed { counter: 2 }),
        "{}",
        qemu.console()
    );
    drop(qemu);
    let update_s = started.elapsed().as_secs_f32();

    // Each saved image booted in a fresh QEMU.
    let (mut old_boots, mut new_boots) = (0, 0);
    for (i, cut) in saved.iter().enumerate() {
        let mut q = Qemu::start(
            &cut.path,
            &[
                "-serial".into(),
                "null".into(),
                "-serial".into(),
                "null".into(),
                "-monitor".into(),
                "none".into(),
            ],
        );
        let line = q
            .line(
                &["update: boot", "firmware error", "signature refused"],
                Duration::from_secs(60),
            )
            .unwrap_or_else(|| panic!("cut {i}: no boot line:\n{}", q.console()));
        assert!(
            line.starts_with("update: boot"),
            "cut {i} (acked {}, {:?}): {line}\n{}",
            cut.acked,
            cut.stage,
            q.console()
        );
        let is_new = line.contains("slot 1,") && line.contains("security counter 2");
        let is_old = line.contains("slot 0,") && line.contains("security counter 0");
        assert!(is_new ^ is_old, "cut {i}: neither model: {line}");
        assert!(
            !q.console().contains("record provisioned"),
            "cut {i}: the saved record was not found: {}",
            q.console()
        );
        match cut.stage {
            Some(UpdateStage::Confirmed) => {
                assert!(is_new, "cut {i} after Confirmed booted the old model")
            }
            Some(UpdateStage::Receiving) | None => {
                assert!(is_old, "cut {i} before Verified booted the new model")
            }
            _ => {}
        }
        if is_new {
            new_boots += 1;
        } else {
            old_boots += 1;
        }
        let _ = std::fs::remove_file(&cut.path);
    }
    eprintln!(
        "power_loss_qemu: {} cuts over an update of {} bytes ({update_s:.0} s): {old_boots} booted the old model, {new_boots} the new confirmed one, 0 half-installed, in {:.0} s",
        saved.len(),
        payload.len(),
        started.elapsed().as_secs_f32()
    );
    assert!(saved.len() >= cuts, "{} cuts of {cuts}", saved.len());
    assert!(old_boots > 0 && new_boots > 0);
}
