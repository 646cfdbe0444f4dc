// omniplan viewer: plain SVG drawn from the service's JSON (maps, territory, graph, plan).
// The world group is flipped (scale(1,-1)) so map coordinates (metres, y up) are used as they are.
"use strict";

const SVG_NS = "http://www.w3.org/2000/svg";
const $ = (id) => document.getElementById(id);

const state = {
  mapId: null,
  vehicleId: "", // a stored vehicle profile's id; "" = the seed vehicle
  bounds: null, // [minx, miny, maxx, maxy] m
  start: null, // {x, y, yaw}
  goal: null,
  drag: null, // pose being placed: {which, x, y, yaw}
  plan: null,
  busy: false,
  view: null, // SVG viewBox [x, y, w, h] (world y flipped)
  pan: null, // {x, y, view} while panning
  territory: [], // polygons of the useful territory: [[ring, ...], ...], rings [[x, y], ...]
};

// ---------------------------------------------------------------- HTTP

async function api(path, options = {}) {
  const response = await fetch(path, options);
  const type = response.headers.get("content-type") || "";
  const body = type.includes("json") ? await response.json() : await response.text();
  if (!response.ok) {
    const detail = body && body.detail ? body.detail : `${response.status} ${response.statusText}`;
    const error = new Error(typeof detail === "string" ? detail : JSON.stringify(detail));
    error.problem = body;
    throw error;
  }
  return body;
}

function setStatus(text, isError = false) {
  const el = $("status");
  el.textContent = text;
  el.classList.toggle("error", isError);
}

// ---------------------------------------------------------------- SVG helpers

function el(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (parent) parent.appendChild(node);
  return node;
}

function clear(node) {
  while (node.firstChild) node.removeChild(node.firstChild);
}

const fmt = (x) => (Math.abs(x) < 1e-9 ? "0" : x.toFixed(3));

function ringPath(ring, close) {
  return ring.map((p, i) => `${i ? "L" : "M"}${fmt(p[0])},${fmt(p[1])}`).join("") + (close ? "Z" : "");
}

// SVG path data of a GeoJSON geometry (polygons closed, lines open); "" for points.
function geometryPath(g) {
  if (!g) return "";
  switch (g.type) {
    case "Polygon":
      return g.coordinates.map((r) => ringPath(r, true)).join("");
    case "MultiPolygon":
      return g.coordinates.map((poly) => poly.map((r) => ringPath(r, true)).join("")).join("");
    case "LineString":
      return ringPath(g.coordinates, false);
    case "MultiLineString":
      return g.coordinates.map((l) => ringPath(l, false)).join("");
    case "GeometryCollection":
      return g.geometries.map(geometryPath).join("");
    default:
      return "";
  }
}

function geometryPoints(g) {
  if (!g) return [];
  if (g.type === "Point") return [g.coordinates];
  if (g.type === "MultiPoint") return g.coordinates;
  return [];
}

function mapScale() {
  const b = state.bounds || [0, 0, 10, 10];
  return Math.max(b[2] - b[0], b[3] - b[1], 1);
}

// Viridis, sampled at eight stops, interpolated linearly (t in [0, 1]).
const VIRIDIS = ["#440154", "#46327e", "#365c8d", "#277f8e", "#1fa187", "#4ac16d", "#a0da39", "#fde725"];

function viridis(t) {
  const x = Math.min(1, Math.max(0, t)) * (VIRIDIS.length - 1);
  const i = Math.min(VIRIDIS.length - 2, Math.floor(x));
  const f = x - i;
  const a = VIRIDIS[i].match(/\w\w/g).map((h) => parseInt(h, 16));
  const b = VIRIDIS[i + 1].match(/\w\w/g).map((h) => parseInt(h, 16));
  const c = a.map((v, k) => Math.round(v + f * (b[k] - v)));
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}

// ---------------------------------------------------------------- maps

async function loadMapList(selectId = null) {
  const list = await api("/v1/maps?limit=500");
  const select = $("map-select");
  clear(select);
  for (const m of list.items) {
    const option = document.createElement("option");
    option.value = m.id;
    option.textContent = `${m.name} (${m.id.slice(0, 6)})`;
    select.appendChild(option);
  }
  if (!list.items.length) {
    setStatus("No map stored yet: upload one (GeoJSON or own JSON).");
    return;
  }
  select.value = selectId && list.items.some((m) => m.id === selectId) ? selectId : list.items[0].id;
  await loadMap(select.value);
}

