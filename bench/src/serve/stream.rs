//! The WebSocket streams of a run: `/runs/{id}/telemetry` (decimated samples of chosen signals)
//! and `/runs/{id}/events`. Each stream reads the run's [`Live`] history every 50 ms of wall
//! time (at most 20 messages a second while live; faster only while catching up), so a
//! stream joining late first gets what the run still holds. When the run has ended and the
//! stream has sent everything, it sends its last message and closes. On shutdown the server
//! waits (briefly) for the open streams ([`OpenStreams`]) to send their end once the runs ended.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde_json::{json, Value};

use super::api::{error, no_run, path_rejection, AppState};
use super::live::{self, Live, MAX_HZ};

type Shared = Arc<AppState>;

/// How often a stream looks for new data.
const POLL: Duration = Duration::from_millis(50);
/// Rows in one `samples` message at most.
const MAX_ROWS_PER_MESSAGE: usize = 2000;

/// The streams open now: axum does not wait for upgraded connections on a graceful shutdown,
/// so the server waits for these itself after the runs ended (their `end` messages).
#[derive(Debug, Default)]
pub struct OpenStreams(AtomicUsize);

/// One open stream, counted while it lives.
struct StreamGuard(Arc<OpenStreams>);

impl OpenStreams {
    fn enter(self: &Arc<Self>) -> StreamGuard {
        self.0.fetch_add(1, Ordering::Relaxed);
        StreamGuard(Arc::clone(self))
    }

    /// Streams open now.
    pub fn count(&self) -> usize {
        self.0.load(Ordering::Relaxed)
    }
}

impl Drop for StreamGuard {
    fn drop(&mut self) {
        self.0 .0.fetch_sub(1, Ordering::Relaxed);
    }
}

/// `/runs/{id}/telemetry` query.
#[derive(serde::Deserialize)]
pub struct TelemetryQuery {
    signals: Option<String>,
    hz: Option<u32>,
}

fn upgrade_rejection(r: WebSocketUpgradeRejection) -> Response {
    let status = if r.status() == StatusCode::UPGRADE_REQUIRED {
        StatusCode::UPGRADE_REQUIRED
    } else {
        StatusCode::BAD_REQUEST
    };
    error(
        status,
        format!(
            "this endpoint is a WebSocket stream: connect with a WebSocket client ({})",
            r.body_text()
        ),
    )
}

type Upgrade = Result<WebSocketUpgrade, WebSocketUpgradeRejection>;

fn run_of(s: &AppState, id: Result<Path<String>, PathRejection>) -> Result<Arc<Live>, Response> {
    let Path(id) = id.map_err(path_rejection)?;
    s.registry
        .live(&id)
        .map(|(_, l)| l)
        .ok_or_else(|| no_run(&id))
}

/// The columns a `signals=` list names, or 400 naming the closest of an unknown one.
fn columns(list: Option<&str>) -> Result<Vec<usize>, Response> {
    let Some(list) = list.filter(|l| !l.trim().is_empty()) else {
        return Ok((1..live::N_COLS).collect());
    };
    list.split(',')
        .map(str::trim)
        .filter(|n| !n.is_empty() && *n != "t_s")
        .map(|n| {
            live::column(n).ok_or_else(|| {
                let near = live::closest(n, live::signals().map(|s| s.1)).unwrap_or_default();
                error(
                    StatusCode::BAD_REQUEST,
                    format!("no signal `{n}`; did you mean `{near}`? (GET /signals lists them)"),
                )
            })
        })
        .collect()
}

/// `GET /runs/{id}/telemetry`.
pub async fn telemetry(
    State(s): State<Shared>,
    id: Result<Path<String>, PathRejection>,
    q: Result<Query<TelemetryQuery>, QueryRejection>,
    ws: Upgrade,
) -> Response {
    let live = match run_of(&s, id) {
        Ok(l) => l,
        Err(r) => return r,
    };
    let q = match q {
        Ok(Query(q)) => q,
        Err(r) => {
            return error(
                StatusCode::BAD_REQUEST,
                format!("bad query: {}", r.body_text()),
            )
        }
    };
    let hz = q.hz.unwrap_or(MAX_HZ);
    if !(1..=MAX_HZ).contains(&hz) {
        return error(
            StatusCode::BAD_REQUEST,
            format!("hz = {hz} is out of range: 1 ..= {MAX_HZ} samples per simulated second"),
        );
    }
    let cols = match columns(q.signals.as_deref()) {
        Ok(c) => c,
        Err(r) => return r,
    };
    let ws = match ws {
        Ok(ws) => ws,
        Err(r) => return upgrade_rejection(r),
    };
    let guard = s.streams.enter();
    ws.on_upgrade(move |socket| async move {
        let _open = guard;
        send_telemetry(socket, live, cols, hz).await;
    })
}

