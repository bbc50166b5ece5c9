//! The routes, their handlers and the OpenAPI document built from the same table ([`ROUTES`]).
//! Every error is JSON `{"error": "..."}` (plus `errors`, the list, for scenario errors) with a
//! 4xx status; no input reaches a panic.

use std::path::{Component, Path as FsPath, PathBuf};
use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, PathRejection};
use axum::extract::{DefaultBodyLimit, Path, Request, State};
use axum::http::{header, HeaderValue, Method, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{on, MethodFilter, MethodRouter};
use axum::{Json, Router};
use scenarios::scenario::{self, Clock, Pos, Scenario, ScenarioError, ScenarioErrors};
use scenarios::{realtime_runner, runner};
use serde_json::{json, Value};

use super::runs::{Refused, Registry, RunState, ARTIFACTS};
use super::{dashboard, signals, stream};
use crate::run_rt::RtBench;

/// Largest request body accepted (an inline scenario is a few KiB).
pub const MAX_BODY_BYTES: usize = 256 * 1024;

/// What the handlers share.
pub struct AppState {
    /// The scenario library directory.
    pub scenarios: PathBuf,
    /// The bearer token every request must carry, if set.
    pub token: Option<String>,
    /// The runs.
    pub registry: Arc<Registry>,
    /// The bench's ports and external devices for real-time runs.
    pub realtime: Arc<RtBench>,
    /// The WebSocket streams open now.
    pub streams: Arc<stream::OpenStreams>,
}

impl AppState {
    /// `Ok` if `s` can run here on its clock, else what the runner refuses (the same messages
    /// as `bench run`): a real-time scenario is checked with the bench's ports and
    /// `--external` devices, a lockstep one as `bench run` checks it (the bench's external
    /// devices join real-time runs only).
    fn runnable(&self, s: &Scenario) -> Result<(), ScenarioErrors> {
        let refused = match s.clock {
            Clock::Lockstep => return crate::run::runnable(s),
            Clock::Realtime => {
                let mut refused =
                    runner::refusals_for(s, self.realtime.clock(), self.realtime.external());
                if refused.is_empty() {
                    // A port fault's name against the server's ports: a 400 now, not a failed
                    // run later.
                    refused = realtime_runner::port_refusals(s, self.realtime.port_names());
                }
                refused
            }
        };
        if refused.is_empty() {
            Ok(())
        } else {
            Err(ScenarioErrors(refused))
        }
    }
}

type Shared = Arc<AppState>;

/// One route: the router and `/openapi.json` are both built from these.
pub struct Route {
    method: Method,
    path: &'static str,
    summary: &'static str,
    /// Name of the request body's schema in `components.schemas`.
    body: Option<&'static str>,
    /// Query parameters: name, JSON schema (as JSON text), description.
    query: &'static [(&'static str, &'static str, &'static str)],
    /// Media type of the success responses.
    media: &'static str,
    /// Status and what it means.
    responses: &'static [(u16, &'static str)],
    handler: fn() -> MethodRouter<Shared>,
}

const E400: (u16, &str) = (
    400,
    "bad input: `error` says what (file:line:column for scenarios)",
);
const E401: (u16, &str) = (401, "missing or wrong `Authorization: Bearer` token");
const E404: (u16, &str) = (404, "no such scenario, run or file");
const JSON: &str = "application/json";
const RUN_QUERY: (&str, &str, &str) = (
    "run",
    r#"{"type": "string"}"#,
    "the run (default: the only queued or running one)",
);
const E404_SIGNAL: (u16, &str) = (
    404,
    "no such signal (`error` names the closest), no such run, or no active run",
);
const E409_RUNS: (u16, &str) = (
    409,
    "several runs are active (give `?run=ID`), or the run has ended (writes only)",
);
const ACCESS_TOKEN: (&str, &str, &str) = (
    "access_token",
    r#"{"type": "string"}"#,
    "the --token, for browsers (which cannot set headers on a WebSocket)",
);
const WS_RESPONSES: &[(u16, &str)] = &[
    (101, "switching to the WebSocket stream"),
    (
        400,
        "bad query, or not a WebSocket upgrade request (`error` says which)",
    ),
    E401,
    (404, "no such run"),
    (426, "the connection cannot be upgraded"),
];

