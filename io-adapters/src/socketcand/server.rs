//! socketcand server: TCP clients take part in the bench's bus, in raw mode.
//!
//! Threading: the tick owns a [`SocketcandPort`]; one I/O thread runs a single-threaded tokio
//! runtime with the listener and one task per client. Between them, two preallocated lock-free
//! SPSC rings ([`plant_rt::executive::spsc_ring`]):
//! - tick -> I/O: every frame the bench sends on this port; the I/O thread copies each into every
//!   raw-mode client's bounded queue, dropping (and counting) for a client whose queue is full,
//!   so a slow client never slows anyone else, least of all the tick;
//! - I/O -> tick: every frame a client sends with `< send .. >`, stamped with CLOCK_MONOTONIC
//!   when it arrived; dropped and counted when the ring is full.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use plant_rt::executive::{monotonic_ns, spsc_ring, RingReceiver, RingSender};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, watch};

use super::protocol::{
    self, beacon_text, parse_client_command, ClientCommand, ElementParser, ProtocolError,
};
use super::{check_frame, unix_time_ns, SocketcandError};
use crate::frame::CanFrame;
use crate::transport::{TimestampedFrame, Transport, TransportError};

/// Set-up of a [`SocketcandServer`]; `Default` documents the defaults.
#[derive(Clone, Debug)]
pub struct ServerConfig {
    /// Slots of the tick -> I/O ring (frames). Default 1024: one second of a busy port.
    pub tx_ring_capacity: usize,
    /// Slots of the I/O -> tick ring (frames). Default 1024.
    pub rx_ring_capacity: usize,
    /// Frames queued per client before frames for it are dropped. Default 1024.
    pub client_queue_capacity: usize,
    /// Largest number of clients at once; more are greeted with an error and closed. Default 16.
    pub max_clients: usize,
    /// Protocol errors a client may make before it is dropped. Default 16.
    pub max_protocol_errors: u32,
    /// Time after `< ok >` to `< rawmode >` before frames flow to the client, so that strict
    /// clients (python-can) read the `< ok >` alone. Default 50 ms.
    pub rawmode_grace: Duration,
    /// How often the I/O thread drains the tick's ring. Default 500 us.
    pub poll_interval: Duration,
    /// Send the UDP discovery beacon to port 42000 this often; `None` (the default) sends none.
    pub beacon_interval: Option<Duration>,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            tx_ring_capacity: 1024,
            rx_ring_capacity: 1024,
            client_queue_capacity: 1024,
            max_clients: 16,
            max_protocol_errors: 16,
            rawmode_grace: Duration::from_millis(50),
            poll_interval: Duration::from_micros(500),
            beacon_interval: None,
        }
    }
}

/// Counters of a server, readable from any thread.
#[derive(Debug, Default)]
pub struct ServerStats {
    /// Clients accepted since start.
    pub clients_accepted: AtomicU64,
    /// Clients connected now.
    pub clients_connected: AtomicU64,
    /// Clients in raw mode that receive the bus's frames now.
    pub clients_streaming: AtomicU64,
    /// Clients dropped for protocol errors or because the server was full.
    pub clients_refused: AtomicU64,
    /// Frames delivered into client queues.
    pub frames_to_clients: AtomicU64,
    /// Frames dropped because a client's queue was full (slow client).
    pub frames_dropped_slow_client: AtomicU64,
    /// Frames received from clients and passed to the tick.
    pub frames_from_clients: AtomicU64,
    /// Frames from clients dropped because the ring to the tick was full.
    pub frames_dropped_rx_ring_full: AtomicU64,
    /// Protocol errors seen (each answered with `< error .. >`).
    pub protocol_errors: AtomicU64,
}

impl ServerStats {
    fn inc(c: &AtomicU64) {
        c.fetch_add(1, Ordering::Relaxed);
    }
}

#[derive(Clone, Copy, Debug)]
struct Outbound {
    frame: CanFrame,
    t_unix_ns: u64,
}

/// The tick side of a socketcand server: a [`Transport`] like any other port.
///
/// `send` puts the frame in the ring to the I/O thread (every raw-mode client gets it);
/// `try_recv` takes frames clients sent. Neither blocks, locks or allocates.
#[derive(Debug)]
pub struct SocketcandPort {
    tx: RingSender<Outbound>,
    rx: RingReceiver<TimestampedFrame>,
}

impl SocketcandPort {
    /// Frames `send` refused because the ring to the I/O thread was full.
    pub fn tx_dropped(&self) -> u64 {
        self.tx.dropped()
    }
}

