// The placerec map viewer: plain JS and a 2D canvas, talking to the public REST API only.
// Poses are 4x4 camera->map, row-major, metres, OpenCV camera axes (x right, y down, z forward).
"use strict";

const KEY_STORE = "placerec.apiKey"; // sessionStorage: the key lives as long as the tab
const BACKGROUND = [16, 20, 28];
const COLOURS = { traj: "#ffd23f", frustum: "#38c6e8", sel: "#ffffff", match: "#ff8c1a", query: "#ff2bd6" };
const TRAJECTORY_PAGE = 10000;
const CLOUD_POINTS = 50000;
const MAX_FRUSTUMS = 150; // more would hide the trajectory
const FOV = (50 * Math.PI) / 180;

const $ = (id) => document.getElementById(id);

// ---- REST ----------------------------------------------------------------------------------------
class ApiError extends Error {
  constructor(status, detail) {
    super(`${status}: ${detail}`);
    this.status = status;
  }
}

async function api(path, options = {}) {
  const headers = { ...(options.headers || {}) };
  const key = sessionStorage.getItem(KEY_STORE);
  if (key) headers.Authorization = `Bearer ${key}`;
  const response = await fetch(path, { ...options, headers });
  if (!response.ok) {
    let detail = response.statusText;
    try {
      const problem = await response.json();
      detail = problem.detail || problem.title || detail;
    } catch (_) { /* not a problem document */ }
    if (response.status === 401) detail = `this server needs an API key (${detail})`;
    throw new ApiError(response.status, detail);
  }
  return response;
}

function say(text, info = false) {
  const el = $("message");
  el.textContent = text;
  el.className = info ? "info" : "";
}

// ---- small linear algebra ----------------------------------------------------------------------
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = (a) => { const n = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / n, a[1] / n, a[2] / n]; };
// p in the camera frame of pose (16 numbers) -> map frame
const apply = (pose, p) => [
  pose[0] * p[0] + pose[1] * p[1] + pose[2] * p[2] + pose[3],
  pose[4] * p[0] + pose[5] * p[1] + pose[6] * p[2] + pose[7],
  pose[8] * p[0] + pose[9] * p[1] + pose[10] * p[2] + pose[11],
];

// ---- the scene -----------------------------------------------------------------------------------
const scene = {
  mapId: null, frameIds: [], poses: [], timestamps: [], cloudXyz: new Float32Array(0),
  cloudRgb: new Uint8Array(0), selected: -1, matches: new Map(), query: null,
  // a world basis whose third axis is "up" (cameras are held roughly upright: up = -mean camera y)
  centre: [0, 0, 0], up: [0, 0, 1], e1: [1, 0, 0], e2: [0, 1, 0], radius: 1, frustumSize: 0.1,
};
const view = { yaw: -Math.PI / 2, pitch: Math.PI / 2 - 0.001, distance: 5, target: [0, 0, 0] };
const canvas = $("canvas");
const ctx2d = canvas.getContext("2d");
let projected = new Float32Array(0); // per frame: screen x, y (CSS px; NaN behind the camera)

function frameCentre(i) { const p = scene.poses[i]; return [p[3], p[7], p[11]]; }

