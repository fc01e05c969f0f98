// smc-runtime web faceplate: overview of the loops, a faceplate per loop (#loop=NAME).
// Plain JavaScript, no library. Live values from /events (server-sent events); writes are
// POST /api/loops/NAME/ACTION with the session's CSRF token, answered after the scan.
"use strict";

const state = { session: null, doc: null, loop: null, trend: null, pendingOp: null, updates: 0 };

function $(sel) { return document.querySelector(sel); }
function el(tag, attrs, text) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}
function fmt(v) {
  if (v === null || v === undefined) return "NaN";
  if (typeof v !== "number") return String(v);
  return Number.isInteger(v) ? v.toFixed(1) : v.toPrecision(6).replace(/(\.\d*?)0+$/, "$1").replace(/\.$/, ".0");
}
function clock(t) { return new Date(t * 1000).toLocaleTimeString([], { hour12: false }); }
function unit(name, which) { const f = state.session.loops[name]; return f ? f[which] : ""; }

// ---------------------------------------------------------------- start
async function start() {
  const r = await fetch("/api/session", { credentials: "same-origin" });
  if (r.status === 401) { location.href = "/login"; return; }
  state.session = await r.json();
  const s = state.session;
  $("#user").textContent = `${s.user} (${s.role})`;
  $("#logout-csrf").value = s.csrf;
  if (!s.csrf) $("#logout").hidden = true;
  document.body.classList.toggle("may-write", s.may.length > 0);
  buildOverview();
  wireFaceplate();
  window.addEventListener("hashchange", route);
  const first = await fetch("/api/status", { credentials: "same-origin" });
  if (first.ok) show(await first.json());
  route();
  connect();
}

function connect() {
  const es = new EventSource("/events");
  es.onopen = () => { $("#link-state").textContent = ""; };
  es.onmessage = (ev) => { state.updates += 1; show(JSON.parse(ev.data)); };
  es.onerror = async () => {
    $("#link-state").textContent = "reconnecting...";
    try {   // a session that ended (timeout, logout elsewhere, a restarted interface process)
      const r = await fetch("/api/session", { credentials: "same-origin" });
      if (r.status === 401) { es.close(); location.href = "/login"; }
    } catch (e) { /* the server is away: EventSource retries */ }
  };
}

// ---------------------------------------------------------------- overview
const COLUMNS = ["tag", "description", "law", "pv", "quality", "sp", "op", "mode", "alarms", "fallback", "awaiting"];

function buildOverview() {
  const body = $("#overview tbody");
  for (const name of Object.keys(state.session.loops)) {
    const tr = el("tr", { "data-loop": name });
    for (const c of COLUMNS) tr.appendChild(el("td", { class: c }));
    tr.querySelector(".tag").textContent = name;
    tr.addEventListener("click", () => { location.hash = "loop=" + encodeURIComponent(name); });
    body.appendChild(tr);
  }
}

function setCell(td, text, raw) {
  td.textContent = text;
  if (raw !== undefined) td.dataset.value = raw === null ? "NaN" : String(raw);
}

function show(doc) {
  state.doc = doc;
  $("#updated").textContent = clock(doc.wall_time);
  $("#scan-info").textContent = `scans ${doc.scan.scans}, overruns ${doc.scan.overruns}`;
  const ra = $("#runtime-alarms");
  ra.textContent = "";
  for (const [n, a] of Object.entries(doc.alarms || {}))
    if (a.active) ra.appendChild(el("div", { "data-alarm": n }, `ALARM ${n}: ${a.message}`));
  for (const [name, st] of Object.entries(doc.loops)) {
    const tr = document.querySelector(`#overview tr[data-loop="${CSS.escape(name)}"]`);
    if (!tr) continue;
    const pu = unit(name, "pv_unit"), ou = unit(name, "op_unit");
    setCell(tr.querySelector(".description"), st.description || "");
    setCell(tr.querySelector(".law"), st.law);
    setCell(tr.querySelector(".pv"), fmt(st.pv) + (pu ? " " + pu : ""), st.pv);
    const q = tr.querySelector(".quality");
    setCell(q, st.quality, st.quality); q.className = "quality quality-" + st.quality;
    setCell(tr.querySelector(".sp"), fmt(st.sp_target) + (pu ? " " + pu : ""), st.sp_target);
    setCell(tr.querySelector(".op"), fmt(st.op) + (ou ? " " + ou : ""), st.op);
    setCell(tr.querySelector(".mode"), st.mode.toUpperCase(), st.mode);
    const al = tr.querySelector(".alarms");
    setCell(al, st.alarms.join(", ") || "-", st.alarms.join(","));
    al.classList.toggle("alarm-active", st.alarms.length > 0);
    setCell(tr.querySelector(".fallback"), st.fallback || "-", st.fallback || "");
    setCell(tr.querySelector(".awaiting"), st.awaiting_pv ? "yes" : "no", String(st.awaiting_pv));
  }
  if (state.loop) showFaceplate();
}

