//! One conformance suite for every [`Transport`], written once (iceoryx2 style) and run against
//! `virtual://`, the socketcand server/client pair and SocketCAN (in the VM).
//!
//! A transport under test is a [`Harness`]: two connected ports `a` and `b` (what `a` sends, `b`
//! receives, and the other way round where the transport allows), a `settle` hook that lets time
//! pass (advance the virtual bus, or sleep a little for real I/O), and the transport's
//! [`Capabilities`]. A factory makes a fresh harness for each case, so cases do not see each
//! other's frames.

use std::time::{Duration, Instant};

use crate::frame::{CanFrame, EXTENDED_ID_MAX, STANDARD_ID_MAX};
use crate::transport::{TimestampedFrame, Transport, TransportError};

/// What a transport can carry; a case checks that what it cannot carry is refused cleanly.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Capabilities {
    /// Remote (RTR) frames in both directions.
    pub remote_frames: bool,
    /// Error frames sent by `a` reach `b`.
    pub error_frames_a_to_b: bool,
    /// `b` can send to `a` (false for a listen-only pair).
    pub b_to_a: bool,
}

/// Two connected ports of one transport and how to let time pass.
pub struct Harness {
    /// The sending side of the pair.
    pub a: Box<dyn Transport>,
    /// The receiving side of the pair.
    pub b: Box<dyn Transport>,
    /// Lets time pass once (called between polls while waiting for frames).
    pub settle: Box<dyn FnMut()>,
    /// What the transport can carry.
    pub caps: Capabilities,
    /// Longest wait for an expected frame.
    pub timeout: Duration,
}

/// One case of the suite: its name and body.
pub struct Case {
    /// Name, as the report shows it.
    pub name: &'static str,
    /// The body; `Err` says what went wrong.
    pub run: fn(&mut Harness) -> Result<(), String>,
}

/// Every case of the suite.
pub const CASES: &[Case] = &[
    Case {
        name: "round_trip_both_directions",
        run: round_trip_both_directions,
    },
    Case {
        name: "ordering_is_kept",
        run: ordering_is_kept,
    },
    Case {
        name: "standard_and_extended_ids",
        run: standard_and_extended_ids,
    },
    Case {
        name: "dlc_0_to_8",
        run: dlc_0_to_8,
    },
    Case {
        name: "remote_frames",
        run: remote_frames,
    },
    Case {
        name: "error_frames",
        run: error_frames,
    },
    Case {
        name: "invalid_frames_are_refused",
        run: invalid_frames_are_refused,
    },
    Case {
        name: "nothing_arrives_unsent",
        run: nothing_arrives_unsent,
    },
];

/// Runs every case, each on a fresh harness from `make`; returns the failures as
/// `(case name, what went wrong)`, empty when the transport conforms.
pub fn run_all(make: &mut dyn FnMut() -> Harness) -> Vec<(&'static str, String)> {
    let mut failures = Vec::new();
    for case in CASES {
        let mut h = make();
        if let Err(why) = (case.run)(&mut h) {
            tracing::error!(case = case.name, "conformance failure: {why}");
            failures.push((case.name, why));
        }
    }
    failures
}

/// Sends `frame` from `tx`, letting time pass while the queue is full.
fn send(h: &mut Harness, from_a: bool, frame: &CanFrame) -> Result<(), String> {
    let deadline = Instant::now() + h.timeout;
    loop {
        let port = if from_a { &mut h.a } else { &mut h.b };
        match port.send(frame) {
            Ok(()) => return Ok(()),
            Err(TransportError::TxQueueFull) if Instant::now() < deadline => (h.settle)(),
            Err(e) => return Err(format!("send {frame:?}: {e}")),
        }
    }
}

/// Receives `n` frames on `b` (or `a`), waiting at most the harness timeout.
fn recv_n(h: &mut Harness, on_b: bool, n: usize) -> Result<Vec<TimestampedFrame>, String> {
    let deadline = Instant::now() + h.timeout;
    let mut got = Vec::with_capacity(n);
    while got.len() < n {
        let port = if on_b { &mut h.b } else { &mut h.a };
        match port.try_recv() {
            Ok(Some(f)) => got.push(f),
            Ok(None) if Instant::now() < deadline => (h.settle)(),
            Ok(None) => {
                return Err(format!(
                    "timed out after {:?}: received {} of {n} frames: {:?}",
                    h.timeout,
                    got.len(),
                    got.iter().map(|f| f.frame).collect::<Vec<_>>()
                ))
            }
            Err(e) => return Err(format!("receive: {e}")),
        }
    }
    Ok(got)
}

