// stripeline live dashboard: cards per station fed by server-sent events; every value from the network
// goes into the page as text (textContent / DOM nodes), never as HTML.
"use strict";
const cards = {};       // station -> {el, state}
let scaleMm = null;     // the height legend's fixed [low, high] mm, from the server's state
const HEALTH = ["running", "belt_speed_mm_s", "encoder", "frames_captured", "dropped_capture",
  "dropped_processing", "trigger_gaps", "serial_errors", "max_latency_ms", "parts", "pending", "published"];

const SEEN_MAX = 5000;
const SCALE_TICKS = 5;   // labels on the height legend, belt to top (the scale is fixed: HostModel.scale_mm)   // part identities remembered per card for de-duplication (bounded: runs for months)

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
  const list = document.getElementById("stations");
  const after = [...list.children].find(c => c.dataset.station > station);
  list.insertBefore(el, after || null);
  cards[station] = {el, counts: {}, decisions: {}, speed: [], seen: new Set()};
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
  const tb = c.el.querySelector(".parts tbody");
  const tr = textRow([p.seq, p.id, p.class, fmt(p.probability, 2), p.decision, reasons(p), classifiedBy(p),
    fmt(p.max_height_mm, 2), fmt(p.mean_height_mm, 2), fmt(p.top_range_mm, 2), fmt(p.slope_deg, 1),
    fmt(p.volume_mm3, 0), fmt(p.footprint_mm2, 0)]);
  tr.children[5].className = "why";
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
  drawCounts(c);
  drawRejects(c);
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
  if (typeof s.belt_speed_mm_s === "number") { c.speed.push([s.t, s.belt_speed_mm_s]); if (c.speed.length > 300) c.speed.shift(); drawSpeed(c); }
}

function drawSpeed(c) {
  const cv = c.el.querySelector("canvas.speed"), g = cv.getContext("2d");
  g.clearRect(0, 0, cv.width, cv.height);
  if (c.speed.length < 2) return;
  const t0 = c.speed[0][0], t1 = c.speed[c.speed.length - 1][0];
  const vmax = Math.max(1, ...c.speed.map(p => p[1])) * 1.1;
  g.strokeStyle = "#999"; g.fillStyle = "#555"; g.font = "10px sans-serif";
  g.fillText(vmax.toFixed(0), 2, 10); g.fillText("0", 2, cv.height - 2);
  g.fillText(`${(t1 - t0).toFixed(0)} s`, cv.width - 30, cv.height - 2);
  g.strokeStyle = "#23324a"; g.beginPath();
  c.speed.forEach(([t, v], i) => {
    const x = 20 + (cv.width - 24) * (t - t0) / Math.max(t1 - t0, 1e-6), y = cv.height - 12 - (cv.height - 20) * v / vmax;
    i ? g.lineTo(x, y) : g.moveTo(x, y);
  });
  g.stroke();
}

function setHeightmap(c, station, meta) {
  c.el.querySelector("img.map").src = `/api/${encodeURIComponent(station)}/heightmap.png?seq=${meta.seq}`;
  setScale(c, meta.scale_mm);
  // the map's extent in mm (pitch_mm is [x, y], shape [rows, cols]: x runs along a row)
  const pitch = Array.isArray(meta.pitch_mm) ? meta.pitch_mm : null, shape = meta.shape || [];
  const size = pitch ? `, ${fmt(shape[1] * pitch[0], 1)} × ${fmt(shape[0] * pitch[1], 1)} mm (x × y)` : "";
  c.el.querySelector(".hm-caption").textContent =
    `part ${meta.id || ""} (seq ${meta.seq}): heights ${fmt(meta.min_mm, 2)} to ${fmt(meta.max_mm, 2)} mm${size}`;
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
    setScale(c, state.scale_mm);
    for (const p of s.parts) addPart(c, p);
    if (s.status && Object.keys(s.status).length) setStatus(c, s.status);
    if (s.heightmap) setHeightmap(c, s.station, s.heightmap);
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
  };
  es.onerror = () => {
    conn.textContent = "dashboard server unreachable"; conn.className = "down";
    for (const c of Object.values(cards)) setOnline(c, false);
  };
}
connect();
