//! `bench validate`: the paper's design checks.

use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    anyhow::bail!("bench validate is not built yet")
}
