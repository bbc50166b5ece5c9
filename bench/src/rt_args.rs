//! The real-time flags shared by the commands that run the executive on the wall clock
//! (`bench perf`, `bench run`, `bench serve`), the bench's ports and external devices
//! (`bench run`, `bench serve`), and the signal wiring that stops a run.

use anyhow::Context;
use plant_rt::executive::{OverrunPolicy, RtConfig, StopHandle};

/// Real-time flags. Each setting the process is not permitted to apply is reported once and
/// the run goes on without it.
#[derive(clap::Args, Debug, Clone)]
pub struct RtArgs {
    /// SCHED_FIFO priority (1-99) for the tick thread; needs CAP_SYS_NICE or an rtprio limit.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u8).range(1..=99))]
    pub rt_priority: Option<u8>,
    /// Pin the tick thread to CPU N.
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,
    /// Busy-spin the last N microseconds before each deadline (lower wake-up latency, more CPU);
    /// 0-999, less than the 1 ms tick (a spin as long as the tick busy-waits all of it).
    #[arg(long, value_name = "N", default_value_t = 0,
          value_parser = clap::value_parser!(u32).range(0..1000))]
    pub spin_us: u32,
    /// What to do when a tick misses its deadline: `skip` (drop missed ticks, keep wall time),
    /// `catch-up` (run them back to back) or `halt-after=N` (stop with an error after N overruns).
    #[arg(long, value_name = "POLICY", default_value_t = OverrunPolicy::Skip)]
    pub overrun: OverrunPolicy,
    /// Do not lock the process's memory (mlockall) during real-time runs.
    #[arg(long)]
    pub no_mlock: bool,
    /// Also keep the timing figures (ticks, overruns, wake-up latency and TET quantiles) of
    /// every window of N ms of a real-time run, in the run's summary (`timing_windows`).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub timing_window_ms: Option<u64>,
}

/// The bench's ports and the devices real controllers play, for real-time runs.
#[derive(clap::Args, Debug, Clone)]
pub struct HilArgs {
    /// A device a real controller plays instead of the emulation in real-time runs: hcu, mcu,
    /// ecu or bms (repeat for several). Needs a port.
    #[arg(long, value_name = "DEVICE")]
    pub external: Vec<String>,
    /// Serve the bench's bus over socketcand (raw mode) on this address, e.g. 127.0.0.1:29536
    /// (port 0 picks a free one; the address is printed on stderr). Real-time runs only.
    #[arg(long, value_name = "ADDR:PORT", value_parser = socket_addr)]
    pub socketcand: Option<std::net::SocketAddr>,
    /// A bench port joined to the bus: socketcan://IFACE or socketcand://HOST:PORT/BUS (repeat
    /// for several). Real-time runs only.
    #[arg(long = "port", value_name = "URI")]
    pub ports: Vec<String>,
    /// Wait up to this long, s, for every external device's first frame before the clock
    /// starts.
    #[arg(long, value_name = "S", default_value_t = 10.0, value_parser = seconds, allow_negative_numbers = true)]
    pub wait_external: f64,
}

/// A flag's time in seconds: a finite number in 0 ..= 10^9 (`nan`, `inf` and negative times
/// are refused: `inf` made the wait for external devices panic).
pub fn seconds(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("`{text}` is not a number of seconds"))?;
    if v.is_finite() && (0.0..=1e9).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} s is not a time in 0 ..= 1e9 s"))
    }
}

/// A flag's listening address: an IP address and a port (host names are not resolved; the
/// standard parser's "invalid socket address syntax" said neither).
pub fn socket_addr(text: &str) -> Result<std::net::SocketAddr, String> {
    text.trim().parse().map_err(|_| {
        format!(
            "`{text}` is not an IP address and port; give e.g. 127.0.0.1:29536 \
             (port 0 picks a free one; host names such as `localhost` are not resolved)"
        )
    })
}

/// A count of workers (`--jobs`, `--threads`): a whole number, at least 1 (`0` was taken as 1
/// by `bench run`, and would have left `bench serve` with no worker for its queue).
pub fn worker_count(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(0) => Err("0 workers: give at least 1".into()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("`{text}` is not a whole number of workers")),
    }
}

/// The flags that only a real-time run uses, by clap id and as typed: the ports and the
/// executive's real-time settings (`--external` is refused by each scenario's own check).
const REALTIME_FLAGS: &[(&str, &str)] = &[
    ("socketcand", "--socketcand"),
    ("ports", "--port"),
    ("wait_external", "--wait-external"),
    ("rt_priority", "--rt-priority"),
    ("cpu", "--cpu"),
    ("spin_us", "--spin-us"),
    ("overrun", "--overrun"),
    ("no_mlock", "--no-mlock"),
    ("timing_window_ms", "--timing-window-ms"),
];

