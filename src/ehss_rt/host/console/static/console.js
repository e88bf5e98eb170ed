// ehss-rt operator console: one WebSocket to the console server, frames in, commands out.
// Plain JS, no build step. uPlot draws; every bin is drawn through its min and its max
// (the server's per-pixel decimation), so no peak of the 1 kHz stream is hidden.
"use strict";

const $ = (id) => document.getElementById(id);
const token = new URLSearchParams(location.search).get("token");
const SERIES = ["ref", "x", "e", "u", "p1", "p2"];
const PLOTS = [
  { id: "plot-pos", title: "position [mm]", series: [["ref", "reference x1d", "#9aa5b1"], ["x", "position x1", "#1f6fb2"]] },
  { id: "plot-err", title: "tracking error e = x1 - x1d [mm]", series: [["e", "e", "#c0392b"]] },
  { id: "plot-u", title: "valve command u [V]", series: [["u", "u", "#6a3d9a"]] },
  { id: "plot-p", title: "chamber pressures [MPa]", series: [["p1", "P1", "#e67e22"], ["p2", "P2", "#16a085"]] },
];

// what the tests and the benchmark read (window.consoleStats)
const stats = (window.consoleStats = {
  frames: 0, paints: 0, rate_hz: 0, latency_ms: null, ws_open: false, replies: [],
  t_last: null, bins: 0, snap: null, resets: 0, paint_js_ms_total: 0,
});

let ws = null;
let reqId = 0;
let dt = 0.01;
let windowS = 10;
let cols = 1000;
const bins = { k: [], mm: {} };
const plots = [];
let pending = null; // the frame waiting for the next animation frame
let rafQueued = false;
const latencies = (stats.lat_log = []); // the last 200 paints' latencies [ms]
let paintsThisSecond = 0;
let gainsValues = {};
let lastSchema = {};
let controllerNames = [];
let lastSnapAt = 0;

function resetBins() {
  bins.k = [];
  for (const s of SERIES) bins.mm[s] = [[], []];
}
resetBins();

// ------------------------------------------------------------------ plots

function makePlots() {
  const width = Math.max(300, $("plots").clientWidth - 2);
  cols = Math.min(4000, Math.round(width));
  for (const p of plots) p.u.destroy();
  plots.length = 0;
  for (const def of PLOTS) {
    const opts = {
      title: def.title, width, height: 165,
      scales: { x: { time: false, range: () => xRange() } },
      series: [{ label: "t [s]", value: (u, v) => (v == null ? "-" : v.toFixed(3)) },
        ...def.series.map(([, label, color]) => ({ label, stroke: color, width: 1, points: { show: false },
          value: (u, v) => (v == null ? "-" : v.toFixed(4)) }))],
      axes: [{ size: 28 }, { size: 56 }],
      legend: { show: true },
      cursor: { drag: { x: false, y: false } },
    };
    const u = new uPlot(opts, [[], ...def.series.map(() => [])], $(def.id));
    plots.push({ def, u });
  }
}

let xMax = windowS;
function xRange() { return [xMax - windowS, xMax]; }

function plotData(def) {
  const n = bins.k.length;
  const xs = new Array(2 * n);
  const ys = def.series.map(() => new Array(2 * n));
  for (let i = 0; i < n; i++) {
    const t = bins.k[i] * dt;
    xs[2 * i] = t;
    xs[2 * i + 1] = t + dt / 2;
    def.series.forEach(([name], j) => {
      const mm = bins.mm[name];
      ys[j][2 * i] = mm[0][i];
      ys[j][2 * i + 1] = mm[1][i];
    });
  }
  return [xs, ...ys];
}

function paint() {
  rafQueued = false;
  const f = pending;
  pending = null;
  if (!f) return;
  if (bins.k.length) xMax = (bins.k[bins.k.length - 1] + 1) * dt;
  const c0 = performance.now();
  for (const p of plots) p.u.setData(plotData(p.def));
  // uPlot commits in a microtask queued before this one: this is data + draw time
  queueMicrotask(() => { stats.paint_js_ms_total += performance.now() - c0; });
  // the canvas is drawn; the browser paints it right after this task
  setTimeout(() => {
    stats.paints++;
    paintsThisSecond++;
    if (f.t_wall != null) {
      const now = performance.timeOrigin + performance.now();
      latencies.push(now - f.t_wall * 1000);
      if (latencies.length > 200) latencies.shift();
    }
  }, 0);
}

