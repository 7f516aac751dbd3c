// bootstap label: drawing one frame of the clip with its points (app.js owns the state). A point is a
// circle in its state's colour (a square on its keyframes), dashed where it is occluded; the selected
// one has a ring and its track over the nearby frames.
"use strict";

const COLORS = { proposed: "#ffb000", corrected: "#00c8ff", accepted: "#3ddc84" };
const TRAIL = 12;  // frames of the selected point's track drawn before and after this one

function positionOf(app, p) {
  if (app.drag && app.drag.kind === "point" && app.drag.id === p.id && app.drag.moved) return [app.drag.x, app.drag.y];
  return p.track[app.t];
}

function paint(app, ctx, canvas) {
  const clip = app.clip;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.fillStyle = "#0d0e11";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  if (!clip) return;
  const v = app.view;
  const img = app.images[app.c] && app.images[app.c][app.t];
  ctx.imageSmoothingEnabled = v.zoom < 3;
  if (img && img.complete && img.naturalWidth) {
    ctx.drawImage(img, v.panX, v.panY, clip.width * v.zoom, clip.height * v.zoom);
  } else {
    ctx.strokeStyle = "#444";
    ctx.strokeRect(v.panX, v.panY, clip.width * v.zoom, clip.height * v.zoom);
  }
  const sel = clip.points.find((p) => p.id === app.selected);
  if (sel) drawTrail(app, ctx, sel);
  for (const p of clip.points) drawPoint(app, ctx, p, p.id === app.selected);
}

function drawTrail(app, ctx, p) {
  ctx.beginPath();
  const lo = Math.max(0, app.t - TRAIL), hi = Math.min(app.clip.frames - 1, app.t + TRAIL);
  for (let t = lo; t <= hi; t++) {
    const [sx, sy] = app.toScreen(...p.track[t]);
    if (t === lo) ctx.moveTo(sx, sy); else ctx.lineTo(sx, sy);
  }
  ctx.strokeStyle = "rgba(0,0,0,0.6)";  // a dark edge under the light line: visible on any image
  ctx.lineWidth = 3.5;
  ctx.stroke();
  ctx.strokeStyle = "rgba(255,255,255,0.8)";
  ctx.lineWidth = 1.5;
  ctx.stroke();
  for (const [t, x, y] of p.keyframes) {
    if (t < lo || t > hi || t === app.t) continue;
    const [sx, sy] = app.toScreen(x, y);
    ctx.fillStyle = "rgba(255,255,255,0.8)";
    ctx.fillRect(sx - 2, sy - 2, 4, 4);
  }
}

function drawPoint(app, ctx, p, selected) {
  const [x, y] = positionOf(app, p);
  const [sx, sy] = app.toScreen(x, y);
  const color = COLORS[p.state];
  const visible = p.visible[app.t];
  const key = p.keyframes.some(([t]) => t === app.t);
  const r = selected ? 7 : 5;
  ctx.fillStyle = color;
  ctx.beginPath();
  if (key) ctx.rect(sx - r, sy - r, 2 * r, 2 * r); else ctx.arc(sx, sy, r, 0, 2 * Math.PI);
  if (visible) { ctx.globalAlpha = 0.35; ctx.fill(); ctx.globalAlpha = 1; }
  ctx.strokeStyle = "rgba(0,0,0,0.75)";  // dark edge first, then the state's colour (dashed: occluded here)
  ctx.lineWidth = 4;
  ctx.stroke();
  ctx.setLineDash(visible ? [] : [4, 3]);
  ctx.strokeStyle = color;
  ctx.lineWidth = 2;
  ctx.stroke();
  ctx.setLineDash([]);
  ctx.beginPath();
  ctx.arc(sx, sy, 1.5, 0, 2 * Math.PI);
  ctx.fill();
  if (selected) {
    ctx.strokeStyle = "#fff";
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    ctx.arc(sx, sy, r + 4, 0, 2 * Math.PI);
    ctx.stroke();
  }
  ctx.font = "bold 12px ui-monospace, monospace";
  ctx.lineWidth = 3;
  ctx.strokeStyle = "rgba(0,0,0,0.8)";
  ctx.strokeText(String(p.id), sx + r + 3, sy - r - 1);
  ctx.fillStyle = "#fff";
  ctx.fillText(String(p.id), sx + r + 3, sy - r - 1);
}
