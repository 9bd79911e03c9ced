// stripeline live dashboard: cards per station fed by server-sent events; every value from the network
// goes into the page as text (textContent / DOM nodes), never as HTML.
"use strict";
const cards = {};       // station -> {el, state}
let scaleMm = null;     // the height legend's fixed [low, high] mm, from the server's state
const HEALTH = ["running", "belt_speed_mm_s", "encoder", "frames_captured", "dropped_capture",
  "dropped_processing", "trigger_gaps", "serial_errors", "max_latency_ms", "parts", "pending", "published"];

const SEEN_MAX = 5000;    // part identities remembered per card for de-duplication (bounded: runs for months)
const SCALE_TICKS = 5;   // labels on the height legend, belt to top (fixed per station by its recipe: picture.recipe_scale)
const TREND_MAX = 200;   // parts kept per card for the trend charts (the host keeps as many: model.RECENT)
const CLEARED_SHOWN = 5; // cleared alarms still shown under the active ones, newest first
const THROUGHPUT_S = 60; // parts/min over this window
const PART_FLAGS = ["not_measured", "review"];   // counted per card and in the header (model.PART_FLAGS)
const MEASUREMENTS = ["max_height_mm", "mean_height_mm", "top_range_mm", "slope_deg", "volume_mm3", "footprint_mm2"];

function fmt(v, d) { return (typeof v === "number") ? v.toFixed(d) : (v === undefined ? "" : String(v)); }

// one table row of text cells: values are set with textContent, so markup in them is shown, never run
function textRow(values) {
  const tr = document.createElement("tr");
  for (const v of values) { const td = document.createElement("td"); td.textContent = v; tr.appendChild(td); }
  return tr;
}

// a part is the same part when its uid is (or its boot and seq are): a store that restarts at seq 1, or a
// restarted daemon, brings new parts with old seq numbers, and they are shown
function partKey(p) {
  if (typeof p.uid === "string" && p.uid) return "u:" + p.uid;
  if (typeof p.boot_id === "string" && p.boot_id) return "b:" + p.boot_id + ":" + p.seq;
  return "s:" + p.seq;
}

function card(station) {
  if (cards[station]) return cards[station];
  document.getElementById("empty")?.remove();
  const el = document.getElementById("station-tpl").content.firstElementChild.cloneNode(true);
  el.dataset.station = station;
  el.querySelector(".name").textContent = station;
  el.querySelector(".cmd-start").onclick = () => command(station, "start");
  el.querySelector(".cmd-stop").onclick = () => command(station, "stop");
  el.querySelector("a.csv").href = `/api/${encodeURIComponent(station)}/parts.csv`;
  const list = document.getElementById("stations");
  const after = [...list.children].find(c => c.dataset.station > station);
  list.insertBefore(el, after || null);
  cards[station] = {el, station, counts: {}, decisions: {}, speed: [], seen: new Set(), trend: [], limits: null,
    learned: {}, alarms: new Map(), cleared: [], counters: {}, flags: {not_measured: 0, review: 0}};
  setScale(cards[station], scaleMm);
  return cards[station];
}

function setOnline(c, on) {
  c.el.classList.toggle("offline", !on);
  const b = c.el.querySelector(".badge");
  b.className = "badge " + (on ? "on" : "off");
  b.textContent = on ? "online" : "offline";
}

