// bootstap label: the page's state, requests and input. Frames and points come from the server
// (bootstap/label/server.py); every edit is a request whose answer is the clip's points, so the page shows
// what is saved. Drawing is draw.js. Image coordinates are (x, y) pixels of the clip's frames, raster
// convention: pixel i spans [i, i+1).
"use strict";

const HIT_PX = 10;  // screen pixels around a point that grab it

const $ = (id) => document.getElementById(id);
const canvas = $("view");
const ctx = canvas.getContext("2d");

const app = {
  session: null, clip: null, c: 0, t: 0, selected: null,
  images: {}, view: { zoom: 1, panX: 0, panY: 0 }, drag: null, pending: 1, chain: Promise.resolve(),
};
window.labelApp = app;  // for the browser tests: app.view, app.clip, toScreen / toImage

// ----------------------------------------------------------------------------- server
async function api(method, url, body) {
  const res = await fetch(url, {
    method, headers: body ? { "Content-Type": "application/json" } : {},
    body: body ? JSON.stringify(body) : undefined,
  });
  let data = null;
  try { data = await res.json(); } catch (e) { data = { error: `${res.status} ${res.statusText}` }; }
  if (!res.ok) throw new Error(data.error || `${res.status} ${res.statusText}`);
  return data;
}

function status(text, error = false) {
  const el = $("status");
  el.textContent = text;
  el.classList.toggle("error", error);
}

function busy(delta) {
  app.pending += delta;
  document.body.dataset.busy = app.pending > 0 ? "1" : "0";
}

// Edits run one after another, in the order they were made.
function edit(label, method, url, body, doing = null) {
  busy(1);
  status(`${doing || label}\u2026`);
  app.chain = app.chain.then(async () => {
    try {
      const view = await api(method, url, body);
      if (view.index === app.c) setClip(view);
      if (view.id !== undefined && view.id !== null && app.clip.points.some((p) => p.id === view.id)) app.selected = view.id;
      else if (!app.clip.points.some((p) => p.id === app.selected)) app.selected = null;
      status(`saved \u00b7 ${label}`);
    } catch (e) {
      status(`${label}: ${e.message}`, true);
    } finally {
      busy(-1);
      render();
    }
  });
  return app.chain;
}

const pointsUrl = () => `/api/clips/${app.c}/points`;

// ----------------------------------------------------------------------------- clips and frames
async function loadClip(c) {
  busy(1);
  try {
    const view = await api("GET", `/api/clips/${c}`);
    app.c = c;
    app.t = Math.min(app.t, view.frames - 1);
    app.selected = null;
    setClip(view);
    if (!app.images[c]) {
      app.images[c] = [];
      for (let t = 0; t < view.frames; t++) {
        const img = new Image();
        img.onload = () => { if (app.c === c && t === app.t) render(); };
        img.src = `/api/clips/${c}/frames/${t}.jpg`;
        app.images[c].push(img);
      }
    }
    $("scrubber").max = view.frames - 1;
    fit();
    location.hash = `clip=${c}`;
  } catch (e) {
    status(`clip ${c}: ${e.message}`, true);
  } finally {
    busy(-1);
  }
}

function setClip(view) {
  app.clip = view;
  const n = app.session.clips.length;
  $("clip-name").textContent = `clip ${view.index + 1}/${n} \u00b7 ${view.name}`;
  const k = view.counts;
  $("counts").textContent = `all clips: ${k.proposed} proposed \u00b7 ${k.corrected} corrected \u00b7 ${k.accepted} accepted`;
  $("undo").disabled = view.undo === 0;
  render();
}

function setFrame(t) {
  if (!app.clip) return;
  app.t = Math.max(0, Math.min(app.clip.frames - 1, t));
  render();
}

// ----------------------------------------------------------------------------- view
function resize() {
  const stage = $("stage");
  canvas.width = stage.clientWidth;
  canvas.height = stage.clientHeight;
  render();
}

function fit() {
  if (!app.clip) return;
  const { width: w, height: h } = app.clip;
  const zoom = Math.min(canvas.width / w, canvas.height / h) * 0.98;
  app.view = { zoom, panX: (canvas.width - w * zoom) / 2, panY: (canvas.height - h * zoom) / 2 };
  render();
}

function zoomAt(factor, sx, sy) {
  const v = app.view;
  const zoom = Math.max(0.1, Math.min(64, v.zoom * factor));
  v.panX = sx - (sx - v.panX) * (zoom / v.zoom);
  v.panY = sy - (sy - v.panY) * (zoom / v.zoom);
  v.zoom = zoom;
  render();
}