// The stored vehicle profiles (GET /v1/vehicles) as choices; the seed vehicle stays first.
async function loadVehicleList() {
  const list = await api("/v1/vehicles");
  const select = $("vehicle-select");
  for (const v of list.items) {
    const option = document.createElement("option");
    option.value = v.id;
    option.textContent = `${v.name} (${v.id.slice(0, 6)})`;
    select.appendChild(option);
  }
}

// "?vehicle=<id>" for the territory and graph of the chosen vehicle's footprint.
function vehicleQuery() {
  return state.vehicleId ? `?vehicle=${encodeURIComponent(state.vehicleId)}` : "";
}

async function loadMap(mapId) {
  state.mapId = mapId;
  state.start = state.goal = state.plan = null;
  state.territory = [];
  for (const id of ["layer-map", "layer-territory", "layer-obstacles", "layer-skeleton", "layer-candidates", "layer-path", "layer-poses"]) {
    clear($(id));
  }
  clearPlanPanels();
  setStatus("Loading map…");
  const info = await api(`/v1/maps/${encodeURIComponent(mapId)}`);
  state.bounds = info.bounds_m;
  fitView();
  drawMap(info.map);
  setStatus("Preparing territory and skeleton…");
  const [territory, graph] = await Promise.all([
    api(`/v1/maps/${encodeURIComponent(mapId)}/territory${vehicleQuery()}`),
    api(`/v1/maps/${encodeURIComponent(mapId)}/graph${vehicleQuery()}`),
  ]);
  if (state.mapId !== mapId) return; // another map was chosen meanwhile
  drawTerritory(territory);
  drawGraph(graph);
  setStatus("Click the start pose.");
  document.body.dataset.mapReady = mapId;
}

function fitView() {
  const [x0, y0, x1, y1] = state.bounds;
  const pad = 0.04 * mapScale();
  // World y is flipped, so the view box spans −y1 … −y0.
  setView([x0 - pad, -(y1 + pad), x1 - x0 + 2 * pad, y1 - y0 + 2 * pad]);
}

function setView(view) {
  state.view = view;
  $("map-view").setAttribute("viewBox", view.map((v) => v.toPrecision(8)).join(" "));
  document.body.dataset.viewWidth = view[2].toPrecision(6);
  drawAxes();
}

// Zoom by `factor` (> 1 zooms in) about the screen point (cx, cy), which stays where it is.
function zoomAt(factor, cx, cy) {
  if (!state.view) return;
  const [x, y, w, h] = state.view;
  const w2 = Math.min(Math.max(w / factor, 0.01 * mapScale() * 0.05), 20 * mapScale());
  const f = w / w2;
  const rect = $("map-view").getBoundingClientRect();
  const p = svgPoint(cx ?? rect.left + rect.width / 2, cy ?? rect.top + rect.height / 2);
  setView([p.x - (p.x - x) / f, p.y - (p.y - y) / f, w / f, h / f]);
}

// Screen point → SVG user coordinates of the view box (world x, −world y).
function svgPoint(clientX, clientY) {
  const svg = $("map-view");
  const pt = svg.createSVGPoint();
  pt.x = clientX;
  pt.y = clientY;
  return pt.matrixTransform(svg.getScreenCTM().inverse());
}

// Axes: ticks and labels in metres along the bottom and left edges of the visible map.
function drawAxes() {
  const axes = $("map-axes");
  clear(axes);
  const svg = $("map-view");
  const rect = svg.getBoundingClientRect();
  if (!state.view || !rect.width) return;
  const W = rect.width;
  const H = rect.height;
  axes.setAttribute("viewBox", `0 0 ${W} ${H}`);
  const m = $("world").getScreenCTM();
  const inv = m.inverse();
  const toWorld = (sx, sy) => ({ x: inv.a * sx + inv.c * sy + inv.e, y: inv.b * sx + inv.d * sy + inv.f });
  const lo = toWorld(rect.left, rect.bottom);
  const hi = toWorld(rect.right, rect.top);
  const sx = (x) => m.a * x + m.e - rect.left;
  const sy = (y) => m.d * y + m.f - rect.top;
  for (const t of niceTicks(lo.x, hi.x, Math.max(2, Math.floor(W / 90)))) {
    const X = sx(t);
    el("line", { x1: X, x2: X, y1: 0, y2: H, class: "gridline" }, axes);
    el("line", { x1: X, x2: X, y1: H, y2: H - 6, class: "tick" }, axes);
    el("text", { x: X, y: H - 9, "text-anchor": "middle", class: "tick-x" }, axes).textContent = `${+t.toPrecision(6)}`;
  }
  for (const t of niceTicks(lo.y, hi.y, Math.max(2, Math.floor(H / 70)))) {
    const Y = sy(t);
    el("line", { x1: 0, x2: W, y1: Y, y2: Y, class: "gridline" }, axes);
    el("line", { x1: 0, x2: 6, y1: Y, y2: Y, class: "tick" }, axes);
    el("text", { x: 9, y: Y + 3, class: "tick-y" }, axes).textContent = `${+t.toPrecision(6)}`;
  }
  el("text", { x: W - 6, y: H - 22, "text-anchor": "end" }, axes).textContent = "x (m)";
  el("text", { x: 40, y: 14 }, axes).textContent = "y (m)";
}

