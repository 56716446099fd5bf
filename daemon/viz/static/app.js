// hydrotrack operator page: one WebSocket, frames at ~50 Hz (daemon/viz/hub.py), uPlot charts.
"use strict";
const WINDOW_S = 10;                      // seconds of history in each plot
const hv = window.hv = { frames: 0, seq: 0, points: {}, lastT: null, commands: false, faults: [] };
const buf = {};                           // axis -> [t[], pos[], des[], err[], cur[]]
const plots = {};                         // axis -> {pos: uPlot, err: uPlot}
let axes = [];
let anchor = null;

function $(id) { return document.getElementById(id); }
function fmt(v, scale, digits) { return (v === null || v === undefined || !isFinite(v)) ? "-" : (v * scale).toFixed(digits); }
function esc(s) { return String(s ?? "").replace(/[&<>"]/g, c => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c])); }

function makePlots() {
  const box = $("plots");
  box.innerHTML = "";
  const width = Math.max(360, Math.floor((box.clientWidth || 1200) / 2) - 20);
  for (const a of axes) {
    buf[a] = [[], [], [], [], []];
    hv.points[a] = 0;
    const p1 = document.createElement("div"); p1.id = `plot-pos-${a}`; box.appendChild(p1);
    plots[a] = {
      pos: new uPlot({ title: `axis ${a}: position (mm)`, width, height: 200, scales: { x: { time: false } },
        series: [{ label: "loop s" }, { label: "desired", stroke: "#222", dash: [6, 4], width: 1 },
                 { label: "measured", stroke: "#1565c0", width: 1.5 }],
        axes: [{}, { label: "mm" }] }, [[], [], []], p1),
    };
  }
  for (const a of axes) {
    const p2 = document.createElement("div"); p2.id = `plot-err-${a}`; box.appendChild(p2);
    plots[a].err = new uPlot({ title: `axis ${a}: following error (mm) and valve current (mA)`, width, height: 200,
      scales: { x: { time: false }, mm: {}, mA: {} },
      series: [{ label: "loop s" }, { label: "error mm", stroke: "#c62828", scale: "mm", width: 2 },
               { label: "current mA", stroke: "#2e7d32", scale: "mA", width: 1, dash: [4, 3] }],
      axes: [{}, { scale: "mm", label: "mm" }, { scale: "mA", label: "mA", side: 1, grid: { show: false } }] },
      [[], [], []], p2);
  }
}

function addRows(a, rows) {
  const b = buf[a];
  if (!b) return;
  for (const r of rows) {
    if (b[0].length && r[0] <= b[0][b[0].length - 1]) { for (const s of b) s.length = 0; } // daemon restarted
    b[0].push(r[0]); b[1].push(r[1] * 1e3); b[2].push(r[2] * 1e3); b[3].push(r[3] * 1e3); b[4].push(r[4] * 1e3);
  }
  const tEnd = b[0].length ? b[0][b[0].length - 1] : 0;
  let cut = 0;
  while (cut < b[0].length && b[0][cut] < tEnd - WINDOW_S) cut++;
  if (cut) for (const s of b) s.splice(0, cut);
  hv.points[a] += rows.length;
}

function redraw() {
  for (const a of axes) {
    const b = buf[a];
    plots[a].pos.setData([b[0], b[2], b[1]]);
    plots[a].err.setData([b[0], b[3], b[4]]);
  }
}

function renderAxes(f) {
  const rows = axes.map(a => {
    const l = (f.latest || {})[a] || {};
    const st = (f.axis_states || {})[a] || l.state_name || "?";
    return `<tr data-axis="${esc(a)}"><td>${esc(a)}</td><td class="${esc(st)}">${esc(st)}</td>` +
      `<td>${esc((f.controller || {})[a] || "-")}</td><td>${fmt(l.position_m, 1e3, 3)}</td>` +
      `<td>${fmt(l.desired_position_m, 1e3, 3)}</td><td>${fmt(l.error_m, 1e3, 3)}</td>` +
      `<td>${fmt(l.velocity_m_per_s, 1e3, 1)}</td><td>${fmt(l.current_A, 1e3, 2)}</td>` +
      `<td>${fmt(l.p_head_Pa, 1e-6, 2)}</td><td>${fmt(l.p_rod_Pa, 1e-6, 2)}</td></tr>`;
  });
  $("axes").tBodies[0].innerHTML = rows.join("");
}

function renderFaults(faults) {
  if (faults.length && !hv.faults.length) hv.faultShownAtMs = Date.now();  // wall clock: when the operator saw it
  hv.faults = faults;
  const box = $("fault-box");
  box.className = faults.length ? "bad" : "ok";
  $("faults").innerHTML = faults.length
    ? faults.map(x => `<li class="fault" data-code="${esc(x.code)}" data-axis="${esc(x.axis)}">` +
        `axis ${esc(x.axis ?? "machine")}: <b>${esc(x.code)}</b>: ${esc(x.message)}` +
        (x.t_s != null ? ` <span class="muted">(loop ${Number(x.t_s).toFixed(3)} s)</span>` : "") + `</li>`).join("")
    : `<li class="none">none</li>`;
}

function renderTargets(ts) {
  $("targets").tBodies[0].innerHTML = (ts || []).map(t =>
    `<tr><td>${esc(t.id)}</td><td>${esc(t.outcome)}${t.reason ? ": " + esc(t.reason) : ""}</td>` +
    `<td>${fmt(t.planned_duration_s, 1, 3)}</td><td>${fmt(t.time_to_in_position_s, 1, 3)}</td>` +
    `<td>${fmt(t.final_error_m, 1e6, 0)}</td></tr>`).join("");
}

function histo(name, h) {
  if (!h || !h.count) return `<tr><td>${name}</td><td colspan="3" class="muted">no samples</td></tr>`;
  return `<tr><td>${name}</td><td>p50 ${fmt(h.p50_us, 1, 0)} us</td><td>p99 ${fmt(h.p99_us, 1, 0)} us</td>` +
    `<td>max ${fmt(h.max_us, 1, 0)} us</td></tr>`;
}

function renderLoop(l, lockstep) {
  if (!l) return;
  $("loop").tBodies[0].innerHTML =
    `<tr><td>ticks</td><td>${esc(l.ticks)}</td><td>overruns ${esc(l.overruns)}</td><td>skipped ${esc(l.skipped_deadlines)}</td></tr>` +
    histo("wake latency", l.wake_latency_us) + histo("compute time", l.compute_time_us) +
    `<tr><td>HAL errors</td><td>${esc(l.hal_errors)}</td><td colspan="2">${lockstep ? "lockstep (simulated time)" : "real time"}</td></tr>`;
}

function onFrame(f) {
  hv.frames++; hv.seq = f.seq;
  for (const a of axes) addRows(a, (f.rows || {})[a] || []);
  redraw();
  const ms = f.machine_state || "no status";
  const badge = $("machine-state");
  badge.textContent = ms; badge.className = "badge " + ms;
  $("frames").textContent = hv.frames;
  const l0 = (f.latest || {})[axes[0]];
  if (l0) {
    hv.lastT = l0.t_s;
    $("loop-t").textContent = l0.t_s.toFixed(3);
    if (f.time && f.time.loop_start_utc_ns && !(f.time.simulated)) {
      anchor = f.time.loop_start_utc_ns;
      $("utc").textContent = new Date(anchor / 1e6 + l0.t_s * 1e3).toISOString();
    }
  }
  renderAxes(f);
  renderFaults(f.faults || []);
  renderTargets(f.targets);
  renderLoop(f.loop, f.lockstep);
}

function onHello(h) {
  axes = h.axes; hv.commands = h.commands;
  $("machine").textContent = h.machine;
  $("controls").hidden = !h.commands;
  if (h.foxglove_url) $("foxglove").textContent = "Foxglove " + h.foxglove_url;
  makePlots();
}

async function command(btn) {
  const body = { name: btn.dataset.cmd };
  if (btn.dataset.kind) body.kind = btn.dataset.kind;
  const token = $("token").value;
  sessionStorage.setItem("hydrotrack-token", token);
  const r = await fetch("/api/command", { method: "POST", headers: { "Content-Type": "application/json",
    "Authorization": "Bearer " + token }, body: JSON.stringify(body) });
  const j = await r.json().catch(() => ({}));
  $("cmd-result").textContent = `${body.name}${body.kind ? " " + body.kind : ""}: ` +
    (j.ok ? "ok" : `refused (${r.status}): ${j.error || JSON.stringify(j)}`);
}

function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  ws.onopen = () => { $("conn").textContent = "page: live"; };
  ws.onmessage = (m) => {
    const d = JSON.parse(m.data);
    if (d.type === "hello") onHello(d); else if (d.type === "frame") onFrame(d);
  };
  ws.onclose = () => { $("conn").textContent = "page: reconnecting"; setTimeout(connect, 1000); };
}

document.addEventListener("DOMContentLoaded", () => {
  $("token").value = sessionStorage.getItem("hydrotrack-token") || "";
  for (const b of document.querySelectorAll("#controls button")) b.addEventListener("click", () => command(b));
  connect();
});