function fitScene() {
  const n = scene.poses.length;
  let down = [0, 0, 0];
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  const widen = (p) => { for (let k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], p[k]); hi[k] = Math.max(hi[k], p[k]); } };
  for (let i = 0; i < n; i++) {
    const p = scene.poses[i];
    down = [down[0] + p[1], down[1] + p[5], down[2] + p[9]];
    widen(frameCentre(i));
  }
  scene.frustumSize = n ? Math.min(0.5, Math.max(0.05, 0.06 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]))) : 0.1;
  // The cloud's 10th-90th percentiles: far walls across a hall must not shrink the trajectory to a dot.
  const xyz = scene.cloudXyz;
  const stride = 3 * Math.max(1, Math.floor(xyz.length / 3 / 5000));
  for (let k = 0; k < 3 && xyz.length; k++) {
    const values = [];
    for (let i = k; i < xyz.length; i += stride) values.push(xyz[i]);
    values.sort((a, b) => a - b);
    const q = (f) => values[Math.min(values.length - 1, Math.floor(f * values.length))];
    lo[k] = Math.min(lo[k], q(0.1)); hi[k] = Math.max(hi[k], q(0.9));
  }
  if (!isFinite(lo[0])) { lo.fill(-1); hi.fill(1); }
  scene.up = Math.hypot(...down) > 1e-6 ? norm([-down[0], -down[1], -down[2]]) : [0, 0, 1];
  const helper = Math.abs(scene.up[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0];
  scene.e1 = norm(cross(helper, scene.up));
  scene.e2 = cross(scene.up, scene.e1);
  // Framed on the cameras, with the surfaces around them: at most 3 trajectory radii (and 1 m) out.
  const cloudRadius = Math.max(0.5, Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) / 2);
  if (n) {
    const mean = [0, 0, 0];
    for (let i = 0; i < n; i++) { const c = frameCentre(i); for (let k = 0; k < 3; k++) mean[k] += c[k] / n; }
    let spread = 0;
    for (let i = 0; i < n; i++) spread = Math.max(spread, Math.hypot(...sub(frameCentre(i), mean)));
    scene.centre = mean;
    scene.radius = Math.min(cloudRadius, Math.max(1.0, 3 * spread));
  } else {
    scene.centre = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2];
    scene.radius = cloudRadius;
  }
  topView();
}

function topView() {
  view.yaw = -Math.PI / 2; view.pitch = Math.PI / 2 - 0.001;
  view.distance = scene.radius / Math.tan(FOV / 2) * 1.1; view.target = [0, 0, 0];
  draw();
}

function orbitView() {
  view.yaw = -Math.PI / 2 + 0.6; view.pitch = 0.6;
  view.distance = scene.radius / Math.tan(FOV / 2) * 1.3; view.target = [0, 0, 0];
  draw();
}

// The camera of the view, in the local basis (x = e1, y = e2, z = up, origin at the scene centre).
function viewCamera(width, height) {
  const cp = Math.cos(view.pitch), sp = Math.sin(view.pitch), cy = Math.cos(view.yaw), sy = Math.sin(view.yaw);
  const eye = [view.target[0] + view.distance * cp * cy, view.target[1] + view.distance * cp * sy,
    view.target[2] + view.distance * sp];
  const forward = [-cp * cy, -cp * sy, -sp];
  const right = [-sy, cy, 0];
  const upward = cross(right, forward);
  return { eye, forward, right, upward, f: (0.5 * height) / Math.tan(FOV / 2), cx: width / 2, cy: height / 2 };
}

function makeProjector(width, height) {
  const cam = viewCamera(width, height);
  const { e1, e2, up, centre } = scene;
  // world -> view camera in one 3x4 matrix: rows = right, upward, forward of the local basis
  const rows = [cam.right, cam.upward, cam.forward].map((r) => [
    r[0] * e1[0] + r[1] * e2[0] + r[2] * up[0],
    r[0] * e1[1] + r[1] * e2[1] + r[2] * up[1],
    r[0] * e1[2] + r[1] * e2[2] + r[2] * up[2],
  ]);
  const origin = [
    centre[0] + cam.eye[0] * e1[0] + cam.eye[1] * e2[0] + cam.eye[2] * up[0],
    centre[1] + cam.eye[0] * e1[1] + cam.eye[1] * e2[1] + cam.eye[2] * up[1],
    centre[2] + cam.eye[0] * e1[2] + cam.eye[1] * e2[2] + cam.eye[2] * up[2],
  ];
  const offsets = rows.map((r) => dot(r, origin));
  return {
    rows, offsets, f: cam.f, cx: cam.cx, cy: cam.cy, right: cam.right, upward: cam.upward,
    // world point -> [x, y, depth] in CSS px, or null behind the camera
    project(p) {
      const z = dot(rows[2], p) - offsets[2];
      if (z <= 1e-3) return null;
      return [cam.cx + (cam.f * (dot(rows[0], p) - offsets[0])) / z, cam.cy - (cam.f * (dot(rows[1], p) - offsets[1])) / z, z];
    },
  };
}

