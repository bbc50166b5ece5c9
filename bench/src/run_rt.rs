//! One real-time scenario of `bench run`: the bench ports (`--socketcand`, `--port`), the
//! external devices, the real-time flags, the live status line on stderr.

use std::io::{IsTerminal, Write};
use std::time::Duration;

use anyhow::Context;
use io_adapters::bus::gateway::{Gateway, GatewayPort};
use io_adapters::socketcan_port::SocketCanPort;
use io_adapters::socketcand::{SocketcandClient, SocketcandServer};
use io_adapters::telemetry::{Delivery, TelemetryConfig};
use io_adapters::uri::TransportUri;
use plant_rt::executive::StopHandle;
use scenarios::can_runner::TestSwitches;
use scenarios::realtime_runner::{self, LiveSnapshot, RealtimeOptions};
use scenarios::runner::RunOutput;
use scenarios::scenario::{Scenario, ScenarioErrors};
use scenarios::tap::NoTap;

use crate::publish::PublishTap;
use crate::run::Args;

/// The bus name the socketcand server offers.
pub const SOCKETCAND_BUS: &str = "can0";

fn open_port(uri: &str) -> anyhow::Result<GatewayPort> {
    let parsed: TransportUri = uri.parse().with_context(|| format!("--port {uri}"))?;
    let port: Box<dyn io_adapters::Transport> = match &parsed {
        TransportUri::SocketCan { .. } => {
            Box::new(SocketCanPort::open_uri(&parsed).with_context(|| format!("--port {uri}"))?)
        }
        TransportUri::Socketcand { .. } => Box::new(
            SocketcandClient::connect_uri(&parsed).with_context(|| format!("--port {uri}"))?,
        ),
        TransportUri::Virtual { .. } => anyhow::bail!(
            "--port {uri}: the virtual bus is the bench's own; give socketcan://IFACE or \
             socketcand://HOST:PORT/BUS"
        ),
    };
    Ok(Gateway::port(uri, port))
}

fn status_line(name: &str, s: &LiveSnapshot) -> String {
    let mut line = format!(
        "{name}: t {:>7.1}/{:.0} s  {:>5.1} km/h  overruns {}  wake max {:.0} us",
        s.t_s, s.max_s, s.speed_kmh, s.overruns, s.wake_max_us
    );
    if s.frames_from_ports > 0 || s.frames_to_ports > 0 {
        line += &format!(
            "  ports in {} out {}",
            s.frames_from_ports, s.frames_to_ports
        );
    }
    if !s.missing.is_empty() {
        line += &format!("  MISSING {}", s.missing.join(","));
    }
    line
}

/// Runs `s` in real time with the ports and devices of `args`.
pub fn run_one(
    args: &Args,
    s: &Scenario,
    stop: &StopHandle,
    replay: &[io_adapters::candump::LogEntry],
) -> anyhow::Result<Result<RunOutput, ScenarioErrors>> {
    let mut ports = Vec::new();
    let mut server = None;
    if let Some(addr) = args.socketcand {
        let (srv, port) = SocketcandServer::bind(addr, SOCKETCAND_BUS)
            .with_context(|| format!("--socketcand {addr}"))?;
        let local = srv.local_addr();
        eprintln!("socketcand server listening on {local} (bus {SOCKETCAND_BUS})");
        ports.push(Gateway::port(
            format!("socketcand server {local}"),
            Box::new(port),
        ));
        server = Some(srv);
    }
    for uri in &args.ports {
        ports.push(open_port(uri)?);
    }
    let external = args
        .external
        .iter()
        .filter_map(|d| realtime_runner::device_node(d))
        .collect();
    let tty = std::io::stderr().is_terminal();
    let name = s.name.clone();
    let mut last_plain = f64::NEG_INFINITY;
    let status = move |snap: &LiveSnapshot| {
        let line = status_line(&name, snap);
        let mut err = std::io::stderr().lock();
        if tty {
            let _ = write!(err, "\r{line:<110}");
            let _ = err.flush();
        } else if snap.t_s - last_plain >= 5.0 {
            // Not a terminal (a log, CI): a plain line every 5 s of the run.
            last_plain = snap.t_s;
            let _ = writeln!(err, "{line}");
        }
    };
    let opts = RealtimeOptions {
        rt: args.rt.rt_config(),
        policy: args.rt.overrun,
        stop: stop.clone(),
        ports,
        external,
        replay: replay.to_vec(),
        wait_external: Duration::from_secs_f64(args.wait_external.max(0.0)),
        status: Some(Box::new(status)),
    };
    // `--publish`: the telemetry services, never waiting for a logger (a real-time run cannot
    // wait; a slow logger sees sequence gaps, counted in the result).
    let out = if args.publish {
        let cfg = TelemetryConfig::with_prefix(&args.prefix);
        let mut tap = PublishTap::new(&cfg, s, Delivery::DropWhenFull, Some(stop.clone()))
            .with_context(|| format!("--publish --prefix {}", args.prefix))?;
        let out = realtime_runner::run_realtime(s, TestSwitches::default(), opts, &mut tap);
        let (counts, _) = tap.finish();
        out.map(|mut o| {
            o.result.telemetry = Some(counts);
            o
        })
    } else {
        realtime_runner::run_realtime(s, TestSwitches::default(), opts, &mut NoTap)
    };
    if tty {
        eprintln!();
    }
    if let Some(srv) = server {
        srv.shutdown();
    }
    Ok(out)
}