// ---------------------------------------------------------------- faceplate
function route() {
  const m = /^#loop=(.+)$/.exec(location.hash);
  const name = m ? decodeURIComponent(m[1]) : null;
  if (name && !(name in state.session.loops)) { location.hash = ""; return; }
  state.loop = name;
  $("#overview-section").hidden = !!name;
  $("#faceplate").hidden = !name;
  setMessage("", "");
  $("#op-confirm").hidden = true;
  if (name) {
    const f = state.session.loops[name];
    $("#fp-title").textContent = name;
    document.querySelectorAll(".pv-unit").forEach(e => { e.textContent = f.pv_unit; });
    document.querySelectorAll(".op-unit").forEach(e => { e.textContent = f.op_unit; });
    $('button.mode[data-mode="cascade"]').hidden = !f.cascade;
    state.trend = null;
    loadTrend(name);
    if (state.doc) showFaceplate();
  }
}

async function loadTrend(name) {
  const r = await fetch("/api/trend/" + encodeURIComponent(name), { credentials: "same-origin" });
  if (!r.ok || state.loop !== name) return;
  state.trend = await r.json();
  drawTrend();
}

function may(action) { return state.session.may.includes(action); }

function showFaceplate() {
  const name = state.loop, st = state.doc.loops[name];
  if (!st) return;
  const pu = unit(name, "pv_unit"), ou = unit(name, "op_unit");
  setCell($("#fp-pv"), fmt(st.pv) + " " + pu, st.pv);
  const q = $("#fp-quality"); q.textContent = st.quality; q.className = "quality-" + st.quality;
  setCell($("#fp-sp"), fmt(st.sp_target) + " " + pu, st.sp_target);
  $("#fp-wsp").textContent = st.sp !== st.sp_target ? "working " + fmt(st.sp) : "";
  setCell($("#fp-op"), fmt(st.op) + " " + ou, st.op);
  $("#fp-limited").textContent = st.limited ? "limited" : "";
  setCell($("#fp-mode"), st.mode.toUpperCase(), st.mode);
  const notes = [];
  if (st.fallback) notes.push("fallback " + st.fallback);
  if (st.awaiting_pv) notes.push("awaiting first good PV");
  if (st.tracking) notes.push("tracking");
  if (st.watchdog_tripped) notes.push("watchdog tripped");
  $("#fp-state").textContent = notes.join(", ");
  $("#fp-description").textContent = st.description || "";
  const bt = state.doc.bumptest, btp = $("#fp-bumptest");
  btp.hidden = !(bt && bt.loop === name);
  if (bt && bt.loop === name)
    btp.textContent = bt.done
      ? `Bump test done (${bt.status})${bt.reason ? ": " + bt.reason : ""}; ${bt.last_event}`
      : `Bump test running: ${bt.phase}, ${bt.samples} samples${bt.last_event ? "; " + bt.last_event : ""}`;
  document.querySelectorAll("button.mode").forEach(b => {
    b.classList.toggle("active", b.dataset.mode === st.mode);
    b.disabled = !may("mode");
  });
  $("#readonly-note").hidden = state.session.may.length > 0;
  document.querySelectorAll(".writes, .writes-alarm").forEach(e => { e.hidden = state.session.may.length === 0; });
  $("#sp-set").disabled = !may("sp");
  $("#op-set").disabled = !may("output") || st.mode !== "manual";
  $("#fp-law").textContent = st.law;
  $("#fp-model").textContent = JSON.stringify(st.model);
  $("#fp-tuning").textContent = JSON.stringify(st.tuning);
  const tf = $("#tuning-form");
  tf.hidden = !may("tuning");
  if (may("tuning") && document.activeElement !== $("#tuning-input") && tf.dataset.loop !== name) {
    $("#tuning-input").value = JSON.stringify(st.tuning);
    tf.dataset.loop = name;
  }
  showAlarms(name, st);
  if (state.trend && state.trend.t.length && state.doc.wall_time > state.trend.t[state.trend.t.length - 1]) {
    const tr = state.trend;
    tr.t.push(state.doc.wall_time); tr.sp.push(st.sp_target); tr.pv.push(st.pv); tr.op.push(st.op);
    const horizon = state.doc.wall_time - 60 * state.session.trend_minutes;
    while (tr.t.length && tr.t[0] < horizon) { tr.t.shift(); tr.sp.shift(); tr.pv.shift(); tr.op.shift(); }
  }
  drawTrend();
}

