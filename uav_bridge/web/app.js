// mrta live map: draws /api/state (pushed by /api/events) on an SVG in km from the depot.
// Plain browser JavaScript, no framework and nothing fetched but this server (and the
// --tiles template when one is given).
"use strict";

const NS = "http://www.w3.org/2000/svg";
// Vehicle colours: matplotlib's tab10, as the PNG map of the run uses.
const COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
  "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"];
const $ = (id) => document.getElementById(id);

let bounds = null; // [minx, miny, maxx, maxy] km; only grows, so the map does not jump
let last = null;
let updates = 0;

function colour(id) { return COLOURS[(id - 1) % COLOURS.length]; }

function el(name, attrs, parent) {
  const e = document.createElementNS(NS, name);
  for (const [k, v] of Object.entries(attrs || {})) if (v !== null && v !== undefined) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

function clear(node) { while (node.firstChild) node.removeChild(node.firstChild); }

function grow(state) {
  const xs = [state.depot.x_km], ys = [state.depot.y_km];
  for (const v of state.victims) { xs.push(v.x_km); ys.push(v.y_km); }
  for (const v of state.vehicles) {
    if (v.x_km !== null) { xs.push(v.x_km); ys.push(v.y_km); }
  }
  const b = [Math.min(...xs), Math.min(...ys), Math.max(...xs), Math.max(...ys)];
  if (bounds) b.splice(0, 4, Math.min(b[0], bounds[0]), Math.min(b[1], bounds[1]),
    Math.max(b[2], bounds[2]), Math.max(b[3], bounds[3]));
  bounds = b;
}

// km -> pixels: one scale for both axes (north up), the extent padded by 6 %.
function projection(svg) {
  const w = svg.clientWidth || 800, h = svg.clientHeight || 600;
  let [x0, y0, x1, y1] = bounds;
  const span = Math.max(x1 - x0, y1 - y0, 0.5);
  const pad = span * 0.06;
  x0 -= pad; y0 -= pad; x1 += pad; y1 += pad;
  const s = Math.min(w / (x1 - x0), h / (y1 - y0));
  const ox = (w - s * (x1 - x0)) / 2, oy = (h - s * (y1 - y0)) / 2;
  return { w, h, s, x0, y0, x1, y1, px: (x) => ox + (x - x0) * s, py: (y) => h - oy - (y - y0) * s,
    kx: (px) => x0 + (px - ox) / s, ky: (py) => y0 + (h - oy - py) / s };
}

function niceStep(span) {
  const raw = span / 8, p = Math.pow(10, Math.floor(Math.log10(raw)));
  return [1, 2, 5, 10].map((m) => m * p).find((st) => st >= raw);
}

function drawGrid(P) {
  const g = $("grid"); clear(g); g.setAttribute("class", "grid");
  const x0 = P.kx(0), x1 = P.kx(P.w), y0 = P.ky(P.h), y1 = P.ky(0);
  const step = niceStep(Math.max(x1 - x0, y1 - y0));
  for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) {
    el("line", { x1: P.px(x), x2: P.px(x), y1: 0, y2: P.h }, g);
    el("text", { x: P.px(x) + 3, y: P.h - 4 }, g).textContent = `${+x.toFixed(3)} km`;
  }
  for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) {
    el("line", { x1: 0, x2: P.w, y1: P.py(y), y2: P.py(y) }, g);
    el("text", { x: 3, y: P.py(y) - 3 }, g).textContent = `${+y.toFixed(3)} km`;
  }
}