/// Checks nothing more arrives on `b` within a short while.
fn expect_quiet(h: &mut Harness, on_b: bool) -> Result<(), String> {
    let until = Instant::now() + (h.timeout / 10).min(Duration::from_millis(200));
    while Instant::now() < until {
        let port = if on_b { &mut h.b } else { &mut h.a };
        match port.try_recv() {
            Ok(Some(f)) => return Err(format!("unexpected frame {:?}", f.frame)),
            Ok(None) => (h.settle)(),
            Err(e) => return Err(format!("receive: {e}")),
        }
    }
    Ok(())
}

fn transfer(h: &mut Harness, from_a: bool, frames: &[CanFrame]) -> Result<(), String> {
    for f in frames {
        send(h, from_a, f)?;
    }
    let got = recv_n(h, from_a, frames.len())?;
    for (i, (want, got)) in frames.iter().zip(&got).enumerate() {
        if *want != got.frame {
            return Err(format!(
                "frame {i}: sent {want:?}, received {:?}",
                got.frame
            ));
        }
    }
    if got.windows(2).any(|w| w[1].t_ns < w[0].t_ns) {
        return Err("receive time stamps go backwards".into());
    }
    expect_quiet(h, from_a)
}

fn ext(id: u32, data: &[u8]) -> CanFrame {
    let mut f = CanFrame::standard(0, data);
    f.id = id;
    f.extended = true;
    f
}

fn round_trip_both_directions(h: &mut Harness) -> Result<(), String> {
    transfer(
        h,
        true,
        &[CanFrame::standard(0x123, &[0xDE, 0xAD, 0xBE, 0xEF])],
    )?;
    if h.caps.b_to_a {
        transfer(h, false, &[CanFrame::standard(0x321, &[1, 2, 3])])?;
    }
    Ok(())
}

fn ordering_is_kept(h: &mut Harness) -> Result<(), String> {
    let frames: Vec<_> = (0u8..20)
        .map(|i| CanFrame::standard(0x200, &[i, 0x55, i.wrapping_mul(7)]))
        .collect();
    transfer(h, true, &frames)?;
    if h.caps.b_to_a {
        transfer(h, false, &frames)?;
    }
    Ok(())
}

fn standard_and_extended_ids(h: &mut Harness) -> Result<(), String> {
    for f in [
        CanFrame::standard(0x000, &[1]),
        CanFrame::standard(STANDARD_ID_MAX, &[2]),
        CanFrame::standard(0x123, &[3]),
        ext(0x123, &[4]),
        ext(0, &[5]),
        ext(EXTENDED_ID_MAX, &[6]),
    ] {
        transfer(h, true, &[f])?;
    }
    Ok(())
}

fn dlc_0_to_8(h: &mut Harness) -> Result<(), String> {
    let payload = [0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88];
    for n in 0..=8 {
        transfer(
            h,
            true,
            &[CanFrame::standard(0x100 + n as u32, &payload[..n])],
        )?;
    }
    Ok(())
}

fn remote_frames(h: &mut Harness) -> Result<(), String> {
    let mut rtr = CanFrame::standard(0x345, &[]);
    rtr.rtr = true;
    rtr.len = 2;
    if h.caps.remote_frames {
        transfer(h, true, &[rtr])?;
        let mut ext_rtr = ext(0x1234_5678, &[]);
        ext_rtr.rtr = true;
        transfer(h, true, &[ext_rtr])
    } else {
        match h.a.send(&rtr) {
            Err(TransportError::InvalidFrame(_)) => expect_quiet(h, true),
            other => Err(format!(
                "remote frame not supported but send gave {other:?}"
            )),
        }
    }
}

fn error_frames(h: &mut Harness) -> Result<(), String> {
    // CAN_ERR_CRTL (0x4) with "RX buffer overflow" in data[1], as a controller reports it.
    let mut err = CanFrame::standard(0x4, &[0, 0x01, 0, 0, 0, 0, 0, 0]);
    err.error = true;
    if h.caps.error_frames_a_to_b {
        transfer(h, true, &[err])
    } else {
        match h.a.send(&err) {
            Err(TransportError::InvalidFrame(_)) => expect_quiet(h, true),
            other => Err(format!(
                "error frames not supported but send gave {other:?}"
            )),
        }
    }
}