function drawMap(fc) {
  const layer = $("layer-map");
  // Obstacles and markers go above the territory layers, the boundary's white floor beneath.
  const top = $("layer-obstacles");
  const features = (fc && fc.features) || [];
  const order = { boundary: 0, speed_limit: 1, keepout: 2, obstacle: 3, marker: 4 };
  features
    .slice()
    .sort((a, b) => (order[a.properties?.role] ?? 3) - (order[b.properties?.role] ?? 3))
    .forEach((f) => {
      const role = f.properties?.role || "obstacle";
      if (role === "marker") {
        for (const p of geometryPoints(f.geometry)) {
          el("circle", { cx: p[0], cy: p[1], r: 0.006 * mapScale(), class: "marker" }, top);
        }
      } else if (role === "boundary") {
        el("path", { d: geometryPath(f.geometry), class: "boundary" }, layer);
      } else if (role === "keepout" || role === "speed_limit") {
        // Site rules: drawn above the territory, labelled with what they demand.
        const cls = role === "keepout" ? "keepout" : "speed-zone";
        const zone = el("path", { d: geometryPath(f.geometry), class: cls, "data-role": role }, top);
        const title = document.createElementNS(SVG_NS, "title");
        title.textContent = role === "keepout" ? "keep-out" : `speed limit ${f.properties.max_speed_mps} m/s`;
        zone.appendChild(title);
      } else {
        el("path", { d: geometryPath(f.geometry), class: "obstacle" }, top);
      }
    });
}

function drawTerritory(fc) {
  const layer = $("layer-territory");
  clear(layer);
  state.territory = [];
  for (const f of fc.features || []) {
    // Keep-outs come with the map's own features (drawn by drawMap).
    if (f.properties?.role === "keepout") continue;
    const role = f.properties?.role === "ezone" ? "ezone" : "territory";
    if (role === "territory" && f.geometry) {
      const g = f.geometry;
      if (g.type === "Polygon") state.territory.push(g.coordinates);
      if (g.type === "MultiPolygon") state.territory.push(...g.coordinates);
    }
    el("path", { d: geometryPath(f.geometry), class: role, "data-role": role }, layer);
  }
}

function drawGraph(fc) {
  const layer = $("layer-skeleton");
  clear(layer);
  const r = 0.004 * mapScale();
  for (const f of fc.features || []) {
    const d = geometryPath(f.geometry);
    if (d) el("path", { d, class: "skeleton" }, layer);
    for (const p of geometryPoints(f.geometry)) el("circle", { cx: p[0], cy: p[1], r, class: "skeleton-node" }, layer);
  }
}