function addPart(c, p) {
  const key = partKey(p);
  if (c.seen.has(key)) return;
  c.seen.add(key);
  if (c.seen.size > SEEN_MAX) c.seen.delete(c.seen.values().next().value);
  c.counts[p.class] = (c.counts[p.class] || 0) + 1;
  c.decisions[p.decision] = (c.decisions[p.decision] || 0) + 1;
  for (const f of PART_FLAGS) if (typeof p[f] === "string") c.flags[f] += 1;
  const tb = c.el.querySelector(".parts tbody");
  const tr = textRow([p.seq, p.id, p.class, fmt(p.probability, 2), p.decision, reasons(p), classifiedBy(p),
    fmt(p.max_height_mm, 2), fmt(p.mean_height_mm, 2), fmt(p.top_range_mm, 2), fmt(p.slope_deg, 1),
    fmt(p.volume_mm3, 0), fmt(p.footprint_mm2, 0), typeof p.review === "string" ? (p.review || "yes") : "", headsText(p)]);
  tr.children[5].className = "why";
  tr.children[13].className = "review";
  if (typeof p.not_measured === "string") tr.classList.add("unmeasured");
  if (typeof p.review === "string") tr.classList.add("for-review");
  tr.children[6].className = "by";
  if (typeof p.model_id === "string") tr.children[6].title = p.model_id;
  tr.dataset.seq = p.seq;
  tr.dataset.t = p.t;
  tr.dataset.key = key;
  tr.children[4].className = p.decision === "pass" ? "pass" : "fail";
  // newest on top, by measuring time (then seq) even when history arrives late or a store restarted at seq 1
  const newer = (r) => Number(r.dataset.t) > p.t || (Number(r.dataset.t) === p.t && Number(r.dataset.seq) > p.seq);
  const later = [...tb.children].find(r => !newer(r));
  tb.insertBefore(tr, later || null);
  while (tb.children.length > 20) tb.lastElementChild.remove();
  learnLimits(c, p);
  c.trend.push(p);
  c.trend.sort((a, b) => a.t - b.t || a.seq - b.seq);
  while (c.trend.length > TREND_MAX) c.trend.shift();
  if (c.trend[c.trend.length - 1] === p) { drawHeads(c, p); drawNote(c, p); }
  drawCounts(c);
  drawFlags();
  drawRejects(c);
  soon(c, "trends", drawTrends);
}

// ---- parts a person should look at: not measured (passed the gate, no measurement) and flagged for review ----

// the last part's note on its card: why it was not measured, or why it is to be reviewed (the station's words, as text)
function drawNote(c, p) {
  const el = c.el.querySelector(".part-note"), bits = [];
  if (typeof p.not_measured === "string") bits.push(`part ${p.seq} not measured: ${p.not_measured || "no reason sent"}`);
  if (typeof p.review === "string") bits.push(`part ${p.seq} for review: ${p.review || "no reason sent"}`);
  el.textContent = bits.join("; ");
  el.className = "part-note" + (typeof p.not_measured === "string" ? " unmeasured" : "") +
    (typeof p.review === "string" ? " for-review" : "");
}

// the header's count over every card, e.g. "3 not measured, 1 for review"
function drawFlags() {
  const n = {not_measured: 0, review: 0};
  for (const c of Object.values(cards)) for (const f of PART_FLAGS) n[f] += c.flags[f] || 0;
  const bits = [];
  if (n.not_measured) bits.push(`${n.not_measured} not measured`);
  if (n.review) bits.push(`${n.review} for review`);
  const el = document.getElementById("part-flags");
  el.textContent = bits.join(", ");
  el.dataset.notMeasured = String(n.not_measured); el.dataset.review = String(n.review);
}

// redraws that many events may ask for at once are done once, a moment later
function soon(c, what, fn) {
  c.pending = c.pending || {};
  if (c.pending[what]) return;
  c.pending[what] = setTimeout(() => { c.pending[what] = null; fn(c); }, 300);
}

// ---- issue 14: both heads ----

// the parts table's heads cell: which heads measured the part, and whether they agree
function headsText(p) {
  if (typeof p.missing_head === "string") return `${p.missing_head} missing`;
  if (!p.heads || typeof p.heads !== "object") return "";
  const both = p.heads.laser && p.heads.colour;
  if (!both) return Object.keys(p.heads).join(", ");
  return p.disagree === true ? "both · DISAGREE" : "both · agree";
}