function frustumLines(pose, size) {
  const c = apply(pose, [0, 0, 0]);
  const corners = [[-0.6, -0.45, 1], [0.6, -0.45, 1], [0.6, 0.45, 1], [-0.6, 0.45, 1]].map((k) =>
    apply(pose, [k[0] * size, k[1] * size, k[2] * size]));
  const lines = corners.map((k) => [c, k]);
  for (let i = 0; i < 4; i++) lines.push([corners[i], corners[(i + 1) % 4]]);
  return lines;
}

function strokeSegments(proj, segments, colour, width) {
  ctx2d.strokeStyle = colour; ctx2d.lineWidth = width; ctx2d.beginPath();
  for (const [a, b] of segments) {
    const pa = proj.project(a), pb = proj.project(b);
    if (!pa || !pb) continue;
    ctx2d.moveTo(pa[0], pa[1]); ctx2d.lineTo(pb[0], pb[1]);
  }
  ctx2d.stroke();
}

function draw() {
  const dpr = window.devicePixelRatio || 1;
  const width = canvas.clientWidth, height = canvas.clientHeight;
  if (canvas.width !== Math.round(width * dpr) || canvas.height !== Math.round(height * dpr)) {
    canvas.width = Math.round(width * dpr); canvas.height = Math.round(height * dpr);
  }
  const proj = makeProjector(width, height);
  // The cloud: 2x2 device-pixel splats with a depth test, written straight into the image.
  const W = canvas.width, H = canvas.height;
  const image = ctx2d.createImageData(W, H);
  const px = image.data;
  for (let i = 0; i < px.length; i += 4) { px[i] = BACKGROUND[0]; px[i + 1] = BACKGROUND[1]; px[i + 2] = BACKGROUND[2]; px[i + 3] = 255; }
  if ($("show-cloud").checked && scene.cloudXyz.length) {
    const depth = new Float32Array(W * H).fill(Infinity);
    const xyz = scene.cloudXyz, rgb = scene.cloudRgb, [r0, r1, r2] = proj.rows, [o0, o1, o2] = proj.offsets;
    for (let i = 0, j = 0; i < xyz.length; i += 3, j++) {
      const x = xyz[i], y = xyz[i + 1], z = xyz[i + 2];
      const zc = r2[0] * x + r2[1] * y + r2[2] * z - o2;
      if (zc <= 1e-3) continue;
      const u = Math.floor((proj.cx + (proj.f * (r0[0] * x + r0[1] * y + r0[2] * z - o0)) / zc) * dpr);
      const v = Math.floor((proj.cy - (proj.f * (r1[0] * x + r1[1] * y + r1[2] * z - o1)) / zc) * dpr);
      if (u < 0 || v < 0 || u >= W - 1 || v >= H - 1) continue;
      for (let dv = 0; dv < 2; dv++) for (let du = 0; du < 2; du++) {
        const k = (v + dv) * W + u + du;
        if (zc >= depth[k]) continue;
        depth[k] = zc;
        px[4 * k] = rgb[3 * j]; px[4 * k + 1] = rgb[3 * j + 1]; px[4 * k + 2] = rgb[3 * j + 2];
      }
    }
  }
  ctx2d.putImageData(image, 0, 0);
  ctx2d.setTransform(dpr, 0, 0, dpr, 0, 0);
  const n = scene.poses.length;
  const size = scene.frustumSize;
  if ($("show-frustums").checked && n) {
    const step = Math.max(1, Math.ceil(n / MAX_FRUSTUMS));
    const segments = [];
    for (let i = 0; i < n; i += step) segments.push(...frustumLines(scene.poses[i], size));
    strokeSegments(proj, segments, COLOURS.frustum, 1);
  }
  // The trajectory last of the map's layers, so every camera centre shows in its colour.
  projected = new Float32Array(2 * n).fill(NaN);
  ctx2d.strokeStyle = COLOURS.traj; ctx2d.fillStyle = COLOURS.traj; ctx2d.lineWidth = 2; ctx2d.beginPath();
  let pen = false;
  for (let i = 0; i < n; i++) {
    const p = proj.project(frameCentre(i));
    if (!p) { pen = false; continue; }
    projected[2 * i] = p[0]; projected[2 * i + 1] = p[1];
    if (pen) ctx2d.lineTo(p[0], p[1]); else ctx2d.moveTo(p[0], p[1]);
    pen = true;
  }
  ctx2d.stroke();
  for (let i = 0; i < n; i++) {
    if (!isNaN(projected[2 * i])) ctx2d.fillRect(projected[2 * i] - 2, projected[2 * i + 1] - 2, 4, 4);
  }
  const labelled = [];
  for (const [i, score] of scene.matches) {
    strokeSegments(proj, frustumLines(scene.poses[i], size * 1.5), COLOURS.match, 2);
    // Neighbouring matches would print over each other: label those 40 px from any labelled one.
    const q = proj.project(frameCentre(i));
    if (q && labelled.every((l) => Math.hypot(l[0] - q[0], l[1] - q[1]) > 40)) {
      labelled.push(q);
      label(proj, frameCentre(i), score.toFixed(3), COLOURS.match);
    }
  }
  if (scene.selected >= 0) strokeSegments(proj, frustumLines(scene.poses[scene.selected], size * 1.8), COLOURS.sel, 2);
  if (scene.query) {
    strokeSegments(proj, frustumLines(scene.query, size * 2.5), COLOURS.query, 3);
    label(proj, apply(scene.query, [0, 0, 0]), "query", COLOURS.query, true);
  }
  ctx2d.setTransform(1, 0, 0, 1, 0, 0);
}