function showAlarms(name, st) {
  const body = $("#fp-alarms tbody");
  const key = name + JSON.stringify(st.alarm_states || {});
  if (body.dataset.key === key) return;     // unchanged: keep the rows (and their buttons)
  body.dataset.key = key;
  body.textContent = "";
  for (const [an, a] of Object.entries(st.alarm_states || {})) {
    const tr = el("tr", { "data-alarm": an });
    tr.appendChild(el("td", {}, an));
    tr.appendChild(el("td", {}, a.priority));
    const words = [a.active ? "ACTIVE" : "cleared", a.acknowledged ? "acknowledged" : "unacknowledged"];
    if (a.shelved_until !== null && a.shelved_until !== undefined) words.push("shelved by " + a.shelved_by);
    if (a.suppressed) words.push("suppressed");
    const stt = el("td", { class: "state" + (a.active ? " alarm-active" : "") }, words.join(", "));
    tr.appendChild(stt);
    tr.appendChild(el("td", {}, a.message || ""));
    const td = el("td");
    if (may("ack") && !a.acknowledged) {
      const b = el("button", { class: "ack" }, "Acknowledge");
      b.addEventListener("click", () => send("ack", an));
      td.appendChild(b);
    }
    if (may("shelve")) {
      if (a.shelved_until === null || a.shelved_until === undefined) {
        const b = el("button", { class: "shelve" }, "Shelve");
        b.addEventListener("click", () => send("shelve", { alarm: an, duration: 60 * Number($("#shelve-minutes").value) }));
        td.appendChild(b);
      } else {
        const b = el("button", { class: "unshelve" }, "Unshelve");
        b.addEventListener("click", () => send("unshelve", an));
        td.appendChild(b);
      }
    }
    tr.appendChild(td);
    body.appendChild(tr);
  }
}

function setMessage(text, cls) { const m = $("#message"); m.textContent = text; m.className = cls; }

async function send(action, value) {
  const name = state.loop;
  setMessage(`${action} sent...`, "");
  let r;
  try {
    r = await fetch(`/api/loops/${encodeURIComponent(name)}/${action}`, {
      method: "POST", credentials: "same-origin",
      headers: { "Content-Type": "application/json", "X-CSRF-Token": state.session.csrf },
      body: JSON.stringify({ value: value }),
    });
  } catch (e) { setMessage("not sent: " + e, "refused"); return; }
  let out;
  try { out = await r.json(); } catch (e) { out = { ok: false, message: `HTTP ${r.status}` }; }
  setMessage(out.ok ? `${action} applied: ${out.message || "ok"}` : out.message, out.ok ? "ok" : "refused");
}

function number(text) {
  const t = text.trim();
  return t !== "" && isFinite(Number(t)) ? Number(t) : t;   // the block refuses what is no number
}

