// quadfleet view: draws the server's snapshots (live over a WebSocket, replay frame by frame).
// Plain SVG and DOM, no library; every text from the wire goes in through escape().
"use strict";

const state = {
  info: null, snap: null, trails: {}, bounds: null,
  renders: 0, lags: [], lastSeq: {}, playing: false, replayT: 0,
};
window.fleetView = state; // read by the tests and the benchmark

const $ = (id) => document.getElementById(id);
const SVGNS = "http://www.w3.org/2000/svg";
const TRAIL_POINTS = 600;
const DRAWN_TRAIL_POINTS = 150;

function escape(text) {
  return String(text).replace(/[&<>"']/g, (c) => ({
    "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;",
  })[c]);
}

function fmt(v, digits = 3) {
  return v === null || v === undefined || !Number.isFinite(v) ? "–" : v.toFixed(digits);
}

async function start() {
  const info = await (await fetch("/api/info")).json();
  state.info = info;
  $("fleet-name").textContent = info.fleet;
  $("mode").textContent = info.mode;
  buildRows(info);
  if (info.mode === "live") {
    $("fleet-controls").hidden = false;
    connect();
  } else {
    for (const [vid, pts] of Object.entries(info.trails)) state.trails[vid] = pts;
    setupReplay(info);
  }
}

function buildRows(info) {
  const body = document.querySelector("#vehicles tbody");
  const fields = ["role", "phase", "autopilot_mode", "armed", "link", "t", "x", "y", "z",
    "error_m", "gain", "safety", "wind", "mesh", "loss"];
  for (const vid of info.ids) {
    const tr = document.createElement("tr");
    tr.dataset.vehicle = vid;
    tr.innerHTML = `<td data-field="id">${escape(vid)}</td>` +
      fields.map((f) => `<td data-field="${f}">–</td>`).join("") +
      (info.mode === "live" ? `<td class="cmd-col">` + info.actions.map(
        (a) => `<button type="button" data-action="${a}" data-vehicle="${escape(vid)}">${a}</button>`,
      ).join(" ") + "</td>" : "<td class=\"cmd-col\"></td>");
    body.appendChild(tr);
  }
  body.addEventListener("click", (ev) => {
    const b = ev.target.closest("button[data-action]");
    if (b) sendCommand(b.dataset.action, b.dataset.vehicle);
  });
  for (const b of document.querySelectorAll("[data-fleet-action]")) {
    b.addEventListener("click", () => confirmFleet(b.dataset.fleetAction));
  }
}

// -- live --------------------------------------------------------------------------------------

function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  ws.onmessage = (ev) => {
    const snap = JSON.parse(ev.data);
    requestAnimationFrame(() => {
      show(snap);
      ws.send("ready"); // flow control: the next snapshot is the state after this frame
    });
  };
  ws.onclose = () => {
    $("broker").textContent = "view server gone: reconnecting";
    $("broker").className = "tag bad";
    setTimeout(connect, 1000);
  };
}

async function sendCommand(action, vehicle) {
  const r = await fetch("/api/command", {
    method: "POST",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify({ action, vehicle: vehicle ?? null, confirm: vehicle == null }),
  });
  if (!r.ok) alertLine(`${action}: ${await r.text()}`);
}

function confirmFleet(action) {
  const dlg = $("confirm");
  $("confirm-text").textContent =
    `Send "${action}" to all ${state.info.ids.length} vehicles of fleet ${state.info.fleet}?`;
  $("confirm-yes").onclick = () => { dlg.close(); sendCommand(action, null); };
  $("confirm-no").onclick = () => dlg.close();
  dlg.showModal();
}

function alertLine(text) {
  const li = document.createElement("li");
  li.className = "refused";
  li.textContent = text;
  $("commands").prepend(li);
}

// -- replay ------------------------------------------------------------------------------------

function setupReplay(info) {
  $("replay-controls").hidden = false;
  const scrub = $("scrub");
  scrub.min = info.t0; scrub.max = info.t1; scrub.value = info.t0;
  scrub.addEventListener("input", () => { state.playing = false; seek(Number(scrub.value)); });
  $("play").addEventListener("click", () => {
    state.playing = !state.playing;
    $("play").textContent = state.playing ? "pause" : "play";
    if (state.playing) play();
  });
  seek(info.t0);
}

let seeking = null;
async function seek(t) {
  state.replayT = t;
  if (seeking) return; // one request at a time; the newest time is fetched after it
  seeking = true;
  try {
    let asked;
    do {
      asked = state.replayT;
      const snap = await (await fetch(`/api/frame?t=${asked}`)).json();
      show(snap);
    } while (asked !== state.replayT);
  } finally { seeking = null; }
}