function addBins(f) {
  if (f.reset) { resetBins(); stats.resets++; }
  dt = f.dt;
  windowS = f.window_s;
  for (let i = 0; i < f.k.length; i++) {
    bins.k.push(f.k[i]);
    for (const s of SERIES) {
      bins.mm[s][0].push(f.mm[s][0][i]);
      bins.mm[s][1].push(f.mm[s][1][i]);
    }
  }
  const kLast = bins.k[bins.k.length - 1];
  let drop = 0;
  while (drop < bins.k.length && bins.k[drop] <= kLast - cols) drop++;
  if (drop) {
    bins.k.splice(0, drop);
    for (const s of SERIES) { bins.mm[s][0].splice(0, drop); bins.mm[s][1].splice(0, drop); }
  }
  stats.bins = bins.k.length;
  stats.t_last = kLast == null ? null : (kLast + 1) * dt;
}

// ------------------------------------------------------------------ socket

function connect() {
  const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws" +
    (token ? "?token=" + encodeURIComponent(token) : "");
  ws = new WebSocket(url);
  ws.onopen = () => {
    stats.ws_open = true;
    send({ op: "hello", cols });
    banner(null);
    const id = request({ op: "recordings" }, "record");
    replyHandlers[id] = (m) => { showMsg("record", true, ""); if (m.ok) showRecordings(m.data); };
  };
  ws.onclose = () => {
    stats.ws_open = false;
    setBadge("conn", "console lost", "off");
    banner("connection to the console server lost; reconnecting ...", true);
    setTimeout(connect, 1000);
  };
  ws.onmessage = (ev) => onMessage(JSON.parse(ev.data));
}

function send(obj) {
  if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(obj));
}

function onMessage(m) {
  if (m.type === "frame") {
    stats.frames++;
    if (m.k) {
      addBins(m);
      pending = m;
      if (!rafQueued) { rafQueued = true; requestAnimationFrame(paint); }
    }
    // the panel changes at the status poll's 5 Hz: redrawing text faster only costs layout
    const now = performance.now();
    if (now - lastSnapAt > 190 || (m.snap && m.snap.connected !== (stats.snap || {}).connected)) {
      lastSnapAt = now;
      showSnap(m.snap);
    }
  } else if (m.type === "reply") {
    onReply(m);
  } else if (m.type === "hello") {
    windowS = m.window_s;
    blackboxHello(m.blackbox);
    fillSelect($("sel-reference"), m.references, "exp-sine");
  }
}

// ------------------------------------------------------------------ state

function setBadge(id, text, cls) {
  const el = $(id);
  el.textContent = text;
  el.className = "badge " + (cls || "");
}

function fillSelect(sel, names, preferred) {
  const now = Array.from(sel.options).map((o) => o.value).join(",");
  if (now === names.join(",")) return;
  const keep = sel.value || preferred;
  sel.innerHTML = "";
  for (const n of names) sel.add(new Option(n, n));
  if (names.includes(keep)) sel.value = keep;
}

function banner(text, bad) {
  const b = $("banner");
  if (!text) { b.className = "banner hidden"; return; }
  b.textContent = text;
  b.className = "banner" + (bad ? " bad" : "");
}

const fmt = (v, d = 1) => (v == null || Number.isNaN(v) ? "-" : Number(v).toFixed(d));
const clock = (t) => new Date(t * 1000).toLocaleTimeString();