async fn send_text(socket: &mut WebSocket, v: &Value) -> bool {
    socket
        .send(Message::Text(v.to_string().into()))
        .await
        .is_ok()
}

async fn close(mut socket: WebSocket, reason: &'static str) {
    let _ = socket
        .send(Message::Close(Some(CloseFrame {
            code: axum::extract::ws::close_code::NORMAL,
            reason: reason.into(),
        })))
        .await;
    // Wait (briefly) for the client's close so it sees a clean close handshake.
    let _ = tokio::time::timeout(Duration::from_secs(2), async {
        while let Some(Ok(m)) = socket.recv().await {
            if matches!(m, Message::Close(_)) {
                break;
            }
        }
    })
    .await;
}

/// Waits one poll period; false when the client closed or went away meanwhile.
async fn wait_poll(socket: &mut WebSocket) -> bool {
    tokio::select! {
        () = tokio::time::sleep(POLL) => true,
        m = socket.recv() => matches!(m, Some(Ok(Message::Text(_) | Message::Binary(_) | Message::Ping(_) | Message::Pong(_)))),
    }
}

async fn send_telemetry(mut socket: WebSocket, live: Arc<Live>, cols: Vec<usize>, hz: u32) {
    let names: Vec<Value> = std::iter::once(0)
        .chain(cols.iter().copied())
        .map(|c| {
            let (_, name, unit, _) = live::signals().nth(c).expect("valid column");
            json!({ "name": name, "unit": unit })
        })
        .collect();
    if !send_text(
        &mut socket,
        &json!({ "type": "header", "signals": names, "hz": hz }),
    )
    .await
    {
        return;
    }
    let (mut cursor, mut next_t, mut missed) = (0u64, 0.0f64, 0u64);
    loop {
        let (batch, complete) =
            live.rows_since(&mut cursor, &mut next_t, &cols, hz, MAX_ROWS_PER_MESSAGE);
        missed += batch.missed;
        let full = batch.columns[0].len() == MAX_ROWS_PER_MESSAGE;
        if !batch.columns[0].is_empty()
            && !send_text(
                &mut socket,
                &json!({ "type": "samples", "columns": batch.columns }),
            )
            .await
        {
            return;
        }
        if complete {
            let state = live.done().unwrap_or("finished");
            let end = json!({ "type": "end", "state": state, "missed": missed,
                              "dropped_in_tick": live.rows_dropped() });
            if send_text(&mut socket, &end).await {
                close(socket, "run ended").await;
            }
            return;
        }
        if !full && !wait_poll(&mut socket).await {
            return;
        }
    }
}

/// `GET /runs/{id}/events`.
pub async fn events(
    State(s): State<Shared>,
    id: Result<Path<String>, PathRejection>,
    ws: Upgrade,
) -> Response {
    let live = match run_of(&s, id) {
        Ok(l) => l,
        Err(r) => return r,
    };
    let ws = match ws {
        Ok(ws) => ws,
        Err(r) => return upgrade_rejection(r),
    };
    let guard = s.streams.enter();
    ws.on_upgrade(move |socket| async move {
        let _open = guard;
        send_events(socket, live).await;
    })
    .into_response()
}

async fn send_events(mut socket: WebSocket, live: Arc<Live>) {
    let mut cursor = 0usize;
    loop {
        let (new, complete) = live.events_since(&mut cursor);
        for e in &new {
            if !send_text(&mut socket, e).await {
                return;
            }
        }
        if complete {
            close(socket, "run ended").await;
            return;
        }
        if !wait_poll(&mut socket).await {
            return;
        }
    }
}
