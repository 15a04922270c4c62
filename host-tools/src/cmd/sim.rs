//! `policy-tools sim`: closed-loop episodes in the `sim` crate's worlds, with the policy (a
//! blob through firmware-bridge's controller and supervisor) or a reference agent driving,
//! reported as SR / SPL / SCT with 95% confidence intervals, as JSON and as pictures.

use std::error::Error;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Args, ValueEnum};
use policy_core::{AlignedBuf, Model};
use sim::config::SimConfig;
use sim::episode::World;
use sim::host_link::LinkFaults;
use sim::render::{contact_sheet, episode_picture};
use sim::run::{run as run_episodes, AgentKind, Report, RunConfig};
use sim::world::generate::{generate, GeneratorConfig};
use sim::world::map_server;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum AgentArg {
    Expert,
    Stop,
    Random,
    Policy,
}

#[derive(Args, Debug, Clone)]
pub struct SimArgs {
    /// The firmware blob: the policy for `--agent policy`, and the action table for all.
    #[arg(long)]
    pub blob: Option<PathBuf>,
    /// Who drives (default: policy with --blob, else expert).
    #[arg(long, value_enum)]
    pub agent: Option<AgentArg>,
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
    /// Write the default config to this file and exit.
    #[arg(long)]
    pub write_config: Option<PathBuf>,
    /// Per-episode results and aggregates.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// A top-down picture per episode and a contact sheet, into this folder.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Link faults for the policy's link: `drop=P,corrupt=P` (per packet).
    #[arg(long, value_parser = LinkFaults::parse)]
    pub link_faults: Option<LinkFaults>,
}

fn load_worlds(a: &SimArgs, config: &SimConfig) -> Result<Vec<World>, Box<dyn Error>> {
    match &a.maps {
        Some(dir) => {
            let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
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
        None => Ok((0..a.generate.max(1))
            .map(|k| {
                let seed = a.seed.wrapping_add(k);
                World::new(
                    format!("gen{seed}"),
                    generate(seed, &GeneratorConfig::default()),
                    &config.robot,
                )
            })
            .collect()),
    }
}

fn print_table(r: &Report, seconds: f64, steps: u64) {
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

pub fn run(a: &SimArgs) -> Result<(), Box<dyn Error>> {
    if let Some(path) = &a.write_config {
        std::fs::write(path, SimConfig::default().to_json())?;
        return Ok(());
    }
    let config = match &a.config {
        Some(p) => SimConfig::from_json(&std::fs::read_to_string(p)?)?,
        None => SimConfig::default(),
    };
    let blob = a
        .blob
        .as_ref()
        .map(|p| std::fs::read(p).map(|b| AlignedBuf::from_bytes(&b)))
        .transpose()?;
    let model = blob
        .as_ref()
        .map(|b| Model::from_bytes(b.as_bytes()).map_err(|e| format!("blob: {e}")))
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
    let worlds = load_worlds(a, &config)?;
    let rc = RunConfig {
        sim: config,
        supervisor: config.supervisor(),
        agent,
        episodes: a.episodes,
        seed: a.seed,
        link_faults: a.link_faults.unwrap_or_default(),
    };
    if let Some(dir) = &a.png {
        std::fs::create_dir_all(dir)?;
    }
    let bar = indicatif::ProgressBar::new(a.episodes as u64);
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
    let report = run_episodes(&worlds, &rc, model.as_ref(), |ep| {
        steps += u64::from(ep.result.steps);
        successes += usize::from(ep.result.success);
        if let Some(dir) = &a.png {
            let img = episode_picture(ep, v_max);
            let path = dir.join(format!("episode_{:04}.png", ep.result.index));
            if let Err(e) = img.save(&path) {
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
    if let Some(e) = png_error {
        return Err(e.into());
    }
    if let Some(dir) = &a.png {
        let sheet = contact_sheet(&pictures, 320, 6);
        let path: &Path = dir.as_ref();
        sheet.save(path.join("contact_sheet.png"))?;
    }
    if let Some(path) = &a.json {
        std::fs::write(path, report.to_json())?;
    }
    print_table(&report, seconds, steps);
    Ok(())
}