/// The API.
pub static ROUTES: &[Route] = &[
    Route {
        method: Method::GET,
        path: "/health",
        summary: "Liveness: `{\"status\": \"ok\"}`, the number of active runs and the \
                  socketcand server's address (`socketcand`, null without `--socketcand`).",
        body: None,
        query: &[],
        media: JSON,
        responses: &[(200, "alive"), E401],
        handler: || on(MethodFilter::GET, health),
    },
    Route {
        method: Method::GET,
        path: "/openapi.json",
        summary: "This document (OpenAPI 3.1), generated from the server's route table.",
        body: None,
        query: &[],
        media: JSON,
        responses: &[(200, "the document"), E401],
        handler: || on(MethodFilter::GET, openapi),
    },
    Route {
        method: Method::GET,
        path: "/scenarios",
        summary: "The scenario library: every `*.toml` in `--scenarios DIR`, whether it loads and \
                  whether the runner can execute it.",
        body: None,
        query: &[],
        media: JSON,
        responses: &[(200, "list of scenarios"), E401],
        handler: || on(MethodFilter::GET, list_scenarios),
    },
    Route {
        method: Method::GET,
        path: "/scenarios/{name}",
        summary: "One library scenario by file stem: its details, errors and TOML text.",
        body: None,
        query: &[],
        media: JSON,
        responses: &[(200, "the scenario"), E400, E401, E404],
        handler: || on(MethodFilter::GET, get_scenario),
    },
    Route {
        method: Method::POST,
        path: "/runs",
        summary: "Start a run of a library scenario (`{\"scenario\": NAME}`) or an inline one \
                  (`{\"toml\": TEXT}`), on the scenario's clock or on `clock` (`lockstep`, \
                  `realtime`), optionally replaying a candump log onto its bus (`replay`); \
                  returns its id. A real-time run runs on the wall clock with the bench's ports, \
                  one at a time.",
        body: Some("RunRequest"),
        query: &[],
        media: JSON,
        responses: &[
            (201, "accepted: `{\"id\", \"url\"}`"),
            E400,
            E401,
            E404,
            (
                409,
                "a real-time run is already queued or running (`error` names it)",
            ),
            (413, "request body too large"),
            (503, "the server is shutting down"),
        ],
        handler: || on(MethodFilter::POST, create_run),
    },
    Route {
        method: Method::GET,
        path: "/runs",
        summary: "Every run since the server started, oldest first.",
        body: None,
        query: &[],
        media: JSON,
        responses: &[(200, "list of runs"), E401],
        handler: || on(MethodFilter::GET, list_runs),
    },
    Route {
        method: Method::GET,
        path: "/runs/{id}",
        summary: "A run: state (queued, running, finished, stopped, failed), progress 0..1, \
                  result with every check's verdict once it ended.",
        body: None,
        query: &[],
        media: JSON,
        responses: &[(200, "the run"), E401, E404],
        handler: || on(MethodFilter::GET, get_run),
    },
    Route {
        method: Method::DELETE,
        path: "/runs/{id}",
        summary: "Stop a run: it ends within a simulated second, its checks are judged on what \
                  ran and its files written (end reason `stopped`).",
        body: None,
        query: &[],
        media: JSON,
        responses: &[
            (202, "stop requested; poll the run"),
            E401,
            E404,
            (409, "the run already ended: nothing to stop"),
        ],
        handler: || on(MethodFilter::DELETE, delete_run),
    },
    Route {
        method: Method::GET,
        path: "/runs/{id}/artifacts/{file}",
        summary:
            "A file of an ended run: result.json, junit.xml, telemetry.csv, can.log, faults.log or report.html.",
        body: None,
        query: &[],
        media: JSON,
        responses: &[(200, "the file"), E401, E404],
        handler: || on(MethodFilter::GET, get_artifact),
    },
    Route {
        method: Method::GET,
        path: "/signals",
        summary: "Every signal of a run: name, unit, current value (the newest 50 Hz sample), \
                  whether it is writable and its override. Without an active run the values are \
                  null.",
        body: None,
        query: &[RUN_QUERY],
        media: JSON,
        responses: &[(200, "the signals"), E400, E401, E404_SIGNAL, E409_RUNS],
        handler: || on(MethodFilter::GET, signals::list),
    },
    Route {
        method: Method::GET,
        path: "/signals/{name}",
        summary: "One signal of a run: its current value, unit, writability and override.",
        body: None,
        query: &[RUN_QUERY],
        media: JSON,
        responses: &[(200, "the signal"), E400, E401, E404_SIGNAL, E409_RUNS],
        handler: || on(MethodFilter::GET, signals::get),
    },
    Route {
        method: Method::PUT,
        path: "/signals/{name}",
        summary: "Write a plant input of a queued or running run (ASAM XIL \"write variable\"): \
                  `{\"value\": NUMBER}`; held from the next tick on until the override is \
                  deleted. Writable: grade_pct, ambient_c, battery_temp_c, motor_winding_temp_c.",
        body: Some("SignalWrite"),
        query: &[RUN_QUERY],
        media: JSON,
        responses: &[
            (200, "the signal with its new override"),
            (400, "bad body or a value out of the signal's range"),
            E401,
            E404_SIGNAL,
            (
                405,
                "the signal is read-only (`error` names the writable ones)",
            ),
            E409_RUNS,
            (413, "request body too large"),
        ],
        handler: || on(MethodFilter::PUT, signals::put),
    },
    Route {
        method: Method::DELETE,
        path: "/signals/{name}/override",
        summary: "Clear a signal's override: the scenario's value applies again from the next \
                  tick.",
        body: None,
        query: &[RUN_QUERY],
        media: JSON,
        responses: &[
            (200, "the signal without override"),
            E400,
            E401,
            E404_SIGNAL,
            (405, "the signal is read-only"),
            E409_RUNS,
        ],
        handler: || on(MethodFilter::DELETE, signals::clear),
    },
    Route {
        method: Method::GET,
        path: "/runs/{id}/telemetry",
        summary: "WebSocket: the run's decimated samples, at most 50 per simulated second \
                  (`hz`), of the chosen `signals` (comma-separated; default all). Text messages: \
                  one `header`, then `samples` batches (`columns`: t_s first, then each signal), \
                  then `end`; an ended run replays what it holds and closes (docs/api.md).",
        body: None,
        query: &[
            (
                "signals",
                r#"{"type": "string"}"#,
                "comma-separated signal names (GET /signals lists them)",
            ),
            (
                "hz",
                r#"{"type": "integer", "minimum": 1, "maximum": 50}"#,
                "samples per simulated second, 1..50 (default 50)",
            ),
            ACCESS_TOKEN,
        ],
        media: JSON,
        responses: WS_RESPONSES,
        handler: || on(MethodFilter::GET, stream::telemetry),
    },
    Route {
        method: Method::GET,
        path: "/runs/{id}/events",
        summary: "WebSocket: the run's events as JSON text messages (start, fault_open, \
                  fault_close, override, stop, one `check` per verdict, end); an ended run \
                  replays them and closes.",
        body: None,
        query: &[ACCESS_TOKEN],
        media: JSON,
        responses: WS_RESPONSES,
        handler: || on(MethodFilter::GET, stream::events),
    },
    Route {
        method: Method::GET,
        path: "/",
        summary: "The dashboard (HTML): run control, live plots, events, finished runs.",
        body: None,
        query: &[],
        media: "text/html",
        responses: &[(200, "the page (served without the token)")],
        handler: || on(MethodFilter::GET, dashboard::index),
    },
    Route {
        method: Method::GET,
        path: "/static/{file}",
        summary: "The dashboard's scripts and style sheets (embedded in the binary).",
        body: None,
        query: &[],
        media: "text/javascript,text/css,text/plain",
        responses: &[
            (200, "the file (served without the token)"),
            (404, "no such file"),
        ],
        handler: || on(MethodFilter::GET, dashboard::file),
    },
];

