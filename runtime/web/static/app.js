// smc-runtime web faceplate: overview of the loops, a faceplate per loop (#loop=NAME).
// Plain JavaScript, no library. Live values from /events (server-sent events); writes are
// POST /api/loops/NAME/ACTION with the session's CSRF token, answered after the scan.
"use strict";

const state = { session: null, doc: null, loop: null, trend: null, pendingOp: null, updates: 0,
  axes: null, review: null };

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
function pad2(n) { return String(n).padStart(2, "0"); }
function clock(t) {   // wall clock HH:MM:SS (local time)
  const d = new Date(t * 1000);
  return `${pad2(d.getHours())}:${pad2(d.getMinutes())}:${pad2(d.getSeconds())}`;
}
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
    loadProposals(name);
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
  $("#proposals").hidden = !may("apply");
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
  $("#proposals-refresh").addEventListener("click", () => { setApplyMessage("", ""); loadProposals(state.loop); });
  $("#apply-button").addEventListener("click", () => {
    const r = state.review;
    if (!r) return;
    const n = r.changes.length;
    $("#apply-confirm-text").textContent = `Apply ${r.name} to the running runtime (${n} online change${n === 1 ? "" : "s"})?`;
    $("#apply-confirm").hidden = false;
  });
  $("#apply-confirm-yes").addEventListener("click", () => { $("#apply-confirm").hidden = true; applyProposal(); });
  $("#apply-confirm-no").addEventListener("click", () => { $("#apply-confirm").hidden = true; setApplyMessage("not applied", ""); });
  $("#op-confirm-yes").addEventListener("click", () => { $("#op-confirm").hidden = true; send("output", state.pendingOp); });
  $("#op-confirm-no").addEventListener("click", () => { $("#op-confirm").hidden = true; setMessage("output not changed", ""); });
}

// ---------------------------------------------------------------- proposals (engineers)
// The runtime lists them (beside its config) and answers the review (a dry run) and the
// apply, through its control socket: the page only ever sends a name it was given.
function setApplyMessage(text, cls) { const m = $("#apply-message"); m.textContent = text; m.className = cls; }
function shown(v) { return v === null || v === undefined ? "absent" : JSON.stringify(v); }

async function getJSON(url) {
  const r = await fetch(url, { credentials: "same-origin" });
  let out;
  try { out = await r.json(); } catch (e) { out = { ok: false, message: `HTTP ${r.status}` }; }
  return [r.status, out];
}

async function loadProposals(name) {
  $("#proposal-review").hidden = true;
  state.review = null;
  if (!may("apply")) return;
  const [code, out] = await getJSON(`/api/loops/${encodeURIComponent(name)}/proposals`);
  if (state.loop !== name) return;
  const body = $("#proposal-list tbody");
  body.textContent = "";
  if (code !== 200) { $("#proposal-none").hidden = true; setApplyMessage(out.message, "refused"); return; }
  $("#proposal-none").hidden = out.proposals.length > 0;
  for (const p of out.proposals) {
    const tr = el("tr", { "data-name": p.name });
    tr.appendChild(el("td", { class: "name" }, p.name));
    tr.appendChild(el("td", {}, new Date(p.mtime * 1000).toLocaleString([], { hourCycle: "h23" })));
    const td = el("td"), b = el("button", { class: "review" }, "Review");
    b.addEventListener("click", () => reviewProposal(p.name));
    td.appendChild(b); tr.appendChild(td);
    body.appendChild(tr);
  }
}