// A map upload from the files picked together: one GeoJSON / own JSON file (sent as JSON), a ROS
// map_server .yaml with its .pgm/.png image, or a Moving AI .map with the cell size (multipart).
async function uploadMap(files) {
  const bySuffix = {};
  for (const f of files) {
    const m = f.name.toLowerCase().match(/\.(json|geojson|ya?ml|pgm|png|map)$/);
    if (!m) {
      setStatus(`${f.name}: not a map file (.json, .geojson, .yaml + .pgm/.png, .map)`, true);
      return;
    }
    bySuffix[m[1] === "yml" ? "yaml" : m[1]] = f;
  }
  const json = bySuffix.json || bySuffix.geojson;
  let created;
  if (json && files.length === 1) {
    const text = await json.text();
    try {
      JSON.parse(text);
    } catch (e) {
      setStatus(`${json.name} is not JSON: ${e.message}`, true);
      return;
    }
    setStatus(`Uploading ${json.name}…`);
    const type = json.name.toLowerCase().endsWith(".geojson") ? "application/geo+json" : "application/json";
    created = await api("/v1/maps", { method: "POST", headers: { "content-type": type }, body: text });
  } else {
    const form = new FormData();
    if (bySuffix.yaml) {
      const image = bySuffix.pgm || bySuffix.png;
      if (!image) {
        setStatus(`${bySuffix.yaml.name}: pick the map's image (.pgm or .png) together with it`, true);
        return;
      }
      form.append("yaml", bySuffix.yaml, bySuffix.yaml.name);
      form.append("image", image, image.name);
    } else if (bySuffix.map) {
      const cell = parseFloat($("cell-size").value);
      if (!(cell > 0)) {
        setStatus(`${bySuffix.map.name}: a Moving AI map needs the cell size (m) first`, true);
        $("cell-size").focus();
        return;
      }
      form.append("file", bySuffix.map, bySuffix.map.name);
      form.append("cell_size_m", String(cell));
    } else {
      setStatus("Pick one GeoJSON/JSON file, a ROS .yaml with its image, or a Moving AI .map", true);
      return;
    }
    setStatus(`Uploading ${[...files].map((f) => f.name).join(" + ")}…`);
    created = await api("/v1/maps", { method: "POST", body: form });
  }
  await loadMapList(created.id);
}

// ---------------------------------------------------------------- poses

function worldPoint(event) {
  const svg = $("map-view");
  const pt = svg.createSVGPoint();
  pt.x = event.clientX;
  pt.y = event.clientY;
  const p = pt.matrixTransform($("world").getScreenCTM().inverse());
  return { x: p.x, y: p.y };
}

function drawPoses() {
  const layer = $("layer-poses");
  clear(layer);
  const r = 0.012 * mapScale();
  const poses = [["start", state.start], ["goal", state.goal]];
  if (state.drag) poses.push([state.drag.which, state.drag]);
  for (const [which, pose] of poses) {
    if (!pose) continue;
    const cls = which === "start" ? "pose-start" : "pose-goal";
    const g = el("g", { class: `pose ${which}`, "data-pose": which }, layer);
    el("circle", { cx: pose.x, cy: pose.y, r, class: cls }, g);
    const L = 3 * r;
    el("line", {
      x1: pose.x, y1: pose.y,
      x2: pose.x + L * Math.cos(pose.yaw), y2: pose.y + L * Math.sin(pose.yaw),
      class: `pose-arrow ${cls}`, stroke: which === "start" ? "#1f77b4" : "#d62728",
    }, g);
  }
}

// Even-odd ray casting over a polygon's rings (exterior and holes).
function inPolygon(rings, x, y) {
  let inside = false;
  for (const ring of rings) {
    for (let i = 0, j = ring.length - 1; i < ring.length; j = i++) {
      const [xi, yi] = ring[i];
      const [xj, yj] = ring[j];
      if (yi > y !== yj > y && x < ((xj - xi) * (y - yi)) / (yj - yi) + xi) inside = !inside;
    }
  }
  return inside;
}

function inTerritory(x, y) {
  return state.territory.some((poly) => inPolygon(poly, x, y));
}

// The closest point of the territory's edge to (x, y), nudged 1 % of the clearance inwards.
function nearestValid(x, y) {
  let best = null;
  for (const poly of state.territory) {
    for (const ring of poly) {
      for (let i = 1; i < ring.length; i++) {
        const [ax, ay] = ring[i - 1];
        const [bx, by] = ring[i];
        const dx = bx - ax;
        const dy = by - ay;
        const L2 = dx * dx + dy * dy || 1e-12;
        const t = Math.min(1, Math.max(0, ((x - ax) * dx + (y - ay) * dy) / L2));
        const px = ax + t * dx;
        const py = ay + t * dy;
        const d = Math.hypot(px - x, py - y);
        if (!best || d < best.d) best = { x: px, y: py, d };
      }
    }
  }
  if (!best) return null;
  // Step a little inside, so the suggested point is itself valid.
  const step = Math.min(0.05, 0.002 * mapScale());
  for (let k = 1; k <= 8; k++) {
    const f = (k * step) / (best.d || 1);
    const p = { x: best.x + (best.x - x) * f, y: best.y + (best.y - y) * f };
    if (inTerritory(p.x, p.y)) return p;
  }
  return { x: best.x, y: best.y };
}

