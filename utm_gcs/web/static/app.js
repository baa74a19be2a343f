// utm-gcs live page: zones, plans, vehicles and tracks in lon/lat (Leaflet), κ(t, x) of one step as a
// heat layer, the fleet table, the event log. Read-only: the page sends nothing to the ground station.
"use strict";

const COLORS = ["#1f77b4", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"];
const utm = window.utm = {
  mode: null, ops: {}, order: [], events: [], totals: {}, heat: null, frames: 0, errors: [],
  markers() { const m = {}; for (const id of utm.order) { const o = utm.ops[id]; if (o.marker) { const p = o.marker.getLatLng(); m[id] = [p.lat, p.lng]; } } return m; },
  table() { const t = {}; document.querySelectorAll("#fleet tbody tr").forEach(r => { t[r.dataset.id] = r.querySelector(".zt").textContent; }); return t; },
  tracksShown() { const s = {}; for (const id of utm.order) { const o = utm.ops[id]; s[id] = [o.shown || 0, o.track.length]; } return s; },
};
window.addEventListener("error", e => utm.errors.push(String(e.message)));

let scene, map, bounds, heatLayer, slider, follow, demandSel, playBtn, stepInfo;
let heatStep = -1, heatDemand = null, heatBusy = false, heatWanted = null;
let tPlay = null, playing = false, lastFrameT = null;

const fmt = (x, d = 1) => (x === null || x === undefined) ? "–" : (x >= 0 && d ? "+" : "") + x.toFixed(d);
const stepOf = t => Math.floor((t - scene.epoch_s) / scene.dt_s + 1e-9);
const timeOf = s => scene.epoch_s + s * scene.dt_s;

function op(id) {
  let o = utm.ops[id];
  if (!o) {
    const color = COLORS[utm.order.length % COLORS.length];
    o = utm.ops[id] = { id, color, track: [], zeta: [], vehicle: null, plan: null, shown: 0,
      line: L.polyline([], { color, weight: 2.5 }).addTo(map), marker: null, planLine: null };
    utm.order.push(id);
  }
  return o;
}

function kappaColor(k) {  // green (empty) - yellow - red (full)
  const r = k < 0.5 ? 40 + (240 - 40) * k * 2 : 240 - 20 * (k - 0.5) * 2;
  const g = k < 0.5 ? 170 + 30 * k * 2 : 200 - 170 * (k - 0.5) * 2;
  const b = k < 0.5 ? 60 - 60 * k * 2 : 30 * (k - 0.5) * 2;
  return [r, g, b, 150 + 105 * Math.min(1, k)];
}

function drawHeat(h) {
  const cv = document.createElement("canvas");
  cv.width = scene.nx; cv.height = scene.ny;
  const ctx = cv.getContext("2d"), img = ctx.createImageData(scene.nx, scene.ny);
  let sum = 0;
  for (const [i, j, v] of h.cells) {  // the cells with demand; the others stay clear
    const px = ((scene.ny - 1 - j) * scene.nx + i) * 4, c = kappaColor(v);
    sum += v;
    img.data[px] = c[0]; img.data[px + 1] = c[1]; img.data[px + 2] = c[2]; img.data[px + 3] = c[3];
  }
  ctx.putImageData(img, 0, 0);
  heatLayer.setUrl(cv.toDataURL());
  utm.heat = { step: h.step, demand: h.demand, cells: h.cells.length, sum: Math.round(sum * 1000) / 1000, max: h.max };
  stepInfo.textContent = `t = ${timeOf(h.step).toFixed(0)} s, κ max ${h.max === null ? "–" : h.max.toFixed(3)} (${h.demand})`;
}

async function loadHeat(step, demand) {
  heatWanted = [step, demand];
  if (heatBusy) return;
  heatBusy = true;
  try {
    while (heatWanted && (heatWanted[0] !== heatStep || heatWanted[1] !== heatDemand)) {
      const [s, d] = heatWanted;
      const r = await fetch(`/api/kappa?step=${s}&demand=${d}`);
      if (!r.ok) throw new Error(`κ of step ${s}: HTTP ${r.status}`);
      const h = await r.json();
      drawHeat(h);
      heatStep = h.demand === "none" ? -1 : s; heatDemand = d;  // no airspace yet: ask again on the next frame
    }
  } finally { heatBusy = false; }
}

function setPlans(plans) {
  let last = 0, first = Infinity;
  for (const p of plans) {
    const o = op(p.id);
    o.plan = p;
    if (o.planLine) o.planLine.remove();
    o.planLine = L.polyline(p.latlon, { color: o.color, weight: 1.5, dashArray: "4 4", opacity: 0.8 }).addTo(map);
    last = Math.max(last, p.steps[p.steps.length - 1]);
    first = Math.min(first, p.steps[0]);
  }
  if (plans.length) {
    slider.min = Math.max(0, first - 1);
    slider.max = Math.min(scene.n_steps - 1, last + 1);
  }
}

function placeMarker(o, p, heading) {
  if (!p) return;
  if (!o.marker) {
    const icon = L.divIcon({ className: "vehicle", iconSize: [18, 18], iconAnchor: [9, 9],
      html: `<span>▲</span><b class="vlabel">${o.id}</b>` });
    o.marker = L.marker([p[1], p[2]], { icon, interactive: false, keyboard: false }).addTo(map);
  } else {
    o.marker.setLatLng([p[1], p[2]]);
  }
  if (heading !== null && heading !== undefined) {
    const el = o.marker.getElement();
    if (el) el.firstChild.style.transform = `rotate(${heading}deg)`;
  }
}

function headingOf(tr, n) {
  for (let k = n - 2; k >= 0; k--) {
    const dy = tr[n - 1][1] - tr[k][1], dx = (tr[n - 1][2] - tr[k][2]) * Math.cos(tr[k][1] * Math.PI / 180);
    if (Math.abs(dx) + Math.abs(dy) > 1e-7) return (Math.atan2(dx, dy) * 180 / Math.PI + 360) % 360;
  }
  return null;
}

function renderTable(rows) {
  const tb = document.querySelector("#fleet tbody");
  tb.innerHTML = "";
  for (const v of rows) {
    const tr = document.createElement("tr");
    tr.dataset.id = v.id; tr.className = v.state;
    const cells = [v.id, v.sysid, v.state, fmt(v.zeta_t), v.steps ? `${v.steps_in_cell}/${v.steps}` : "–", v.reason || ""];
    cells.forEach((c, n) => {
      const td = document.createElement("td");
      td.textContent = c;
      if (n === 3) td.className = "zt";
      if (n === 5) td.className = "reason";
      tr.appendChild(td);
    });
    tb.appendChild(tr);
  }
}

function renderTotals(t) {
  utm.totals = t;
  const parts = [t.phase, `planned ${t.planned}/${t.total}`, `rejected ${t.rejected}`, `airborne ${t.airborne}`,
    `completed ${t.completed}`, `aborted ${t.aborted}`];
  if (t.t_s !== null && t.t_s !== undefined) parts.push(`plan time ${t.t_s.toFixed(1)} s`);
  if (t.max_kappa !== null && t.max_kappa !== undefined) parts.push(`max κ now ${t.max_kappa.toFixed(3)}`);
  document.getElementById("totals").textContent = parts.join("   ");
}

function addEvents(evs) {
  const ol = document.getElementById("events");
  for (const e of evs) {
    utm.events.push(e);
    const li = document.createElement("li");
    li.textContent = `${e.t_s === null ? "" : "t=" + e.t_s.toFixed(1) + " s  "}${e.op}: ${e.kind}${e.reason ? " — " + e.reason : ""}`;
    ol.appendChild(li);
  }
}

// -- live ------------------------------------------------------------------------------------------
function onLive(m) {
  utm.frames += 1;
  if (m.plans) { setPlans(m.plans); heatStep = -1; }  // new plans: the planned demand changed
  for (const [id, pts] of Object.entries(m.tracks || {})) { const o = op(id); o.track.push(...pts); }
  for (const [id, zs] of Object.entries(m.zeta || {})) { const o = op(id); o.zeta.push(...zs); }
  for (const v of m.vehicles || []) {
    const o = op(v.id);
    o.vehicle = v;
    if (o.track.length === o.shown) continue;  // no new point: its line and marker stand as drawn
    o.line.setLatLngs(o.track.map(p => [p[1], p[2]]));
    o.shown = o.track.length;
    placeMarker(o, o.track[o.track.length - 1], v.heading);
  }
  renderTable(m.vehicles || []);
  renderTotals(m.totals);
  addEvents(m.events || []);
  if (follow.checked && m.totals.t_s !== null) {
    slider.value = Math.max(0, stepOf(m.totals.t_s));
  }
  if (follow.checked || m.type === "full" || heatStep === -1) loadHeat(Number(slider.value), demandSel.value);
}

// -- replay ----------------------------------------------------------------------------------------
function replayEnd() {
  let end = -Infinity;
  for (const id of utm.order) { const tr = utm.ops[id].track; if (tr.length) end = Math.max(end, tr[tr.length - 1][0]); }
  return end;
}

function renderAt(t) {
  const rows = [];
  for (const id of utm.order) {
    const o = utm.ops[id], tr = o.track;
    let n = 0;
    while (n < tr.length && tr[n][0] <= t + 1e-6) n++;
    if (n !== o.shown) {  // redraw only what the time moved
      o.shown = n;
      o.line.setLatLngs(tr.slice(0, n).map(p => [p[1], p[2]]));
      if (n) placeMarker(o, tr[n - 1], headingOf(tr, n));
    }
    let z = null;
    for (const s of o.zeta) { if (s[0] <= t + 1e-6) z = s[1]; else break; }
    const v = o.vehicle || { id, sysid: "", steps: 0 };
    const done = tr.length && n === tr.length;
    rows.push({ ...v, zeta_t: z, state: !tr.length ? v.state : done ? v.state : n ? "flying" : "waiting" });
  }
  renderTable(rows);
  renderTotals({ ...utm.totals, t_s: t });
}

function onReplay(m) {
  utm.frames += 1;
  setPlans(m.plans || []);
  for (const [id, pts] of Object.entries(m.tracks || {})) op(id).track = pts;
  for (const [id, zs] of Object.entries(m.zeta || {})) op(id).zeta = zs;
  for (const v of m.vehicles || []) op(v.id).vehicle = v;
  utm.totals = m.totals;
  addEvents(m.events || []);
  const end = replayEnd();
  if (isFinite(end)) slider.max = Math.max(Number(slider.max), Math.ceil((end - scene.epoch_s) / scene.dt_s));
  slider.value = slider.min;
  tPlay = timeOf(Number(slider.value));
  renderAt(tPlay);
  loadHeat(Number(slider.value), demandSel.value);
}

function playTick(now) {
  if (!playing) return;
  if (lastFrameT !== null) tPlay += (now - lastFrameT) / 1000 * scene.dt_s * 2;  // two plan steps a second
  lastFrameT = now;
  const end = timeOf(Number(slider.max));
  if (tPlay >= end) { tPlay = end; playing = false; playBtn.textContent = "▶"; }
  slider.value = stepOf(tPlay);
  renderAt(tPlay);
  loadHeat(Number(slider.value), demandSel.value);
  if (playing) requestAnimationFrame(playTick);
}

// -- start -----------------------------------------------------------------------------------------
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.onmessage = ev => {
    const m = JSON.parse(ev.data);
    (utm.mode === "replay" ? onReplay : onLive)(m);
  };
  ws.onclose = () => { document.getElementById("totals").textContent += "   (disconnected: the run has ended)"; };
}

