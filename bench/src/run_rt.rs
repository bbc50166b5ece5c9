//! Real-time runs on the bench's ports: [`RtBench`] (the ports of `--socketcand` and `--port`,
//! the external devices, the real-time flags; shared by `bench run` and `bench serve`) and one
//! real-time scenario of `bench run` with its live status line on stderr ([`run_one`]).

use std::io::{IsTerminal, Write};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use io_adapters::bus::gateway::{Gateway, GatewayPort};
use io_adapters::socketcan_port::SocketCanPort;
use io_adapters::socketcand::{SocketcandClient, SocketcandPort, SocketcandServer};
use io_adapters::telemetry::{Delivery, TelemetryConfig};
use io_adapters::transport::{TimestampedFrame, TransportError};
use io_adapters::uri::TransportUri;
use io_adapters::Transport;
use plant_rt::executive::StopHandle;
use scenarios::can_runner::TestSwitches;
use scenarios::realtime_runner::{self, LiveSnapshot, RealtimeOptions, StatusFn};
use scenarios::runner::{RunClock, RunOutput};
use scenarios::scenario::{Scenario, ScenarioErrors};
use scenarios::tap::NoTap;

use crate::publish::PublishTap;
use crate::rt_args::{HilArgs, RtArgs};
use crate::run::Args;

/// The bus name the socketcand server offers.
pub const SOCKETCAND_BUS: &str = "can0";

/// The gateway name of the socketcand server's port on `addr` (a port fault names it
/// `socketcand`: `realtime_runner::port_fault_names`).
pub fn socketcand_port_name(addr: SocketAddr) -> String {
    format!("socketcand server {addr}")
}

/// The socketcand server's tick-side port while no run holds it.
type PortSlot = Arc<Mutex<Option<SocketcandPort>>>;

/// The bench's side of real-time runs, set up once per command (`bench run`, `bench serve`)
/// from `--socketcand`, `--port`, `--external` and the real-time flags.
///
/// The socketcand server is bound here, so its address is known (and printed) before any run
/// and a bad address is an error at start; its clients stay connected from run to run. Each
/// real-time run borrows the server's tick-side port ([`RtBench::options`]) and gives it back
/// when the run's gateway drops it; frames clients sent between runs are discarded. The
/// `--port` URIs are checked here and opened for each run (a remote socketcand or a SocketCAN
/// interface is joined for the run only).
pub struct RtBench {
    server: Option<(SocketcandServer, PortSlot)>,
    uris: Vec<String>,
    port_names: Vec<String>,
    external: Vec<usize>,
    rt: RtArgs,
    wait_external: Duration,
}

impl RtBench {
    /// Binds the socketcand server (if asked) and checks the ports and devices.
    pub fn new(hil: &HilArgs, rt: &RtArgs) -> anyhow::Result<RtBench> {
        let external = hil.external_devices().map_err(anyhow::Error::msg)?;
        for uri in &hil.ports {
            port_uri(uri)?;
        }
        let server = match hil.socketcand {
            Some(addr) => {
                let (srv, port) = SocketcandServer::bind(addr, SOCKETCAND_BUS)
                    .with_context(|| format!("--socketcand {addr}"))?;
                errln!(
                    "socketcand server listening on {} (bus {SOCKETCAND_BUS})",
                    srv.local_addr()
                );
                Some((srv, Arc::new(Mutex::new(Some(port)))))
            }
            None => None,
        };
        Ok(RtBench {
            port_names: hil.port_names(),
            server,
            uris: hil.ports.clone(),
            external,
            rt: rt.clone(),
            wait_external: Duration::from_secs_f64(hil.wait_external.max(0.0)),
        })
    }

    /// Where the socketcand server listens, if there is one.
    pub fn socketcand_addr(&self) -> Option<SocketAddr> {
        self.server.as_ref().map(|(srv, _)| srv.local_addr())
    }

    /// The gateway names of the ports, in order (what port faults are checked against).
    pub fn port_names(&self) -> &[String] {
        &self.port_names
    }

    /// The `--external` devices (node indices).
    pub fn external(&self) -> &[usize] {
        &self.external
    }

    /// The clock a real-time run has here (the number of bench ports, for the refusals).
    pub fn clock(&self) -> RunClock {
        RunClock::Realtime {
            ports: self.uris.len() + usize::from(self.server.is_some()),
        }
    }

