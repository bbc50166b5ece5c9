//! `/signals`: read the current values of a run's signals and write its plant inputs (the ASAM
//! XIL "write variable"). Which run: `?run=ID`, or else the only queued or running one (404 when
//! there is none, 409 when there are several).
//!
//! Besides the plant inputs, each of the run's faults is a switch `fault_N` (N from 1, the
//! `[[fault]]` order, as in `faults.log`): 1 holds it active, 0 inactive, whatever its window;
//! `DELETE /signals/fault_N/override` gives it back to its window.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, PathRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::{json, Value};

use super::api::{error, no_run, path_rejection, too_large, AppState};
use super::live::{self, Live, Row, WRITABLE};
use super::runs::{RunState, RunView};
use scenarios::tap::FaultSwitches;

type Shared = Arc<AppState>;

/// `?run=ID`.
#[derive(serde::Deserialize)]
pub struct RunQuery {
    run: Option<String>,
}

fn query_rejection(r: QueryRejection) -> Response {
    error(
        StatusCode::BAD_REQUEST,
        format!("bad query: {}", r.body_text()),
    )
}

/// The run a `/signals` request means, or the error response.
fn pick(s: &AppState, run: Option<String>) -> Result<Option<(RunView, Arc<Live>)>, Response> {
    if let Some(id) = run {
        return s.registry.live(&id).map(Some).ok_or_else(|| no_run(&id));
    }
    let mut active = s.registry.active();
    match active.len() {
        0 => Ok(None),
        1 => Ok(active.pop()),
        _ => Err(error(
            StatusCode::CONFLICT,
            format!(
                "several runs are active ({}); say which with ?run=ID",
                active
                    .iter()
                    .map(|(v, _)| v.id.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        )),
    }
}

fn need_run(s: &AppState, run: Option<String>) -> Result<(RunView, Arc<Live>), Response> {
    pick(s, run)?.ok_or_else(|| {
        error(
            StatusCode::NOT_FOUND,
            "no active run: start one with POST /runs, or name an ended one with ?run=ID",
        )
    })
}

fn view(col: usize, run: Option<&(RunView, Arc<Live>)>, latest: Option<&Row>) -> Value {
    let (_, name, unit, description) = live::signals()
        .nth(col)
        .expect("columns come from signals()");
    let w = live::writable(name);
    let over = w.and_then(|i| run.and_then(|(_, l)| l.override_of(i)));
    let mut v = json!({
        "name": name,
        "unit": unit,
        "value": latest.map(|r| r.0[col]),
        "writable": w.is_some(),
        "override": over,
    });
    if !description.is_empty() {
        v["description"] = description.into();
    }
    if let Some(i) = w {
        let wr = &WRITABLE[i];
        v["range"] = json!([wr.min, wr.max]);
        v["writes"] = wr.what.into();
    }
    v
}

/// `fault_N` -> N (from 1).
fn fault_number(name: &str) -> Option<usize> {
    name.strip_prefix("fault_")?
        .parse::<usize>()
        .ok()
        .filter(|n| *n >= 1)
}

/// The hand switch of fault `n` (from 1) of `run`, or 404 naming the faults there are.
fn fault_view(run: &(RunView, Arc<Live>), n: usize) -> Result<Value, Response> {
    let faults = run.1.faults();
    let Some((kind, target)) = faults.get(n - 1) else {
        return Err(error(
            StatusCode::NOT_FOUND,
            match faults.len() {
                0 => format!("run `{}` has no faults", run.0.id),
                k => format!("run `{}` has faults fault_1 ..= fault_{k}", run.0.id),
            },
        ));
    };
    let over = run.1.fault_switch(n - 1).map(|b| f64::from(u8::from(b)));
    Ok(json!({
        "name": format!("fault_{n}"),
        "unit": "0/1",
        "run": run.0.id,
        "kind": kind,
        "target": target,
        "writable": n <= FaultSwitches::MAX,
        "override": over,
        "writes": "1 holds the fault active, 0 inactive, whatever its window; DELETE \
                   /signals/fault_N/override gives it back to its window",
    }))
}

fn fault_views(run: &(RunView, Arc<Live>)) -> Vec<Value> {
    (1..=run.1.faults().len())
        .filter_map(|n| fault_view(run, n).ok())
        .collect()
}

/// `PUT` (`Some`) or `DELETE .../override` (`None`) of fault switch `n`.
fn switch_fault(s: &AppState, run: Option<String>, n: usize, value: Option<f64>) -> Response {
    let run = match writable_run(s, run) {
        Ok(r) => r,
        Err(r) => return r,
    };
    if let Err(r) = fault_view(&run, n) {
        return r;
    }
    if n > FaultSwitches::MAX {
        return error(
            StatusCode::BAD_REQUEST,
            format!(
                "fault_{n}: only the first {} faults can be switched",
                FaultSwitches::MAX
            ),
        );
    }
    let name = format!("fault_{n}");
    run.1.set_fault_switch(n - 1, value.map(|v| v == 1.0));
    run.1.note_override(&name, value);
    tracing::info!(run = %run.0.id, signal = %name, ?value, "fault switch");
    match fault_view(&run, n) {
        Ok(v) => Json(v).into_response(),
        Err(r) => r,
    }
}

fn unknown_signal(name: &str) -> Response {
    let near = live::closest(name, live::signals().map(|s| s.1)).unwrap_or_default();
    error(
        StatusCode::NOT_FOUND,
        format!("no signal `{name}`; did you mean `{near}`? (GET /signals lists them)"),
    )
}

fn read_only(name: &str) -> Response {
    let names: Vec<&str> = WRITABLE.iter().map(|w| w.name).collect();
    let near = live::closest(name, names.iter().copied()).unwrap_or_default();
    let mut r = error(
        StatusCode::METHOD_NOT_ALLOWED,
        format!(
            "signal `{name}` is read-only; the writable signals are {} (closest: `{near}`)",
            names.join(", ")
        ),
    );
    r.headers_mut()
        .insert(header::ALLOW, HeaderValue::from_static("GET"));
    r
}

/// A signal's column, or 404 naming the closest.
fn signal_column(name: &str) -> Result<usize, Response> {
    live::column(name).ok_or_else(|| unknown_signal(name))
}

/// A writable signal's index, 404 for unknown and 405 for read-only names.
fn writable_index(name: &str) -> Result<usize, Response> {
    signal_column(name)?;
    live::writable(name).ok_or_else(|| read_only(name))
}

fn one(run: &(RunView, Arc<Live>), col: usize) -> Response {
    let latest = run.1.latest();
    let mut v = view(col, Some(run), latest.as_ref());
    v["run"] = run.0.id.clone().into();
    v["t_s"] = latest.map(|r| r.t_s()).into();
    Json(v).into_response()
}

/// `GET /signals`.
pub async fn list(State(s): State<Shared>, q: Result<Query<RunQuery>, QueryRejection>) -> Response {
    let Query(q) = match q {
        Ok(q) => q,
        Err(r) => return query_rejection(r),
    };
    let run = match pick(&s, q.run) {
        Ok(r) => r,
        Err(r) => return r,
    };
    let latest = run.as_ref().and_then(|(_, l)| l.latest());
    let signals: Vec<Value> = (0..live::N_COLS)
        .map(|c| view(c, run.as_ref(), latest.as_ref()))
        .collect();
    Json(json!({
        "run": run.as_ref().map(|(v, _)| v.id.clone()),
        "state": run.as_ref().map(|(v, _)| v.state),
        "t_s": latest.map(|r| r.t_s()),
        "signals": signals,
        "faults": run.as_ref().map(fault_views).unwrap_or_default(),
    }))
    .into_response()
}

/// `GET /signals/{name}`.
pub async fn get(
    State(s): State<Shared>,
    name: Result<Path<String>, PathRejection>,
    q: Result<Query<RunQuery>, QueryRejection>,
) -> Response {
    let (Path(name), Query(q)) = match (name, q) {
        (Ok(n), Ok(q)) => (n, q),
        (Err(r), _) => return path_rejection(r),
        (_, Err(r)) => return query_rejection(r),
    };
    if let Some(n) = fault_number(&name) {
        return match need_run(&s, q.run).and_then(|run| fault_view(&run, n)) {
            Ok(v) => Json(v).into_response(),
            Err(r) => r,
        };
    }
    let col = match signal_column(&name) {
        Ok(c) => c,
        Err(r) => return r,
    };
    match need_run(&s, q.run) {
        Ok(run) => one(&run, col),
        Err(r) => r,
    }
}

/// `PUT /signals/{name}` body.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SignalWrite {
    value: f64,
}

fn writable_run(s: &AppState, run: Option<String>) -> Result<(RunView, Arc<Live>), Response> {
    let run = need_run(s, run)?;
    if !matches!(run.0.state, RunState::Queued | RunState::Running) {
        return Err(error(StatusCode::CONFLICT, ended(&run.0.id, run.0.state)));
    }
    Ok(run)
}

/// Why a write to the ended run `id` (in `state`) is refused.
fn ended(id: &str, state: RunState) -> String {
    format!("run `{id}` has ended ({state}); overrides act on queued or running runs")
}

/// `PUT /signals/{name}`.
pub async fn put(
    State(s): State<Shared>,
    name: Result<Path<String>, PathRejection>,
    q: Result<Query<RunQuery>, QueryRejection>,
    body: Result<Bytes, BytesRejection>,
) -> Response {
    let (Path(name), Query(q)) = match (name, q) {
        (Ok(n), Ok(q)) => (n, q),
        (Err(r), _) => return path_rejection(r),
        (_, Err(r)) => return query_rejection(r),
    };
    let body = match body {
        Ok(b) => b,
        Err(r) if r.status() == StatusCode::PAYLOAD_TOO_LARGE => return too_large(),
        Err(r) => return error(StatusCode::BAD_REQUEST, r.body_text()),
    };
    if let Some(n) = fault_number(&name) {
        return match serde_json::from_slice::<SignalWrite>(&body) {
            Ok(b) if b.value == 0.0 || b.value == 1.0 => switch_fault(&s, q.run, n, Some(b.value)),
            Ok(b) => error(
                StatusCode::BAD_REQUEST,
                format!(
                    "{name} = {}: a fault switch is 1 (active) or 0 (inactive)",
                    b.value
                ),
            ),
            Err(e) => error(
                StatusCode::BAD_REQUEST,
                format!("the body is not a signal write ({e}); send {{\"value\": 0 or 1}}"),
            ),
        };
    }
    let i = match writable_index(&name) {
        Ok(i) => i,
        Err(r) => return r,
    };
    let w = &WRITABLE[i];
    let value = match serde_json::from_slice::<SignalWrite>(&body) {
        Ok(b) => b.value,
        Err(e) => {
            return error(
                StatusCode::BAD_REQUEST,
                format!("the body is not a signal write ({e}); send {{\"value\": NUMBER}}"),
            )
        }
    };
    if !(w.min..=w.max).contains(&value) {
        return error(
            StatusCode::BAD_REQUEST,
            format!(
                "{name} = {value} {} is out of range: {} ..= {} {}",
                w.unit, w.min, w.max, w.unit
            ),
        );
    }
    let run = match writable_run(&s, q.run) {
        Ok(r) => r,
        Err(r) => return r,
    };
    run.1.set_override(i, Some(value));
    run.1.note_override(w.name, Some(value));
    tracing::info!(run = %run.0.id, signal = w.name, value, "override set");
    one(&run, live::column(&name).expect("checked"))
}

/// `DELETE /signals/{name}/override`.
pub async fn clear(
    State(s): State<Shared>,
    name: Result<Path<String>, PathRejection>,
    q: Result<Query<RunQuery>, QueryRejection>,
) -> Response {
    let (Path(name), Query(q)) = match (name, q) {
        (Ok(n), Ok(q)) => (n, q),
        (Err(r), _) => return path_rejection(r),
        (_, Err(r)) => return query_rejection(r),
    };
    if let Some(n) = fault_number(&name) {
        return switch_fault(&s, q.run, n, None);
    }
    let i = match writable_index(&name) {
        Ok(i) => i,
        Err(r) => return r,
    };
    let run = match writable_run(&s, q.run) {
        Ok(r) => r,
        Err(r) => return r,
    };
    run.1.set_override(i, None);
    run.1.note_override(WRITABLE[i].name, None);
    tracing::info!(run = %run.0.id, signal = WRITABLE[i].name, "override cleared");
    one(&run, live::column(&name).expect("checked"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_write_to_an_ended_run_names_its_state_as_the_api_does() {
        assert_eq!(
            ended("r1", RunState::Finished),
            "run `r1` has ended (finished); overrides act on queued or running runs"
        );
        for state in [
            RunState::Queued,
            RunState::Running,
            RunState::Finished,
            RunState::Stopped,
            RunState::Failed,
        ] {
            let json = serde_json::to_value(state).unwrap();
            assert_eq!(json.as_str(), Some(state.name()), "{state:?}");
        }
    }
}