app.toScreen = (x, y) => [app.view.panX + x * app.view.zoom, app.view.panY + y * app.view.zoom];
app.toImage = (sx, sy) => [(sx - app.view.panX) / app.view.zoom, (sy - app.view.panY) / app.view.zoom];

function inside(x, y) {
  return x >= 0 && y >= 0 && x < app.clip.width && y < app.clip.height;
}

function render() {
  paint(app, ctx, canvas);
  if (app.clip) updatePanel();
}

function updatePanel() {
  const clip = app.clip;
  $("scrubber").value = app.t;
  $("frame-label").textContent = `frame ${app.t} / ${clip.frames - 1}`;
  $("zoom-label").textContent = `${Math.round(app.view.zoom * 100)}%`;
  const p = clip.points.find((q) => q.id === app.selected);
  for (const id of ["accept", "occlude", "reveal", "delete"]) $(id).disabled = !p;
  $("sel-id").textContent = p ? `#${p.id}` : "\u2013";
  const st = $("sel-state");
  st.textContent = p ? p.state : "";
  st.className = `state ${p ? p.state : ""}`;
  if (p) {
    const [x, y] = p.track[app.t];
    $("sel-info").textContent = `(${x.toFixed(1)}, ${y.toFixed(1)}) ${p.visible[app.t] ? "visible" : "occluded"} on this frame; `
      + `${p.keyframes.length} keyframe${p.keyframes.length === 1 ? "" : "s"}`;
    $("accept").firstChild.textContent = p.state === "accepted" ? "Unaccept " : "Accept ";
  } else {
    $("sel-info").textContent = "Click on the frame to add a point; click a point to select it.";
  }
  const list = $("points");
  list.replaceChildren(...clip.points.map((q) => {
    const li = document.createElement("li");
    li.className = q.id === app.selected ? "sel" : "";
    li.dataset.id = q.id;
    const dot = document.createElement("span");
    dot.className = "dot";
    dot.style.background = COLORS[q.state];
    const name = document.createElement("span");
    name.textContent = `#${q.id} ${q.state}`;
    const occ = document.createElement("span");
    occ.className = "occ";
    occ.textContent = q.visible[app.t] ? "" : "occluded";
    li.append(dot, name, occ);
    li.onclick = () => { app.selected = q.id; render(); };
    return li;
  }));
}

// ----------------------------------------------------------------------------- mouse
function eventPos(e) {
  const r = canvas.getBoundingClientRect();
  return [e.clientX - r.left, e.clientY - r.top];
}

function hit(sx, sy) {
  let best = null, bestD = HIT_PX;
  for (const p of app.clip.points) {
    const [px, py] = app.toScreen(...p.track[app.t]);
    const d = Math.hypot(px - sx, py - sy);
    if (d <= bestD) { best = p; bestD = d; }
  }
  return best;
}

canvas.addEventListener("mousedown", (e) => {
  if (!app.clip || e.button !== 0) return;
  canvas.focus();
  const [sx, sy] = eventPos(e);
  const p = hit(sx, sy);
  if (p) {
    app.selected = p.id;
    app.drag = { kind: "point", id: p.id, sx, sy, moved: false, x: p.track[app.t][0], y: p.track[app.t][1] };
  } else {
    app.drag = { kind: "pan", sx, sy, panX: app.view.panX, panY: app.view.panY, moved: false };
  }
  render();
  e.preventDefault();
});

window.addEventListener("mousemove", (e) => {
  const d = app.drag;
  if (!d) return;
  const [sx, sy] = eventPos(e);
  if (Math.hypot(sx - d.sx, sy - d.sy) > 3) d.moved = true;
  if (!d.moved) return;
  if (d.kind === "point") {
    const [x, y] = app.toImage(sx, sy);
    d.x = Math.max(0, Math.min(app.clip.width - 1e-3, x));
    d.y = Math.max(0, Math.min(app.clip.height - 1e-3, y));
  } else {
    app.view.panX = d.panX + sx - d.sx;
    app.view.panY = d.panY + sy - d.sy;
  }
  render();
});

window.addEventListener("mouseup", (e) => {
  const d = app.drag;
  if (!d) return;
  app.drag = null;
  if (d.kind === "point" && d.moved) {
    edit(`point ${d.id} moved on frame ${app.t}`, "POST", `${pointsUrl()}/${d.id}/keyframe`, { t: app.t, x: d.x, y: d.y },
      `re-tracking point ${d.id}`);
  } else if (d.kind === "pan" && !d.moved) {
    const [x, y] = app.toImage(...eventPos(e));
    if (inside(x, y)) edit(`point added on frame ${app.t}`, "POST", pointsUrl(), { t: app.t, x, y }, "tracking the new point");
  }
  render();
});

canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  const [sx, sy] = eventPos(e);
  zoomAt(e.deltaY < 0 ? 1.25 : 0.8, sx, sy);
}, { passive: false });

// ----------------------------------------------------------------------------- actions
function selectedPoint() {
  return app.clip && app.clip.points.find((p) => p.id === app.selected);
}

function accept() {
  const p = selectedPoint();
  if (p) edit(`point ${p.id} ${p.state === "accepted" ? "unaccepted" : "accepted"}`, "POST",
    `${pointsUrl()}/${p.id}/accept`, { accepted: p.state !== "accepted" });
}

function visibility(visible) {
  const p = selectedPoint();
  if (p) edit(`point ${p.id} ${visible ? "visible again" : "occluded"} from frame ${app.t}`, "POST",
    `${pointsUrl()}/${p.id}/visibility`, { t: app.t, visible });
}

function remove() {
  const p = selectedPoint();
  if (p) edit(`point ${p.id} deleted`, "DELETE", `${pointsUrl()}/${p.id}`);
}

function undo() {
  if (app.clip) edit("undone", "POST", `/api/clips/${app.c}/undo`);
}

function cyclePoint(step) {
  const pts = app.clip ? app.clip.points : [];
  if (!pts.length) return;
  const i = pts.findIndex((p) => p.id === app.selected);
  app.selected = pts[(i + step + pts.length) % pts.length].id;
  render();
}

async function exportSet() {
  busy(1);
  try {
    await app.chain;
    const res = await api("POST", "/api/export");
    status(res.message);
  } catch (e) {
    status(`export: ${e.message}`, true);
  } finally {
    busy(-1);
  }
}

function switchClip(step) {
  const n = app.session.clips.length;
  const c = app.c + step;
  if (c >= 0 && c < n) loadClip(c);
}

$("accept").onclick = accept;
$("occlude").onclick = () => visibility(false);
$("reveal").onclick = () => visibility(true);
$("delete").onclick = remove;
$("undo").onclick = undo;
$("export").onclick = exportSet;
$("prev-clip").onclick = () => switchClip(-1);
$("next-clip").onclick = () => switchClip(1);
$("prev-frame").onclick = () => setFrame(app.t - 1);
$("next-frame").onclick = () => setFrame(app.t + 1);
$("scrubber").oninput = (e) => setFrame(Number(e.target.value));
$("zoom-in").onclick = () => zoomAt(1.25, canvas.width / 2, canvas.height / 2);
$("zoom-out").onclick = () => zoomAt(0.8, canvas.width / 2, canvas.height / 2);
$("zoom-fit").onclick = fit;

document.addEventListener("keydown", (e) => {
  if (!app.clip || e.altKey) return;
  const k = e.key;
  const mod = e.ctrlKey || e.metaKey;
  const step = e.shiftKey ? 10 : 1;
  const keys = {
    ArrowLeft: () => setFrame(app.t - step), ArrowRight: () => setFrame(app.t + step),
    Home: () => setFrame(0), End: () => setFrame(app.clip.frames - 1),
    "+": () => zoomAt(1.25, canvas.width / 2, canvas.height / 2), "=": () => zoomAt(1.25, canvas.width / 2, canvas.height / 2),
    "-": () => zoomAt(0.8, canvas.width / 2, canvas.height / 2), 0: fit,
    a: accept, o: () => visibility(false), v: () => visibility(true), Delete: remove, Backspace: remove,
    u: undo, "[": () => switchClip(-1), "]": () => switchClip(1),
    Tab: () => cyclePoint(e.shiftKey ? -1 : 1), Escape: () => { app.selected = null; render(); },
  };
  const action = mod ? (k.toLowerCase() === "z" ? undo : null) : keys[k.length === 1 ? k.toLowerCase() : k];
  if (!action) return;
  e.preventDefault();
  action();
});

window.addEventListener("resize", resize);

async function start() {
  try {
    app.session = await api("GET", "/api/session");
    resize();
    const m = /clip=(\d+)/.exec(location.hash);
    const c = m ? Math.min(Number(m[1]), app.session.clips.length - 1) : 0;
    await loadClip(c);
    status(`work is saved as you go in ${app.session.sidecar}`);
  } catch (e) {
    status(`cannot load the session: ${e.message}`, true);
  } finally {
    busy(-1);  // the page starts busy until the first clip is in
  }
}

start();
