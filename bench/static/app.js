// The bench dashboard: run control, live plots (uPlot) fed by the run's telemetry WebSocket,
// the event timeline fed by its events WebSocket, and the list of runs with their artifacts.
// Talks only to the server that served it (docs/api.md).
"use strict";

const HZ = 10; // samples per simulated second asked of the telemetry stream
const PLOTS = [
  { id: "p-speed", title: "Vehicle speed [km/h]", series: [
    { s: "vehicle_speed_kmh", label: "speed", color: "#1f77b4" },
    { s: "target_speed_kmh", label: "cycle target", color: "#ff7f0e", dash: [6, 4] }] },
  { id: "p-soc", title: "State of charge [0..1]", series: [
    { s: "battery_soc", label: "SOC (plant)", color: "#2ca02c" },
    { s: "bms_soc_estimate", label: "SOC (BMS)", color: "#98df8a", dash: [4, 3] }] },
  { id: "p-battery", title: "Battery: voltage [V] (left), current and DCL/CCL [A] (right)",
    scales: { V: {}, A: {} }, series: [
    { s: "battery_voltage_v", label: "voltage V", color: "#9467bd", scale: "V" },
    { s: "battery_current_a", label: "current A", color: "#d62728", scale: "A" },
    { s: "discharge_limit_a", label: "DCL A", color: "#8c564b", scale: "A", dash: [5, 3] },
    { s: "charge_limit_a", label: "CCL A", color: "#e377c2", scale: "A", dash: [5, 3],
      neg: true }] },
  { id: "p-speeds", title: "Engine and motor speed [rpm]", series: [
    { s: "engine_speed_rpm", label: "engine", color: "#7f7f7f" },
    { s: "motor_speed_rpm", label: "motor", color: "#17becf" }] },
  { id: "p-torques", title: "Engine and motor torque [Nm]", series: [
    { s: "engine_torque_nm", label: "engine", color: "#7f7f7f" },
    { s: "motor_torque_nm", label: "motor", color: "#17becf" },
    { s: "motor_torque_limit_nm", label: "motor limit", color: "#bcbd22", dash: [4, 3] }] },
  { id: "p-mode", title: "Mode and gear (codes, docs/api.md)", step: true, series: [
    { s: "driveline_mode", label: "mode 0 EV 1 hybrid 2 engine 3 shifting", color: "#1f77b4" },
    { s: "gear", label: "gear", color: "#ff7f0e" },
    { s: "engine_state", label: "engine 0 off 1 crank 2 on", color: "#2ca02c" }] },
];

const $ = (id) => document.getElementById(id);
const state = {
  token: sessionStorage.getItem("bench-token"),
  run: null, // id of the run shown
  ws: [], // open sockets of the run shown
  cols: [], // column names of the telemetry stream (t_s first)
  data: {}, // column name -> array of values
  plots: [],
  events: [],
  faults: {}, // fault index -> [open t, close t | null, kind]
  tmax: 0,
  samples: 0,
  redraw: false,
  poll: null,
};
window.dash = state; // for the browser test and for curious people

function headers(json) {
  const h = {};
  if (json) h["Content-Type"] = "application/json";
  if (state.token) h["Authorization"] = "Bearer " + state.token;
  return h;
}

async function api(method, path, body) {
  const sent = state.token;
  const r = await fetch(path, { method, headers: headers(body !== undefined),
    body: body === undefined ? undefined : JSON.stringify(body) });
  if (r.status === 401) {
    // Calls refused together ask once: the others retry with the token the first one got.
    if (state.token !== sent) return api(method, path, body);
    const t = prompt("This bench needs its access token (bench serve --token):");
    if (t) { state.token = t; sessionStorage.setItem("bench-token", t); return api(method, path, body); }
  }
  let data = null;
  try { data = await r.json(); } catch (_) { /* not JSON */ }
  return { status: r.status, data };
}

function say(msg) { $("message").textContent = msg || ""; }

function wsUrl(path) {
  const u = new URL(path, location.href);
  u.protocol = u.protocol === "https:" ? "wss:" : "ws:";
  if (state.token) u.searchParams.set("access_token", state.token);
  return u.toString();
}