fn invalid_frames_are_refused(h: &mut Harness) -> Result<(), String> {
    let mut long = CanFrame::standard(0x10, &[0; 8]);
    long.len = 9;
    let mut big_id = CanFrame::standard(0, &[]);
    big_id.id = 0x800;
    for bad in [long, big_id] {
        match h.a.send(&bad) {
            Err(TransportError::InvalidFrame(_)) => {}
            other => return Err(format!("invalid frame {bad:?} gave {other:?}")),
        }
    }
    expect_quiet(h, true)
}

fn nothing_arrives_unsent(h: &mut Harness) -> Result<(), String> {
    expect_quiet(h, true)?;
    expect_quiet(h, false)
}

/// Harness for `virtual://`: two nodes of a fresh virtual bus at 500 kbit/s; `settle` advances
/// bus time by 1 ms.
pub fn virtual_harness() -> Harness {
    use std::cell::RefCell;
    use std::rc::Rc;

    use crate::bus::{BusConfig, VirtualBus, VirtualPort};
    let bus = Rc::new(RefCell::new(VirtualBus::new(BusConfig::default())));
    let a = VirtualPort::attach(&bus, "a").expect("attach a");
    let b = VirtualPort::attach(&bus, "b").expect("attach b");
    Harness {
        a: Box::new(a),
        b: Box::new(b),
        settle: Box::new(move || {
            let mut bus = bus.borrow_mut();
            let t_ns = bus.now_ns() + 1_000_000;
            bus.advance(t_ns);
        }),
        caps: Capabilities {
            remote_frames: true,
            error_frames_a_to_b: false,
            b_to_a: true,
        },
        timeout: Duration::from_secs(2),
    }
}

/// Harness for socketcand over loopback: `a` is the tick side of a [`SocketcandServer`] on
/// 127.0.0.1 (a free port), `b` a [`SocketcandClient`] connected to it. Waits until the client
/// receives the bus's frames.
///
/// [`SocketcandServer`]: crate::socketcand::SocketcandServer
/// [`SocketcandClient`]: crate::socketcand::SocketcandClient
pub fn socketcand_loopback_harness() -> Harness {
    use std::sync::atomic::Ordering;

    use crate::socketcand::{SocketcandClient, SocketcandServer};
    let (server, port) =
        SocketcandServer::bind("127.0.0.1:0".parse().expect("address"), "can0").expect("bind");
    let addr = server.local_addr();
    let client =
        SocketcandClient::connect(&addr.ip().to_string(), addr.port(), "can0").expect("connect");
    let deadline = Instant::now() + Duration::from_secs(5);
    while server.stats().clients_streaming.load(Ordering::Relaxed) == 0 {
        assert!(Instant::now() < deadline, "client never entered raw mode");
        std::thread::sleep(Duration::from_millis(1));
    }
    Harness {
        a: Box::new(port),
        b: Box::new(client),
        // The server lives as long as the harness.
        settle: Box::new(move || {
            let _ = &server;
            std::thread::sleep(Duration::from_micros(200));
        }),
        caps: Capabilities {
            remote_frames: false,
            error_frames_a_to_b: true,
            b_to_a: true,
        },
        timeout: Duration::from_secs(5),
    }
}

/// Harness for SocketCAN: two sockets on interface `iface` (e.g. `vcan0`); `settle` sleeps
/// 200 us. Only where the kernel has SocketCAN (the VM test).
pub fn socketcan_harness(iface: &str) -> Result<Harness, crate::socketcan_port::SocketCanError> {
    use crate::socketcan_port::SocketCanPort;
    Ok(Harness {
        a: Box::new(SocketCanPort::open(iface)?),
        b: Box::new(SocketCanPort::open(iface)?),
        settle: Box::new(|| std::thread::sleep(Duration::from_micros(200))),
        caps: Capabilities {
            remote_frames: true,
            error_frames_a_to_b: true,
            b_to_a: true,
        },
        timeout: Duration::from_secs(5),
    })
}