function play() {
  let last = performance.now();
  const speed = () => Number($("speed").value);
  const tick = (now) => {
    if (!state.playing) return;
    let t = state.replayT + speed() * (now - last) / 1000;
    last = now;
    if (t >= state.info.t1) { t = state.info.t1; state.playing = false; $("play").textContent = "play"; }
    $("scrub").value = t;
    seek(t);
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
}

// -- drawing -----------------------------------------------------------------------------------

function show(snap) {
  state.snap = snap;
  const fresh = [];
  for (const v of Object.values(snap.vehicles)) {
    if (snap.mode === "live" && v.position && !v.position.includes(null)) {
      const trail = (state.trails[v.id] ||= []);
      const last = trail[trail.length - 1];
      if (!last || last[0] !== v.t) trail.push([v.t, ...v.position]);
      if (trail.length > TRAIL_POINTS) trail.splice(0, trail.length - TRAIL_POINTS);
    }
    if (snap.mode === "live" && v.seq != null && v.wall_time != null && state.lastSeq[v.id] !== v.seq) {
      state.lastSeq[v.id] = v.seq;
      fresh.push(v.wall_time);
    }
  }
  header(snap);
  banner(snap.banners);
  rows(snap);
  commands(snap.commands);
  draw(snap);
  // display lag: from the companion's publish (its wall_time) to this frame's DOM being ready
  const now = Date.now() / 1000;
  for (const wall of fresh) state.lags.push(now - wall);
  if (state.lags.length > 100000) state.lags.splice(0, 50000);
  state.renders += 1;
  document.body.dataset.t = snap.t ?? "";
}

function header(snap) {
  $("mission-time").textContent = fmt(snap.t, 2);
  if (snap.mode === "replay") $("replay-time").textContent = `${fmt(snap.t, 2)} / ${fmt(state.info.t1, 2)} s`;
  if (snap.broker) {
    $("broker").textContent = snap.broker.connected ? `broker ${snap.broker.url}` :
      `broker ${snap.broker.url} disconnected: ${snap.broker.error}`;
    $("broker").className = "tag " + (snap.broker.connected ? "ok" : "bad");
  }
  $("wind").textContent = windText(snap);
  $("wind").dataset.state = snap.wind ? "estimate" : "none";
  if (snap.input) {
    $("input").textContent = `${snap.input.messages} msgs` +
      (snap.input.superseded ? `, ${snap.input.superseded} superseded` : "") + (snap.input.malformed ?
      `, ${snap.input.malformed} malformed (last: ${snap.input.last_error})` : "");
  }
}

function windText(snap) {
  const w = snap.wind;
  if (!w) return snap.mode === "live" ? "wind: no estimate (no autopilot sends one)" : "wind: not in states.csv";
  const what = w.source === "truth" ? "simulated, states.csv" :
    `PX4 estimate, ${w.vehicles} of ${state.info.ids.length} vehicles`;
  return `wind ${fmt(w.speed, 2)} m/s from ${fmt(w.from_deg, 0)}° (${what})`;
}

function pct(x) { return x == null ? "–" : `${(100 * x).toFixed(0)}%`; }

function lossCell(v) {
  const links = Object.entries(v.mesh_links || {});
  // each link: [loss over the window, loss since the first packet, expected in the window, degraded]
  // one unbreakable "L1 0%" per link, so a narrow cell wraps between links only
  const html = links.map(([k, [loss]]) => `<span class="link">${escape(k)} ${pct(loss)}</span>`).join(" ");
  const title = links.map(([k, [loss, total, n]]) =>
    `${k}: ${pct(loss)} over the window (${n} expected), ${pct(total)} since its first packet`).join("\n");
  return { html: html || "–", title, bad: links.some(([, l]) => l[3]) };
}

function banner(list) {
  const el = $("banner");
  el.hidden = !list.length;
  el.innerHTML = list.map((b) => `<div data-kind="${escape(b.kind)}">⚠ ${escape(b.text)}</div>`).join("");
}

function rows(snap) {
  const pair = snap.closest;
  for (const v of Object.values(snap.vehicles)) {
    const tr = document.querySelector(`tr[data-vehicle="${CSS.escape(v.id)}"]`);
    if (!tr) continue;
    const p = v.position || [null, null, null];
    const link = v.lost ? (v.status === "offline" ? "offline" : `silent ${fmt(v.age_s, 1)} s`) :
      v.status === "replay" ? "–" : `${v.status}${v.age_s != null ? ` ${fmt(v.age_s, 1)} s` : ""}`;
    const mesh = v.mesh || {};
    const ages = mesh.ages ? Object.entries(mesh.ages) : [];
    const oldest = ages.reduce((m, [k, a]) => (m && m[1] >= a ? m : [k, a]), null);
    const meshText = (mesh.lost && mesh.lost.length ? `lost ${mesh.lost.join(",")} ` : "") +
      (oldest ? `oldest ${oldest[0]} ${fmt(oldest[1], 2)} s` : "");
    const cells = {
      role: v.role, phase: v.phase ?? "–", autopilot_mode: v.autopilot_mode ?? "–",
      armed: v.armed == null ? "–" : v.armed ? "yes" : "no", link, t: fmt(v.t, 2),
      x: fmt(p[0]), y: fmt(p[1]), z: fmt(p[2]), error_m: fmt(v.error_m), gain: fmt(v.gain, 2),
      safety: v.safety_interventions ?? "–", mesh: meshText || "–",
      wind: v.wind ? `${fmt(Math.hypot(v.wind.velocity[0], v.wind.velocity[1]), 2)} m/s` :
        v.seen ? "no estimate" : "–",
    };
    for (const [k, text] of Object.entries(cells)) {
      const td = tr.querySelector(`td[data-field="${k}"]`);
      if (td.textContent !== String(text)) td.textContent = text;
    }
    const meshCell = tr.querySelector('td[data-field="mesh"]');
    meshCell.className = mesh.lost && mesh.lost.length ? "mesh-bad" : "";
    meshCell.title = ages.map(([k, a]) => `${k} ${fmt(a, 3)} s`).join("\n"); // every age on hover
    const loss = lossCell(v), lossTd = tr.querySelector('td[data-field="loss"]');
    if (lossTd.dataset.html !== loss.html) { lossTd.innerHTML = loss.html; lossTd.dataset.html = loss.html; }
    lossTd.className = loss.bad ? "mesh-bad" : "";
    lossTd.title = loss.title;
    tr.classList.toggle("lost", !!v.lost);
    tr.classList.toggle("closest", !!(pair && pair.below && (pair.a === v.id || pair.b === v.id)));
  }
}

function commands(list) {
  if (!list) return;
  const items = list.slice().reverse().map((c) => {
    const acks = Object.entries(c.acks).map(([vid, verdict]) =>
      `<span class="${verdict === "ok" ? "ok" : "refused"}" data-ack="${escape(vid)}">${escape(vid)}: ${escape(verdict)}</span>`);
    const silent = c.silent.map((vid) => `<span class="silent">${escape(vid)}: no ack</span>`);
    const err = c.error ? `<span class="refused">${escape(c.error)}</span>` : "";
    return `<li data-command="${escape(c.id)}" data-action="${escape(c.action)}" data-target="${escape(c.target)}">` +
      `${escape(c.action)} → ${escape(c.target)} <small>${escape(c.id)}</small> ` +
      [...acks, ...silent, err].join(" ") + (c.done ? "" : " …") + "</li>";
  });
  const html = items.join("");
  if ($("commands").dataset.html !== html) {
    $("commands").innerHTML = html;
    $("commands").dataset.html = html;
  }
}

function grow(points) {
  let b = state.bounds || { x0: -1, x1: 1, y0: -1, y1: 1, z0: 0, z1: 1.5 };
  for (const [x, y, z] of points) {
    b = { x0: Math.min(b.x0, x - 0.5), x1: Math.max(b.x1, x + 0.5), y0: Math.min(b.y0, y - 0.5),
      y1: Math.max(b.y1, y + 0.5), z0: Math.min(b.z0, z - 0.2), z1: Math.max(b.z1, z + 0.3) };
  }
  state.bounds = b;
  return b;
}

function draw(snap) {
  const vs = Object.values(snap.vehicles).filter((v) => v.position && !v.position.includes(null));
  if (!state.bounds) grow(Object.values(state.trails).flat().map((p) => p.slice(1)));
  const b = grow(vs.map((v) => v.position));
  plot($("top"), snap, vs, b, 0, 1, [b.x0, b.x1], [b.y0, b.y1], true);
  plot($("side"), snap, vs, b, 0, 2, [b.x0, b.x1], [b.z0, b.z1], false);
}

function plot(svg, snap, vs, b, i, j, [u0, u1], [w0, w1], top) {
  const W = svg.clientWidth || 520, H = svg.clientHeight || 360;
  const s = Math.min((W - 20) / (u1 - u0), (H - 20) / (w1 - w0));
  const X = (u) => 10 + (u - u0) * s, Y = (w) => H - 10 - (w - w0) * s;
  const parts = [];
  for (let g = Math.ceil(u0); g <= u1; g++) parts.push(`<line class="grid" x1="${X(g)}" x2="${X(g)}" y1="0" y2="${H}" stroke="#eef1f5"/>`);
  for (let g = Math.ceil(w0); g <= w1; g++) parts.push(`<line x1="0" x2="${W}" y1="${Y(g)}" y2="${Y(g)}" stroke="#eef1f5"/>`);
  if (top && snap.hull.length >= 2) {
    parts.push(`<polygon class="hull" points="${snap.hull.map(([x, y]) => `${X(x)},${Y(y)}`).join(" ")}" fill="#1f5fbf22" stroke="#1f5fbf" stroke-width="1"/>`);
  }
  const tNow = snap.t ?? Infinity;
  for (const [vid, pts] of Object.entries(state.trails)) {
    const upTo = snap.mode === "replay" ? pts.filter((p) => p[0] <= tNow) : pts;
    const every = Math.ceil(upTo.length / DRAWN_TRAIL_POINTS); // the drawing's cost is per point
    const shown = upTo.filter((_, k) => k % every === 0 || k === upTo.length - 1);
    if (shown.length < 2) continue;
    const color = state.info.roles[vid] === "leader" ? "#1f5fbf" : "#c25e00";
    parts.push(`<polyline points="${shown.map((p) => `${X(p[1 + i]).toFixed(1)},${Y(p[1 + j]).toFixed(1)}`).join(" ")}" fill="none" stroke="${color}" stroke-opacity="0.35"/>`);
  }
  const r = (state.info.safety_distance_m / 2) * s;
  const pair = snap.closest;
  if (pair) {
    const a = snap.vehicles[pair.a].position, c = snap.vehicles[pair.b].position;
    parts.push(`<line class="closest" x1="${X(a[i])}" y1="${Y(a[j])}" x2="${X(c[i])}" y2="${Y(c[j])}" stroke="${pair.below ? "#b3261e" : "#e08a84"}" stroke-width="${pair.below ? 3 : 1}"/>`);
  }
  for (const v of vs) {
    const p = v.position, x = X(p[i]), y = Y(p[j]);
    const leader = v.role === "leader", color = v.lost ? "#888" : leader ? "#1f5fbf" : "#c25e00";
    if (!leader && v.desired && !v.desired.includes(null)) {
      const dx = X(v.desired[i]), dy = Y(v.desired[j]);
      parts.push(`<line x1="${x}" y1="${y}" x2="${dx}" y2="${dy}" stroke="#c25e00" stroke-dasharray="2 2"/>` +
        `<path d="M${dx - 4},${dy - 4}L${dx + 4},${dy + 4}M${dx - 4},${dy + 4}L${dx + 4},${dy - 4}" stroke="#c25e00"/>`);
    }
    parts.push(`<circle cx="${x}" cy="${y}" r="${r}" fill="none" stroke="${color}" stroke-dasharray="3 3"/>`);
    parts.push(leader ? `<rect x="${x - 5}" y="${y - 5}" width="10" height="10" fill="${color}"/>` :
      `<circle cx="${x}" cy="${y}" r="5" fill="${color}"/>`);
    parts.push(`<text x="${x + 7}" y="${y - 7}" font-size="11" fill="${color}" data-label="${escape(v.id)}">${escape(v.id)}</text>`);
  }
  if (top) parts.push(windArrow(snap.wind, W));
  svg.innerHTML = parts.join("");
}

// The wind in the top view's corner: an arrow where it blows (screen up = north), its length
// growing with the speed (full at 5 m/s); a crossed circle when there is no estimate.
function windArrow(w, W) {
  const cx = W - 40, cy = 40, R = 28;
  const ring = `<circle cx="${cx}" cy="${cy}" r="${R}" fill="#ffffffcc" stroke="#8a94a6"/>`;
  if (!w) {
    return `<g data-wind-arrow="none">${ring}<text x="${cx}" y="${cy + 4}" font-size="10" text-anchor="middle" fill="#5a6478">no wind</text>` +
      `<text x="${cx}" y="${cy + 15}" font-size="10" text-anchor="middle" fill="#5a6478">estimate</text></g>`;
  }
  const len = 6 + (R - 8) * Math.min(1, w.speed / 5);
  return `<g data-wind-arrow="${fmt(w.toward_deg, 1)}" transform="rotate(${w.toward_deg.toFixed(1)} ${cx} ${cy})">${ring}` +
    `<line x1="${cx}" y1="${cy + len}" x2="${cx}" y2="${cy - len}" stroke="#0b6e4f" stroke-width="3"/>` +
    `<path d="M${cx - 6},${cy - len + 8}L${cx},${cy - len}L${cx + 6},${cy - len + 8}" fill="none" stroke="#0b6e4f" stroke-width="3"/></g>` +
    `<text x="${cx}" y="${cy + R + 12}" font-size="11" text-anchor="middle" fill="#0b6e4f">${fmt(w.speed, 1)} m/s</text>`;
}

start();