// A pose outside the useful territory is flagged at once, with the nearest valid point.
function flagOutside(which, x, y) {
  if (!state.territory.length || inTerritory(x, y)) return false;
  const layer = $("layer-poses");
  const r = 0.012 * mapScale();
  const g = el("g", { id: "flagged", "data-pose": which }, layer);
  el("circle", { cx: x, cy: y, r, class: "flagged" }, g);
  const near = nearestValid(x, y);
  let text = `The ${which} (${x.toFixed(2)}, ${y.toFixed(2)}) m is in the E-zone`;
  if (near) {
    el("line", { x1: x, y1: y, x2: near.x, y2: near.y, class: "nearest-link" }, g);
    el("circle", { cx: near.x, cy: near.y, r: 1.25 * r, class: "nearest", id: "nearest-valid" }, g);
    text += `: the nearest valid point is (${near.x.toFixed(2)}, ${near.y.toFixed(2)}) m`;
    document.body.dataset.nearestValid = `${near.x.toFixed(3)},${near.y.toFixed(3)}`;
  }
  setStatus(`${text}. Click again inside the green territory.`, true);
  document.body.dataset.flagged = which;
  return true;
}

function onPointerDown(event) {
  if (!state.mapId || state.busy) return;
  if (event.button === 1 || (event.button === 0 && event.shiftKey)) {
    // Pan: the view box follows the pointer.
    state.pan = { x: event.clientX, y: event.clientY, view: state.view.slice() };
    $("map-view").classList.add("panning");
    $("map-view").setPointerCapture(event.pointerId);
    event.preventDefault();
    return;
  }
  if (event.button !== 0) return;
  const p = worldPoint(event);
  const which = !state.start || (state.start && state.goal) ? "start" : "goal";
  if (which === "start") {
    state.start = state.goal = null;
    clear($("layer-path"));
    clear($("layer-candidates"));
  }
  state.drag = { which, x: p.x, y: p.y, yaw: 0 };
  $("map-view").setPointerCapture(event.pointerId);
  drawPoses();
}

function showCursor(event) {
  const p = worldPoint(event);
  $("cursor-xy").textContent = `x ${p.x.toFixed(2)}, y ${p.y.toFixed(2)} m`;
}

function onPointerMove(event) {
  showCursor(event);
  if (state.pan) {
    const a = svgPoint(state.pan.x, state.pan.y);
    const b = svgPoint(event.clientX, event.clientY);
    // svgPoint uses the current view: move by the pointer's offset from where the pan began.
    const [x, y, w, h] = state.view;
    setView([x - (b.x - a.x), y - (b.y - a.y), w, h]);
    state.pan.x = event.clientX;
    state.pan.y = event.clientY;
    return;
  }
  if (!state.drag) return;
  const p = worldPoint(event);
  const dx = p.x - state.drag.x;
  const dy = p.y - state.drag.y;
  // A drag shorter than 1 % of the map is a click: the heading stays 0.
  state.drag.yaw = Math.hypot(dx, dy) > 0.01 * mapScale() ? Math.atan2(dy, dx) : 0;
  drawPoses();
}

function onPointerUp() {
  if (state.pan) {
    state.pan = null;
    $("map-view").classList.remove("panning");
    return;
  }
  if (!state.drag) return;
  const { which, x, y, yaw } = state.drag;
  state.drag = null;
  delete document.body.dataset.flagged;
  delete document.body.dataset.nearestValid;
  drawPoses();
  if (flagOutside(which, x, y)) return; // not kept: the next click places it again
  state[which] = { x, y, yaw };
  drawPoses();
  if (which === "start") {
    setStatus(`Start (${x.toFixed(2)}, ${y.toFixed(2)}) m, yaw ${yaw.toFixed(2)} rad. Click the goal.`);
  } else {
    plan();
  }
}

// ---------------------------------------------------------------- plan