async function reviewProposal(file) {
  const name = state.loop;
  setApplyMessage("", "");
  $("#apply-confirm").hidden = true;
  const [code, out] = await getJSON(`/api/loops/${encodeURIComponent(name)}/proposals/review?name=${encodeURIComponent(file)}`);
  if (state.loop !== name) return;
  $("#proposal-review").hidden = false;
  $("#review-title").textContent = "Review of " + file;
  const body = $("#review-changes tbody");
  body.textContent = "";
  for (const c of out.changes || []) {
    const tr = el("tr", { "data-path": c.path, class: c.online ? "online" : "restart" });
    tr.appendChild(el("td", {}, c.path));
    tr.appendChild(el("td", { class: "old" }, shown(c.old)));
    tr.appendChild(el("td", { class: "new" }, shown(c.new)));
    tr.appendChild(el("td", { class: "how" }, c.online ? `online (${c.action})` : "restart: " + c.reason));
    body.appendChild(tr);
  }
  const issues = $("#review-issues");
  issues.textContent = "";
  for (const i of out.issues || []) issues.appendChild(el("li", {}, i));
  for (const c of (out.restart || []).filter(c => !(out.changes || []).some(d => d.path === c.path)))
    issues.appendChild(el("li", {}, `${c.path}: ${c.reason}`));
  const ok = code === 200 && out.ok;
  const m = $("#review-message");
  m.textContent = ok ? out.message : "refused: " + out.message.replace(/^refused: /, "");
  m.className = ok ? "ok" : "refused";
  state.review = ok && (out.changes || []).length ? { name: file, changes: out.changes } : null;
  $("#apply-button").disabled = !state.review;
}

async function applyProposal() {
  const name = state.loop, file = state.review.name;
  setApplyMessage(`apply of ${file} sent...`, "");
  let r, out;
  try {
    r = await fetch(`/api/loops/${encodeURIComponent(name)}/proposals/apply`, {
      method: "POST", credentials: "same-origin",
      headers: { "Content-Type": "application/json", "X-CSRF-Token": state.session.csrf },
      body: JSON.stringify({ name: file }),
    });
    out = await r.json();
  } catch (e) { setApplyMessage("not sent: " + e, "refused"); return; }
  const pending = (out.restart_pending || []).map(c => c.path);
  const tail = pending.length ? `; restart pending (earlier partial reloads): ${pending.join(", ")}` : "";
  if (r.status === 200 && out.ok) setApplyMessage(`applied: ${out.message}${tail}`, "ok");
  else setApplyMessage(`refused: ${String(out.message).replace(/^refused: /, "")}${tail}`, "refused");
  state.review = null;
  $("#apply-button").disabled = true;
}

// ---------------------------------------------------------------- trend (canvas)
// Axis ticks at "nice" steps (1, 2 or 5 x 10^n) of the value, the axis spanning whole steps;
// time ticks at whole seconds/minutes of the wall clock (HH:MM:SS). state.axes keeps the
// labels drawn (what the browser tests read back).
function niceStep(span, n) {
  const raw = span / n, p = Math.pow(10, Math.floor(Math.log10(raw))), f = raw / p;
  return (f <= 1 ? 1 : f <= 2 ? 2 : f <= 5 ? 5 : 10) * p;
}
function niceAxis(lo, hi, n) {
  if (!(hi > lo)) { const d = Math.abs(lo) > 0 ? Math.abs(lo) * 0.1 : 1; lo -= d; hi += d; }
  const step = niceStep(hi - lo, n), dec = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
  const first = Math.floor(lo / step + 1e-9), last = Math.ceil(hi / step - 1e-9);
  const ticks = [];
  for (let i = first; i <= last; i++) ticks.push(Number((i * step).toFixed(dec)));
  return { lo: first * step, hi: last * step, step, ticks, labels: ticks.map(v => v.toFixed(dec)) };
}
const TIME_STEPS = [1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600];
function timeAxis(t0, t1, n) {
  const step = TIME_STEPS.find(s => (t1 - t0) / s <= n) || 3600;
  const off = -new Date(t0 * 1000).getTimezoneOffset() * 60;     // s east of UTC
  const ticks = [];
  for (let t = Math.ceil((t0 + off) / step) * step - off; t <= t1; t += step) ticks.push(t);
  return { step, ticks, labels: ticks.map(clock) };
}


