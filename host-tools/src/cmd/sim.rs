//! `policy-tools sim`: closed-loop episodes in the `sim` crate's worlds, with the policy (a
//! blob through firmware-bridge's controller and supervisor) or a reference agent driving,
//! reported as SR / SPL / SCT with 95% confidence intervals, as JSON and as pictures.

use std::error::Error;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Args, ValueEnum};
use link_model::{FaultRates, LineSpec};
use policy_core::{AlignedBuf, Model};
use sim::config::SimConfig;
use sim::deployed::FeatureSource;
use sim::observer::{Observer, Unobserved};
use sim::render::{contact_sheet, episode_picture};
use sim::run::{run_observed, AgentKind, Report, RunConfig};
use sim::view::{render, textures::Textures};
use sim::world::generate::{generate, GeneratorConfig};
use sim::world::map_server;
use sim::world::World;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum AgentArg {
    Expert,
    Stop,
    Random,
    Policy,
}

/// The worlds and episodes a run takes: `sim`'s and `drive`'s, so that two runs with the same
/// flags are the same episodes.
#[derive(Args, Debug, Clone)]
pub struct WorldArgs {
    /// Episodes to run (at least 1).
    #[arg(long, default_value_t = 100, value_parser = super::at_least_one)]
    pub episodes: usize,
    /// Seed of the worlds, the episodes and the noise: the same seed gives the same report.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A folder of ROS map_server maps (every *.yaml in it).
    #[arg(long, conflicts_with = "generate")]
    pub maps: Option<PathBuf>,
    /// Procedural floor plans to generate (from --seed), when no --maps.
    #[arg(long, default_value_t = 8)]
    pub generate: u64,
    /// Simulation config (JSON; missing fields take the defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

#[derive(Args, Debug, Clone)]
pub struct SimArgs {
    /// The firmware blob: the policy for `--agent policy`, and the action table for all.
    #[arg(long)]
    pub blob: Option<PathBuf>,
    /// Who drives (default: policy with --blob, else expert).
    #[arg(long, value_enum)]
    pub agent: Option<AgentArg>,
    #[command(flatten)]
    pub world: WorldArgs,
    /// Write the default config to this file and exit.
    #[arg(long)]
    pub write_config: Option<PathBuf>,
    /// Per-episode results and aggregates.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// A top-down picture per episode and a contact sheet, into this folder.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Link faults for the policy's link, per packet: `drop=P,corrupt=P,duplicate=P,reorder=P,delay=P,garbage=P` (any subset).
    #[arg(long, value_parser = FaultRates::parse)]
    pub link_faults: Option<FaultRates>,
    /// The physical line under the packet faults, both ways: `baud=BPS` (8N1, 10 bits a byte:
    /// bytes queue and take time), `ber=P` (independent bit errors), `burst=N,gap=M`
    /// (Gilbert-Elliott bursts: mean N packets destroyed, mean M between). Any subset, e.g.
    /// `baud=115200,ber=1e-6,burst=10,gap=490`. Without it the link is an instant pipe.
    #[arg(long, value_parser = LineSpec::parse)]
    pub link: Option<LineSpec>,
    /// Run the RGB path: the rendered view through this ViT (as `policy-tools extract`
    /// names it) to the blob's projector, instead of synthetic features. Needs --weights.
    #[arg(long, requires = "weights")]
    pub encoder: Option<String>,
    /// The ViT checkpoint for --encoder.
    #[arg(long, requires = "encoder")]
    pub weights: Option<PathBuf>,
    /// JSON `VitConfig` overriding the --encoder preset (as extract's --config).
    #[arg(long, requires = "encoder")]
    pub vit_config: Option<PathBuf>,
    /// Time the simulation's own cost per agent step (physics, lidar, supervisor; no agent)
    /// next to a paper-size CAP K=4 policy step, print one line, and exit.
    #[arg(long)]
    pub bench: bool,
    /// Record the policy's deployed path to this MCAP file (as `drive --record`).
    #[arg(long, requires = "blob")]
    pub record: Option<PathBuf>,
}

/// The worlds of `--maps DIR` (every map_server .yaml in it), or `plans` floor plans from
/// `seed` (`drive` takes the same flags).
pub(crate) fn load_worlds(
    world: &WorldArgs,
    config: &SimConfig,
) -> Result<Vec<World>, Box<dyn Error>> {
    let (plans, seed) = (world.generate, world.seed);
    match world.maps.as_deref() {
        Some(dir) => {
            let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
                .map_err(|e| format!("--maps {}: {e}", dir.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "yaml" || x == "yml"))
                .collect();
            files.sort();
            if files.is_empty() {
                return Err(format!("{}: no map_server .yaml files", dir.display()).into());
            }
            files
                .iter()
                .map(|f| {
                    let name = f
                        .file_stem()
                        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
                    Ok(World::new(name, map_server::load(f)?, &config.robot))
                })
                .collect()
        }
        None => Ok((0..plans.max(1))
            .map(|k| {
                let seed = seed.wrapping_add(k);
                World::new(
                    format!("gen{seed}"),
                    generate(seed, &GeneratorConfig::default()),
                    &config.robot,
                )
            })
            .collect()),
    }
}

pub(crate) fn print_table(r: &Report, seconds: f64, steps: u64) {
    let a = &r.aggregate;
    println!(
        "agent {}, {} episodes, seed {}",
        r.agent.name(),
        a.episodes,
        r.seed
    );
    println!("| metric | mean | 95% CI |");
    println!("| --- | --- | --- |");
    for (name, e) in [
        ("SR", a.sr),
        ("SR at rest", a.sr_at_rest),
        ("SPL", a.spl),
        ("SCT", a.sct),
        ("collisions / episode", a.contacts),
        ("mean speed (m/s)", a.mean_speed),
    ] {
        println!("| {name} | {:.3} | ±{:.3} |", e.mean, e.ci95);
    }
    eprintln!(
        "{:.1} episodes/s, {:.0} us per agent step ({} steps in {:.2} s)",
        a.episodes as f64 / seconds.max(1e-9),
        seconds * 1e6 / steps.max(1) as f64,
        steps,
        seconds
    );
}

/// `--bench`: the sim's own cost per agent step against a paper-size policy step, both on
/// this machine now.
fn bench(worlds: &[World], config: &SimConfig) -> Result<(), Box<dyn Error>> {
    let world = worlds.first().ok_or("no world to time")?;
    let cost = sim::cost::measure(world, config, 20, 100)
        .ok_or_else(|| format!("map {}: no episode in the geodesic range", world.name))?;
    let (name, paper) = step_bench::paper_configs()
        .into_iter()
        .find(|(n, _)| *n == "cap_k4")
        .ok_or("no cap_k4 config")?;
    let policy = step_bench::measure(&paper, 100)?;
    // The sim's CPU time (the machine may be shared) against the policy's fastest step (the
    // least disturbed by other load): both what the code costs on an idle core.
    let sim_us = cost.cpu_us.unwrap_or(cost.wall_us);
    let episodes_per_s = 1e6 / (sim_us * f64::from(config.episode.max_steps));
    println!(
        "sim {sim_us:.1} us CPU ({:.1} us wall) per agent step, {:.2} lidar summaries of {} beams; \
         policy {name} step {:.3} ms (median {:.3}); sim / policy {:.1}%; \
         {episodes_per_s:.1} sim-only episodes/s of {} steps",
        cost.wall_us,
        cost.scans_per_step,
        config.lidar.beams,
        policy.step_min_ms,
        policy.step_ms,
        100.0 * sim_us / (policy.step_min_ms * 1e3),
        config.episode.max_steps,
    );
    Ok(())
}

/// `--config FILE` (missing fields take the defaults), or the defaults.
pub(crate) fn load_config(path: Option<&Path>) -> Result<SimConfig, Box<dyn Error>> {
    Ok(match path {
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))?;
            SimConfig::from_json(&text).map_err(|e| format!("--config {}: {e}", p.display()))?
        }
        None => SimConfig::default(),
    })
}