impl Transport for SocketcandPort {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        check_frame(frame, true)?;
        if self.tx.is_abandoned() {
            return Err(TransportError::Closed);
        }
        let item = Outbound {
            frame: *frame,
            t_unix_ns: unix_time_ns(),
        };
        if self.tx.push_or_drop(item) {
            Ok(())
        } else {
            Err(TransportError::TxQueueFull)
        }
    }

    fn try_recv(&mut self) -> Result<Option<TimestampedFrame>, TransportError> {
        super::ring_try_recv(&mut self.rx)
    }
}

/// A running socketcand server. Dropping it (or [`shutdown`](Self::shutdown)) stops the I/O
/// thread and closes every client.
#[derive(Debug)]
pub struct SocketcandServer {
    local_addr: SocketAddr,
    stats: Arc<ServerStats>,
    stop: Option<watch::Sender<bool>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

type Clients = Vec<(u64, mpsc::Sender<Outbound>)>;

impl SocketcandServer {
    /// Binds `addr` (port 0 picks a free port) serving bus `bus_name`, with the default
    /// [`ServerConfig`]. Returns the server handle and the tick's port.
    pub fn bind(
        addr: SocketAddr,
        bus_name: &str,
    ) -> Result<(SocketcandServer, SocketcandPort), SocketcandError> {
        Self::bind_with(addr, bus_name, ServerConfig::default())
    }

    /// As [`bind`](Self::bind), with a configuration.
    pub fn bind_with(
        addr: SocketAddr,
        bus_name: &str,
        config: ServerConfig,
    ) -> Result<(SocketcandServer, SocketcandPort), SocketcandError> {
        if bus_name.is_empty() || bus_name.len() > protocol::MAX_BUS_NAME_LEN {
            return Err(SocketcandError::BadBusName(bus_name.to_owned()));
        }
        let std_listener =
            std::net::TcpListener::bind(addr).map_err(|e| SocketcandError::Bind(addr, e))?;
        std_listener
            .set_nonblocking(true)
            .map_err(|e| SocketcandError::Bind(addr, e))?;
        let local_addr = std_listener
            .local_addr()
            .map_err(|e| SocketcandError::Bind(addr, e))?;
        let (tick_tx, io_rx) = spsc_ring::<Outbound>(config.tx_ring_capacity);
        let (io_tx, tick_rx) = spsc_ring::<TimestampedFrame>(config.rx_ring_capacity);
        let stats = Arc::new(ServerStats::default());
        let (stop_tx, stop_rx) = watch::channel(false);
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(SocketcandError::Runtime)?;
        let bus = bus_name.to_owned();
        let st = Arc::clone(&stats);
        let thread = std::thread::Builder::new()
            .name(format!("socketcand-{}", local_addr.port()))
            .spawn(move || {
                rt.block_on(async move {
                    match TcpListener::from_std(std_listener) {
                        Ok(listener) => {
                            serve(listener, local_addr, bus, config, st, io_rx, io_tx, stop_rx)
                                .await
                        }
                        Err(e) => tracing::error!("socketcand: listener: {e}"),
                    }
                });
            })
            .map_err(SocketcandError::Runtime)?;
        tracing::info!(%local_addr, bus = bus_name, "socketcand server listening");
        Ok((
            SocketcandServer {
                local_addr,
                stats,
                stop: Some(stop_tx),
                thread: Some(thread),
            },
            SocketcandPort {
                tx: tick_tx,
                rx: tick_rx,
            },
        ))
    }

    /// The address the server listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The server's counters.
    pub fn stats(&self) -> &ServerStats {
        &self.stats
    }

    /// Stops the server and waits for its I/O thread.
    pub fn shutdown(mut self) {
        self.stop_and_join();
    }