async function plan() {
  const k = Math.max(1, Math.min(10, parseInt($("opt-k").value, 10) || 5));
  state.busy = true;
  delete document.body.dataset.planStatus;
  setStatus("Planning and verifying…");
  const t0 = performance.now();
  try {
    const result = await api(`/v1/maps/${encodeURIComponent(state.mapId)}/plans`, {
      method: "POST",
      headers: { "content-type": "application/json" },
      body: JSON.stringify({
        start: state.start,
        goal: state.goal,
        options: { k },
        ...(state.vehicleId ? { vehicle: state.vehicleId } : {}),
      }),
    });
    state.plan = result;
    drawPlan(result);
    const dt = ((performance.now() - t0) / 1000).toFixed(2);
    const ok = result.status === "ok";
    setStatus(ok ? `Plan ${result.id.slice(0, 8)}: ok (${dt} s).` : `No plan: ${result.status}. ${result.reason || ""}`, !ok);
    document.body.dataset.planStatus = result.status;
    if (ok && !forceSeries(result)) {
      // The plan keeps only the verified minimum; plot the nominal F_z(t) the service computes.
      api(`/v1/plans/${encodeURIComponent(result.id)}/forces`)
        .then((forces) => {
          drawForces({
            t: forces.t_s, f: forces.min_vertical_force_n_series, limit: forces.f_safe_n,
            verified: forces.verified_min_vertical_force_n, label: "nominal min Fz (N)",
          });
          document.body.dataset.forcesDrawn = result.id;
        })
        .catch((e) => message($("plot-fz"), e.message));
    }
  } catch (e) {
    setStatus(e.message, true);
    const nearest = e.problem && e.problem.nearest_valid;
    if (nearest) {
      el("circle", { cx: nearest[0], cy: nearest[1], r: 0.015 * mapScale(), class: "nearest" }, $("layer-poses"));
    }
  } finally {
    state.busy = false;
  }
}

function pathSamples(result) {
  const path = result.path || [];
  let s = 0;
  return path.map((p, i) => {
    if (i) s += Math.hypot(p.x - path[i - 1].x, p.y - path[i - 1].y);
    return { ...p, s };
  });
}

function drawPlan(result) {
  const cands = $("layer-candidates");
  const layer = $("layer-path");
  clear(cands);
  clear(layer);
  for (const [i, c] of (result.candidates || []).entries()) {
    const pts = c.points || [];
    if (pts.length >= 2) el("path", { d: ringPath(pts, false), class: "candidate", "data-rank": i }, cands);
  }
  // The skeleton route the chosen path was bent from (geometry "time"): its largest-clearance line.
  const route = result.geometry === "time" ? result.skeleton_route || [] : [];
  if (route.length >= 2) el("path", { id: "skeleton-route", d: ringPath(route, false), class: "skeleton-route" }, cands);
  const samples = pathSamples(result);
  drawSummary(result, samples);
  drawCandidateTable(result);
  if (samples.length < 2) {
    clearPlots();
    return;
  }
  const pts = samples.map((p) => [p.x, p.y]);
  el("path", { id: "chosen-path", d: ringPath(pts, false), class: "path-outline", "data-points": pts.length, "data-geometry": result.geometry || "" }, layer);
  const vmax = Math.max(...samples.map((p) => p.v), 1e-6);
  // One segment per sample pair, coloured by the mean speed on it.
  const g = el("g", { id: "path-speed" }, layer);
  for (let i = 1; i < samples.length; i++) {
    const a = samples[i - 1];
    const b = samples[i];
    el("path", {
      d: `M${fmt(a.x)},${fmt(a.y)}L${fmt(b.x)},${fmt(b.y)}`,
      class: "path-speed",
      stroke: viridis((a.v + b.v) / (2 * vmax)),
    }, g);
  }
  drawLegend(vmax);
  const low = result.min_vertical_force_at;
  if (low && typeof low.x === "number" && typeof low.y === "number") {
    // Where the verification saw the smallest floor force: the riskiest spot of the path.
    const ring = el("circle", { cx: low.x, cy: low.y, r: 0.012 * mapScale(), class: "fz-min", id: "fz-min" }, layer);
    el("title", {}, ring).textContent = `min F_z ${Number(result.min_vertical_force_n).toFixed(0)} N at t = ${Number(low.t).toFixed(2)} s`;
  }
  lineChart($("plot-speed"), samples.map((p) => p.s), samples.map((p) => p.v), {
    xlabel: "s (m)", ylabel: "v (m/s)", color: "#2a6f97",
  });
  const fz = forceSeries(result);
  if (fz) drawForces({ ...fz, label: "min Fz (N)" });
  else message($("plot-fz"), "Computing F_z(t)…");
}

function drawForces(fz) {
  lineChart($("plot-fz"), fz.t, fz.f, {
    xlabel: "t (s)", ylabel: fz.label, color: "#a05a2c", limit: fz.limit, mark: fz.verified,
  });
}