function drawHeads(c, p) {
  const tb = c.el.querySelector("table.agreement tbody"), badge = c.el.querySelector(".agree-badge");
  const heads = (p.heads && typeof p.heads === "object") ? p.heads : {};
  const L = heads.laser || {}, C = heads.colour || {};
  const rows = MEASUREMENTS.filter(m => typeof L[m] === "number" || typeof C[m] === "number").map(m => {
    const d = (typeof L[m] === "number" && typeof C[m] === "number") ? C[m] - L[m] : null;
    const digits = m.startsWith("volume") || m.startsWith("footprint") ? 0 : 2;
    return textRow([m.replaceAll("_", " "), fmt(L[m], digits), fmt(C[m], digits), d === null ? "–" : (d >= 0 ? "+" : "") + fmt(d, digits)]);
  });
  tb.replaceChildren(...rows);
  const ag = (p.agreement && typeof p.agreement === "object") ? p.agreement : {};
  const bits = Object.entries(ag).filter(([, v]) => typeof v === "number")
    .map(([k, v]) => `${k.replaceAll("_", " ")} ${v >= 0 ? "+" : ""}${fmt(v, 2)}`);
  if (typeof p.missing_head === "string") {
    badge.textContent = `part ${p.seq}: ${p.missing_head} head missing — ${p.missing_reason || "no reason sent"}`;
    badge.className = "agree-badge missing";
  } else if (typeof p.disagree === "boolean") {
    badge.textContent = `part ${p.seq}: heads ${p.disagree ? "DISAGREE" : "agree"}` + (bits.length ? ` (${bits.join(", ")})` : "");
    badge.className = "agree-badge " + (p.disagree ? "disagree" : "agree");
  } else {
    badge.textContent = ""; badge.className = "agree-badge";
  }
  drawHitRate(c);
}

// the colour head's hit rate: the station's own counter when it sends one, else from the parts seen here
function drawHitRate(c) {
  const el = c.el.querySelector(".hit-rate"), k = c.counters || {};
  const judged = c.trend.filter(p => (p.heads && typeof p.heads === "object") || typeof p.missing_head === "string");
  const hits = judged.filter(p => p.heads && p.heads.colour).length;
  if (typeof k.colour_hit_rate === "number") {
    el.textContent = `colour head hit rate ${fmt(100 * k.colour_hit_rate, 1)} % (station: ${fmt(k.colour_parts, 0)} measured, ` +
      `${fmt(k.colour_missing, 0)} missing); ${hits} of the last ${judged.length} parts here`;
  } else {
    el.textContent = judged.length ? `colour head hit rate ${fmt(100 * hits / judged.length, 1)} % (${hits} of the last ${judged.length} parts)` : "";
  }
  el.dataset.hits = String(hits); el.dataset.parts = String(judged.length);
}

function setColourHeightmap(c, station, meta) {
  c.el.querySelector("img.map-colour").src = `/api/${encodeURIComponent(station)}/heightmap.png?head=colour&seq=${meta.seq}`;
  c.el.querySelector(".colour-caption").textContent =
    `colour head, part ${meta.id || ""} (seq ${meta.seq}): ${fmt(meta.min_mm, 2)} to ${fmt(meta.max_mm, 2)} mm`;
}

// ---- trends ----

// limits the station did not send are learned from the bounds its failing parts name (failed_limits)
function learnLimits(c, p) {
  for (const f of Array.isArray(p.failed_limits) ? p.failed_limits : []) {
    if (f && typeof f === "object" && typeof f.limit === "string" && !(f.limit in c.learned))
      c.learned[f.limit] = [typeof f.min === "number" ? f.min : null, typeof f.max === "number" ? f.max : null];
  }
}