function label(proj, p, text, colour, below = false) {
  const q = proj.project(p);
  if (!q) return;
  ctx2d.font = "12px system-ui, sans-serif"; ctx2d.fillStyle = colour;
  ctx2d.fillText(text, q[0] + 8, below ? q[1] + 18 : q[1] - 8);
}

// ---- maps and frames -----------------------------------------------------------------------------
const fmtBytes = (b) => (b >= 1 << 20 ? `${(b / (1 << 20)).toFixed(1)} MB` : `${(b / 1024).toFixed(0)} kB`);

async function loadMaps() {
  const body = $("maps").tBodies[0];
  body.replaceChildren();
  try {
    const { maps } = await (await api("/v1/maps")).json();
    for (const m of maps) {
      const row = body.insertRow();
      row.dataset.mapId = m.map_id;
      for (const text of [m.map_id, m.frame_count, m.version, fmtBytes(m.size_bytes),
        m.model_fingerprint.slice(0, 12), m.compatible ? "yes" : "no"]) row.insertCell().textContent = text;
      row.title = m.model_fingerprint;
      row.addEventListener("click", () => openMap(m.map_id));
    }
    say(maps.length ? "" : "no maps you may read on this server", true);
    document.body.dataset.state = "maps";
  } catch (err) {
    say(`maps: ${err.message}`);
    document.body.dataset.state = "error";
  }
}

async function fetchTrajectory(mapId) {
  const out = { frameIds: [], poses: [], timestamps: [], version: null };
  let offset = 0;
  while (offset !== null) {
    const page = await (await api(`/v1/maps/${encodeURIComponent(mapId)}/trajectory?offset=${offset}&limit=${TRAJECTORY_PAGE}`)).json();
    if (out.version !== null && page.map_version !== out.version) { // the map changed mid-walk: start again
      return fetchTrajectory(mapId);
    }
    out.version = page.map_version;
    out.frameIds.push(...page.frame_ids); out.poses.push(...page.poses); out.timestamps.push(...page.timestamps);
    offset = page.next_offset;
  }
  return out;
}

