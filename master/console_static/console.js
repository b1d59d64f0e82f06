// teleop operator console: vanilla JavaScript, no dependencies, served by the master process.
// Telemetry arrives as Server-Sent Events (/events: one "init" with the history, then "snap" at ~25 Hz),
// the overlaid camera frames as MJPEG (/frames.mjpg). Requests go back as JSON POSTs (/api/model, /api/drive).
"use strict";

const KEEP_S = 90;                     // history kept in the page (the traces show the last `win` s)
const S = {
  info: {}, win: 20, samples: [], states: [], params: [], events: [], view: null, diag: null,
  snaps: 0, samplesRx: 0, statesRx: 0, draws: 0, connected: false, dirty: true,
};
window.consoleStats = S;               // read by the end-to-end test

const $ = (id) => document.getElementById(id);
const fmt = (v, d = 2) => (v === null || v === undefined || !isFinite(v)) ? "–" : Number(v).toFixed(d);
const mm = (v, d = 2) => (v === null || v === undefined) ? "–" : fmt(v * 1e3, d) + " mm";
const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}[c]));

// the console's token (beyond loopback): from the URL the master printed; sent on every request
const TOKEN = new URLSearchParams(location.search).get("token");
const withToken = (path) => TOKEN ? path + (path.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(TOKEN) : path;

// ------------------------------------------------------------------ telemetry
function connect() {
  const es = new EventSource(withToken("/events"));
  es.addEventListener("init", (e) => onInit(JSON.parse(e.data)));
  es.addEventListener("snap", (e) => onSnap(JSON.parse(e.data)));
  es.onopen = () => setConn(true);
  es.onerror = () => setConn(false);
}

function setConn(ok) {
  S.connected = ok;
  const c = $("conn");
  c.textContent = ok ? "live" : "offline";
  c.className = "pill " + (ok ? "ok" : "bad");
}

function onInit(d) {
  S.info = d.info || {};
  S.win = d.window_s || 20;
  S.samples = d.samples || [];
  S.states = d.states || [];
  S.params = d.params || [];
  S.events = d.events || [];
  if (d.view) S.view = d.view;
  if (d.diagnosis) S.diag = d.diagnosis;
  $("win-s").textContent = S.win;
  const i = S.info;
  $("hdr-info").textContent = `robot ${i.robot || "?"} · scenario ${i.scenario || "?"} · correction ${i.correction || "?"}`;
  fillTermSelect();
  renderPanels();
  renderDiagnosis();
  S.dirty = true;
}

function onSnap(d) {
  S.snaps++;
  S.samplesRx += d.samples.length;
  S.statesRx += d.states.length;
  S.samples.push(...d.samples);
  S.states.push(...d.states);
  S.params.push(...d.params);
  S.events.push(...d.events);
  S.view = d;
  if (d.diagnosis) { S.diag = d.diagnosis; S.diagDirty = true; }
  if (d.events.length) S.diagDirty = true;
  const tcut = d.t - KEEP_S;
  prune(S.samples, tcut);
  prune(S.states, tcut);
  if (S.params.length > 3000) S.params.splice(0, S.params.length - 3000);
  S.dirty = true;
  S.panelsDirty = true;
}

function prune(a, tcut) {
  let i = 0;
  while (i < a.length && a[i][0] < tcut) i++;
  if (i) a.splice(0, i);
}

// ------------------------------------------------------------------ panels
function renderPanels() {
  const v = S.view;
  if (!v) return;
  $("hdr-t").textContent = `t = ${fmt(v.t, 1)} s`;
  // link
  const l = v.link;
  $("l-rtt").textContent = l.rtt_s === null ? "–" : `${fmt(l.rtt_s, 3)} s`;
  $("l-loss").textContent = l.loss_pct === null ? "–" : `${fmt(l.loss_pct, 2)} % (${l.states_lost} of ${l.states + l.states_lost})`;
  $("l-age").textContent = l.state_age_s === null ? "none yet" : `${fmt(Math.max(0, l.state_age_s) * 1e3, 0)} ms ago`;
  $("l-frame").textContent = l.frame_age_s === null ? "none yet" : `${fmt(Math.max(0, l.frame_age_s) * 1e3, 0)} ms ago`;
  const wd = $("l-wd");
  wd.textContent = l.watchdog;
  wd.className = l.watchdog === "ok" ? "ok" : (l.watchdog === "hold" ? "badtxt" : "warn");
  $("l-alive").textContent = l.slave_alive === null ? "–" : (l.slave_alive ? "alive" : "gone");
  if (v.loop) $("l-loop").textContent = `${v.loop.ticks} ticks, missed ${v.loop.missed}, max ${fmt(v.loop.max_ms, 2)} ms`;
  // vision
  const vi = v.vision;
  if (vi) {
    $("frame-count").textContent = `${vi.frames_ok} ok of ${vi.frames_rx} received`;
    const dd = Object.entries(vi.dropped || {}).map(([k, n]) => `${k} ${n}`).join(", ");
    $("frame-dropped").textContent = `${vi.dropped_total}${dd ? " (" + dd + ")" : ""}; superseded ${vi.ring_dropped}`;
    const e = vi.error || {};
    $("ov-arm").textContent = e.arm_px === null || e.arm_px === undefined ? "–" : `${fmt(e.arm_px, 1)} px (${mm(e.arm_m)})`;
    $("ov-block").textContent = e.block_px === null || e.block_px === undefined ? "–" : `${fmt(e.block_px, 1)} px (${mm(e.block_m)})`;
    $("vis-est").textContent = mm(vi.estimate_m);
    $("frame-none").style.display = vi.frame_seq > 0 ? "none" : "flex";
  }
  // master's virtual environment
  const mv = v.model.master;
  $("vm-rest").textContent = mm(mv.rest_m);
  $("vm-eq").textContent = `${mv.equation}, object at ${mm(mv.rest_m)}, arm offset ${mm(mv.offset_m, 3)}; estimates used ${mv.params_used}`;
  // slave estimates
  const sl = v.model.slave;
  if (sl) {
    $("model-eq").textContent = sl.equation || "–";
    $("slave-model-id").textContent = sl.model_id;
    $("slave-terms").textContent = sl.terms.join(", ");
    const val = $("model-valid");
    const cond = sl.cond ? `cond ${sl.cond.toExponential(2)}` : "cond –";
    val.innerHTML = (sl.valid ? '<span class="ok">valid</span>' : '<span class="badtxt">not valid</span>') +
      ` · ${cond} · window ${sl.n_samples}/${sl.window}` + (sl.reason ? ` · <span class="warn">${esc(sl.reason)}</span>` : "");
    renderParamTable(sl, v.t);
  }
  // operator / drive
  const op = v.op;
  $("op-mode").textContent = op.mode === "page" ? "driven from this page" :
    `simulated (${op.phase}${op.target_N !== null ? ", target " + fmt(op.target_N, 1) + " N" : ""})`;
  $("force-val").textContent = `${fmt(op.f_reflected, 2)} N`;
  $("force-bar").style.width = `${Math.min(100, Math.abs(op.f_reflected || 0) / 15 * 100)}%`;
  if (!$("drive-toggle").checked) {
    $("drive-slider").value = (op.x_m || 0) * 1e3;
    $("drive-x").textContent = mm(op.x_i);
  }
}

function renderParamTable(sl, tNow) {
  const tb = $("param-table").tBodies[0];
  if (tb.dataset.key !== sl.names.join(",")) {
    tb.innerHTML = sl.names.map((n, i) => `<tr><td>${esc(n)}</td><td id="pv-${i}"></td><td id="pe-${i}"></td>` +
      `<td id="pi-${i}"></td><td><canvas id="ps-${i}" width="120" height="22"></canvas></td></tr>`).join("");
    tb.dataset.key = sl.names.join(",");
  }
  const hist = S.params.filter((p) => p.model_id === sl.model_id && p.valid && p.t >= tNow - 60);
  sl.names.forEach((n, i) => {
    const u = sl.units[n] || "";
    $(`pv-${i}`).textContent = `${fmtSig(sl.theta[i])} ${u}`;
    $(`pe-${i}`).textContent = sl.stderr[i] === null || sl.stderr[i] < 0 ? "–" : fmtSig(sl.stderr[i]);
    const id = sl.identified ? sl.identified[i] : null;
    const c = $(`pi-${i}`);
    c.textContent = id === null ? "–" : (id ? "yes" : "held");
    c.className = id === false ? "warn" : "";
    spark($(`ps-${i}`), hist.map((p) => [p.t, p.theta[n]]));
  });
}

function fmtSig(v) {
  if (v === null || v === undefined || !isFinite(v)) return "–";
  const a = Math.abs(v);
  if (a === 0) return "0";
  if (a >= 1e-3 && a < 1e5) return v.toFixed(Math.max(0, 2 - Math.floor(Math.log10(a))));
  return v.toPrecision(3);
}

function spark(cv, pts) {
  const g = cv.getContext("2d");
  g.clearRect(0, 0, cv.width, cv.height);
  pts = pts.filter((p) => p[1] !== null && p[1] !== undefined);
  if (pts.length < 2) return;
  let lo = Infinity, hi = -Infinity;
  for (const p of pts) { lo = Math.min(lo, p[1]); hi = Math.max(hi, p[1]); }
  if (hi - lo < 1e-12) { hi += 1e-9; lo -= 1e-9; }
  const t0 = pts[0][0], t1 = pts[pts.length - 1][0] || t0 + 1;
  g.strokeStyle = "#9fd"; g.lineWidth = 1; g.beginPath();
  pts.forEach((p, i) => {
    const x = (p[0] - t0) / Math.max(1e-9, t1 - t0) * (cv.width - 2) + 1;
    const y = cv.height - 2 - (p[1] - lo) / (hi - lo) * (cv.height - 4);
    i ? g.lineTo(x, y) : g.moveTo(x, y);
  });
  g.stroke();
}

// ------------------------------------------------------------------ traces
const COLORS = {white: "#ffffff", cyan: "#00e5ff", orange: "#ffa040", blue: "#6090ff", green: "#60d060",
  red: "#ff5a5a", magenta: "#ff40ff"};

function plot(cv, series, t0, t1, opts = {}) {
  const dpr = window.devicePixelRatio || 1;
  const W = cv.clientWidth || cv.width, H = cv.height;
  if (cv.width !== Math.round(W * dpr)) { cv.width = Math.round(W * dpr); cv.style.height = H + "px"; }
  const g = cv.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  const h = parseFloat(cv.style.height) || H;
  g.clearRect(0, 0, W, h);
  let lo = Infinity, hi = -Infinity;
  for (const s of series) for (const p of s.pts) if (p[0] >= t0 && p[1] !== null) { lo = Math.min(lo, p[1]); hi = Math.max(hi, p[1]); }
  for (const y of opts.hlines || []) if (y !== null) { lo = Math.min(lo, y); hi = Math.max(hi, y); }
  if (opts.zero) { lo = Math.min(lo, 0); hi = Math.max(hi, 0); }
  if (!isFinite(lo)) { lo = -1; hi = 1; }
  if (opts.minSpan && hi - lo < opts.minSpan) { const c = (hi + lo) / 2; lo = c - opts.minSpan / 2; hi = c + opts.minSpan / 2; }
  const pad = (hi - lo) * 0.08 || 1; lo -= pad; hi += pad;
  const L = 44, R = 6, T = 4, B = 16;
  const X = (t) => L + (t - t0) / (t1 - t0) * (W - L - R);
  const Y = (v) => T + (hi - v) / (hi - lo) * (h - T - B);
  // grid + labels
  g.strokeStyle = "#26303a"; g.fillStyle = "#8a96a3"; g.font = "10px sans-serif"; g.lineWidth = 1;
  const step = niceStep((hi - lo) / 4);
  for (let v = Math.ceil(lo / step) * step; v <= hi; v += step) {
    g.beginPath(); g.moveTo(L, Y(v)); g.lineTo(W - R, Y(v)); g.stroke();
    g.fillText(fmtTick(v, step), 2, Y(v) + 3);
  }
  for (let t = Math.ceil(t0 / 5) * 5; t <= t1; t += 5) {
    g.beginPath(); g.moveTo(X(t), T); g.lineTo(X(t), h - B); g.stroke();
    g.fillText(`${t.toFixed(0)} s`, X(t) - 10, h - 4);
  }
  for (const ev of opts.marks || []) {
    if (ev.t < t0) continue;
    g.strokeStyle = COLORS.magenta; g.setLineDash([3, 3]);
    g.beginPath(); g.moveTo(X(ev.t), T); g.lineTo(X(ev.t), h - B); g.stroke(); g.setLineDash([]);
    g.fillStyle = COLORS.magenta; g.fillText(ev.label, Math.min(X(ev.t) + 3, W - 90), T + 10);
  }
  for (const y of opts.hlines || []) {
    if (y === null) continue;
    g.strokeStyle = COLORS.green; g.setLineDash([5, 4]);
    g.beginPath(); g.moveTo(L, Y(y)); g.lineTo(W - R, Y(y)); g.stroke(); g.setLineDash([]);
  }
  for (const s of series) {
    g.strokeStyle = COLORS[s.color]; g.lineWidth = s.width || 1.4; g.setLineDash(s.dash || []);
    g.beginPath();
    let pen = false;
    for (const p of s.pts) {
      if (p[0] < t0 || p[1] === null) { pen = false; continue; }
      pen ? g.lineTo(X(p[0]), Y(p[1])) : g.moveTo(X(p[0]), Y(p[1]));
      pen = true;
    }
    g.stroke(); g.setLineDash([]);
  }
}

function niceStep(x) {
  const e = Math.pow(10, Math.floor(Math.log10(x || 1)));
  const m = x / e;
  return (m < 1.5 ? 1 : m < 3.5 ? 2 : m < 7.5 ? 5 : 10) * e;
}
function fmtTick(v, step) { return Math.abs(v) < step / 1e6 ? "0" : v.toFixed(Math.max(0, -Math.floor(Math.log10(step)))); }

function col(a, i, k = 1) { return a.map((r) => [r[0], r[i] === null ? null : r[i] * k]); }

function modelMarks() {
  return S.events.filter((e) => e.kind === "model").map((e) => ({t: e.t, label: `model ${e.model_id}: +${e.added || ""}`}));
}

function draw() {
  if (!S.dirty || !S.view) return;
  S.dirty = false;
  S.draws++;
  const t1 = S.view.t, t0 = t1 - S.win;
  const rest = S.view.model.master.rest_m;
  plot($("trace-pos"), [
    {pts: col(S.samples, 1, 1e3), color: "white"},
    {pts: col(S.samples, 2, 1e3), color: "cyan"},
    {pts: col(S.states, 1, 1e3), color: "orange"},
  ], t0, t1, {hlines: [rest === null ? null : rest * 1e3], minSpan: 5});
  plot($("trace-force"), [
    {pts: col(S.samples, 3), color: "cyan"},
    {pts: col(S.states, 2), color: "orange"},
    {pts: col(S.states, 3), color: "blue", dash: [4, 3]},
  ], t0, t1, {zero: true, minSpan: 1});
  plot($("trace-err"), [{pts: col(S.states, 4), color: "red"}], t0, t1, {zero: true, minSpan: 0.4, marks: modelMarks()});
  const r = rmsErr(t1 - 5, t1);
  $("err-rms").textContent = r === null ? "" : `RMS over the last 5 s ${fmt(r, 3)} N`;
}

function rmsErr(ta, tb) {
  let s = 0, n = 0;
  for (const r of S.states) if (r[0] >= ta && r[0] <= tb && r[4] !== null && r[5]) { s += r[4] * r[4]; n++; }
  return n ? Math.sqrt(s / n) : null;
}

// ------------------------------------------------------------------ diagnosis and the live model change
const ADDABLE = () => new Set(S.info.terms_available || []);

function fillTermSelect() {
  const sel = $("add-select");
  sel.innerHTML = (S.info.terms_available || []).map((n) => `<option value="${esc(n)}">${esc(n)}</option>`).join("");
  if ((S.info.terms_available || []).includes("coulomb")) sel.value = "coulomb";
}

function termName(spec) { return String(spec).split("(")[0].trim(); }

function renderDiagnosis() {
  const d = S.diag;
  const info = S.info.diagnosis || {};
  $("diag-note").textContent = `runs every ${info.every_s || "?"} s on the last ${info.window_s || "?"} s of slave state the ` +
    `master received (x_s, f_s at the state rate, ~100 Hz, one delay late: coarse for the derivatives, enough to see what is missing), ` +
    `against the model the slave estimates now`;
  renderModelLog();
  if (!d) return;
  const btn = $("btn-add-rec");
  if (d.error) {
    $("diag-summary").textContent = d.waiting ? d.error : `no diagnosis yet: ${d.error}`;
    btn.disabled = true;
    return;
  }
  const ratio = d.noise_floor_N ? d.rms_error_N / d.noise_floor_N : null;
  $("diag-summary").innerHTML = `model <span class="mono">${esc(d.specs.join(", "))}</span>: held-out error ` +
    `<b>${fmt(d.rms_error_N, 3)} N</b>, sensor noise ${fmt(d.noise_floor_N, 3)} N` + (ratio ? ` (${fmt(ratio, 1)}×)` : "") +
    ` · ${d.contact_episodes} contacts, ${d.samples} samples over ${fmt(d.duration_s, 0)} s · took ${fmt(d.elapsed_s, 2)} s`;
  const ph = (d.phase_summary || []).filter((p) => p.rms_error_N !== null && p.n > 0);
  const top = Math.max(...ph.map((p) => p.rms_error_N), 1e-9);
  $("diag-phases").innerHTML = ph.map((p) => `<div class="phase"><span>${esc(p.label)}</span>` +
    `<div><div class="pbar${p.name === "free_motion" ? " noise" : ""}" style="width:${(p.rms_error_N / top * 100).toFixed(1)}%"></div></div>` +
    `<span class="mono">${fmt(p.rms_error_N, 3)} N</span></div>`).join("");
  $("diag-findings").innerHTML = (d.findings || []).slice(0, 3).map((f) => `<li>${esc(f)}</li>`).join("");
  $("diag-rec").textContent = d.recommendation_text || "–";
  const rec = (d.candidates || []).find((c) => c.effect === d.recommendation);
  const can = rec && ADDABLE().has(termName(rec.spec));
  btn.disabled = !can;
  btn.textContent = rec ? (can ? `add ${rec.spec} to the running model` : `${rec.effect}: not a term the slave can estimate`) :
    "nothing to add";
  btn.dataset.spec = rec ? rec.spec : "";
  btn.dataset.replaces = rec && rec.variant && rec.variant.startsWith("replaces") ? rec.variant.replace("replaces ", "") : "";
  const tb = $("cand-table").tBodies[0];
  tb.innerHTML = (d.candidates || []).map((c, i) => {
    const ok = ADDABLE().has(termName(c.spec));
    return `<tr><td>${esc(c.spec)}${c.variant && c.variant !== "added" ? " <span class='dim'>(" + esc(c.variant) + ")</span>" : ""}</td>` +
      `<td>${fmt(c.rms_error_N, 3)} N</td><td>${fmt(100 * c.reduction, 0)} %</td>` +
      `<td><button class="cand-add" data-i="${i}" ${ok ? "" : "disabled title='not a model term'"}>add</button></td></tr>`;
  }).join("");
  tb.querySelectorAll("button.cand-add").forEach((b) => b.onclick = () => {
    const c = d.candidates[+b.dataset.i];
    const rep = c.variant && c.variant.startsWith("replaces") ? c.variant.replace("replaces ", "").split(/,\s*/) : [];
    addEffect(c.spec, rep);
  });
}

function renderModelLog() {
  const ev = S.events.filter((e) => e.kind === "model");
  const rtt = (S.view && S.view.link.rtt_s) || 0;
  $("model-log").innerHTML = ev.map((e) => {
    const applied = S.params.find((p) => p.model_id === e.model_id);
    const before = rmsErr(e.t - 15, e.t);
    let after = null, tApplied = "";
    if (applied) {
      tApplied = `, slave's first estimate at ${fmt(applied.t, 1)} s`;
      after = rmsErr(applied.t + rtt, S.view ? S.view.t : applied.t);
    }
    return `<div>t = ${fmt(e.t, 1)} s: ${esc(e.text)}${tApplied}; error RMS ${fmt(before, 3)} N before` +
      (after !== null ? ` → <b>${fmt(after, 3)} N</b> after` : "") + `</div>`;
  }).join("");
}

async function post(path, body) {
  const headers = {"Content-Type": "application/json"};
  if (TOKEN) headers["X-Teleop-Token"] = TOKEN;
  const r = await fetch(path, {method: "POST", headers, body: JSON.stringify(body)});
  return r.json();
}

async function addEffect(spec, replaces = []) {
  const res = await post("/api/model", {add: spec, replaces});
  const log = $("model-log");
  const div = document.createElement("div");
  div.textContent = res.error ? `refused: ${res.error}` : `asked for ${res.terms.join(", ")}…`;
  log.appendChild(div);
}

$("btn-add-rec").onclick = () => {
  const b = $("btn-add-rec");
  addEffect(b.dataset.spec, b.dataset.replaces ? b.dataset.replaces.split(/,\s*/) : []);
};
$("btn-add").onclick = () => addEffect($("add-select").value);

// ------------------------------------------------------------------ driving from the page
let driveTimer = null;
function sendDrive(active) {
  const x = parseFloat($("drive-slider").value) / 1e3;
  $("drive-x").textContent = mm(x);
  post("/api/drive", {x_m: x, active}).catch(() => {});
}
$("drive-toggle").onchange = (e) => {
  const on = e.target.checked;
  $("drive-slider").disabled = !on;
  if (on) {
    if (S.view) $("drive-slider").value = (S.view.op.x_m || 0) * 1e3;
    sendDrive(true);
    driveTimer = setInterval(() => sendDrive(true), 200);
  } else {
    clearInterval(driveTimer);
    sendDrive(false);
  }
};
$("drive-slider").oninput = () => sendDrive(true);

// ------------------------------------------------------------------ frames
function startFrames() {
  const img = $("frame");
  img.onerror = () => setTimeout(() => { img.src = withToken("/frames.mjpg?" + Date.now()); }, 2000);
  img.src = withToken("/frames.mjpg");
}

window.addEventListener("load", () => { startFrames(); });
// redraw at 10 Hz (traces) and 4 Hz (text panels), whatever the telemetry rate: a browser on the same
// machine as the master takes CPU from it, so the page does as little as it can
let tick = 0;
setInterval(() => {
  tick++;
  draw();
  if (S.panelsDirty && tick % 2 === 0) { S.panelsDirty = false; renderPanels(); }
  if (tick % 10 === 0) renderModelLog();  // the error after a model change goes on accumulating
  if (S.diagDirty) { S.diagDirty = false; renderDiagnosis(); }
}, 100);
connect();