function showSnap(s) {
  if (!s) return;
  stats.snap = s;
  const st = s.status || {};
  if (s.connected) setBadge("conn", "service connected", "on");
  else setBadge("conn", "service lost", "off");
  setBadge("state", st.state || "-", st.state || "");
  $("controller").textContent = st.controller || "-";
  const ref = st.reference || {};
  $("reference").textContent = ref.mode === "trajectory"
    ? `${ref.name} t=${fmt(ref.t, 1)} s` : ref.mode === "hold"
      ? `hold ${fmt((ref.hold_x || 0) * 1e3, 3)} mm` : (ref.mode || "-");
  $("claim-holder").textContent = (s.claim || {}).holder || "-";
  const srv = s.server || {};
  $("server").textContent = srv.server ? `${srv.server} ${srv.version}${srv.curve ? " CURVE" : ""}` : "";

  const f = st.fault;
  const fe = $("fault");
  if (f) {
    fe.textContent = `${f.code}: ${f.message} (period ${f.period}, reaction ${f.reaction})`;
    fe.className = "bad";
  } else {
    fe.textContent = "none";
    fe.className = "ok";
  }
  const err = s.error;
  $("err-max").textContent = err ? err.max_abs_mm.toFixed(3) : "-";
  $("err-rms").textContent = err ? err.rms_mm.toFixed(3) : "-";

  if (s.controller_names && s.controller_names.length) {
    const names = s.controller_names.filter((n) => n !== "hold");
    if (names.join(",") !== controllerNames.join(",")) {
      controllerNames = names;
      fillSelect($("sel-controller"), names, st.controller);
      loadGains();
    }
  }
  $("rec-state").textContent = s.recording ? `recording: ${s.recording.samples} samples` : "";
  showHealth(s);
  if (!s.connected) {
    banner(`service not answering since ${clock(s.since)}; reconnecting ...`, true);
  } else if (stats.ws_open) {
    const last = (s.events || []).slice(-1)[0];
    if (last && last[1].startsWith("service back") && Date.now() / 1000 - last[0] < 15) {
      banner(`${last[1]} at ${clock(last[0])}`, false);
    } else {
      banner(null);
    }
  }
  const ev = $("events");
  const items = (s.events || []).slice().reverse().map((e) => `${clock(e[0])} ${e[1]}`);
  if (ev.dataset.v !== items.join("\n")) {
    ev.dataset.v = items.join("\n");
    ev.innerHTML = "";
    for (const it of items) { const li = document.createElement("li"); li.textContent = it; ev.appendChild(li); }
  }
}

function showHealth(s) {
  const h = s.health || {};
  const loop = h.loop || {};
  const lat = loop.lateness_us || {};
  const cmp = loop.compute_us || {};
  const ch = h.channel || {};
  const rows = [
    ["loop", loop.rate_hz ? `${loop.rate_hz} Hz, ${loop.periods} periods` : "-"],
    ["lateness p50/p99/p99.9/max", `${fmt(lat.p50)} / ${fmt(lat.p99)} / ${fmt(lat.p999)} / ${fmt(lat.max)} us`],
    ["compute p50/p99/max", `${fmt(cmp.p50)} / ${fmt(cmp.p99)} / ${fmt(cmp.max)} us`],
    ["overruns (late > 1 ms)", `${loop.overruns ?? "-"} (${loop.late_over_1ms ?? "-"})`],
    ["telemetry lost (here / service)", `${s.lost_samples} / ${ch.telemetry_server_dropped ?? "-"}`],
    ["commander, clients", `${ch.commander || "none"}, ${ch.clients ?? "-"}`],
    ["faults, refused commands", `${h.faults ?? "-"}, ${(h.commands || {}).refused ?? "-"}`],
  ];
  const tb = $("health").tBodies[0];
  if (tb.rows.length !== rows.length) {
    tb.innerHTML = "";
    for (let i = 0; i < rows.length; i++) tb.insertRow().append(document.createElement("td"), document.createElement("td"));
  }
  rows.forEach(([k, v], i) => { tb.rows[i].cells[0].textContent = k; tb.rows[i].cells[1].textContent = v; });
}

// ------------------------------------------------------------------ commands

function showMsg(control, ok, text) {
  const el = $("msg-" + control);
  if (!el) return;
  el.textContent = text;
  el.className = "msg " + (ok ? "ok" : "err");
}

function request(msg, control) {
  const id = ++reqId;
  showMsg(control, true, "...");
  send({ ...msg, id, control });
  return id;
}

function cmd(type, fields, control) {
  return request({ op: "cmd", type, fields: fields || {} }, control);
}

const replyHandlers = {};

function onReply(m) {
  stats.replies.push({ control: m.control, ok: m.ok, code: m.code, message: m.message });
  if (stats.replies.length > 100) stats.replies.shift();
  const h = replyHandlers[m.id];
  delete replyHandlers[m.id];
  if (h) { h(m); return; }
  if (!m.control) return;
  if (m.ok) showMsg(m.control, true, summary(m.data));
  else showMsg(m.control, false, `${m.code}: ${m.message}`);
}

