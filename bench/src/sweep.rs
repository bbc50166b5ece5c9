//! `bench sweep FILE` and `bench sweep merge`: design by simulation over a sweep file, sharded
//! for batch systems (thin wiring over `scenarios::sweep`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use scenarios::design_checks::DesignCase;
use scenarios::sweep::{self, SweepFile, SweepResult};

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    #[command(subcommand)]
    merge: Option<MergeCommand>,
    /// The sweep file (TOML).
    file: Option<PathBuf>,
    /// Run only the I-th of N disjoint slices (0-based), e.g. 2/8.
    #[arg(long, value_name = "I/N", default_value = "0/1")]
    shard: String,
    /// Output folder (default runs/sweep-<name>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Worker threads, at least 1 (default: the machine's cores).
    #[arg(long, value_parser = crate::rt_args::worker_count)]
    threads: Option<usize>,
    /// Print the result as one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Subcommand)]
enum MergeCommand {
    /// Join shard results (their sweep.json files) into the result of the whole sweep.
    Merge {
        /// The shards' sweep.json files.
        #[arg(required = true)]
        shards: Vec<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
}

fn write_outputs(dir: &Path, result: &SweepResult, whole: bool) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let json = serde_json::to_string_pretty(result)? + "\n";
    std::fs::write(dir.join("sweep.json"), json)?;
    std::fs::write(dir.join("sweep.csv"), sweep::to_csv(result))?;
    if whole {
        std::fs::write(dir.join("sweep.html"), sweep::to_html(result))?;
    }
    Ok(())
}

fn summary(result: &SweepResult) {
    let feasible = result.designs.iter().filter(|d| d.feasible).count();
    errln!(
        "{}: {} designs, {} feasible; {}",
        result.name,
        result.designs.len(),
        feasible,
        match result.chosen {
            Some(i) => format!("chosen design {i}"),
            None if result.shard == "0/1" => "no design meets every requirement".into(),
            None => format!("shard {}: merge the shards to choose", result.shard),
        }
    );
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if let Some(MergeCommand::Merge { shards, out }) = args.merge {
        let mut parts = Vec::with_capacity(shards.len());
        for path in &shards {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            let part: SweepResult = serde_json::from_str(&text)
                .with_context(|| format!("{}: not a sweep.json", path.display()))?;
            parts.push(part);
        }
        let whole = sweep::merge(parts)?;
        write_outputs(&out, &whole, true)?;
        summary(&whole);
        return Ok(ExitCode::SUCCESS);
    }
    let file = args
        .file
        .context("give a sweep file (bench sweep FILE) or `bench sweep merge`")?;
    let text =
        std::fs::read_to_string(&file).with_context(|| format!("reading {}", file.display()))?;
    let spec = match SweepFile::parse(&file.display().to_string(), &text) {
        Ok(s) => s,
        Err(e) => {
            errln!("error: {e}");
            return Ok(ExitCode::from(2));
        }
    };
    let shard = match sweep::parse_shard(&args.shard) {
        Ok(s) => s,
        Err(e) => {
            errln!("error: {e}");
            return Ok(ExitCode::from(2));
        }
    };
    let threads = args.threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} designs, {elapsed} elapsed, ~{eta} left",
        )
        .expect("valid template"),
    );
    let progress = |done: usize, of: usize| {
        bar.set_length(of as u64);
        bar.set_position(done as u64);
    };
    let result = sweep::run(
        &spec,
        &text,
        &DesignCase::default(),
        shard,
        threads,
        &progress,
    );
    bar.finish_and_clear();
    let out = args
        .out
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("sweep-{}", spec.name)));
    write_outputs(&out, &result, shard.1 == 1)?;
    summary(&result);
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&result)?);
    }
    Ok(ExitCode::SUCCESS)
}