// The min F_z(t) series of the verifying simulation, wherever the plan dict carries it.
function forceSeries(result) {
  const v = result.verification || result.verdict || {};
  const t = v.t_s || v.t;
  const f = v.min_vertical_force_n_series || v.min_vertical_force_n || v.min_fz_n;
  const limit = v.f_safe_n ?? result.f_safe_n;
  if (Array.isArray(t) && Array.isArray(f) && t.length === f.length && t.length > 1) return { t, f, limit };
  const path = result.path || [];
  for (const key of ["min_vertical_force_n", "min_fz_n", "fz_min_n"]) {
    if (path.length > 1 && path.every((p) => typeof p[key] === "number")) {
      return { t: path.map((p) => p.t), f: path.map((p) => p[key]), limit };
    }
  }
  return null;
}

function drawLegend(vmax) {
  const legend = $("legend");
  legend.textContent = "";
  const stops = VIRIDIS.map((c, i) => `${c} ${(100 * i) / (VIRIDIS.length - 1)}%`).join(",");
  const ramp = document.createElement("span");
  ramp.className = "ramp";
  ramp.style.background = `linear-gradient(to right, ${stops})`;
  legend.append("speed 0", ramp, `${vmax.toFixed(2)} m/s`);
}

function drawSummary(result, samples) {
  const box = $("summary");
  box.textContent = "";
  const dl = document.createElement("dl");
  const rows = [
    ["status", result.status],
    ["duration", result.duration_s != null ? `${Number(result.duration_s).toFixed(2)} s` : "–"],
    ["length", result.length_m != null ? `${Number(result.length_m).toFixed(2)} m` : "–"],
    ["min F_z", result.min_vertical_force_n != null ? `${Number(result.min_vertical_force_n).toFixed(1)} N` : "–"],
    ["samples", String(samples.length)],
  ];
  for (const [k, v] of rows) {
    const dt = document.createElement("dt");
    dt.textContent = k;
    const dd = document.createElement("dd");
    dd.textContent = v;
    dl.append(dt, dd);
  }
  box.appendChild(dl);
  const exports = $("exports");
  exports.textContent = "";
  if (result.status === "ok" && result.id) {
    for (const [label, suffix] of [["VDA 5050", "vda5050"], ["nav_msgs/Path", "path"], ["GeoJSON", "geojson"], ["PNG", "plot.png"]]) {
      const a = document.createElement("a");
      a.href = `/v1/plans/${encodeURIComponent(result.id)}/${suffix}`;
      a.textContent = label;
      a.target = "_blank";
      exports.appendChild(a);
    }
  }
}

function drawCandidateTable(result) {
  const table = $("candidates-table");
  table.textContent = "";
  const cands = result.candidates || [];
  if (!cands.length) return;
  // The figures that explain the choice; the full rows are in the plan JSON.
  const wanted = ["status", "length_m", "lower_bound_s", "verified_duration_s", "min_vertical_force_n", "rejected_reason"];
  const keys = wanted.filter((k) => cands.some((c) => k in c));
  const head = table.createTHead().insertRow();
  const titles = { length_m: "length m", lower_bound_s: "T_lb s", verified_duration_s: "verified s", min_vertical_force_n: "min Fz N", rejected_reason: "why not" };
  for (const k of ["#", ...keys]) {
    const th = document.createElement("th");
    th.textContent = titles[k] || k;
    head.appendChild(th);
  }
  const body = table.createTBody();
  cands.forEach((c, i) => {
    const row = body.insertRow();
    row.insertCell().textContent = String(i);
    for (const k of keys) {
      const v = c[k];
      const cell = row.insertCell();
      cell.textContent = typeof v === "number" ? (Number.isInteger(v) ? String(v) : v.toFixed(2)) : String(v ?? "");
      if (k === "rejected_reason") cell.className = "why";
    }
  });
}

// ---------------------------------------------------------------- plots

function niceTicks(lo, hi, n = 5) {
  if (!(hi > lo)) hi = lo + 1;
  const raw = (hi - lo) / n;
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw);
  const ticks = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9 * step; v += step) ticks.push(v);
  return ticks;
}

function message(svg, text) {
  clear(svg);
  el("text", { x: 10, y: 20 }, svg).textContent = text;
}

function clearPlots() {
  clear($("plot-speed"));
  clear($("plot-fz"));
}

function clearPlanPanels() {
  clearPlots();
  $("summary").textContent = "No plan yet.";
  $("candidates-table").textContent = "";
  $("exports").textContent = "";
  $("legend").textContent = "";
}