function summary(d) {
  if (!d || typeof d !== "object") return "ok";
  const parts = [];
  for (const [k, v] of Object.entries(d)) {
    if (typeof v === "object" && v !== null) continue;
    parts.push(`${k} ${typeof v === "number" ? +v.toPrecision(6) : v}`);
  }
  return "ok" + (parts.length ? ": " + parts.join(", ") : "");
}

function parseParams(text) {
  text = text.trim();
  if (!text) return {};
  if (text.startsWith("{")) return JSON.parse(text);
  const out = {};
  for (const tok of text.split(/\s+/)) {
    const i = tok.indexOf("=");
    if (i < 1) throw new Error(`param ${JSON.stringify(tok)}: use NAME=VALUE`);
    out[tok.slice(0, i)] = JSON.parse(tok.slice(i + 1));
  }
  return out;
}

function duration() {
  const v = $("ref-duration").value.trim();
  return v === "" ? null : Number(v);
}

function loadGains() {
  const name = $("sel-controller").value;
  if (!name) return;
  $("gains-name").textContent = name;
  const id = request({ op: "gains", name }, "gains");
  replyHandlers[id] = (m) => {
    if (!m.ok) { showMsg("gains", false, `${m.code}: ${m.message}`); return; }
    showMsg("gains", true, "");
    buildGainsForm(m.data);
  };
}

function buildGainsForm(d) {
  const form = $("gains-form");
  form.innerHTML = "";
  gainsValues = d.values || {};
  lastSchema = d.schema || lastSchema;
  $("gains-source").textContent = "values: " + d.source;
  const props = (d.schema || {}).properties || {};
  for (const [key, p] of Object.entries(props)) {
    if (p.type !== "number" && p.type !== "integer") continue;
    const lo = p.minimum ?? p.exclusiveMinimum;
    const hi = p.maximum ?? p.exclusiveMaximum;
    const label = document.createElement("label");
    const input = document.createElement("input");
    input.type = "number"; input.step = "any"; input.name = key;
    if (lo != null) input.min = lo;
    if (hi != null) input.max = hi;
    input.value = gainsValues[key] ?? p.default ?? "";
    label.append(input, ` ${key} `);
    const hint = document.createElement("span");
    hint.className = "dim";
    hint.textContent = `${p.description || ""} [${lo ?? "-inf"}${p.exclusiveMinimum != null ? " (excl.)" : ""} .. ${hi ?? "inf"}]`;
    label.append(hint);
    form.append(label);
  }
}

function setGains() {
  const gains = {};
  for (const input of $("gains-form").querySelectorAll("input")) {
    if (input.value === "") continue;
    const v = Number(input.value);
    if (v !== gainsValues[input.name]) gains[input.name] = v;
  }
  if (!Object.keys(gains).length) { showMsg("gains", false, "no gain changed"); return; }
  const name = $("sel-controller").value;
  const id = cmd("set_gains", { controller: name, gains }, "gains");
  replyHandlers[id] = (m) => {
    if (!m.ok) { showMsg("gains", false, `${m.code}: ${m.message}`); return; }
    showMsg("gains", true, `ok: ${Object.keys(gains).join(", ")} set` + (m.data.applied ? " (running)" : ""));
    buildGainsForm({ schema: lastSchema, values: m.data.gains, source: "the service's set_gains reply" });
  };
}

function showRecordings(files) {
  const ul = $("recordings");
  ul.innerHTML = "";
  for (const f of files || []) {
    const li = document.createElement("li");
    const a = document.createElement("a");
    a.href = "api/recordings/" + encodeURIComponent(f.name);
    a.textContent = `${f.name} (${Math.round(f.bytes / 1024)} KiB)`;
    a.setAttribute("download", f.name);
    li.append(a);
    ul.append(li);
  }
}

// ------------------------------------------------------------------ black box

// the service's fault files (console with --config on the service's machine); refreshed
// every few seconds: a file appears post_s (1 s) after its fault
let blackboxTimer = null;