    fn stop_and_join(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(true);
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for SocketcandServer {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

#[allow(clippy::too_many_arguments)]
async fn serve(
    listener: TcpListener,
    local_addr: SocketAddr,
    bus: String,
    config: ServerConfig,
    stats: Arc<ServerStats>,
    mut from_tick: RingReceiver<Outbound>,
    to_tick: RingSender<TimestampedFrame>,
    mut stop: watch::Receiver<bool>,
) {
    // Client tasks on this one thread share the ring's producer; the tick never sees this lock.
    let to_tick = Arc::new(Mutex::new(to_tick));
    let clients: Arc<Mutex<Clients>> = Arc::new(Mutex::new(Vec::new()));
    let mut next_id = 0u64;
    let mut poll = tokio::time::interval(config.poll_interval);
    poll.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut beacon = match config.beacon_interval {
        Some(iv) => match tokio::net::UdpSocket::bind("0.0.0.0:0").await {
            Ok(sock) if sock.set_broadcast(true).is_ok() => {
                let text = beacon_text(
                    "minibus-bench",
                    "minibus HIL bench",
                    &format!("can://{}:{}", local_addr.ip(), local_addr.port()),
                    &bus,
                );
                Some((sock, text, tokio::time::interval(iv)))
            }
            _ => {
                tracing::warn!("socketcand: cannot open the beacon socket; no beacon");
                None
            }
        },
        None => None,
    };
    let (done_tx, mut done_rx) = mpsc::unbounded_channel::<u64>();
    loop {
        tokio::select! {
            _ = stop.changed() => break,
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => {
                    ServerStats::inc(&stats.clients_accepted);
                    let _ = stream.set_nodelay(true);
                    let id = next_id;
                    next_id += 1;
                    let full = clients.lock().map(|c| c.len()).unwrap_or(0) >= config.max_clients
                        || stats.clients_connected.load(Ordering::Relaxed) as usize >= config.max_clients;
                    if full {
                        ServerStats::inc(&stats.clients_refused);
                        tokio::spawn(refuse(stream));
                        continue;
                    }
                    tracing::info!(%peer, "socketcand client connected");
                    stats.clients_connected.fetch_add(1, Ordering::Relaxed);
                    let ctx = ClientCtx {
                        id,
                        bus: bus.clone(),
                        config: config.clone(),
                        stats: Arc::clone(&stats),
                        clients: Arc::clone(&clients),
                        to_tick: Arc::clone(&to_tick),
                    };
                    let done = done_tx.clone();
                    let mut stop_c = stop.clone();
                    tokio::spawn(async move {
                        tokio::select! {
                            r = client(stream, &ctx) => {
                                if let Err(e) = r { tracing::info!(%peer, "socketcand client gone: {e}"); }
                            }
                            _ = stop_c.changed() => {}
                        }
                        let _ = done.send(ctx.id);
                    });
                }
                Err(e) => tracing::warn!("socketcand accept: {e}"),
            },
            Some(id) = done_rx.recv() => {
                if let Ok(mut c) = clients.lock() {
                    let before = c.len();
                    c.retain(|(cid, _)| *cid != id);
                    if c.len() < before {
                        stats.clients_streaming.fetch_sub(1, Ordering::Relaxed);
                    }
                }
                stats.clients_connected.fetch_sub(1, Ordering::Relaxed);
            }
            _ = poll.tick() => {
                if let Ok(c) = clients.lock() {
                    while let Some(out) = from_tick.pop() {
                        for (_, q) in c.iter() {
                            match q.try_send(out) {
                                Ok(()) => ServerStats::inc(&stats.frames_to_clients),
                                Err(_) => ServerStats::inc(&stats.frames_dropped_slow_client),
                            }
                        }
                    }
                }
            }
            _ = async { beacon.as_mut().unwrap().2.tick().await }, if beacon.is_some() => {
                if let Some((sock, text, _)) = &beacon {
                    let _ = sock.send_to(text.as_bytes(), "255.255.255.255:42000").await;
                }
            }
        }
    }
}

async fn refuse(mut stream: TcpStream) {
    let mut out = Vec::new();
    protocol::encode_error(&mut out, "too many clients");
    let _ = stream.write_all(&out).await;
}

struct ClientCtx {
    id: u64,
    bus: String,
    config: ServerConfig,
    stats: Arc<ServerStats>,
    clients: Arc<Mutex<Clients>>,
    to_tick: Arc<Mutex<RingSender<TimestampedFrame>>>,
}

#[derive(PartialEq, Eq)]
enum Mode {
    NoBus,
    BusOpen,
    Raw,
}

async fn client(stream: TcpStream, ctx: &ClientCtx) -> Result<(), std::io::Error> {
    let (mut rd, mut wr) = stream.into_split();
    wr.write_all(protocol::HI).await?;
    let mut parser = ElementParser::new();
    let mut buf = [0u8; 4096];
    let mut mode = Mode::NoBus;
    let mut errors = 0u32;
    let mut out = Vec::with_capacity(512);
    let mut frames_rx: Option<mpsc::Receiver<Outbound>> = None;
    let mut raw_since: Option<tokio::time::Instant> = None;
    loop {
        out.clear();
        tokio::select! {
            n = rd.read(&mut buf) => {
                let n = n?;
                if n == 0 {
                    return Ok(());
                }
                let mut replies: Vec<Reply> = Vec::new();
                parser.feed(&buf[..n], |el| replies.push(handle(el, &mut mode, ctx)));
                for r in replies {
                    match r {
                        Reply::None => {}
                        Reply::Bytes(b) => {
                            // Each reply in its own write, as strict clients expect.
                            wr.write_all(&b).await?;
                        }
                        Reply::EnterRaw => {
                            wr.write_all(protocol::OK).await?;
                            raw_since = Some(tokio::time::Instant::now());
                        }
                        Reply::Error(text) => {
                            ServerStats::inc(&ctx.stats.protocol_errors);
                            errors += 1;
                            out.clear();
                            protocol::encode_error(&mut out, text);
                            wr.write_all(&out).await?;
                            if errors >= ctx.config.max_protocol_errors {
                                ServerStats::inc(&ctx.stats.clients_refused);
                                return Err(std::io::Error::other("too many protocol errors"));
                            }
                        }
                    }
                }
            }
            _ = async {
                match raw_since {
                    Some(t) => tokio::time::sleep_until(t + ctx.config.rawmode_grace).await,
                    None => std::future::pending().await,
                }
            }, if frames_rx.is_none() && raw_since.is_some() => {
                let (tx, rx) = mpsc::channel(ctx.config.client_queue_capacity.max(1));
                if let Ok(mut c) = ctx.clients.lock() {
                    c.push((ctx.id, tx));
                    ServerStats::inc(&ctx.stats.clients_streaming);
                }
                frames_rx = Some(rx);
            }
            Some(first) = async {
                match frames_rx.as_mut() {
                    Some(rx) => rx.recv().await,
                    None => std::future::pending().await,
                }
            } => {
                protocol::encode_frame(&mut out, &first.frame, first.t_unix_ns);
                if let Some(rx) = frames_rx.as_mut() {
                    while out.len() < 16 * 1024 {
                        match rx.try_recv() {
                            Ok(f) => protocol::encode_frame(&mut out, &f.frame, f.t_unix_ns),
                            Err(_) => break,
                        }
                    }
                }
                wr.write_all(&out).await?;
            }
        }
    }
}

enum Reply {
    None,
    Bytes(Vec<u8>),
    EnterRaw,
    Error(&'static str),
}

fn handle(el: Result<&str, ProtocolError>, mode: &mut Mode, ctx: &ClientCtx) -> Reply {
    let text = match el {
        Ok(t) => t,
        Err(ProtocolError::Garbage) => return Reply::Error("garbage outside an element"),
        Err(ProtocolError::Overlong) => return Reply::Error("element too long"),
        Err(_) => return Reply::Error("malformed element"),
    };
    let cmd = match parse_client_command(text) {
        Ok(c) => c,
        Err(ProtocolError::UnknownCommand) => return Reply::Error("unknown command"),
        Err(ProtocolError::BadArguments(why)) => return Reply::Error(why),
        Err(_) => return Reply::Error("malformed element"),
    };
    match (cmd, &*mode) {
        (ClientCommand::Echo, _) => Reply::Bytes(protocol::ECHO.to_vec()),
        (ClientCommand::Open(bus), Mode::NoBus) => {
            if bus == ctx.bus {
                *mode = Mode::BusOpen;
                Reply::Bytes(protocol::OK.to_vec())
            } else {
                Reply::Error("could not open bus")
            }
        }
        (ClientCommand::Open(_), _) => Reply::Error("bus already open"),
        (ClientCommand::RawMode, Mode::BusOpen) => {
            *mode = Mode::Raw;
            Reply::EnterRaw
        }
        (ClientCommand::RawMode, Mode::Raw) => Reply::Bytes(protocol::OK.to_vec()),
        (ClientCommand::BcmMode, _) => Reply::Error("bcmmode is not supported by the bench"),
        (ClientCommand::ControlMode, _) => {
            Reply::Error("controlmode is not supported by the bench")
        }
        (ClientCommand::IsoTpMode, _) => Reply::Error("isotpmode is not supported by the bench"),
        (ClientCommand::Send(frame), Mode::Raw) => {
            let tf = TimestampedFrame {
                t_ns: monotonic_ns(),
                frame,
            };
            let pushed = ctx
                .to_tick
                .lock()
                .map(|mut r| r.push(tf).is_ok())
                .unwrap_or(false);
            if pushed {
                ServerStats::inc(&ctx.stats.frames_from_clients);
            } else {
                ServerStats::inc(&ctx.stats.frames_dropped_rx_ring_full);
            }
            Reply::None
        }
        (ClientCommand::RawMode | ClientCommand::Send(_), _) => {
            Reply::Error("open a bus and enter rawmode first")
        }
    }
}
