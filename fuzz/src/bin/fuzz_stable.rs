//! `fuzz-stable TARGET SECONDS [SEED]`: the stable-toolchain fuzzer on one target (or `all`),
//! printing one JSON line per target: inputs, panics, inputs per second.
//! `fuzz-stable corpus DIR`: writes every target's seed corpus to `DIR/TARGET/` (for
//! cargo-fuzz).

use std::time::Duration;

use navpolicy_fuzz::mutate::{run, seeds_for, Budget};
use navpolicy_fuzz::TARGETS;

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if let (Some("corpus"), Some(dir)) = (args.first().map(String::as_str), args.get(1)) {
        return write_corpus(std::path::Path::new(dir));
    }
    let (Some(which), Some(secs)) = (args.first(), args.get(1).and_then(|s| s.parse().ok())) else {
        eprintln!("usage: fuzz-stable TARGET|all SECONDS [SEED]");
        return std::process::ExitCode::from(2);
    };
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let mut failed = false;
    for (name, target) in TARGETS {
        if which != "all" && which != name {
            continue;
        }
        let seeds = seeds_for(name);
        if seeds.is_empty() {
            eprintln!("{name}: no seeds");
            failed = true;
            continue;
        }
        let r = run(
            target,
            &seeds,
            Budget::Time(Duration::from_secs_f64(secs)),
            seed,
        );
        println!("{}", r.json_line(name));
        if let Some(input) = r.first_panic {
            let path = std::env::temp_dir().join(format!("fuzz-{name}-crash.bin"));
            let _ = std::fs::write(&path, input);
            eprintln!(
                "{name}: first panicking input written to {}",
                path.display()
            );
            failed = true;
        }
    }
    if failed {
        std::process::ExitCode::from(1)
    } else {
        std::process::ExitCode::SUCCESS
    }
}

fn write_corpus(dir: &std::path::Path) -> std::process::ExitCode {
    for (name, _) in TARGETS {
        let d = dir.join(name);
        let written = std::fs::create_dir_all(&d).and_then(|()| {
            seeds_for(name)
                .iter()
                .enumerate()
                .try_for_each(|(i, s)| std::fs::write(d.join(format!("seed-{i:03}")), s))
        });
        if let Err(e) = written {
            eprintln!("{}: {e}", d.display());
            return std::process::ExitCode::from(2);
        }
    }
    std::process::ExitCode::SUCCESS
}