// Line chart of ys over xs; `limit` draws a dashed red line (e.g. F_safe), `mark` a dotted one
// (e.g. the verified minimum).
function lineChart(svg, xs, ys, { xlabel, ylabel, color, limit, mark }) {
  clear(svg);
  const W = svg.clientWidth || 400;
  const H = svg.clientHeight || 170;
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  const m = { l: 48, r: 10, t: 8, b: 30 };
  const x0 = Math.min(...xs);
  const x1 = Math.max(...xs);
  const values = [...ys, ...[limit, mark].filter((v) => v != null)];
  const y0 = Math.min(0, ...values);
  const y1 = Math.max(...values) * 1.05 || 1;
  const X = (x) => m.l + ((x - x0) / (x1 - x0 || 1)) * (W - m.l - m.r);
  const Y = (y) => H - m.b - ((y - y0) / (y1 - y0 || 1)) * (H - m.t - m.b);
  for (const t of niceTicks(y0, y1, 4)) {
    el("line", { x1: m.l, x2: W - m.r, y1: Y(t), y2: Y(t), class: "grid" }, svg);
    el("text", { x: m.l - 4, y: Y(t) + 3, "text-anchor": "end" }, svg).textContent = +t.toPrecision(4);
  }
  for (const t of niceTicks(x0, x1, 6)) {
    el("text", { x: X(t), y: H - m.b + 12, "text-anchor": "middle" }, svg).textContent = +t.toPrecision(4);
  }
  el("path", { d: `M${m.l},${m.t}V${H - m.b}H${W - m.r}`, class: "axis" }, svg);
  el("text", { x: (m.l + W - m.r) / 2, y: H - 4, "text-anchor": "middle" }, svg).textContent = xlabel;
  el("text", { x: 10, y: (m.t + H - m.b) / 2, transform: `rotate(-90 10 ${(m.t + H - m.b) / 2})`, "text-anchor": "middle" }, svg).textContent = ylabel;
  if (limit != null) el("line", { x1: m.l, x2: W - m.r, y1: Y(limit), y2: Y(limit), class: "limit" }, svg);
  if (mark != null) {
    el("line", { x1: m.l, x2: W - m.r, y1: Y(mark), y2: Y(mark), class: "mark" }, svg);
    el("text", { x: W - m.r, y: Y(mark) - 3, "text-anchor": "end" }, svg).textContent = `verified min ${mark.toFixed(0)} N`;
  }
  const d = xs.map((x, i) => `${i ? "L" : "M"}${X(x).toFixed(1)},${Y(ys[i]).toFixed(1)}`).join("");
  el("path", { d, class: "series", stroke: color }, svg);
}

// ---------------------------------------------------------------- wiring

function init() {
  const svg = $("map-view");
  svg.addEventListener("pointerdown", onPointerDown);
  svg.addEventListener("pointermove", onPointerMove);
  svg.addEventListener("pointerup", onPointerUp);
  svg.addEventListener("pointercancel", () => {
    state.drag = null;
    drawPoses();
  });
  $("map-select").addEventListener("change", (e) => loadMap(e.target.value).catch((err) => setStatus(err.message, true)));
  $("vehicle-select").addEventListener("change", (e) => {
    state.vehicleId = e.target.value;
    // Another footprint has another territory: reload it (the poses are placed anew).
    if (state.mapId) loadMap(state.mapId).catch((err) => setStatus(err.message, true));
  });
  $("map-upload").addEventListener("change", (e) => {
    const files = [...e.target.files];
    if (files.length) uploadMap(files).catch((err) => setStatus(err.message, true));
    e.target.value = "";
  });
  svg.addEventListener(
    "wheel",
    (e) => {
      e.preventDefault();
      zoomAt(Math.exp(-e.deltaY * 0.0015), e.clientX, e.clientY);
    },
    { passive: false },
  );
  svg.addEventListener("pointerleave", () => {
    $("cursor-xy").textContent = "x –, y – m";
  });
  $("zoom-in").addEventListener("click", () => zoomAt(1.5));
  $("zoom-out").addEventListener("click", () => zoomAt(1 / 1.5));
  $("zoom-fit").addEventListener("click", () => state.bounds && fitView());
  window.addEventListener("resize", drawAxes);
  $("reset").addEventListener("click", () => {
    state.start = state.goal = state.plan = null;
    clear($("layer-path"));
    clear($("layer-candidates"));
    clearPlanPanels();
    drawPoses();
    setStatus("Click the start pose.");
  });
  loadVehicleList().catch((err) => setStatus(err.message, true));
  loadMapList().catch((err) => setStatus(err.message, true));
}

init();