function drawTrends(c) {
  const charts = window.stripelineCharts;
  if (!charts) return;
  for (const el of c.el.querySelectorAll(".trend")) {
    const m = el.dataset.m;
    const pts = c.trend.filter(p => typeof p[m] === "number").map(p => [p.seq, p[m]]).sort((a, b) => a[0] - b[0]);
    const limits = (c.limits && c.limits[m]) || c.learned[m] || null;
    charts.run(el, m, pts, limits);
  }
  // parts per minute: the parts measured in the THROUGHPUT_S before each part (the first minute: so far)
  const ts = c.trend.map(p => p.t), t0 = ts[0];
  const xs = [], ys = [];
  ts.forEach((t, i) => {
    const span = Math.min(THROUGHPUT_S, t - t0);
    if (span < 5) return;
    let n = 0;
    for (let j = i; j >= 0 && ts[j] > t - span; j--) n++;
    xs.push(t); ys.push(60 * n / span);
  });
  charts.line(c.el.querySelector(".throughput-chart"), "throughput (parts/min)", xs, ys, {xlabel: "time", ylabel: "parts/min", time: true});
  const total = Object.values(c.counts).reduce((a, b) => a + b, 0);
  const tb = c.el.querySelector("table.shares tbody");
  tb.replaceChildren(...Object.entries(c.counts).sort((a, b) => b[1] - a[1]).map(([name, n]) => {
    const tr = textRow([name, n, fmt(100 * n / Math.max(total, 1), 1) + " %", ""]);
    const bar = document.createElement("div");
    bar.className = "bar";
    bar.style.width = `${Math.round(100 * n / Math.max(total, 1))}px`;   // CSSOM, not markup: allowed by the CSP
    tr.lastElementChild.appendChild(bar);
    return tr;
  }));
}

// ---- live sensor view ----

function setFrame(c, station, meta) {
  const cv = c.el.querySelector("canvas.frame"), img = new Image();
  img.onload = () => {
    const [h, w] = meta.shape;
    if (cv.width !== w || cv.height !== h) { cv.width = w; cv.height = h; }
    const g = cv.getContext("2d");
    g.drawImage(img, 0, 0);
    const xs = Array.isArray(meta.stripe_x) ? meta.stripe_x : [], ys = Array.isArray(meta.stripe_y) ? meta.stripe_y : [];
    g.fillStyle = "#ff2020";
    for (let i = 0; i < xs.length; i++) g.fillRect(xs[i] - 0.5, ys[i] - 0.5, 1.6, 1.6);
    cv.dataset.stripe = String(xs.length);
    cv.dataset.encoder = String(meta.encoder);
    c.el.querySelector(".frame-caption").textContent =
      `frame at count ${meta.encoder}, ${new Date(1000 * meta.t).toLocaleTimeString()}; stripe found in ${xs.length} of ${w} columns` +
      (Array.isArray(meta.source_shape) ? ` (camera ${meta.source_shape[1]} × ${meta.source_shape[0]} px)` : "");
  };
  img.src = `/api/${encodeURIComponent(station)}/frame.png?t=${encodeURIComponent(meta.t)}`;
  const px = Array.isArray(meta.profile_x_mm) ? meta.profile_x_mm : [], pz = Array.isArray(meta.profile_z_mm) ? meta.profile_z_mm : [];
  const order = px.map((_, i) => i).sort((a, b) => px[a] - px[b]);
  if (window.stripelineCharts) window.stripelineCharts.line(c.el.querySelector(".profile-chart"), "profile (mm)",
    order.map(i => px[i]), order.map(i => pz[i]), {xlabel: "x across the belt (mm)", ylabel: "height (mm)", points: true});
}

// ---- alarms ----

function clock(t) { return typeof t === "number" ? new Date(1000 * t).toLocaleTimeString() : "?"; }

function setAlarm(c, a) {
  if (!a || typeof a.id !== "string") return;
  if (a.state === "cleared") {
    c.alarms.delete(a.id);
    c.cleared = [a, ...c.cleared.filter(x => x.id !== a.id)].slice(0, CLEARED_SHOWN);
  } else {
    c.alarms.set(a.id, a);
  }
  drawAlarms(c);
}