/// The router over [`ROUTES`] with the token check and the body limit.
pub fn router(state: Shared) -> Router {
    let mut r: Router<Shared> = Router::new();
    for route in ROUTES {
        r = r.route(route.path, (route.handler)());
    }
    r.fallback(|| async {
        error(
            StatusCode::NOT_FOUND,
            "no such endpoint (see /openapi.json)",
        )
    })
    .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
    .layer(middleware::from_fn_with_state(Arc::clone(&state), guard))
    .with_state(state)
}

pub(super) fn error(status: StatusCode, message: impl Into<String>) -> Response {
    (status, Json(json!({ "error": message.into() }))).into_response()
}

fn scenario_errors(e: &ScenarioErrors) -> Response {
    (
        StatusCode::BAD_REQUEST,
        Json(json!({ "error": e.to_string(), "errors": e.0 })),
    )
        .into_response()
}

/// Token check (constant time in the token's length) and an early 413 on a declared length.
async fn guard(State(s): State<Shared>, req: Request, next: Next) -> Response {
    // The page and its scripts hold no bench data and a browser cannot add a header to a page
    // load: they are served without the token; the page then asks for it for every API call.
    let public = req.method() == Method::GET
        && (req.uri().path() == "/" || req.uri().path().starts_with("/static/"));
    if let Some(token) = s.token.as_ref().filter(|_| !public) {
        let expected = format!("Bearer {token}");
        let given = req
            .headers()
            .get(header::AUTHORIZATION)
            .map(HeaderValue::as_bytes)
            .unwrap_or_default();
        // Browsers cannot put headers on a WebSocket: the two streams also take the token as
        // `access_token` in the query.
        let path = req.uri().path();
        let stream = path.starts_with("/runs/")
            && (path.ends_with("/telemetry") || path.ends_with("/events"));
        let in_query = stream
            && req.uri().query().is_some_and(|q| {
                q.split('&')
                    .filter_map(|kv| kv.strip_prefix("access_token="))
                    .any(|t| same_secret(t.as_bytes(), token.as_bytes()))
            });
        if !same_secret(given, expected.as_bytes()) && !in_query {
            let mut r = error(
                StatusCode::UNAUTHORIZED,
                "this server needs `Authorization: Bearer TOKEN`",
            );
            r.headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            return r;
        }
    }
    let declared = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if declared.is_some_and(|n| n > MAX_BODY_BYTES as u64) {
        return too_large();
    }
    next.run(req).await
}