pub fn run(a: &SimArgs) -> Result<(), Box<dyn Error>> {
    // Every error names the file it is about: a bare "No such file or directory" does not.
    let at = |p: &Path| {
        let p = p.display().to_string();
        move |e: std::io::Error| format!("{p}: {e}")
    };
    if let Some(path) = &a.write_config {
        std::fs::write(path, SimConfig::default().to_json()).map_err(at(path))?;
        return Ok(());
    }
    let config = load_config(a.world.config.as_deref())?;
    let blob = a
        .blob
        .as_ref()
        .map(|p| {
            std::fs::read(p)
                .map(|b| (p, AlignedBuf::from_bytes(&b)))
                .map_err(at(p))
        })
        .transpose()?;
    let model = blob
        .as_ref()
        .map(|(p, b)| Model::from_bytes(b.as_bytes()).map_err(|e| format!("{}: {e}", p.display())))
        .transpose()?;
    let agent = match a.agent.unwrap_or(if model.is_some() {
        AgentArg::Policy
    } else {
        AgentArg::Expert
    }) {
        AgentArg::Expert => AgentKind::Expert,
        AgentArg::Stop => AgentKind::Stop,
        AgentArg::Random => AgentKind::Random,
        AgentArg::Policy => AgentKind::Policy,
    };
    let worlds = load_worlds(&a.world, &config)?;
    if a.bench {
        return bench(&worlds, &config);
    }
    let mut encoder = match (&a.encoder, &a.weights) {
        (Some(name), Some(weights)) => {
            let e = sim_camera::ViewEncoder::load(name, weights, a.vit_config.as_deref())?;
            let model = model
                .as_ref()
                .ok_or("--encoder feeds the policy: it needs --blob")?;
            e.check(model)
                .map_err(|m| format!("--encoder {name}: {m}"))?;
            Some(e)
        }
        _ => None,
    };
    let rc = RunConfig {
        sim: config,
        supervisor: config.supervisor(),
        agent,
        episodes: a.world.episodes,
        seed: a.world.seed,
        link_faults: a.link_faults.unwrap_or_default(),
        line: a.link,
    };
    if let Some(dir) = &a.png {
        std::fs::create_dir_all(dir).map_err(at(dir))?;
    }
    let bar = indicatif::ProgressBar::new(a.world.episodes as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{bar:40} {pos}/{len} episodes [{elapsed_precise} < {eta_precise}] {msg}",
    ) {
        bar.set_style(style);
    }
    let mut pictures = Vec::new();
    let mut png_error = None;
    let mut steps = 0u64;
    let mut successes = 0usize;
    let v_max = rc.supervisor.limits.v_max;
    let started = Instant::now();
    let features = encoder.as_mut().map(|e| e as &mut dyn FeatureSource);
    let mut recorder = match (&a.record, &model, &a.blob) {
        (Some(path), Some(m), Some(blob)) => {
            if agent != AgentKind::Policy {
                return Err("--record records the policy's deployed path (--agent policy)".into());
            }
            let session = recording::Session::of("sim --record", blob, m, rc.seed, rc.episodes);
            Some(recording::Recorder::create(path, &session)?)
        }
        _ => None,
    };
    let mut unobserved = Unobserved;
    let observer: &mut dyn Observer = match recorder.as_mut() {
        Some(r) => r,
        None => &mut unobserved,
    };
    let report = run_observed(&worlds, &rc, model.as_ref(), features, observer, |ep| {
        steps += u64::from(ep.result.steps);
        successes += usize::from(ep.result.success);
        if let Some(dir) = &a.png {
            let img = episode_picture(ep, v_max);
            let path = dir.join(format!("episode_{:04}.png", ep.result.index));
            if let Err(e) = img.save(&path) {
                png_error.get_or_insert(format!("{}: {e}", path.display()));
            }
            // What the camera sees at the start.
            let view = render(
                &ep.world.grid,
                &ep.spec.start,
                &rc.sim.camera,
                &Textures::for_world(&ep.world.name),
            );
            let path = dir.join(format!("episode_{:04}_view.png", ep.result.index));
            if let Err(e) = view.save(&path) {
                png_error.get_or_insert(format!("{}: {e}", path.display()));
            }
            if pictures.len() < 48 {
                pictures.push(img);
            }
        }
        bar.inc(1);
        bar.set_message(format!(
            "SR {:.2}",
            successes as f64 / bar.position().max(1) as f64
        ));
    })?;
    let seconds = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    if let Some(r) = recorder {
        eprintln!("recording: {}", r.finish()?.display());
    }
    if let Some(e) = png_error {
        return Err(e.into());
    }
    if let Some(dir) = &a.png {
        let sheet = contact_sheet(&pictures, 320, 6);
        let path = dir.join("contact_sheet.png");
        sheet
            .save(&path)
            .map_err(|e| format!("{}: {e}", path.display()))?;
    }
    if let Some(path) = &a.json {
        std::fs::write(path, report.to_json()).map_err(at(path))?;
    }
    print_table(&report, seconds, steps);
    Ok(())
}
