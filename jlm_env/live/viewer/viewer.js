// jlm-env live view: the bodies of every tracking session, drawn in 3D on a 2D canvas (a perspective
// camera orbiting the first body; no library, nothing fetched). Feed: ws://<host>/watch (docs/live.md).
"use strict";
const canvas = document.getElementById("view");
const ctx = canvas.getContext("2d");
const statusEl = document.getElementById("status");
const infoEl = document.getElementById("info");
const bodies = new Map(); // session -> {joints, hands, frame, seen}
let parents = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19];
let names = [];
let frames = 0, floor = null, yaw = -0.6, pitch = 0.2, dist = 2.6, dragging = null;
const recent = [];

function side(j) {
  const n = names[j] || "";
  return n.startsWith("L_") ? "#4aa3ff" : n.startsWith("R_") ? "#ff6b5a" : "#e6e6e6";
}

function connect() {
  const ws = new WebSocket(`ws://${location.host}/watch`);
  ws.onopen = () => { statusEl.textContent = "connected, waiting for a tracked session"; document.body.dataset.status = "open"; };
  ws.onclose = () => { statusEl.textContent = "disconnected: retrying"; document.body.dataset.status = "closed"; setTimeout(connect, 1000); };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === "watching") { parents = m.parents; names = m.joints; return; }
    if (m.type !== "view") return;
    const now = performance.now();
    bodies.set(m.session, { joints: m.joints, hands: m.hands, frame: m.frame, seen: now });
    frames += 1;
    recent.push(now);
    while (recent.length && now - recent[0] > 1000) recent.shift();
    const low = Math.min(...m.joints.map((p) => p[2]));
    floor = floor === null ? low : Math.min(floor, low);
    document.body.dataset.frames = String(frames);
    document.body.dataset.session = String(m.session);
    document.body.dataset.head = m.joints[15].map((v) => v.toFixed(3)).join(",");
  };
}

function camera(target) {
  const cp = Math.cos(pitch), eye = [
    target[0] + dist * cp * Math.cos(yaw), target[1] + dist * cp * Math.sin(yaw), target[2] + dist * Math.sin(pitch)];
  const f = norm(sub(target, eye)), r = norm(cross(f, [0, 0, 1])), u = cross(r, f);
  const scale = 0.9 * Math.min(canvas.width, canvas.height);
  return (p) => {
    const d = sub(p, eye), z = dot(d, f);
    if (z < 0.05) return null;
    return [canvas.width / 2 + scale * dot(d, r) / z, canvas.height / 2 - scale * dot(d, u) / z, z];
  };
}
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = (a) => { const n = Math.hypot(...a) || 1; return [a[0] / n, a[1] / n, a[2] / n]; };

function draw() {
  canvas.width = canvas.clientWidth * devicePixelRatio;
  canvas.height = canvas.clientHeight * devicePixelRatio;
  ctx.fillStyle = "#15181d";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  const now = performance.now();
  for (const [s, b] of bodies) if (now - b.seen > 3000) bodies.delete(s);
  const first = bodies.values().next().value;
  const pelvis = first ? first.joints[0] : [0, 0, 1];
  const z0 = floor === null ? 0 : floor;
  const project = camera([pelvis[0], pelvis[1], z0 + 0.8]);
  const line = (a, b, color, width) => {
    const pa = project(a), pb = project(b);
    if (!pa || !pb) return;
    ctx.strokeStyle = color; ctx.lineWidth = width;
    ctx.beginPath(); ctx.moveTo(pa[0], pa[1]); ctx.lineTo(pb[0], pb[1]); ctx.stroke();
  };
  const cx = Math.round(pelvis[0]), cy = Math.round(pelvis[1]);
  for (let i = -4; i <= 4; i++) { // floor grid, 0.5 m
    line([cx + i / 2, cy - 2, z0], [cx + i / 2, cy + 2, z0], "#2c323a", 1 * devicePixelRatio);
    line([cx - 2, cy + i / 2, z0], [cx + 2, cy + i / 2, z0], "#2c323a", 1 * devicePixelRatio);
  }
  const info = [];
  for (const [s, b] of bodies) {
    const J = b.joints;
    line([J[0][0], J[0][1], z0], J[0], "#3a4048", 1 * devicePixelRatio); // pelvis shadow line
    for (let j = 1; j < J.length; j++) line(J[parents[j]], J[j], side(j), 5 * devicePixelRatio);
    for (let j = 0; j < J.length; j++) {
      const p = project(J[j]);
      if (!p) continue;
      const lost = (j === 20 && b.hands[0] !== "tracked") || (j === 21 && b.hands[1] !== "tracked");
      ctx.fillStyle = j === 15 || j === 20 || j === 21 ? (lost ? "#ffb000" : "#7CFC00") : "#cfd5dc";
      ctx.beginPath(); ctx.arc(p[0], p[1], (j === 15 ? 9 : 5) * devicePixelRatio * 2 / p[2], 0, 2 * Math.PI); ctx.fill();
    }
    info.push(`session ${s}: frame ${b.frame}, hands ${b.hands.join("/")}`);
  }
  if (bodies.size) statusEl.textContent = `${bodies.size} body${bodies.size > 1 ? "ies" : ""}, ${recent.length} bodies/s`;
  infoEl.innerHTML = info.join("<br>");
  requestAnimationFrame(draw);
}

canvas.addEventListener("mousedown", (e) => { dragging = [e.clientX, e.clientY]; });
window.addEventListener("mouseup", () => { dragging = null; });
window.addEventListener("mousemove", (e) => {
  if (!dragging) return;
  yaw -= (e.clientX - dragging[0]) * 0.01;
  pitch = Math.max(-0.2, Math.min(1.4, pitch + (e.clientY - dragging[1]) * 0.01));
  dragging = [e.clientX, e.clientY];
});
canvas.addEventListener("wheel", (e) => { dist = Math.max(1, Math.min(15, dist * Math.exp(e.deltaY * 0.001))); e.preventDefault(); });
connect();
requestAnimationFrame(draw);