/// Equal, in time that depends only on the lengths.
fn same_secret(given: &[u8], expected: &[u8]) -> bool {
    given.len() == expected.len()
        && given
            .iter()
            .zip(expected)
            .fold(0u8, |acc, (a, b)| acc | (a ^ b))
            == 0
}

pub(super) fn too_large() -> Response {
    error(
        StatusCode::PAYLOAD_TOO_LARGE,
        format!("request body larger than {MAX_BODY_BYTES} bytes"),
    )
}

async fn health(State(s): State<Shared>) -> Response {
    let active = s
        .registry
        .list()
        .iter()
        .filter(|r| matches!(r.state, RunState::Queued | RunState::Running))
        .count();
    Json(json!({
        "status": "ok",
        "version": env!("CARGO_PKG_VERSION"),
        "active_runs": active,
        "socketcand": s.realtime.socketcand_addr().map(|a| a.to_string()),
    }))
    .into_response()
}

async fn openapi() -> Response {
    Json(openapi_document()).into_response()
}

/// A library name: the file stem, letters, digits, `_` and `-` only (so never a path).
fn check_name(name: &str) -> Result<(), Response> {
    let ok = !name.is_empty()
        && name.len() <= 128
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if ok {
        Ok(())
    } else {
        Err(error(
            StatusCode::BAD_REQUEST,
            "a scenario name has only letters, digits, `_` and `-` (the file stem in the library)",
        ))
    }
}

/// The library file whose stem is `name`, looked up among the directory's entries (the name is
/// never joined to a path).
fn library_file(dir: &FsPath, name: &str) -> Result<PathBuf, Response> {
    check_name(name)?;
    let files = scenario::collect_files(dir).map_err(|e| {
        error(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("cannot read the scenario directory: {e}"),
        )
    })?;
    files
        .into_iter()
        .find(|f| f.file_stem().is_some_and(|s| s == name))
        .ok_or_else(|| {
            error(
                StatusCode::NOT_FOUND,
                format!("no scenario `{name}` in the library (GET /scenarios lists them)"),
            )
        })
}