// --tiles: Web Mercator tiles placed by a local flat-earth approximation around the depot
// (the run's frame is azimuthal equidistant; over tens of km the two agree to metres).
let tileKey = "";
function drawTiles(P, state) {
  const tpl = state.map && state.map.tiles, g = $("tiles");
  if (!tpl) { clear(g); tileKey = ""; return; }
  const d = state.depot, kmLat = 110.574, kmLon = 111.320 * Math.cos(d.lat * Math.PI / 180);
  const lat = (y) => d.lat + (y - d.y_km) / kmLat, lon = (x) => d.lon + (x - d.x_km) / kmLon;
  const west = lon(P.kx(0)), east = lon(P.kx(P.w)), north = lat(P.ky(0)), south = lat(P.ky(P.h));
  const z = Math.max(0, Math.min(19, Math.round(Math.log2(360 * P.w / ((east - west) * 256)))));
  const n = 2 ** z;
  const tx = (lo) => Math.floor((lo + 180) / 360 * n);
  const ty = (la) => {
    const r = la * Math.PI / 180;
    return Math.floor((1 - Math.log(Math.tan(r) + 1 / Math.cos(r)) / Math.PI) / 2 * n);
  };
  const tileLon = (x) => x / n * 360 - 180;
  const tileLat = (y) => Math.atan(Math.sinh(Math.PI * (1 - 2 * y / n))) * 180 / Math.PI;
  const key = [z, tx(west), tx(east), ty(north), ty(south), P.w, P.h, tpl].join(",");
  if (key === tileKey) return;
  tileKey = key; clear(g);
  for (let x = tx(west); x <= tx(east); x++) {
    for (let y = ty(north); y <= ty(south); y++) {
      const left = P.px(d.x_km + (tileLon(x) - d.lon) * kmLon);
      const right = P.px(d.x_km + (tileLon(x + 1) - d.lon) * kmLon);
      const top = P.py(d.y_km + (tileLat(y) - d.lat) * kmLat);
      const bottom = P.py(d.y_km + (tileLat(y + 1) - d.lat) * kmLat);
      const href = tpl.replace("{z}", z).replace("{x}", x).replace("{y}", y);
      el("image", { href, x: left, y: top, width: right - left, height: bottom - top,
        preserveAspectRatio: "none", opacity: 0.8 }, g);
    }
  }
}

function drawMap(state) {
  const svg = $("map"), P = projection(svg);
  drawTiles(P, state);
  drawGrid(P);
  const targets = new Map();
  for (const v of state.vehicles) {
    if (v.task !== null && !v.lost) targets.set(v.task, v.id);
  }
  const gv = $("victims"); clear(gv);
  for (const t of state.victims) {
    const c = el("circle", { class: "victim" + (targets.has(t.id) ? " target" : ""),
      cx: P.px(t.x_km), cy: P.py(t.y_km), r: 5, "data-victim": t.id, "data-status": t.status }, gv);
    const who = t.served_by === null ? "" : `, by vehicle ${t.served_by} at ${t.served_min} min`;
    el("title", {}, c).textContent =
      `victim ${t.id}: ${t.status}${who}; deadline ${t.deadline_min} min`;
    if (t.status === "expiring") {
      el("text", { class: "deadline", x: P.px(t.x_km) + 7, y: P.py(t.y_km) + 3 }, gv).textContent =
        `${Math.max(0, t.deadline_min - state.mission_min).toFixed(0)} min`;
    }
  }
  const gd = $("depot"); clear(gd);
  const dx = P.px(state.depot.x_km), dy = P.py(state.depot.y_km);
  const dep = el("rect", { x: dx - 6, y: dy - 6, width: 12, height: 12, fill: "#000",
    "data-depot": "1" }, gd);
  el("title", {}, dep).textContent = `depot ${state.depot.lat.toFixed(5)}, ${state.depot.lon.toFixed(5)}`;
  const gr = $("routes"); clear(gr);
  const gk = $("vehicles"); clear(gk);
  for (const v of state.vehicles) {
    if (v.x_km === null) continue;
    if (v.route_km.length > 1) {
      el("polyline", { class: "route", stroke: colour(v.id), "data-route": v.id,
        points: v.route_km.map(([x, y]) => `${P.px(x)},${P.py(y)}`).join(" ") }, gr);
    }
    const g = el("g", { class: "vehicle", "data-vehicle": v.id, "data-status": v.status,
      transform: `translate(${P.px(v.x_km)},${P.py(v.y_km)})` }, gk);
    if (v.heading_deg === null) {
      el("circle", { class: "body", r: 6, fill: colour(v.id) }, g);
    } else {
      el("path", { d: "M0,-10 L6.5,7 L0,3.5 L-6.5,7 Z", fill: colour(v.id),
        transform: `rotate(${v.heading_deg})` }, g);
    }
    if (v.lost) el("circle", { class: "lost-ring", r: 12 }, g);
    el("text", { x: 10, y: -8 }, g).textContent = v.lost ? `${v.id} lost` : `${v.id}`;
    el("title", {}, g).textContent = `vehicle ${v.id}: ${v.status}` +
      (v.task === null ? "" : `, to victim ${v.task}`) + (v.next_task === null ? "" : ` then ${v.next_task}`);
  }
}