function signalsWanted() {
  const s = new Set();
  for (const p of PLOTS) for (const x of p.series) s.add(x.s);
  return [...s];
}

function makePlots() {
  for (const p of state.plots) p.u.destroy();
  state.plots = [];
  for (const p of PLOTS) {
    const el = $(p.id);
    el.innerHTML = "";
    const width = Math.max(300, el.clientWidth - 10);
    const series = [{ label: "t [s]" }];
    for (const x of p.series) {
      const s = { label: x.label, stroke: x.color, width: 1.5, scale: x.scale || "y" };
      if (x.dash) s.dash = x.dash;
      if (p.step) s.paths = uPlot.paths.stepped({ align: 1 });
      series.push(s);
    }
    const axes = [{ label: "t [s]" }];
    const scales = { x: { time: false } };
    if (p.scales) {
      axes.push({ scale: "V", label: "V", size: 60 });
      axes.push({ scale: "A", label: "A", side: 1, size: 60, grid: { show: false } });
      scales.V = { auto: true }; scales.A = { auto: true };
    } else {
      axes.push({ size: 60 }); // room for "-2,000"
    }
    const opts = { title: p.title, width, height: 210, series, axes, scales,
      legend: { live: true }, cursor: { drag: { x: true, y: false } } };
    const u = new uPlot(opts, [[], ...p.series.map(() => [])], el);
    state.plots.push({ def: p, u });
  }
}

function plotData(p) {
  const t = state.data["t_s"] || [];
  return [t, ...p.def.series.map((x) => {
    const v = state.data[x.s] || [];
    // CCL is drawn below zero, where charging current is.
    return x.neg ? v.map((a) => (a === null ? null : -a)) : v;
  })];
}

function scheduleRedraw() {
  if (state.redraw) return;
  state.redraw = true;
  requestAnimationFrame(() => {
    state.redraw = false;
    for (const p of state.plots) p.u.setData(plotData(p));
    $("sample-count").textContent = String(state.samples);
    $("sim-time").textContent = state.tmax.toFixed(1);
    drawTimeline();
  });
}

function closeSockets() {
  for (const w of state.ws) { try { w.close(); } catch (_) { /* gone */ } }
  state.ws = [];
  if (state.poll) { clearInterval(state.poll); state.poll = null; }
}

function attach(id) {
  closeSockets();
  state.run = id;
  state.cols = []; state.data = {}; state.events = []; state.faults = {};
  state.tmax = 0; state.samples = 0;
  $("run-id").textContent = id;
  $("events").tBodies[0].innerHTML = "";
  makePlots();
  const sigs = signalsWanted().join(",");
  const tel = new WebSocket(wsUrl(`/runs/${encodeURIComponent(id)}/telemetry?hz=${HZ}&signals=${sigs}`));
  tel.onmessage = (m) => {
    if (state.run !== id) return;
    const msg = JSON.parse(m.data);
    if (msg.type === "header") {
      state.cols = msg.signals.map((s) => s.name);
      for (const c of state.cols) state.data[c] = [];
    } else if (msg.type === "samples") {
      msg.columns.forEach((col, i) => { state.data[state.cols[i]].push(...col); });
      const t = msg.columns[0];
      state.samples += t.length;
      if (t.length) state.tmax = Math.max(state.tmax, t[t.length - 1]);
      scheduleRedraw();
    } else if (msg.type === "end" && msg.missed) {
      say(`the plot misses ${msg.missed} early samples (the server keeps the last 20 min)`);
    }
  };
  tel.onerror = () => say("telemetry stream failed");
  const ev = new WebSocket(wsUrl(`/runs/${encodeURIComponent(id)}/events`));
  ev.onmessage = (m) => { if (state.run === id) addEvent(JSON.parse(m.data)); };
  state.ws.push(tel, ev);
  pollRun();
  state.poll = setInterval(pollRun, 500);
}

function describe(e) {
  switch (e.kind) {
    case "fault_open": case "fault_close":
      return `fault ${e.fault + 1} ${e.fault_kind} on ${JSON.stringify(e.target)}`;
    case "check": return `${e.name}: ${e.pass ? "pass" : "FAIL"} — ${e.message}`;
    case "check_violation": return `${e.name} violated`;
    case "override": return e.value === null ? `${e.signal} override cleared` : `${e.signal} := ${e.value}`;
    case "stop": return e.reason;
    case "end": return e.state;
    default: return "";
  }
}