function blackboxHello(bb) {
  clearInterval(blackboxTimer);
  if (!bb || !bb.available) {
    $("bb-state").textContent = "not available here: " + ((bb && bb.why) || "old console");
    $("blackbox").innerHTML = "";
    return;
  }
  const refresh = () => {
    const id = request({ op: "blackbox" }, "blackbox");
    replyHandlers[id] = (m) => {
      if (m.ok) showBlackbox(m.data);
      else $("bb-state").textContent = `${m.code}: ${m.message}`;
    };
  };
  refresh();
  blackboxTimer = setInterval(refresh, 3000);
}

function showBlackbox(files) {
  $("bb-state").textContent = files.length ? `${files.length} file(s), newest first` : "no fault recorded";
  const ul = $("blackbox");
  ul.innerHTML = "";
  for (const f of files) {
    const li = document.createElement("li");
    const a = document.createElement("a");
    a.href = "api/blackbox/" + encodeURIComponent(f.name);
    a.textContent = f.name;
    a.setAttribute("download", f.name);
    a.title = f.message || "";
    li.append(a, ` ${f.code} at ${f.time} (${Math.round(f.bytes / 1024)} KiB)`);
    li.dataset.code = f.code;
    ul.append(li);
  }
}

function wire() {
  for (const b of document.querySelectorAll("button[data-cmd]")) {
    b.addEventListener("click", () => {
      const fields = b.dataset.cmd === "start" && $("start-approach").checked ? { approach: true } : {};
      cmd(b.dataset.cmd, fields, b.dataset.control);
    });
  }
  $("btn-select").addEventListener("click", () => cmd("select_controller", { name: $("sel-controller").value }, "controller"));
  $("sel-controller").addEventListener("change", loadGains);
  $("btn-gains").addEventListener("click", setGains);
  $("btn-load").addEventListener("click", () => {
    let params;
    try { params = parseParams($("ref-params").value); } catch (e) { showMsg("load", false, String(e.message || e)); return; }
    cmd("load_trajectory", { spec: { name: $("sel-reference").value, params }, duration: duration(),
      approach: $("ref-approach").checked }, "load");
  });
  $("btn-wp").addEventListener("click", () => {
    const file = $("wp-file").files[0];
    if (!file) { showMsg("wp", false, "choose a waypoint file first"); return; }
    file.text().then((text) => {
      const rate = $("wp-rate").value.trim();
      request({ op: "waypoints", text, filename: file.name, rate: rate === "" ? null : Number(rate),
        duration: duration(), approach: $("ref-approach").checked }, "wp");
    });
  });
  $("btn-record").addEventListener("click", () => request({ op: "record", action: "start" }, "record"));
  $("btn-record-stop").addEventListener("click", () => {
    const id = request({ op: "record", action: "stop" }, "record");
    replyHandlers[id] = (m) => {
      if (!m.ok) { showMsg("record", false, `${m.code}: ${m.message}`); return; }
      showMsg("record", true, "saved " + m.data.file);
      showRecordings(m.data.files);
    };
  });
  let resizeTimer = null;
  window.addEventListener("resize", () => {
    clearTimeout(resizeTimer);
    resizeTimer = setTimeout(() => { makePlots(); resetBins(); send({ op: "hello", cols }); }, 300);
  });
}

// heartbeats keep the claim at the service only while this page is alive
setInterval(() => send({ op: "hb" }), 250);

setInterval(() => {
  stats.rate_hz = paintsThisSecond;
  paintsThisSecond = 0;
  if (latencies.length) {
    const s = latencies.slice().sort((a, b) => a - b);
    const q = (p) => s[Math.min(s.length - 1, Math.floor(p * s.length))];
    stats.latency_ms = { p50: q(0.5), p95: q(0.95), max: s[s.length - 1], n: s.length };
  }
  const lm = stats.latency_ms;
  $("disp").textContent = `${stats.rate_hz} updates/s, display latency ` +
    (lm ? `p50 ${lm.p50.toFixed(0)} ms, p95 ${lm.p95.toFixed(0)} ms` : "-") +
    ` (${stats.frames} frames received)`;
  const rid = ++reqId;
  send({ op: "stats", id: rid, rate_hz: stats.rate_hz, latency_ms: stats.latency_ms, paints: stats.paints, frames: stats.frames });
}, 1000);

makePlots();
wire();
connect();