fn describe(state: &AppState, path: &FsPath) -> Value {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    match scenario::load(path) {
        Ok(s) => {
            let refusals = state.runnable(&s).err().map(|e| e.0).unwrap_or_default();
            json!({
                "name": stem,
                "scenario": s.name,
                "description": s.description,
                "clock": s.clock,
                "drive": s.drive.name,
                "checks": s.checks.iter().map(|c| c.name.clone()).collect::<Vec<_>>(),
                "runnable": refusals.is_empty(),
                "errors": refusals,
            })
        }
        Err(e) => json!({ "name": stem, "runnable": false, "errors": e.0 }),
    }
}

async fn list_scenarios(State(s): State<Shared>) -> Response {
    match scenario::collect_files(&s.scenarios) {
        Ok(files) => Json(json!({
            "scenarios": files.iter().map(|f| describe(&s, f)).collect::<Vec<_>>()
        }))
        .into_response(),
        Err(e) => error(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("cannot read the scenario directory: {e}"),
        ),
    }
}

pub(super) fn path_rejection(r: PathRejection) -> Response {
    error(
        StatusCode::BAD_REQUEST,
        format!("bad path: {}", r.body_text()),
    )
}

async fn get_scenario(
    State(s): State<Shared>,
    name: Result<Path<String>, PathRejection>,
) -> Response {
    let Path(name) = match name {
        Ok(n) => n,
        Err(r) => return path_rejection(r),
    };
    let file = match library_file(&s.scenarios, &name) {
        Ok(f) => f,
        Err(r) => return r,
    };
    let mut v = describe(&s, &file);
    v["toml"] = std::fs::read_to_string(&file).unwrap_or_default().into();
    Json(v).into_response()
}

/// `POST /runs` body.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RunRequest {
    /// A library scenario's name.
    scenario: Option<String>,
    /// An inline scenario (TOML text).
    toml: Option<String>,
    /// The clock to run on instead of the scenario's `clock` (as `bench run --realtime`).
    clock: Option<RequestClock>,
    /// A `candump -l` log (its text) to replay onto the bus, as `bench run --replay`.
    replay: Option<String>,
}

/// `POST /runs`'s `clock`.
#[derive(serde::Deserialize, Clone, Copy)]
#[serde(rename_all = "snake_case")]
enum RequestClock {
    Lockstep,
    Realtime,
}

/// The name inline scenarios get in error messages.
const INLINE_FILE: &str = "request.toml";

/// An inline scenario may name a vehicle file or a CSV cycle only inside the library directory.
fn inline_paths_stay_inside(text: &str) -> Result<(), ScenarioErrors> {
    #[derive(serde::Deserialize)]
    struct Keys {
        vehicle: Option<toml::Spanned<toml::Value>>,
        drive: Option<DriveKeys>,
    }
    #[derive(serde::Deserialize)]
    struct DriveKeys {
        csv: Option<toml::Spanned<toml::Value>>,
    }
    // Text that does not parse is left to the scenario parser, which says where.
    let Ok(keys) = toml::from_str::<Keys>(text) else {
        return Ok(());
    };
    let candidates = [keys.vehicle, keys.drive.and_then(|d| d.csv)];
    let errors: Vec<ScenarioError> = candidates
        .into_iter()
        .flatten()
        .filter_map(|v| {
            let p = v.get_ref().as_str()?;
            let escapes = FsPath::new(p)
                .components()
                .any(|c| !matches!(c, Component::Normal(_) | Component::CurDir));
            escapes.then(|| ScenarioError {
                file: INLINE_FILE.into(),
                pos: Pos::of(text, v.span().start),
                message: format!("path `{p}` leaves the scenario directory"),
                hint: "an inline scenario may name files inside the server's --scenarios \
                       directory only (a relative path without `..`)"
                    .into(),
            })
        })
        .collect();
    if errors.is_empty() {
        Ok(())
    } else {
        Err(ScenarioErrors(errors))
    }
}