function wireFaceplate() {
  document.querySelectorAll("button.mode").forEach(b => b.addEventListener("click", () => send("mode", b.dataset.mode)));
  $("#sp-form").addEventListener("submit", (e) => { e.preventDefault(); send("sp", number($("#sp-input").value)); });
  $("#op-form").addEventListener("submit", (e) => {
    e.preventDefault();
    const v = number($("#op-input").value);
    state.pendingOp = v;
    $("#op-confirm-text").textContent = `Set the output of ${state.loop} to ${v} ${unit(state.loop, "op_unit")}?`;
    $("#op-confirm").hidden = false;
  });
  $("#tuning-form").addEventListener("submit", (e) => {
    e.preventDefault();
    let v;
    try { v = JSON.parse($("#tuning-input").value); } catch (err) { setMessage("tuning: not JSON: " + err.message, "refused"); return; }
    send("tuning", v);
  });
  $("#op-confirm-yes").addEventListener("click", () => { $("#op-confirm").hidden = true; send("output", state.pendingOp); });
  $("#op-confirm-no").addEventListener("click", () => { $("#op-confirm").hidden = true; setMessage("output not changed", ""); });
}

// ---------------------------------------------------------------- trend (canvas)
function drawTrend() {
  const c = $("#trend"), g = c.getContext("2d"), tr = state.trend;
  const W = c.width, H = c.height, L = 60, R = 60, T = 10, B = 30;
  g.clearRect(0, 0, W, H);
  g.font = "11px sans-serif";
  if (!tr || tr.t.length < 2) { g.fillStyle = "#667"; g.fillText("trend: waiting for data", L, H / 2); return; }
  const t0 = tr.t[0], t1 = tr.t[tr.t.length - 1];
  const finite = (a) => a.filter(v => v !== null && isFinite(v));
  const range = (vals) => { let lo = Math.min(...vals), hi = Math.max(...vals); if (!(hi > lo)) { lo -= 1; hi += 1; } const m = (hi - lo) * 0.05; return [lo - m, hi + m]; };
  const [plo, phi] = range(finite(tr.sp.concat(tr.pv)));
  const [olo, ohi] = range(finite(tr.op));
  const x = (t) => L + (W - L - R) * (t - t0) / Math.max(1e-9, t1 - t0);
  const yl = (v) => T + (H - T - B) * (1 - (v - plo) / (phi - plo));
  const yr = (v) => T + (H - T - B) * (1 - (v - olo) / (ohi - olo));
  g.strokeStyle = "#cfd4da"; g.fillStyle = "#444"; g.lineWidth = 1;
  for (let i = 0; i <= 4; i++) {
    const yy = T + (H - T - B) * i / 4;
    g.beginPath(); g.moveTo(L, yy); g.lineTo(W - R, yy); g.stroke();
    g.fillText(fmt(phi - (phi - plo) * i / 4), 2, yy + 4);
    g.fillText(fmt(ohi - (ohi - olo) * i / 4), W - R + 4, yy + 4);
  }
  for (let i = 0; i <= 4; i++) {
    const tt = t0 + (t1 - t0) * i / 4;
    g.fillText(clock(tt), x(tt) - 24 * i / 2, H - 10);
  }
  g.fillText(unit(state.loop, "pv_unit"), 2, T + 14 + (H - T - B) / 8);
  g.fillText(unit(state.loop, "op_unit"), W - R + 4, T + 14 + (H - T - B) / 8);
  const line = (vals, y, color) => {
    g.strokeStyle = color; g.lineWidth = 1.5; g.beginPath();
    let pen = false;
    for (let i = 0; i < vals.length; i++) {
      const v = vals[i];
      if (v === null || !isFinite(v)) { pen = false; continue; }
      if (pen) g.lineTo(x(tr.t[i]), y(v)); else g.moveTo(x(tr.t[i]), y(v));
      pen = true;
    }
    g.stroke();
  };
  const css = getComputedStyle(document.documentElement);
  line(tr.op, yr, css.getPropertyValue("--op").trim() || "#b35c00");
  line(tr.sp, yl, css.getPropertyValue("--sp").trim() || "#1f5fbf");
  line(tr.pv, yl, css.getPropertyValue("--pv").trim() || "#16803c");
  $("#trend-span").textContent = `${clock(t0)} to ${clock(t1)}`;
}

document.addEventListener("DOMContentLoaded", start);
