//! socketcand client transport (`socketcand://HOST:PORT/BUS`).
//!
//! [`SocketcandClient::connect`] does the handshake (`< hi >`, `< open BUS >`, `< ok >`,
//! `< rawmode >`, `< ok >`) on the calling thread, then hands the connection to two I/O threads:
//! a reader (server frames -> ring -> tick) and a writer (tick -> ring -> `< send .. >`). The tick
//! side only touches the two lock-free rings.

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use plant_rt::executive::{monotonic_ns, spsc_ring, RingReceiver, RingSender};

use super::protocol::{self, parse_server_message, ElementParser, ServerMessage};
use super::{check_frame, SocketcandError};
use crate::frame::CanFrame;
use crate::transport::{TimestampedFrame, Transport, TransportError};
use crate::uri::TransportUri;

/// Set-up of a [`SocketcandClient`]; `Default` documents the defaults.
#[derive(Clone, Debug)]
pub struct ClientConfig {
    /// Time to connect and to complete the handshake. Default 5 s.
    pub timeout: Duration,
    /// Slots of each ring (frames). Default 1024.
    pub ring_capacity: usize,
    /// How often the writer thread drains the tick's ring. Default 500 us.
    pub poll_interval: Duration,
}

impl Default for ClientConfig {
    fn default() -> Self {
        ClientConfig {
            timeout: Duration::from_secs(5),
            ring_capacity: 1024,
            poll_interval: Duration::from_micros(500),
        }
    }
}

/// A connection to a socketcand server in raw mode, as a [`Transport`].
///
/// Received frames carry CLOCK_MONOTONIC time of their arrival (the server's own time stamp is
/// wall time on another machine). Remote and error frames cannot be sent (socketcand has no
/// syntax for them); error frames from the server are received as error frames.
#[derive(Debug)]
pub struct SocketcandClient {
    tx: RingSender<CanFrame>,
    rx: RingReceiver<TimestampedFrame>,
    stop: Arc<AtomicBool>,
    stream: TcpStream,
    rx_dropped: Arc<AtomicU64>,
    threads: Vec<JoinHandle<()>>,
}

fn handshake_next(
    stream: &mut TcpStream,
    parser: &mut ElementParser,
    pending: &mut VecDeque<String>,
    deadline: Instant,
    expected: &'static str,
) -> Result<String, SocketcandError> {
    let mut buf = [0u8; 1024];
    loop {
        if let Some(e) = pending.pop_front() {
            return Ok(e);
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(SocketcandError::Handshake {
                expected,
                got: "nothing (timed out)".into(),
            });
        }
        let _ = stream.set_read_timeout(Some(left));
        let n = match stream.read(&mut buf) {
            Ok(0) => {
                return Err(SocketcandError::Handshake {
                    expected,
                    got: "end of stream".into(),
                })
            }
            Ok(n) => n,
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => continue,
            Err(e) => {
                return Err(SocketcandError::Handshake {
                    expected,
                    got: format!("I/O error {e}"),
                })
            }
        };
        parser.feed(&buf[..n], |el| {
            pending.push_back(match el {
                Ok(t) => t.to_owned(),
                Err(e) => format!("(bad element: {e})"),
            })
        });
    }
}

fn expect(
    stream: &mut TcpStream,
    parser: &mut ElementParser,
    pending: &mut VecDeque<String>,
    deadline: Instant,
    expected: &'static str,
    want: ServerMessage<'static>,
) -> Result<(), SocketcandError> {
    let got = handshake_next(stream, parser, pending, deadline, expected)?;
    match parse_server_message(&got) {
        Ok(m) if m == want => Ok(()),
        _ => Err(SocketcandError::Handshake {
            expected,
            got: format!("< {got} >"),
        }),
    }
}

impl SocketcandClient {
    /// Connects to `host:port`, opens `bus` in raw mode, with the default [`ClientConfig`].
    pub fn connect(host: &str, port: u16, bus: &str) -> Result<Self, SocketcandError> {
        Self::connect_with(host, port, bus, ClientConfig::default())
    }

    /// Connects to the server a `socketcand://HOST:PORT/BUS` URI names.
    pub fn connect_uri(uri: &TransportUri) -> Result<Self, SocketcandError> {
        match uri {
            TransportUri::Socketcand { host, port, bus } => Self::connect(host, *port, bus),
            other => Err(SocketcandError::Connect {
                addr: other.to_string(),
                source: std::io::Error::new(ErrorKind::InvalidInput, "not a socketcand:// URI"),
            }),
        }
    }