/// The frames of a `replay` log; an error names the line (from 1) and what was wrong. A log
/// without a classic frame is refused, as `bench run --replay` refuses it (`"replay": ""` ran
/// as if no replay had been asked for).
fn parse_replay(text: &str) -> Result<Vec<io_adapters::candump::LogEntry>, String> {
    let entries = io_adapters::candump::CandumpReader::new(text.as_bytes())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| {
            format!("replay: {e}; `replay` is a candump -l log (`(SEC.USEC) IFACE ID#DATA` a line)")
        })?;
    crate::run::replayable(&entries).map_err(|e| format!("replay: {e}"))?;
    Ok(entries)
}

async fn create_run(State(s): State<Shared>, body: Result<Bytes, BytesRejection>) -> Response {
    let body = match body {
        Ok(b) => b,
        Err(r) if r.status() == StatusCode::PAYLOAD_TOO_LARGE => return too_large(),
        Err(r) => return error(r.status(), r.body_text()),
    };
    let req: RunRequest = match serde_json::from_slice(&body) {
        Ok(r) => r,
        Err(e) => {
            return error(
                StatusCode::BAD_REQUEST,
                format!(
                    "the body is not a run request ({e}); send {{\"scenario\": NAME}} or \
                     {{\"toml\": TEXT}}, optionally with \"clock\": \"lockstep\" or \
                     \"realtime\""
                ),
            )
        }
    };
    let loaded = match (req.scenario, req.toml) {
        (Some(name), None) => match library_file(&s.scenarios, &name) {
            Ok(f) => scenario::load(&f),
            Err(r) => return r,
        },
        (None, Some(text)) => inline_paths_stay_inside(&text)
            .and_then(|()| scenario::parse(INLINE_FILE, &text, &s.scenarios)),
        _ => {
            return error(
                StatusCode::BAD_REQUEST,
                "give exactly one of `scenario` (a library name) and `toml` (inline text)",
            )
        }
    };
    let replay = match req.replay.as_deref().map(parse_replay).transpose() {
        Ok(r) => r.unwrap_or_default(),
        Err(message) => return error(StatusCode::BAD_REQUEST, message),
    };
    let clock = req.clock;
    let sc = match loaded.and_then(|mut sc| {
        match clock {
            Some(RequestClock::Lockstep) => sc.clock = Clock::Lockstep,
            Some(RequestClock::Realtime) => sc.clock = Clock::Realtime,
            None => {}
        }
        s.runnable(&sc)?;
        if !replay.is_empty() {
            // A replay runs on the CAN loop: what it refuses there (as `bench run --replay`).
            let refused = runner::refusals_for(&sc, runner::RunClock::Realtime { ports: 1 }, &[]);
            if !refused.is_empty() {
                return Err(ScenarioErrors(refused));
            }
        }
        Ok(sc)
    }) {
        Ok(sc) => sc,
        Err(e) => return scenario_errors(&e),
    };
    match s.registry.submit(sc, replay) {
        Ok(id) => {
            let url = format!("/runs/{id}");
            let mut r = (
                StatusCode::CREATED,
                Json(json!({ "id": id, "url": url.clone() })),
            )
                .into_response();
            if let Ok(v) = HeaderValue::from_str(&url) {
                r.headers_mut().insert(header::LOCATION, v);
            }
            r
        }
        Err(Refused::RealtimeBusy(other)) => error(
            StatusCode::CONFLICT,
            format!("real-time run {other} is active; one real-time run at a time"),
        ),
        Err(Refused::ShuttingDown) => error(
            StatusCode::SERVICE_UNAVAILABLE,
            "the server is shutting down",
        ),
    }
}

async fn list_runs(State(s): State<Shared>) -> Response {
    Json(json!({ "runs": s.registry.list() })).into_response()
}

pub(super) fn no_run(id: &str) -> Response {
    error(StatusCode::NOT_FOUND, format!("no run `{id}`"))
}

async fn get_run(State(s): State<Shared>, id: Result<Path<String>, PathRejection>) -> Response {
    let Path(id) = match id {
        Ok(i) => i,
        Err(r) => return path_rejection(r),
    };
    match s.registry.get(&id) {
        Some(v) => Json(v).into_response(),
        None => no_run(&id),
    }
}