// one plain sentence per alarm, with its raise (and clear) time; the station's words are text, never markup
function drawAlarms(c) {
  const box = c.el.querySelector(".alarms");
  const line = (a, cleared) => {
    const p = document.createElement("p");
    p.className = `alarm ${cleared ? "cleared" : (a.severity === "warning" ? "warning" : "fault")}`;
    p.dataset.id = a.id; p.dataset.state = cleared ? "cleared" : "raised";
    p.textContent = cleared ? `Cleared at ${clock(a.cleared)} (raised ${clock(a.raised)}): ${a.text}`
      : `${a.severity === "warning" ? "Warning" : "Fault"} since ${clock(a.raised)}: ${a.text}`;
    return p;
  };
  box.replaceChildren(...[...c.alarms.values()].map(a => line(a, false)), ...c.cleared.map(a => line(a, true)));
  c.el.classList.toggle("alarmed", c.alarms.size > 0);
  const n = Object.values(cards).reduce((k, x) => k + x.alarms.size, 0);
  document.getElementById("alarm-count").textContent = n ? `${n} alarm${n === 1 ? "" : "s"} active` : "";
}

function loadAlarms(c, summary) {
  if (!summary || typeof summary !== "object") return;
  c.alarms = new Map((summary.active || []).map(a => [a.id, a]));
  c.cleared = (summary.cleared || []).slice(0, CLEARED_SHOWN);
  drawAlarms(c);
}

// which classifier named the part: the recipe's rules ("rules:<recipe>") or a learned model ("<file>-<sha>")
function classifiedBy(p) {
  if (typeof p.model_id !== "string" || p.model_id === "") return "";
  return p.model_id.startsWith("rules") ? "rules" : "model";
}

// why a part failed, as text: each broken limit with the measured value and the bound it broke
// (failed_limits: [{limit, value, min, max}], a bound null when the recipe sets none; bare names accepted)
function reasons(p) {
  if (p.decision === "pass") return "";
  const out = [];
  if (p.class === "unknown") out.push("no class of the recipe matches");
  if (typeof p.not_measured === "string") out.push(`not measured: ${p.not_measured || "no reason sent"}`);
  for (const f of Array.isArray(p.failed_limits) ? p.failed_limits : []) {
    if (typeof f === "string") { out.push(f); continue; }
    if (!f || typeof f !== "object") continue;
    const v = f.value, name = String(f.limit);
    if (typeof f.min === "number" && typeof v === "number" && v < f.min) out.push(`${name} ${fmt(v, 2)} < min ${fmt(f.min, 2)}`);
    else if (typeof f.max === "number" && typeof v === "number" && v >= f.max) out.push(`${name} ${fmt(v, 2)} ≥ max ${fmt(f.max, 2)}`);
    else out.push(`${name} ${fmt(v, 2)} outside ${fmt(f.min ?? "", 2)}..${fmt(f.max ?? "", 2)}`);
  }
  return out.length ? out.join("; ") : "(no reason sent by the station)";
}

// failed parts seen here beside the station's own reject counters (status counters, proto/zenoh.md)
function drawRejects(c) {
  const k = c.counters || {}, el = c.el.querySelector(".rejects");
  const failed = c.decisions.fail || 0;
  el.querySelector(".failed").textContent = String(failed);
  el.querySelector(".scheduled").textContent = fmt(k.rejects_scheduled, 0) || "–";
  el.querySelector(".late").textContent = fmt(k.rejects_late, 0) || "–";
  el.querySelector(".fired").textContent = fmt(k.rejects_fired, 0) || "–";
}

// the height legend: fixed ticks from the model's scale (never the part's own range)
function setScale(c, scale) {
  if (!Array.isArray(scale) || scale.length !== 2 || c.scale === scale.join()) return;
  c.scale = scale.join();
  const [lo, hi] = scale.map(Number), box = c.el.querySelector(".scale");
  const ticks = [];
  for (let i = SCALE_TICKS - 1; i >= 0; i--) {
    const s = document.createElement("span");
    s.textContent = fmt(lo + (hi - lo) * i / (SCALE_TICKS - 1), 0) + " mm";
    if (i === SCALE_TICKS - 1) s.className = "hi"; else if (i === 0) s.className = "lo";
    ticks.push(s);
  }
  box.replaceChildren(...ticks);
  box.dataset.lo = lo; box.dataset.hi = hi;
}

