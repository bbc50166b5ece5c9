//! `bench report RUN_DIR`: rebuild `report.html` from a run folder's `result.json` and
//! `telemetry.csv` (a scenario folder, or a `bench run --out` folder holding several).
//!
//! In a batch folder every scenario folder is rebuilt that can be: one that cannot (a file
//! missing or broken) is reported with the reason and the others still get their report; the
//! exit status is 2 at the end if any failed. A sub-folder without `result.json` is named in a
//! note, not passed over in silence.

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

/// The sub-folders of `dir`, sorted: those with a `result.json` (scenario folders) and those
/// without.
fn sub_folders(dir: &Path) -> anyhow::Result<(Vec<PathBuf>, Vec<PathBuf>)> {
    let mut sub: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    sub.sort();
    Ok(sub
        .into_iter()
        .partition(|p| p.join("result.json").is_file()))
}

/// Rebuilds the report of every folder of `dirs`, printing each one written and each error;
/// returns how many failed.
fn rebuild_each(dirs: &[PathBuf]) -> usize {
    let mut failed = 0;
    for d in dirs {
        match write_report(d) {
            Ok(path) => outln!("{}", path.display()),
            Err(e) => {
                errln!("error: {}", crate::error_text::error_text(e.as_ref()));
                failed += 1;
            }
        }
    }
    failed
}

/// Runs `bench report`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let dir = &args.run_dir;
    if !dir.is_dir() {
        bail!("{} is not a directory", dir.display());
    }
    if dir.join("result.json").is_file() {
        outln!("{}", write_report(dir)?.display());
        return Ok(ExitCode::SUCCESS);
    }
    let (dirs, others) = sub_folders(dir)?;
    if dirs.is_empty() {
        bail!(
            "no result.json in {} nor in its sub-folders: give a folder written by `bench run`",
            dir.display()
        );
    }
    for o in &others {
        errln!(
            "note: {} has no result.json: not a scenario folder, no report rebuilt there",
            o.display()
        );
    }
    let failed = rebuild_each(&dirs);
    if failed > 0 {
        errln!(
            "error: {failed} of {} scenario folder(s) in {} could not be rebuilt (reasons \
             above); the other {} were",
            dirs.len(),
            dir.display(),
            dirs.len() - failed
        );
        return Ok(ExitCode::from(2));
    }
    Ok(ExitCode::SUCCESS)
}