async fn delete_run(State(s): State<Shared>, id: Result<Path<String>, PathRejection>) -> Response {
    let Path(id) = match id {
        Ok(i) => i,
        Err(r) => return path_rejection(r),
    };
    match s.registry.stop(&id) {
        Some(Ok(v)) => (StatusCode::ACCEPTED, Json(v)).into_response(),
        // Stop 22: an ended run answered 202 again, as if a stop had been accepted.
        Some(Err(v)) => error(
            StatusCode::CONFLICT,
            format!(
                "run `{id}` already ended ({}): nothing to stop",
                serde_json::to_value(v.state)
                    .ok()
                    .and_then(|s| s.as_str().map(str::to_string))
                    .unwrap_or_default()
            ),
        ),
        None => no_run(&id),
    }
}

async fn get_artifact(
    State(s): State<Shared>,
    p: Result<Path<(String, String)>, PathRejection>,
) -> Response {
    let Path((id, file)) = match p {
        Ok(p) => p,
        Err(r) => return path_rejection(r),
    };
    let Some(run) = s.registry.get(&id) else {
        return no_run(&id);
    };
    // Only the fixed names, never a path from the request.
    let Some(name) = ARTIFACTS.iter().find(|a| **a == file) else {
        return error(
            StatusCode::NOT_FOUND,
            format!("no artifact `{file}`; there are {}", ARTIFACTS.join(", ")),
        );
    };
    if !run.artifacts.contains(name) {
        return error(
            StatusCode::NOT_FOUND,
            format!("run `{id}` has no files yet (state {:?})", run.state),
        );
    }
    let content_type = match FsPath::new(name).extension().and_then(|e| e.to_str()) {
        Some("json") => "application/json",
        Some("xml") => "application/xml",
        Some("csv") => "text/csv",
        Some("html") => "text/html; charset=utf-8",
        _ => "text/plain; charset=utf-8",
    };
    match std::fs::read(s.registry.dir(&id).join(name)) {
        Ok(bytes) => ([(header::CONTENT_TYPE, content_type)], bytes).into_response(),
        Err(e) => error(
            StatusCode::NOT_FOUND,
            format!("{name} of run `{id}` cannot be read: {e}"),
        ),
    }
}

/// The schema of path parameter `param` of `path`: as precise as the handler's own check, so
/// a fuzzer's schema-valid values reach the handler's logic.
fn path_param_schema(path: &str, param: &str) -> Value {
    match (path, param) {
        ("/scenarios/{name}", "name") => {
            json!({ "type": "string", "pattern": SCENARIO_NAME_PATTERN })
        }
        (p, "name") if p.starts_with("/signals/") => json!({
            "type": "string",
            "enum": super::live::signals().map(|s| s.1).collect::<Vec<_>>(),
        }),
        ("/runs/{id}/artifacts/{file}", "file") => json!({ "type": "string", "enum": ARTIFACTS }),
        ("/static/{file}", "file") => json!({ "type": "string", "enum": dashboard::FILE_NAMES }),
        _ => json!({ "type": "string" }),
    }
}

/// What [`check_name`] accepts.
const SCENARIO_NAME_PATTERN: &str = "^[A-Za-z0-9_-]{1,128}$";