async function fetchCloud(mapId) {
  const response = await api(`/v1/maps/${encodeURIComponent(mapId)}/cloud?max_points=${CLOUD_POINTS}`);
  const count = Number(response.headers.get("X-Point-Count"));
  const bytes = await response.arrayBuffer();
  if (bytes.byteLength !== 15 * count) throw new Error(`cloud of ${bytes.byteLength} bytes for ${count} points`);
  // xyz float32 little-endian, then rgb uint8 (copied: the xyz block need not be 4-byte aligned later)
  const xyz = new Float32Array(count * 3);
  const data = new DataView(bytes);
  for (let i = 0; i < 3 * count; i++) xyz[i] = data.getFloat32(4 * i, true);
  return { xyz, rgb: new Uint8Array(bytes, 12 * count, 3 * count) };
}

async function openMap(mapId) {
  const started = performance.now();
  document.body.dataset.state = "loading";
  for (const row of $("maps").tBodies[0].rows) row.classList.toggle("open", row.dataset.mapId === mapId);
  $("map-name").textContent = mapId;
  try {
    const [trajectory, cloud] = await Promise.all([fetchTrajectory(mapId), fetchCloud(mapId)]);
    Object.assign(scene, {
      mapId, frameIds: trajectory.frameIds, poses: trajectory.poses, timestamps: trajectory.timestamps,
      cloudXyz: cloud.xyz, cloudRgb: cloud.rgb, selected: -1, matches: new Map(), query: null,
    });
    fitScene();
    const ms = performance.now() - started;
    $("frame-count").textContent = String(scene.frameIds.length);
    $("point-count").textContent = String(cloud.xyz.length / 3);
    $("load-ms").textContent = ms.toFixed(0);
    $("frame-info").textContent = "Click a camera in the view.";
    $("loc-result").replaceChildren();
    $("loc-run").disabled = false;
    say("", true);
    document.body.dataset.state = "ready";
  } catch (err) {
    say(`map ${mapId}: ${err.message}`);
    document.body.dataset.state = "error";
  }
}

function definitionList(pairs) {
  const dl = document.createElement("dl");
  for (const [k, v] of pairs) {
    const dt = document.createElement("dt"); dt.textContent = k;
    const dd = document.createElement("dd"); dd.textContent = v;
    dl.append(dt, dd);
  }
  return dl;
}

const poseText = (pose) => [0, 4, 8, 12].map((r) => pose.slice(r, r + 4).map((v) => v.toFixed(4)).join(" ")).join("\n");

async function selectFrame(i) {
  scene.selected = i;
  draw();
  const info = $("frame-info");
  const id = scene.frameIds[i];
  const ts = scene.timestamps[i];
  const pre = document.createElement("pre"); pre.textContent = poseText(scene.poses[i]);
  info.replaceChildren(definitionList([["frame id", id], ["timestamp", ts === null ? "none" : String(ts)]]), pre);
  info.classList.remove("muted");
  try {
    const frame = await (await api(`/v1/maps/${encodeURIComponent(scene.mapId)}/frames/${encodeURIComponent(id)}`)).json();
    const k = frame.intrinsics;
    info.append(definitionList([
      ["intrinsics", `fx ${k.fx} fy ${k.fy} cx ${k.cx} cy ${k.cy}, ${k.width}x${k.height}`],
      ["stored points", String(frame.num_points)],
    ]));
  } catch (err) {
    info.append(document.createTextNode(`details: ${err.message}`));
  }
}

// ---- localization ---------------------------------------------------------------------------------
const picked = { color: null, depth: null };

// A 16-bit single-channel PNG is a depth image; anything else is colour.
async function isDepthPng(file) {
  const head = new Uint8Array(await file.slice(0, 26).arrayBuffer());
  const png = head.length === 26 && head[1] === 0x50 && head[2] === 0x4e && head[3] === 0x47;
  return png && head[24] === 16 && head[25] === 0;
}

async function pickFiles(files) {
  const images = [...files].filter((f) => /\.(png|jpe?g)$/i.test(f.name)).sort((a, b) => a.name.localeCompare(b.name));
  picked.color = picked.depth = null;
  for (const f of images) {
    if (await isDepthPng(f)) picked.depth ??= f; else picked.color ??= f;
  }
  const more = images.length > 2 ? ` (first of ${images.length} images)` : "";
  $("loc-picked").textContent = `colour: ${picked.color ? picked.color.name : "none"}, depth: ${picked.depth ? picked.depth.name : "none"}${more}`;
}