function drawTrend() {
  const c = $("#trend"), g = c.getContext("2d"), tr = state.trend;
  const W = c.width, H = c.height, L = 64, R = 64, T = 24, B = 28;
  g.clearRect(0, 0, W, H);
  g.font = "11px sans-serif";
  if (!tr || tr.t.length < 2) { state.axes = null; g.fillStyle = "#667"; g.fillText("trend: waiting for data", L, H / 2); return; }
  const t0 = tr.t[0], t1 = tr.t[tr.t.length - 1];
  const finite = (a) => a.filter(v => v !== null && isFinite(v));
  const span = (vals) => vals.length ? [Math.min(...vals), Math.max(...vals)] : [0, 1];
  const left = niceAxis(...span(finite(tr.sp.concat(tr.pv))), 5);
  const right = niceAxis(...span(finite(tr.op)), 5);
  const time = timeAxis(t0, t1, 6);
  const x = (t) => L + (W - L - R) * (t - t0) / Math.max(1e-9, t1 - t0);
  const yl = (v) => T + (H - T - B) * (1 - (v - left.lo) / (left.hi - left.lo));
  const yr = (v) => T + (H - T - B) * (1 - (v - right.lo) / (right.hi - right.lo));
  const css = getComputedStyle(document.documentElement);
  const color = (k, d) => css.getPropertyValue(k).trim() || d;
  g.lineWidth = 1;
  g.strokeStyle = "#cfd4da"; g.fillStyle = "#444"; g.textBaseline = "middle";
  g.textAlign = "right";
  for (let i = 0; i < left.ticks.length; i++) {
    const yy = yl(left.ticks[i]);
    g.beginPath(); g.moveTo(L, yy); g.lineTo(W - R, yy); g.stroke();
    g.fillText(left.labels[i], L - 4, yy);
  }
  g.textAlign = "left";
  for (let i = 0; i < right.ticks.length; i++) {
    const yy = yr(right.ticks[i]);
    g.beginPath(); g.moveTo(W - R, yy); g.lineTo(W - R + 4, yy); g.stroke();
    g.fillText(right.labels[i], W - R + 6, yy);
  }
  g.textAlign = "center"; g.textBaseline = "top";
  for (let i = 0; i < time.ticks.length; i++) {
    const xx = x(time.ticks[i]);
    g.beginPath(); g.moveTo(xx, T); g.lineTo(xx, H - B + 4); g.stroke();
    g.fillText(time.labels[i], Math.min(W - 26, Math.max(26, xx)), H - B + 6);
  }
  const pu = unit(state.loop, "pv_unit"), ou = unit(state.loop, "op_unit");
  g.textBaseline = "alphabetic"; g.font = "bold 11px sans-serif";
  g.textAlign = "left"; g.fillStyle = color("--pv", "#16803c"); g.fillText(`SP, PV [${pu}]`, 2, 12);
  g.textAlign = "left"; g.fillStyle = color("--op", "#b35c00"); g.fillText(`OP [${ou}]`, W - R + 6, 12);
  g.textAlign = "start"; g.font = "11px sans-serif";
  state.axes = { left: { unit: pu, step: left.step, labels: left.labels },
                 right: { unit: ou, step: right.step, labels: right.labels },
                 time: { step: time.step, labels: time.labels } };
  const line = (vals, y, col) => {
    g.strokeStyle = col; g.lineWidth = 1.5; g.beginPath();
    let pen = false;
    for (let i = 0; i < vals.length; i++) {
      const v = vals[i];
      if (v === null || !isFinite(v)) { pen = false; continue; }
      if (pen) g.lineTo(x(tr.t[i]), y(v)); else g.moveTo(x(tr.t[i]), y(v));
      pen = true;
    }
    g.stroke();
  };
  line(tr.op, yr, color("--op", "#b35c00"));
  line(tr.sp, yl, color("--sp", "#1f5fbf"));
  line(tr.pv, yl, color("--pv", "#16803c"));
  $("#trend-span").textContent = `${clock(t0)} to ${clock(t1)}`;
}

document.addEventListener("DOMContentLoaded", start);