/// The OpenAPI 3.1 document of [`ROUTES`].
pub fn openapi_document() -> Value {
    let mut paths = serde_json::Map::new();
    for r in ROUTES {
        let mut params: Vec<Value> = r
            .path
            .split('/')
            .filter_map(|seg| seg.strip_prefix('{')?.strip_suffix('}'))
            .map(|p| {
                json!({ "name": p, "in": "path", "required": true,
                             "schema": path_param_schema(r.path, p) })
            })
            .collect();
        for (name, schema, what) in r.query {
            let schema: Value = serde_json::from_str(schema).expect("query schemas are JSON");
            params.push(json!({ "name": name, "in": "query", "required": false,
                                "schema": schema, "description": what }));
        }
        let mut responses = serde_json::Map::new();
        for (code, what) in r.responses {
            let (schema, media) = if *code >= 400 {
                ("Error", JSON)
            } else {
                ("Any", r.media)
            };
            let mut resp = json!({ "description": what });
            if *code != 101 {
                let mut content = serde_json::Map::new();
                for m in media.split(',') {
                    content.insert(
                        m.to_string(),
                        json!({ "schema": { "$ref": format!("#/components/schemas/{schema}") } }),
                    );
                }
                resp["content"] = content.into();
            }
            responses.insert(code.to_string(), resp);
        }
        let mut op = json!({
            "summary": r.summary,
            "operationId": format!("{} {}", r.method, r.path),
            "parameters": params,
            "responses": responses,
        });
        if let Some(body) = r.body {
            op["requestBody"] = json!({ "required": true, "content": { "application/json": {
                "schema": { "$ref": format!("#/components/schemas/{body}") } } } });
        }
        let entry = paths.entry(r.path.to_string()).or_insert_with(|| json!({}));
        entry[r.method.as_str().to_lowercase()] = op;
    }
    json!({
        "openapi": "3.1.0",
        "info": {
            "title": "minibus HIL bench",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Control API of `bench serve` (docs/api.md). With `--token`, every \
                            request needs `Authorization: Bearer TOKEN`.",
        },
        "paths": paths,
        "components": {
            "securitySchemes": { "bearer": { "type": "http", "scheme": "bearer" } },
            "schemas": {
                "Any": {},
                "Error": {
                    "type": "object",
                    "required": ["error"],
                    "properties": {
                        "error": { "type": "string", "description": "what was wrong; for a scenario, `file:line:column: message` lines as `bench run` prints them" },
                        "errors": { "type": "array", "items": { "type": "object" } },
                    },
                },
                "SignalWrite": {
                    "type": "object",
                    "additionalProperties": false,
                    "required": ["value"],
                    "properties": {
                        "value": { "type": "number", "description": "the new value, in the signal's unit" },
                    },
                },
                "RunRequest": {
                    "type": "object",
                    "additionalProperties": false,
                    "description": "exactly one of the two",
                    "oneOf": [{ "required": ["scenario"] }, { "required": ["toml"] }],
                    "properties": {
                        "scenario": { "type": "string", "pattern": SCENARIO_NAME_PATTERN,
                                      "description": "a library scenario (file stem)" },
                        "toml": { "type": "string", "description": "an inline scenario (docs/scenarios.md)" },
                        "clock": { "type": "string", "enum": ["lockstep", "realtime"],
                                   "description": "run on this clock instead of the scenario's `clock`" },
                        "replay": { "type": "string",
                                    "description": "a candump -l log (its text) replayed onto the bus from a REPLAY node at its recorded times, the first frame at t = 0 (as `bench run --replay`); the run is then on the CAN loop" },
                    },
                },
            },
        },
        // Optional: only a server started with `--token` asks for it.
        "security": [{}, { "bearer": [] }],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn openapi_lists_every_route_with_its_path_parameters() {
        let doc = openapi_document();
        for r in ROUTES {
            let op = &doc["paths"][r.path][r.method.as_str().to_lowercase()];
            assert!(op.is_object(), "{} {} missing", r.method, r.path);
            let n = r.path.matches('{').count();
            let in_path = op["parameters"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|p| p["in"] == "path")
                .count();
            assert_eq!(in_path, n, "{}", r.path);
        }
        assert!(doc["paths"]["/runs"]["post"]["requestBody"].is_object());
    }

    #[test]
    fn inline_paths_outside_the_library_are_refused_with_their_position() {
        let text = "name = \"x\"\nvehicle = \"../../etc/passwd\"\n";
        let e = inline_paths_stay_inside(text).unwrap_err();
        assert_eq!(
            e.0[0].pos,
            Pos {
                line: 2,
                column: 11
            }
        );
        assert!(inline_paths_stay_inside("[drive]\ncsv = \"/etc/passwd\"\n").is_err());
        assert!(inline_paths_stay_inside("[drive]\ncsv = \"cycles/crawl_10kmh.csv\"\n").is_ok());
    }
}
