//! `bench report RUN_DIR`: rebuild `report.html` from a run folder's `result.json` and
//! `telemetry.csv` (a scenario folder, or a `bench run --out` folder holding several).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};
use plant_rt::params::HybridParams;
use scenarios::report_html;

/// `bench report` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// A scenario's output folder (with result.json and telemetry.csv), or the folder `bench run`
    /// wrote (one such folder per scenario inside).
    run_dir: PathBuf,
}

/// Builds `dir/report.html` from the files in `dir`; returns its path.
pub fn write_report(dir: &Path) -> anyhow::Result<PathBuf> {
    let read = |name: &str| {
        let p = dir.join(name);
        std::fs::read_to_string(&p).with_context(|| {
            format!(
                "cannot read {}: is {} a scenario folder written by `bench run`?",
                p.display(),
                dir.display()
            )
        })
    };
    let result = read("result.json")?;
    let telemetry = read("telemetry.csv")?;
    // The maps are drawn for the embedded minibus (result.json does not carry the parameters).
    let html = report_html::build(&result, &telemetry, &HybridParams::minibus())
        .with_context(|| format!("building the report of {}", dir.display()))?;
    let out = dir.join("report.html");
    std::fs::write(&out, html).with_context(|| format!("writing {}", out.display()))?;
    Ok(out)
}

/// Runs `bench report`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let dir = &args.run_dir;
    if !dir.is_dir() {
        bail!("{} is not a directory", dir.display());
    }
    let dirs: Vec<PathBuf> = if dir.join("result.json").is_file() {
        vec![dir.clone()]
    } else {
        let mut sub: Vec<PathBuf> = std::fs::read_dir(dir)
            .with_context(|| format!("reading {}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("result.json").is_file())
            .collect();
        sub.sort();
        sub
    };
    if dirs.is_empty() {
        bail!(
            "no result.json in {} nor in its sub-folders: give a folder written by `bench run`",
            dir.display()
        );
    }
    for d in &dirs {
        outln!("{}", write_report(d)?.display());
    }
    Ok(ExitCode::SUCCESS)
}
