//! `bench serve`: the HTTP/JSON control API over the scenario library and the runner
//! (docs/api.md). Thin wiring: the routes and their OpenAPI document come from one table
//! ([`api::ROUTES`]); runs execute on worker threads ([`runs::Registry`]), never on the I/O
//! runtime: lockstep runs on a pool, real-time runs (`clock = "realtime"`, one at a time) on
//! their own thread with the bench's ports (`--socketcand`, `--port`, `--external`; the
//! socketcand server is bound at start and serves every real-time run in turn). Loopback by
//! default; any other address needs `--token`.

mod api;
mod dashboard;
mod live;
mod runs;
mod signals;
mod stream;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;

use crate::rt_args::{HilArgs, RtArgs};
use crate::run_rt::RtBench;

/// How long, on shutdown, the open streams get to send their end once the runs ended.
const STREAMS_GRACE: Duration = Duration::from_secs(5);

/// `bench serve` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Address to listen on. Anything but loopback needs `--token`.
    #[arg(long, default_value = "127.0.0.1:8080")]
    bind: SocketAddr,
    /// The scenario library: `GET /scenarios` lists its `*.toml`, `POST /runs` runs them by name.
    #[arg(long, default_value = "scenarios/library")]
    scenarios: PathBuf,
    /// Require `Authorization: Bearer TOKEN` on every request.
    #[arg(long, env = "BENCH_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Where each run's folder (named by its id) is written.
    #[arg(long, default_value = "runs/serve")]
    out: PathBuf,
    /// Lockstep runs executing at once, at least 1 (default: the number of cores); more queue.
    #[arg(long, value_parser = crate::rt_args::worker_count)]
    jobs: Option<usize>,
    #[command(flatten)]
    hil: HilArgs,
    #[command(flatten)]
    rt: RtArgs,
}

/// Runs `bench serve` until SIGINT/SIGTERM.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if !args.bind.ip().is_loopback() && args.token.as_deref().is_none_or(str::is_empty) {
        errln!(
            "error: refusing to listen on {} without --token: only loopback addresses are served \
             without authentication",
            args.bind
        );
        return Ok(ExitCode::from(2));
    }
    if !args.scenarios.is_dir() {
        errln!(
            "error: the scenario directory {} does not exist (give --scenarios DIR)",
            args.scenarios.display()
        );
        return Ok(ExitCode::from(2));
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    // The bench's ports before anything else: a bad address is an error at start (exit 2).
    let bench = Arc::new(RtBench::new(&args.hil, &args.rt)?);
    let stop = crate::rt_args::stop_on_signals()?;
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let registry = runs::Registry::new(args.out.clone(), jobs, Arc::clone(&bench));
    let streams = Arc::new(stream::OpenStreams::default());
    let state = Arc::new(api::AppState {
        scenarios: args.scenarios.clone(),
        token: args.token.clone().filter(|t| !t.is_empty()),
        registry: Arc::clone(&registry),
        realtime: bench,
        streams: Arc::clone(&streams),
    });
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the I/O runtime")?;
    rt.block_on(async {
        let listener = tokio::net::TcpListener::bind(args.bind)
            .await
            .with_context(|| format!("listening on {}", args.bind))?;
        let local = listener.local_addr()?;
        tracing::info!(
            "serving on http://{local} (scenarios from {}, runs into {})",
            args.scenarios.display(),
            args.out.display()
        );
        let registry_for_stop = Arc::clone(&registry);
        let shutdown = async move {
            while !stop.is_stop_requested() {
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            tracing::info!("stopping: finishing open requests and runs");
            // The runs end now (their streams close with them, so open requests can finish).
            registry_for_stop.stop_all();
        };
        axum::serve(listener, api::router(state))
            .with_graceful_shutdown(shutdown)
            .await
            .context("serving")?;
        // The runs end and write their files (joining the real-time thread too, the socketcand
        // server's last holder: it closes here); then the streams send their `end` and close.
        let reg = Arc::clone(&registry);
        tokio::task::spawn_blocking(move || reg.shutdown())
            .await
            .context("stopping the runs")?;
        let deadline = tokio::time::Instant::now() + STREAMS_GRACE;
        while streams.count() > 0 && tokio::time::Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        anyhow::Ok(())
    })?;
    tracing::info!("stopped");
    Ok(ExitCode::SUCCESS)
}