function fmt(v, f) { return v === null || v === undefined ? "-" : f(v); }

function drawTable(state) {
  const body = $("table").tBodies[0]; clear(body);
  for (const v of state.vehicles) {
    const tr = document.createElement("tr");
    tr.dataset.vehicleRow = v.id; tr.dataset.status = v.status;
    if (v.lost) tr.className = "lost";
    const task = v.task === null ? "-" : String(v.task) + (v.next_task === null ? "" : `>${v.next_task}`);
    const cells = [`<span class="swatch" style="background:${colour(v.id)}"></span>${v.id}`,
      v.lost ? "LOST" : v.status, fmt(v.battery, (b) => `${Math.round(100 * b)} %`),
      fmt(v.range_km, (r) => `${r.toFixed(1)} km`), fmt(v.payload, String), task, String(v.delivered)];
    for (const c of cells) { const td = document.createElement("td"); td.innerHTML = c; tr.appendChild(td); }
    body.appendChild(tr);
  }
}

function drawTimeline(state) {
  const svg = $("timeline"); clear(svg);
  const w = svg.clientWidth || 400, h = 44, H = Math.max(state.horizon_min, 1);
  const x = (m) => 4 + (w - 8) * Math.min(m, H) / H;
  el("line", { class: "axis", x1: x(0), x2: x(H), y1: 24, y2: 24 }, svg);
  for (const d of state.deliveries) {
    const t = el("line", { x1: x(d.min), x2: x(d.min), y1: 12, y2: 30, stroke: colour(d.vehicle),
      "stroke-width": 2, "data-delivery": d.victim }, svg);
    el("title", {}, t).textContent = `victim ${d.victim} by vehicle ${d.vehicle} at ${d.min} min`;
  }
  el("line", { class: "now", x1: x(state.mission_min), x2: x(state.mission_min), y1: 6, y2: 34 }, svg);
  el("text", { x: 4, y: 42 }, svg).textContent = "0";
  el("text", { x: w - 4, y: 42, "text-anchor": "end" }, svg).textContent = `${H} min`;
  const ol = $("deliveries"); clear(ol);
  ol.setAttribute("start", state.deliveries.length); // numbered as delivered, newest first
  for (const d of state.deliveries.slice(-30).reverse()) {
    const li = document.createElement("li");
    li.innerHTML = `${d.min.toFixed(1)} min: <b>victim ${d.victim}</b> by vehicle ${d.vehicle}`;
    ol.appendChild(li);
  }
}

function render(state) {
  if (!state || !state.vehicles) return; // the run has not started yet
  last = state;
  grow(state);
  draw(state);
  updates += 1;
  document.body.dataset.updates = updates;
  document.body.dataset.missionMin = state.mission_min;
}

function draw(state) {
  const c = state.counts;
  $("clock").textContent = `mission ${state.mission_min.toFixed(1)} / ${state.horizon_min} min`;
  $("counts").textContent = `served ${c.served} · open ${c.open} · expiring ${c.expiring} · ` +
    `lost ${c.lost} · vehicles lost ${c.vehicles_lost}`;
  if (state.ended) setLink("ended", `ended: ${state.ended}`);
  drawMap(state);
  drawTable(state);
  drawTimeline(state);
}

function setLink(kind, text) { const l = $("link"); l.dataset.link = kind; l.textContent = text; }

function connect() {
  const es = new EventSource("api/events");
  es.onopen = () => { if (!last || !last.ended) setLink("live", "live"); };
  es.onmessage = (e) => render(JSON.parse(e.data));
  // The run is over: keep its last state on the screen, and stop asking for more.
  es.addEventListener("end", () => { es.close(); setLink("ended", last && last.ended ? `ended: ${last.ended}` : "ended"); });
  es.onerror = () => { if (es.readyState !== EventSource.CLOSED) setLink("reconnecting", "reconnecting"); };
}

window.addEventListener("resize", () => { if (last) draw(last); });
fetch("api/state").then((r) => r.json()).then(render).finally(connect);