function base64Of(file) {
  return new Promise((resolve, reject) => {
    const reader = new FileReader();
    reader.onload = () => resolve(String(reader.result).split(",", 2)[1]);
    reader.onerror = () => reject(reader.error);
    reader.readAsDataURL(file);
  });
}

async function localizeBody() {
  const pasted = $("loc-json").value.trim();
  const topK = Number($("top-k").value) || 5;
  if (pasted) {
    const body = JSON.parse(pasted);
    if (typeof body !== "object" || body === null || Array.isArray(body)) throw new Error("the JSON must be an object");
    return { top_k: topK, ...body };
  }
  if (!picked.depth) throw new Error("pick a depth image (16-bit PNG) and optionally its colour image");
  const number = (id) => {
    const v = Number($(id).value);
    if (!$(id).value || !isFinite(v)) throw new Error(`${id} is needed`);
    return v;
  };
  const body = {
    depth: await base64Of(picked.depth), depth_scale: number("depth-scale"),
    intrinsics: { fx: number("fx"), fy: number("fy"), cx: number("cx"), cy: number("cy") }, top_k: topK,
  };
  if (picked.color) body.color = await base64Of(picked.color);
  return body;
}

async function localize() {
  const out = $("loc-result");
  out.replaceChildren(document.createTextNode("localizing..."));
  document.body.dataset.localize = "running";
  try {
    const body = await localizeBody();
    const started = performance.now();
    const result = await (await api(`/v1/maps/${encodeURIComponent(scene.mapId)}/localize`, {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
    })).json();
    showLocalization(result, performance.now() - started);
    document.body.dataset.localize = "done";
  } catch (err) {
    out.replaceChildren(document.createTextNode(`localize: ${err.message}`));
    document.body.dataset.localize = "error";
  }
}

function showLocalization(result, ms) {
  const out = $("loc-result");
  const status = document.createElement("div");
  status.className = `status ${result.status}`; status.id = "loc-status"; status.textContent = result.status;
  out.replaceChildren(status);
  if (result.reasons && result.reasons.length) out.append(definitionList([["reasons", result.reasons.join("; ")]]));
  const ev = result.evidence || {};
  const pairs = [["confidence", result.pose_confidence == null ? "-" : result.pose_confidence.toFixed(3)],
    ["method", ev.method || "-"], ["from frame", result.pose_candidate || "-"],
    ["inliers", result.inliers == null ? "-" : String(result.inliers)], ["map version", String(result.map_version)],
    ["round trip", `${ms.toFixed(0)} ms`]];
  out.append(definitionList(pairs));
  scene.query = result.pose || null;
  if (result.pose) {
    const pose = document.createElement("pre");
    pose.id = "loc-pose"; pose.dataset.pose = JSON.stringify(result.pose); pose.textContent = poseText(result.pose);
    out.append(pose);
  }
  const stages = document.createElement("table");
  stages.innerHTML = "<thead><tr><th>stage</th><th>ms</th></tr></thead>";
  const stageRows = stages.createTBody();
  for (const [stage, value] of Object.entries(result.timing_ms || {})) {
    const row = stageRows.insertRow(); row.insertCell().textContent = stage; row.insertCell().textContent = value.toFixed(1);
  }
  const matches = document.createElement("table");
  matches.id = "loc-matches";
  matches.innerHTML = "<thead><tr><th>match</th><th>score</th><th>global</th><th>overlap</th></tr></thead>";
  const matchRows = matches.createTBody();
  const index = new Map(scene.frameIds.map((id, i) => [id, i]));
  scene.matches = new Map();
  for (const m of result.matches || []) {
    const row = matchRows.insertRow();
    row.insertCell().textContent = m.frame_id;
    row.insertCell().textContent = m.score.toFixed(3);
    row.insertCell().textContent = m.global_score.toFixed(3);
    row.insertCell().textContent = m.overlap == null ? "-" : m.overlap.toFixed(3);
    const i = index.get(m.frame_id);
    if (i !== undefined) { scene.matches.set(i, m.score); row.addEventListener("click", () => selectFrame(i)); }
  }
  out.append(matches, stages);
  draw();
}