/// The real-time flags typed on the command line of `m` (a command with [`RtArgs`] and
/// [`HilArgs`]), as typed: for a command to refuse them where nothing runs in real time,
/// rather than ignore them (a `--port` that is never opened looks like a bench test that ran).
pub fn realtime_flags_given(m: &clap::ArgMatches) -> Vec<&'static str> {
    REALTIME_FLAGS
        .iter()
        .filter(|(id, _)| {
            m.try_contains_id(id).unwrap_or(false)
                && m.value_source(id) == Some(clap::parser::ValueSource::CommandLine)
        })
        .map(|&(_, flag)| flag)
        .collect()
}

impl HilArgs {
    /// The gateway names the bench's ports get, in order (`--socketcand` first, then each
    /// `--port`): what a scenario's port faults are checked against before anything runs.
    pub fn port_names(&self) -> Vec<String> {
        self.socketcand
            .map(crate::run_rt::socketcand_port_name)
            .into_iter()
            .chain(self.ports.iter().cloned())
            .collect()
    }

    /// Bench ports given (`--socketcand` and each `--port`).
    pub fn port_count(&self) -> usize {
        self.ports.len() + usize::from(self.socketcand.is_some())
    }

    /// The `--external` devices as node indices, or what is wrong with one.
    pub fn external_devices(&self) -> Result<Vec<usize>, String> {
        self.external
            .iter()
            .map(|d| {
                scenarios::realtime_runner::device_node(d).ok_or_else(|| {
                    format!("--external {d}: unknown device; expected hcu, mcu, ecu or bms")
                })
            })
            .collect()
    }
}

impl RtArgs {
    /// The executive's real-time settings from these flags.
    pub fn rt_config(&self) -> RtConfig {
        RtConfig {
            priority: self.rt_priority,
            cpu: self.cpu,
            spin_us: self.spin_us,
            lock_memory: !self.no_mlock,
            timing_window_ms: self.timing_window_ms,
            ..RtConfig::default()
        }
    }
}

/// A stop handle that SIGINT and SIGTERM set. A second SIGINT or SIGTERM, once the flag is set,
/// exits the process at once with status 130 (for a run that does not react).
pub fn stop_on_signals() -> anyhow::Result<StopHandle> {
    let stop = StopHandle::new();
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Order matters: the conditional shutdown sees the flag as it was before this signal.
        signal_hook::flag::register_conditional_shutdown(signal, 130, stop.flag())
            .with_context(|| format!("installing the handler for signal {signal}"))?;
        signal_hook::flag::register(signal, stop.flag())
            .with_context(|| format!("installing the handler for signal {signal}"))?;
    }
    Ok(stop)
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser, Debug)]
    struct Cli {
        #[command(flatten)]
        hil: HilArgs,
    }

    #[derive(Parser, Debug)]
    struct RtCli {
        #[command(flatten)]
        hil: HilArgs,
        #[command(flatten)]
        rt: RtArgs,
    }

    fn given(args: &[&str]) -> Vec<&'static str> {
        use clap::CommandFactory;
        let m = RtCli::command().try_get_matches_from(args).unwrap();
        realtime_flags_given(&m)
    }

    #[test]
    fn the_real_time_flags_typed_are_found_even_when_they_give_the_default() {
        assert!(given(&["bench"]).is_empty());
        assert!(given(&["bench", "--external", "hcu"]).is_empty());
        assert_eq!(
            given(&["bench", "--port", "socketcan://vcan0", "--spin-us", "0"]),
            ["--port", "--spin-us"]
        );
        assert_eq!(
            given(&[
                "bench",
                "--socketcand",
                "127.0.0.1:0",
                "--overrun",
                "skip",
                "--cpu",
                "1"
            ]),
            ["--socketcand", "--cpu", "--overrun"]
        );
        assert_eq!(
            given(&[
                "bench",
                "--rt-priority",
                "50",
                "--no-mlock",
                "--wait-external",
                "1"
            ]),
            ["--wait-external", "--rt-priority", "--no-mlock"]
        );
    }

    #[test]
    fn a_socketcand_address_without_an_ip_names_the_flag_and_says_what_is_needed() {
        let e = Cli::try_parse_from(["bench", "--socketcand", "localhost:0"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("--socketcand"), "{e}");
        assert!(
            e.contains("`localhost:0` is not an IP address and port"),
            "{e}"
        );
        assert!(e.contains("127.0.0.1:29536"), "{e}");
        let cli = Cli::try_parse_from(["bench", "--socketcand", "127.0.0.1:0"]).unwrap();
        assert_eq!(cli.hil.socketcand, Some("127.0.0.1:0".parse().unwrap()));
        assert!(socket_addr("[::1]:29536").is_ok());
    }
}