function drawCounts(c) {
  const tb = c.el.querySelector(".counts tbody");
  const rows = Object.entries(c.counts).sort().concat(Object.entries(c.decisions).sort());
  tb.replaceChildren(...rows.map(([k, v]) => textRow([k, v])));
}

function setStatus(c, s) {
  const tb = c.el.querySelector(".health tbody");
  const counters = Object.assign({}, s, s.counters || {});
  tb.replaceChildren(...HEALTH.filter(k => k in counters).map(k =>
    textRow([k.replaceAll("_", " "), fmt(counters[k], k.endsWith("_s") || k.endsWith("_ms") ? 1 : 0)])));
  c.el.querySelector(".faults").textContent = (s.faults && s.faults.length) ? "Faults: " + s.faults.join(", ") : "";
  // the MCU's latched faults by name (decoded by the host from the status byte)
  const mf = Array.isArray(s.mcu_faults) ? s.mcu_faults : [];
  c.el.querySelector(".mcu-faults").textContent = mf.length ? "MCU faults: " + mf.join(", ") : "";
  const mcu = (s.mcu && typeof s.mcu === "object") ? s.mcu : {};
  c.counters = Object.assign({}, counters, {rejects_fired: mcu.rejects_fired});
  drawRejects(c);
  if (typeof counters.colour_hit_rate === "number") drawHitRate(c);
  if (typeof s.belt_speed_mm_s === "number") { c.speed.push([s.t, s.belt_speed_mm_s]); if (c.speed.length > 300) c.speed.shift(); soon(c, "speed", drawSpeed); }
}

function drawSpeed(c) {
  if (!window.stripelineCharts) return;
  window.stripelineCharts.line(c.el.querySelector(".speed-chart"), "belt speed (mm/s)", c.speed.map(p => p[0]),
    c.speed.map(p => p[1]), {xlabel: "time", ylabel: "mm/s", time: true});
}

function setHeightmap(c, station, meta) {
  c.el.querySelector("img.map").src = `/api/${encodeURIComponent(station)}/heightmap.png?seq=${meta.seq}`;
  setScale(c, meta.scale_mm);
  // the map's extent in mm (pitch_mm is [x, y], shape [rows, cols]: x runs along a row)
  const pitch = Array.isArray(meta.pitch_mm) ? meta.pitch_mm : null, shape = meta.shape || [];
  const size = pitch ? `, ${fmt(shape[1] * pitch[0], 1)} × ${fmt(shape[0] * pitch[1], 1)} mm (x × y)` : "";
  c.el.querySelector(".hm-caption").textContent =
    `laser head, part ${meta.id || ""} (seq ${meta.seq}): heights ${fmt(meta.min_mm, 2)} to ${fmt(meta.max_mm, 2)} mm${size}`;
  const v3 = c.el.querySelector("canvas.view3d");
  if (window.stripelineView3d) window.stripelineView3d.show(v3, station, meta.seq);
  else v3.dataset.wanted = String(meta.seq);     // the module is still loading: it shows this part when ready
}

async function command(station, name) {
  const c = card(station), out = c.el.querySelector(".cmd-result");
  out.className = "cmd-result"; out.textContent = "…";
  let reply;
  try {
    const r = await fetch(`/api/${encodeURIComponent(station)}/cmd/${name}`, {method: "POST",
      // the custom header and JSON type are the dashboard's CSRF check: a cross-site form cannot send them
      headers: {"Content-Type": "application/json", "X-Stripeline-Request": "dashboard"}, body: JSON.stringify({token: document.getElementById("token").value})});
    reply = await r.json();
  } catch (e) { reply = {ok: false, error: "dashboard unreachable: " + e}; }
  out.className = "cmd-result " + (reply.ok ? "ok" : "refused");
  out.textContent = reply.ok ? `${name}: done` : `${name} ${reply.error}`;
}