function addEvent(e) {
  state.events.push(e);
  state.tmax = Math.max(state.tmax, e.t_s || 0);
  if (e.kind === "fault_open") state.faults[e.fault] = [e.t_s, null, e.fault_kind];
  if (e.kind === "fault_close" && state.faults[e.fault]) state.faults[e.fault][1] = e.t_s;
  const tr = document.createElement("tr");
  tr.className = "ev-" + e.kind;
  const cls = e.kind === "check" ? (e.pass ? "pass" : "fail") : e.kind === "check_violation" ? "fail" : "";
  tr.innerHTML = `<td>${(e.t_s ?? 0).toFixed(2)}</td><td>${e.kind}</td><td class="${cls}"></td>`;
  tr.lastChild.textContent = describe(e);
  $("events").tBodies[0].appendChild(tr);
  scheduleRedraw();
}

function drawTimeline() {
  const svg = $("timeline");
  const w = svg.clientWidth || 800;
  const tmax = Math.max(state.tmax, 1);
  const x = (t) => 40 + (w - 60) * (t / tmax);
  const parts = [`<line x1="40" x2="${w - 20}" y1="80" y2="80" stroke="#999"/>`,
    `<text x="40" y="90" font-size="10">0 s</text>`,
    `<text x="${w - 20}" y="90" font-size="10" text-anchor="end">${tmax.toFixed(0)} s</text>`,
    `<text x="0" y="30" font-size="10">faults</text>`, `<text x="0" y="62" font-size="10">checks</text>`];
  let lane = 0;
  for (const [i, f] of Object.entries(state.faults)) {
    const y = 14 + 8 * (lane++ % 4);
    const x1 = x(f[0]), x2 = x(f[1] === null ? state.tmax : f[1]);
    parts.push(`<rect class="fault-bar" x="${x1}" y="${y}" width="${Math.max(2, x2 - x1)}" height="6" fill="#d62728" opacity=".7"><title>fault ${+i + 1} ${f[2]}</title></rect>`);
  }
  for (const e of state.events) {
    if (e.kind === "check") {
      parts.push(`<circle cx="${x(e.t_s)}" cy="58" r="5" fill="${e.pass ? "#2ca02c" : "#d62728"}"><title>${e.name}: ${e.pass ? "pass" : "FAIL"}</title></circle>`);
    } else if (e.kind === "check_violation") {
      parts.push(`<path d="M${x(e.t_s)},51 l5,7 l-5,7 l-5,-7 z" fill="#ff7f0e"><title>${e.name} violated at ${e.t_s.toFixed(2)} s</title></path>`);
    } else if (e.kind === "override") {
      parts.push(`<line x1="${x(e.t_s)}" x2="${x(e.t_s)}" y1="45" y2="80" stroke="#9467bd"><title>${e.signal} ${e.value}</title></line>`);
    } else if (e.kind === "start" || e.kind === "stop") {
      parts.push(`<line x1="${x(e.t_s)}" x2="${x(e.t_s)}" y1="70" y2="86" stroke="#333"/>`);
    }
  }
  svg.innerHTML = parts.join("");
}

async function pollRun() {
  const id = state.run;
  if (!id) return;
  const r = await api("GET", `/runs/${encodeURIComponent(id)}`);
  if (state.run !== id || r.status !== 200) return;
  const v = r.data;
  const badge = $("run-state");
  badge.textContent = v.state + (v.result ? (v.result.pass ? " · pass" : " · FAIL") : "");
  badge.className = "badge " + v.state;
  $("progress").value = v.progress;
  const active = v.state === "queued" || v.state === "running";
  $("stop").disabled = !active;
  if (!active && state.poll) {
    clearInterval(state.poll); state.poll = null;
    if (v.error) say(v.error);
    refreshRuns();
  }
}