async function main() {
  slider = document.getElementById("slider");
  follow = document.getElementById("follow");
  demandSel = document.getElementById("demand");
  playBtn = document.getElementById("play");
  stepInfo = document.getElementById("stepinfo");
  scene = await (await fetch("/api/scene")).json();
  utm.mode = scene.mode;
  slider.max = scene.n_steps - 1;
  map = L.map("map", { zoomSnap: 0.25, attributionControl: !!scene.tiles });
  bounds = L.latLngBounds(scene.bounds);
  if (scene.tiles) L.tileLayer(scene.tiles, { maxZoom: 22, attribution: "basemap: " + new URL(scene.tiles.replace(/[{}]/g, "")).host }).addTo(map);
  map.fitBounds(bounds);
  L.rectangle(bounds, { color: "#2a7", weight: 1, fillColor: "#8c8", fillOpacity: 0.2, interactive: false }).addTo(map);
  L.geoJSON(scene.zones, { interactive: false, style: f => ({ color: f.properties.zone === "red" ? "#c00" : "#d9b400",
    weight: 1, fillOpacity: f.properties.zone === "red" ? 0.6 : 0.35 }) }).addTo(map);
  heatLayer = L.imageOverlay("data:image/gif;base64,R0lGODlhAQABAAAAACH5BAEKAAEALAAAAAABAAEAAAICTAEAOw==", bounds, { opacity: 0.85, className: "heat", interactive: false }).addTo(map);
  heatLayer.getElement().style.imageRendering = "pixelated";
  slider.addEventListener("input", () => {
    follow.checked = false;
    if (utm.mode === "replay") { tPlay = timeOf(Number(slider.value)); renderAt(tPlay); }
    loadHeat(Number(slider.value), demandSel.value);
  });
  demandSel.addEventListener("change", () => loadHeat(Number(slider.value), demandSel.value));
  if (utm.mode === "replay") {
    follow.parentElement.hidden = true;
    playBtn.hidden = false;
    playBtn.addEventListener("click", () => {
      playing = !playing;
      playBtn.textContent = playing ? "⏸" : "▶";
      if (playing) {
        if (tPlay >= timeOf(Number(slider.max))) tPlay = timeOf(Number(slider.min));
        lastFrameT = null;
        requestAnimationFrame(playTick);
      }
    });
  }
  connect();
}

main().catch(e => { utm.errors.push(String(e)); console.error(e); });