function setSigning(c, signing) {
  // whether this host checks the station's signature (it has the station's key), shown on its card
  const el = c.el.querySelector(".signing");
  el.textContent = signing ? "signed parts checked" : "unsigned (no key for this station)";
  el.className = "signing " + (signing ? "on" : "off");
}

function setRefused(refused, last) {
  // messages that failed their schema (stripeline.proto.payloads) or their station's signature
  // (proto.signing): counted by the server per kind, shown here
  const entries = Object.entries(refused || {}), el = document.getElementById("refused");
  const n = entries.reduce((a, [, b]) => a + b, 0);
  const forged = entries.filter(([k]) => / (unsigned|forged)$/.test(k)).reduce((a, [, b]) => a + b, 0);
  el.textContent = !n ? "" : `${n} malformed message${n === 1 ? "" : "s"} refused` +
    (forged ? ` (${forged} unsigned or forged)` : "");
  el.title = entries.map(([k, v]) => `${k}: ${v}`).join(", ") + (last ? "\nlast: " + last : "");
}

function loadState(state) {
  scaleMm = state.scale_mm;
  setRefused(state.refused, state.last_refusal);
  for (const s of state.stations) {
    const c = card(s.station);
    setScale(c, s.scale_mm || state.scale_mm);
    for (const p of s.parts) addPart(c, p);
    if (s.status && Object.keys(s.status).length) setStatus(c, s.status);
    if (s.heightmap) setHeightmap(c, s.station, s.heightmap);
    if (s.colour_heightmap) setColourHeightmap(c, s.station, s.colour_heightmap);
    if (s.frame) setFrame(c, s.station, s.frame);
    if (s.limits) c.limits = s.limits;
    // the host counted every part since it started, the page only the recent ones it was sent
    if (s.flags && typeof s.flags === "object")
      for (const f of PART_FLAGS) if (typeof s.flags[f] === "number") c.flags[f] = Math.max(c.flags[f], s.flags[f]);
    drawFlags();
    loadAlarms(c, s.alarms);
    drawTrends(c);
    setOnline(c, s.online);
    setSigning(c, s.signing);
  }
}

function connect() {
  const es = new EventSource("/events"), conn = document.getElementById("conn");
  es.addEventListener("state", e => { conn.textContent = "live"; conn.className = ""; loadState(JSON.parse(e.data)); });
  es.onmessage = e => {
    const ev = JSON.parse(e.data);
    if (ev.type === "tick") {
      for (const [s, on] of Object.entries(ev.online)) setOnline(card(s), on);
      setRefused(ev.refused, ev.last_refusal);
      return;
    }
    const c = card(ev.station);
    if (typeof ev.signing === "boolean") setSigning(c, ev.signing);
    if (ev.type === "part") addPart(c, ev.part);
    else if (ev.type === "status") { setStatus(c, ev.status); setOnline(c, ev.online); }
    else if (ev.type === "alive") setOnline(c, ev.online);
    else if (ev.type === "heightmap") setHeightmap(c, ev.station, ev.meta);
    else if (ev.type === "colour_heightmap") setColourHeightmap(c, ev.station, ev.meta);
    else if (ev.type === "frame") setFrame(c, ev.station, ev.meta);
    else if (ev.type === "alarm") setAlarm(c, ev.alarm);
    else if (ev.type === "limits") { c.limits = ev.limits; setScale(c, ev.scale_mm); soon(c, "trends", drawTrends); }
  };
  es.onerror = () => {
    conn.textContent = "dashboard server unreachable"; conn.className = "down";
    for (const c of Object.values(cards)) setOnline(c, false);
  };
}
// the 3-D module loads after this script: show the part each card waited with
document.addEventListener("stripeline-view3d", () => {
  for (const c of Object.values(cards)) {
    const v3 = c.el.querySelector("canvas.view3d");
    if (v3.dataset.wanted) window.stripelineView3d.show(v3, c.station, v3.dataset.wanted);
  }
});
connect();
