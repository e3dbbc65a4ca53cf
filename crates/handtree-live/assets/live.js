// handtree live: draws the frames the server streams over a WebSocket. No dependencies; the
// 3D view is a small orthographic renderer on a 2D canvas.
"use strict";
const FINGER_COLOURS = ["#ff6b6b", "#ffd23f", "#3bceac", "#4d96ff", "#c77dff"];
const PALM_COLOUR = "#e8e8e8";
let hello = null;
let latest = null;
let shown = 0;
const drawTimes = [];
let yaw = 0.6, pitch = -0.3;

const $ = (id) => document.getElementById(id);
const colourOf = (j) => {
  const f = hello && hello.fingers[j];
  return f >= 0 ? FINGER_COLOURS[f % FINGER_COLOURS.length] : PALM_COLOUR;
};

function grey(ctx, bytes, offset, w, h, tint) {
  const img = ctx.createImageData(w, h);
  for (let i = 0; i < w * h; i++) {
    const g = bytes[offset + i];
    img.data[4 * i] = g === 0 ? tint[0] : g;
    img.data[4 * i + 1] = g === 0 ? tint[1] : g;
    img.data[4 * i + 2] = g === 0 ? tint[2] : g;
    img.data[4 * i + 3] = 255;
  }
  ctx.putImageData(img, 0, 0);
}

function skeleton(ctx, points, scale) {
  if (!hello) return;
  ctx.lineWidth = 2;
  for (const [a, b] of hello.bones) {
    ctx.strokeStyle = colourOf(b);
    ctx.beginPath();
    ctx.moveTo(points[a][0] * scale, points[a][1] * scale);
    ctx.lineTo(points[b][0] * scale, points[b][1] * scale);
    ctx.stroke();
  }
  points.forEach((p, j) => {
    ctx.fillStyle = colourOf(j);
    ctx.beginPath();
    ctx.arc(p[0] * scale, p[1] * scale, 3, 0, 2 * Math.PI);
    ctx.fill();
  });
}

function draw3d(h) {
  const c = $("view3d"), ctx = c.getContext("2d");
  ctx.fillStyle = "#0b0e15";
  ctx.fillRect(0, 0, c.width, c.height);
  if (!h.joints_3d.length) return;
  const cy = Math.cos(yaw), sy = Math.sin(yaw), cp = Math.cos(pitch), sp = Math.sin(pitch);
  // Camera frame to view: turn about y (yaw), then about x (pitch); y drawn downwards.
  const projected = h.joints_3d.map(([x, y, z]) => {
    const x1 = cy * x + sy * z, z1 = -sy * x + cy * z;
    const y2 = cp * y - sp * z1, z2 = sp * y + cp * z1;
    return [c.width / 2 + x1 * 1.4, c.height / 2 - y2 * 1.4, z2];
  });
  skeleton(ctx, projected, 1);
}

function render() {
  requestAnimationFrame(render);
  if (!latest) return;
  const { h, bytes, offset } = latest;
  latest = null;
  const [pw, ph, step] = h.preview;
  const depth = $("depth"), dctx = depth.getContext("2d");
  if (depth.width !== pw || depth.height !== ph) { depth.width = pw; depth.height = ph; }
  grey(dctx, bytes, offset, pw, ph, [16, 20, 34]);
  if (h.crop_box.length) {
    dctx.strokeStyle = "#3bceac";
    dctx.lineWidth = 1.5;
    dctx.beginPath();
    h.crop_box.forEach(([u, v], i) => (i ? dctx.lineTo(u / step, v / step) : dctx.moveTo(u / step, v / step)));
    dctx.closePath();
    dctx.stroke();
  }
  const crop = $("crop"), cctx = crop.getContext("2d");
  cctx.fillStyle = "#0b0e15";
  cctx.fillRect(0, 0, crop.width, crop.height);
  if (h.crop_size) {
    const s = h.crop_size;
    const tile = document.createElement("canvas");
    tile.width = s; tile.height = s;
    grey(tile.getContext("2d"), bytes, offset + pw * ph, s, s, [12, 16, 38]);
    cctx.imageSmoothingEnabled = false;
    cctx.drawImage(tile, 0, 0, crop.width, crop.height);
    skeleton(cctx, h.joints_2d, crop.width / s);
  }
  draw3d(h);
  const state = $("state");
  state.textContent = h.state;
  state.className = h.state === "no hand" ? "nohand" : "";
  $("fps").textContent = h.fps.toFixed(1);
  for (const k of ["read_ms", "localise_ms", "infer_ms", "send_ms", "total_ms"]) $(k).textContent = h.stages[k].toFixed(2);
  for (const k of ["dropped", "skipped", "unreadable"]) $(k).textContent = h[k];
  $("error").textContent = h.mean_error_mm == null ? "" : `mean error ${h.mean_error_mm.toFixed(1)} mm`;
  shown++;
  const now = performance.now();
  drawTimes.push(now);
  while (drawTimes.length && now - drawTimes[0] > 1000) drawTimes.shift();
  $("shown").textContent = shown;
  $("pagefps").textContent = pageFps().toFixed(1);
}

function pageFps() {
  const span = drawTimes.length < 2 ? 0 : (drawTimes[drawTimes.length - 1] - drawTimes[0]) / 1000;
  return span > 0 ? (drawTimes.length - 1) / span : 0; // a clock that stood still (virtual time) reads 0
}

function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  ws.onmessage = (e) => {
    if (typeof e.data === "string") {
      hello = JSON.parse(e.data);
      $("source").textContent = `${hello.source} · ${hello.model} · ${hello.engine}`;
      return;
    }
    const bytes = new Uint8Array(e.data);
    const n = new DataView(e.data).getUint32(0, true);
    const h = JSON.parse(new TextDecoder().decode(bytes.subarray(4, 4 + n)));
    latest = { h, bytes, offset: 4 + n }; // a newer frame replaces one not yet drawn
  };
  ws.onclose = () => { $("state").textContent = "disconnected"; setTimeout(connect, 1000); };
}

const v3 = $("view3d");
let drag = null;
v3.addEventListener("pointerdown", (e) => { drag = [e.clientX, e.clientY]; v3.setPointerCapture(e.pointerId); });
v3.addEventListener("pointermove", (e) => {
  if (!drag) return;
  yaw += (e.clientX - drag[0]) * 0.01;
  pitch += (e.clientY - drag[1]) * 0.01;
  drag = [e.clientX, e.clientY];
});
v3.addEventListener("pointerup", () => { drag = null; });

// The page tells the server what it drew, for the session's summary (one id per page load).
const pageId = Math.floor(Math.random() * 2 ** 48);
setInterval(() => {
  fetch("/page-stats", { method: "POST", body: JSON.stringify({ id: pageId, shown, fps: pageFps() }) }).catch(() => {});
}, 250);

connect();
requestAnimationFrame(render);