// ---- events ---------------------------------------------------------------------------------------
function pick(clientX, clientY) {
  const rect = canvas.getBoundingClientRect();
  const x = clientX - rect.left, y = clientY - rect.top;
  let best = -1, bestD = 10 * 10;
  for (let i = 0; i < projected.length / 2; i++) {
    const d = (projected[2 * i] - x) ** 2 + (projected[2 * i + 1] - y) ** 2;
    if (d < bestD) { bestD = d; best = i; }
  }
  if (best >= 0) selectFrame(best);
}

let drag = null;
canvas.addEventListener("pointerdown", (e) => { drag = { x: e.clientX, y: e.clientY, moved: false, pan: e.shiftKey || e.button === 2 }; canvas.setPointerCapture(e.pointerId); });
canvas.addEventListener("pointermove", (e) => {
  if (!drag) return;
  const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
  if (Math.abs(dx) + Math.abs(dy) > 2) drag.moved = true;
  drag.x = e.clientX; drag.y = e.clientY;
  if (drag.pan) {
    const cam = viewCamera(canvas.clientWidth, canvas.clientHeight);
    const s = view.distance / cam.f;
    for (let k = 0; k < 3; k++) view.target[k] += -dx * s * cam.right[k] + dy * s * cam.upward[k];
  } else {
    view.yaw -= dx * 0.01;
    view.pitch = Math.max(-Math.PI / 2 + 0.01, Math.min(Math.PI / 2 - 0.001, view.pitch + dy * 0.01));
  }
  draw();
});
canvas.addEventListener("pointerup", (e) => { if (drag && !drag.moved) pick(e.clientX, e.clientY); drag = null; });
canvas.addEventListener("contextmenu", (e) => e.preventDefault());
canvas.addEventListener("wheel", (e) => { e.preventDefault(); view.distance *= Math.exp(e.deltaY * 0.001); draw(); }, { passive: false });
window.addEventListener("resize", draw);
$("top-view").addEventListener("click", topView);
$("orbit-view").addEventListener("click", orbitView);
$("show-cloud").addEventListener("change", draw);
$("show-frustums").addEventListener("change", draw);
$("key-form").addEventListener("submit", (e) => {
  e.preventDefault();
  const key = $("api-key").value.trim();
  if (key) sessionStorage.setItem(KEY_STORE, key); else sessionStorage.removeItem(KEY_STORE);
  loadMaps();
});
$("preset").addEventListener("change", () => {
  const v = $("preset").value.split(",");
  if (v.length === 5) ["fx", "fy", "cx", "cy", "depth-scale"].forEach((id, i) => { $(id).value = v[i]; });
});
$("loc-files").addEventListener("change", (e) => pickFiles(e.target.files));
$("loc-folder").addEventListener("change", (e) => pickFiles(e.target.files));
const drop = $("drop");
drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
drop.addEventListener("dragleave", () => drop.classList.remove("over"));
drop.addEventListener("drop", (e) => { e.preventDefault(); drop.classList.remove("over"); pickFiles(e.dataTransfer.files); });
$("loc-run").addEventListener("click", localize);

// For scripts driving the page (the browser test): where frame i's camera centre is drawn, in page px.
window.placerecViewer = {
  framePixel(i) {
    const rect = canvas.getBoundingClientRect();
    return [rect.left + projected[2 * i], rect.top + projected[2 * i + 1]];
  },
  queryPixel() {
    if (!scene.query) return null;
    const proj = makeProjector(canvas.clientWidth, canvas.clientHeight);
    const q = proj.project(apply(scene.query, [0, 0, 0]));
    const rect = canvas.getBoundingClientRect();
    return q ? [rect.left + q[0], rect.top + q[1]] : null;
  },
};

$("api-key").value = sessionStorage.getItem(KEY_STORE) || "";
draw();
loadMaps();