async function refreshRuns() {
  const r = await api("GET", "/runs");
  if (r.status !== 200) return;
  const body = $("runs").tBodies[0];
  body.innerHTML = "";
  for (const v of r.data.runs.slice().reverse()) {
    const tr = document.createElement("tr");
    const res = v.result ? (v.result.pass ? `<span class="pass">pass</span>` : `<span class="fail">FAIL</span>`) : "";
    const files = v.artifacts.map((a) =>
      `<a href="/runs/${encodeURIComponent(v.id)}/artifacts/${a}" target="_blank">${a}</a>`).join(" ");
    tr.innerHTML = `<td class="mono"></td><td></td><td>${v.state}</td><td>${res}</td><td>${files}</td>` +
      `<td><button type="button">show</button></td>`;
    tr.children[0].textContent = v.id;
    tr.children[1].textContent = v.scenario;
    tr.querySelector("button").onclick = () => attach(v.id);
    body.appendChild(tr);
  }
  return r.data.runs;
}

async function loadScenarios() {
  const r = await api("GET", "/scenarios");
  if (r.status !== 200) { say("cannot list the scenarios"); return; }
  const sel = $("scenario");
  sel.innerHTML = "";
  for (const s of r.data.scenarios) {
    const o = document.createElement("option");
    o.value = s.name;
    o.textContent = s.name + (s.runnable ? "" : " (not runnable)");
    o.disabled = !s.runnable;
    sel.appendChild(o);
  }
}

async function loadWritable() {
  const r = await api("GET", "/signals");
  if (r.status !== 200) return;
  const sel = $("w-signal");
  sel.innerHTML = "";
  for (const s of r.data.signals.filter((x) => x.writable)) {
    const o = document.createElement("option");
    o.value = s.name; o.textContent = s.name; o.dataset.unit = s.unit;
    o.dataset.range = s.range.join(" .. ");
    sel.appendChild(o);
  }
  sel.onchange = () => {
    const o = sel.selectedOptions[0];
    $("w-unit").textContent = o ? `${o.dataset.unit} (${o.dataset.range})` : "";
  };
  sel.onchange();
}

async function writeSignal(clear) {
  if (!state.run) { say("start or show a run first"); return; }
  const name = $("w-signal").value;
  const q = `?run=${encodeURIComponent(state.run)}`;
  const r = clear
    ? await api("DELETE", `/signals/${name}/override${q}`)
    : await api("PUT", `/signals/${name}${q}`, { value: Number($("w-value").value) });
  if (r.status === 200) {
    say("");
    $("w-state").textContent = r.data.override === null ? `${name}: scenario value` : `${name} held at ${r.data.override}`;
  } else {
    say(r.data ? r.data.error : `HTTP ${r.status}`);
  }
}

/** The run request with the clock picked in the control panel (none: the scenario's own). */
function withClock(body) {
  const clock = $("clock").value;
  return clock ? { ...body, clock } : body;
}

$("start").onclick = async () => {
  say("");
  const r = await api("POST", "/runs", withClock({ scenario: $("scenario").value }));
  if (r.status !== 201) { say(r.data ? r.data.error : `HTTP ${r.status}`); return; }
  attach(r.data.id);
  refreshRuns();
};
$("start-inline").onclick = async () => {
  say("");
  const r = await api("POST", "/runs", withClock({ toml: $("toml").value }));
  if (r.status !== 201) { say(r.data ? r.data.error : `HTTP ${r.status}`); return; }
  attach(r.data.id);
  refreshRuns();
};
$("stop").onclick = async () => {
  if (!state.run) return;
  const r = await api("DELETE", `/runs/${encodeURIComponent(state.run)}`);
  if (r.status !== 202) say(r.data ? r.data.error : `HTTP ${r.status}`);
};
$("w-set").onclick = () => writeSignal(false);
$("w-clear").onclick = () => writeSignal(true);

async function health() {
  const r = await api("GET", "/health");
  $("health").textContent = r.status === 200 ? `server ${r.data.version}, ${r.data.active_runs} active` : "server unreachable";
}

(async function main() {
  makePlots();
  drawTimeline();
  await Promise.all([loadScenarios(), loadWritable(), health()]);
  const runs = await refreshRuns();
  const active = (runs || []).filter((v) => v.state === "queued" || v.state === "running");
  if (active.length) attach(active[active.length - 1].id);
  setInterval(health, 2000);
})();