    /// The options of one real-time run: the ports opened (the socketcand server's lent),
    /// `stop` to end it, a replay and a status callback.
    pub fn options(
        &self,
        stop: &StopHandle,
        replay: &[io_adapters::candump::LogEntry],
        status: Option<StatusFn>,
    ) -> anyhow::Result<RealtimeOptions> {
        let mut ports = Vec::new();
        if let Some((srv, slot)) = &self.server {
            let mut port = slot
                .lock()
                .map_err(|_| anyhow::anyhow!("the socketcand port's holder panicked"))?
                .take()
                .context("the socketcand server's port is held by another run")?;
            // What clients sent while no run was on the bus: not this run's.
            while let Ok(Some(_)) = port.try_recv() {}
            ports.push(Gateway::port(
                socketcand_port_name(srv.local_addr()),
                Box::new(LentPort {
                    port: Some(port),
                    home: Arc::clone(slot),
                }),
            ));
        }
        for uri in &self.uris {
            ports.push(open_port(uri)?);
        }
        Ok(RealtimeOptions {
            rt: self.rt.rt_config(),
            policy: self.rt.overrun,
            stop: stop.clone(),
            ports,
            external: self.external.clone(),
            replay: replay.to_vec(),
            wait_external: self.wait_external,
            status,
        })
    }
}

/// The socketcand server's port for one run; back in its slot when the run drops it. Nothing
/// here locks on the tick: the lock is taken once, on drop.
struct LentPort {
    port: Option<SocketcandPort>,
    home: PortSlot,
}

impl Transport for LentPort {
    fn send(&mut self, frame: &io_adapters::CanFrame) -> Result<(), TransportError> {
        match self.port.as_mut() {
            Some(p) => p.send(frame),
            None => Err(TransportError::Closed),
        }
    }

    fn try_recv(&mut self) -> Result<Option<TimestampedFrame>, TransportError> {
        match self.port.as_mut() {
            Some(p) => p.try_recv(),
            None => Err(TransportError::Closed),
        }
    }
}

impl Drop for LentPort {
    fn drop(&mut self) {
        if let (Some(port), Ok(mut slot)) = (self.port.take(), self.home.lock()) {
            *slot = Some(port);
        }
    }
}

/// `uri` parsed, if it names a port the bench can join.
fn port_uri(uri: &str) -> anyhow::Result<TransportUri> {
    let parsed: TransportUri = uri.parse().with_context(|| format!("--port {uri}"))?;
    if let TransportUri::Virtual { .. } = parsed {
        anyhow::bail!(
            "--port {uri}: the virtual bus is the bench's own; give socketcan://IFACE or \
             socketcand://HOST:PORT/BUS"
        );
    }
    Ok(parsed)
}

fn open_port(uri: &str) -> anyhow::Result<GatewayPort> {
    let parsed = port_uri(uri)?;
    let port: Box<dyn Transport> = match &parsed {
        TransportUri::SocketCan { .. } => {
            Box::new(SocketCanPort::open_uri(&parsed).with_context(|| format!("--port {uri}"))?)
        }
        TransportUri::Socketcand { .. } => Box::new(
            SocketcandClient::connect_uri(&parsed).with_context(|| format!("--port {uri}"))?,
        ),
        TransportUri::Virtual { .. } => unreachable!("refused by port_uri"),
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

/// Runs `s` in real time on `bench`'s ports, with the flags of `args`.
pub fn run_one(
    args: &Args,
    bench: &RtBench,
    s: &Scenario,
    stop: &StopHandle,
    replay: &[io_adapters::candump::LogEntry],
) -> anyhow::Result<Result<RunOutput, ScenarioErrors>> {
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
    let opts = bench.options(stop, replay, Some(Box::new(status)))?;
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
        errln!();
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bench_with_server() -> RtBench {
        let hil = HilArgs {
            external: Vec::new(),
            socketcand: Some("127.0.0.1:0".parse().unwrap()),
            ports: Vec::new(),
            wait_external: 0.0,
        };
        let rt = RtArgs {
            rt_priority: None,
            cpu: None,
            spin_us: 0,
            overrun: plant_rt::executive::OverrunPolicy::Skip,
            no_mlock: true,
            timing_window_ms: None,
        };
        RtBench::new(&hil, &rt).unwrap()
    }

    #[test]
    fn the_socketcand_port_is_lent_to_one_realtime_run_at_a_time() {
        let bench = bench_with_server();
        assert!(bench.socketcand_addr().is_some());
        assert_eq!(bench.clock(), RunClock::Realtime { ports: 1 });
        let stop = StopHandle::new();
        let first = bench.options(&stop, &[], None).unwrap();
        assert_eq!(first.ports.len(), 1);
        let busy = bench
            .options(&stop, &[], None)
            .err()
            .expect("held by the first");
        assert!(
            format!("{busy:#}").contains("held by another run"),
            "{busy:#}"
        );
        // The first run's gateway drops its ports: the next run has the server's port again.
        drop(first);
        let second = bench.options(&stop, &[], None).unwrap();
        assert_eq!(second.ports.len(), 1);
    }

    #[test]
    fn a_port_uri_on_the_virtual_bus_is_refused_before_any_run() {
        let hil = HilArgs {
            external: vec!["hcu".into()],
            socketcand: None,
            ports: vec!["virtual://vcan".into()],
            wait_external: 0.0,
        };
        let rt = bench_with_server().rt;
        let e = RtBench::new(&hil, &rt).err().expect("refused");
        assert!(
            format!("{e:#}").contains("the virtual bus is the bench's own"),
            "{e:#}"
        );
    }
}