    /// As [`connect`](Self::connect), with a configuration.
    pub fn connect_with(
        host: &str,
        port: u16,
        bus: &str,
        config: ClientConfig,
    ) -> Result<Self, SocketcandError> {
        let addr_s = format!("{host}:{port}");
        let conn_err = |source| SocketcandError::Connect {
            addr: addr_s.clone(),
            source,
        };
        if bus.is_empty() || bus.len() > protocol::MAX_BUS_NAME_LEN {
            return Err(SocketcandError::BadBusName(bus.to_owned()));
        }
        let addrs: Vec<_> = (host, port).to_socket_addrs().map_err(conn_err)?.collect();
        let mut last = std::io::Error::new(ErrorKind::NotFound, "host has no address");
        let mut stream = None;
        for a in addrs {
            match TcpStream::connect_timeout(&a, config.timeout) {
                Ok(s) => {
                    stream = Some(s);
                    break;
                }
                Err(e) => last = e,
            }
        }
        let mut stream = stream.ok_or_else(|| conn_err(last))?;
        let _ = stream.set_nodelay(true);
        let deadline = Instant::now() + config.timeout;
        let mut parser = ElementParser::new();
        let mut pending = VecDeque::new();
        let io = |e| SocketcandError::Handshake {
            expected: "a writable connection",
            got: format!("I/O error {e}"),
        };
        expect(
            &mut stream,
            &mut parser,
            &mut pending,
            deadline,
            "< hi >",
            ServerMessage::Hi,
        )?;
        let mut out = Vec::new();
        protocol::encode_open(&mut out, bus);
        stream.write_all(&out).map_err(io)?;
        expect(
            &mut stream,
            &mut parser,
            &mut pending,
            deadline,
            "< ok > to open",
            ServerMessage::Ok,
        )?;
        stream.write_all(b"< rawmode >").map_err(io)?;
        expect(
            &mut stream,
            &mut parser,
            &mut pending,
            deadline,
            "< ok > to rawmode",
            ServerMessage::Ok,
        )?;
        tracing::info!(addr = %addr_s, bus, "socketcand client in raw mode");

        let (tick_tx, mut io_rx) = spsc_ring::<CanFrame>(config.ring_capacity);
        let (mut io_tx, tick_rx) = spsc_ring::<TimestampedFrame>(config.ring_capacity);
        let stop = Arc::new(AtomicBool::new(false));
        let rx_dropped = Arc::new(AtomicU64::new(0));
        // Frames that came with the last `< ok >`.
        for el in pending.drain(..) {
            if let Ok(ServerMessage::Frame { frame, .. }) = parse_server_message(&el) {
                let _ = io_tx.push(TimestampedFrame {
                    t_ns: monotonic_ns(),
                    frame,
                });
            }
        }
        let spawn_err = SocketcandError::Runtime;
        let mut rd = stream.try_clone().map_err(spawn_err)?;
        let mut wr = stream.try_clone().map_err(spawn_err)?;
        let _ = rd.set_read_timeout(Some(Duration::from_millis(100)));
        let (stop_r, stop_w, dropped) = (
            Arc::clone(&stop),
            Arc::clone(&stop),
            Arc::clone(&rx_dropped),
        );
        let reader = std::thread::Builder::new()
            .name("socketcand-client-rx".into())
            .spawn(move || {
                let mut buf = [0u8; 4096];
                while !stop_r.load(Ordering::Relaxed) {
                    let n = match rd.read(&mut buf) {
                        Ok(0) => break,
                        Ok(n) => n,
                        Err(e)
                            if matches!(
                                e.kind(),
                                ErrorKind::WouldBlock
                                    | ErrorKind::TimedOut
                                    | ErrorKind::Interrupted
                            ) =>
                        {
                            continue
                        }
                        Err(e) => {
                            tracing::warn!("socketcand client read: {e}");
                            break;
                        }
                    };
                    parser.feed(&buf[..n], |el| match el.map(parse_server_message) {
                        Ok(Ok(ServerMessage::Frame { frame, .. })) => {
                            let tf = TimestampedFrame {
                                t_ns: monotonic_ns(),
                                frame,
                            };
                            if io_tx.push(tf).is_err() {
                                dropped.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                        Ok(Ok(ServerMessage::Error(text))) => {
                            tracing::warn!("socketcand server: error {text}")
                        }
                        Ok(Ok(_)) => {}
                        Ok(Err(e)) | Err(e) => {
                            tracing::warn!("socketcand server sent a bad element: {e}")
                        }
                    });
                }
                // Dropping `io_tx` tells the tick the connection is gone.
            })
            .map_err(spawn_err)?;
        let poll = config.poll_interval;
        let writer = std::thread::Builder::new()
            .name("socketcand-client-tx".into())
            .spawn(move || {
                let mut out = Vec::with_capacity(4096);
                while !stop_w.load(Ordering::Relaxed) && !io_rx.is_abandoned() {
                    out.clear();
                    while out.len() < 4000 {
                        match io_rx.pop() {
                            Some(f) => protocol::encode_send(&mut out, &f),
                            None => break,
                        }
                    }
                    if out.is_empty() {
                        std::thread::sleep(poll);
                    } else if let Err(e) = wr.write_all(&out) {
                        tracing::warn!("socketcand client write: {e}");
                        break;
                    }
                }
            })
            .map_err(spawn_err)?;
        Ok(SocketcandClient {
            tx: tick_tx,
            rx: tick_rx,
            stop,
            stream,
            rx_dropped,
            threads: vec![reader, writer],
        })
    }

    /// Frames received but dropped because the tick did not take them fast enough.
    pub fn rx_dropped(&self) -> u64 {
        self.rx_dropped.load(Ordering::Relaxed)
    }

    /// Frames `send` refused because the ring to the writer thread was full.
    pub fn tx_dropped(&self) -> u64 {
        self.tx.dropped()
    }
}

impl Drop for SocketcandClient {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.stream.shutdown(Shutdown::Both);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Transport for SocketcandClient {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        check_frame(frame, false)?;
        if self.tx.is_abandoned() {
            return Err(TransportError::Closed);
        }
        if self.tx.push_or_drop(*frame) {
            Ok(())
        } else {
            Err(TransportError::TxQueueFull)
        }
    }

    fn try_recv(&mut self) -> Result<Option<TimestampedFrame>, TransportError> {
        super::ring_try_recv(&mut self.rx)
    }
}
