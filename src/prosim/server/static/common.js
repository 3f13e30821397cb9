// Shared by the editor and the QA page: fetch helpers and a pannable, zoomable canvas map view.
// World coordinates are the scene frame (metres, y up); the canvas has y down.
"use strict";

const PROMPT_COLORS = ["#1f77b4", "#d62728", "#9467bd", "#ff7f0e", "#e377c2", "#17becf", "#8c564b", "#bcbd22"];
const UNPROMPTED = "#2ca02c";
const $ = (id) => document.getElementById(id);

/** Fill the #scene-select picker, load the scene named by ?scene= (default 0) and reload on change. */
async function initScenePicker(loadScene) {
  const scenes = await api("/api/scenes?limit=1000");
  for (const s of scenes) { const o = document.createElement("option"); o.value = s.index; o.textContent = `${s.index}: ${s.scenario_id}`; $("scene-select").appendChild(o); }
  $("scene-select").addEventListener("change", (e) => loadScene(Number(e.target.value)));
  const start = Number(new URLSearchParams(location.search).get("scene") || 0);
  $("scene-select").value = String(start);
  await loadScene(start);
}

async function api(path, options) {
  const res = await fetch(path, options);
  const type = res.headers.get("content-type") || "";
  const body = type.includes("json") ? await res.json() : await res.text();
  if (!res.ok) {
    const msg = body && body.detail ? (typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail)) : String(body);
    throw new Error(`${res.status}: ${msg}`);
  }
  return body;
}

function postJSON(path, data) {
  return api(path, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(data) });
}

class MapView {
  // canvas: the element; opts.onDraw(ctx, view) draws overlays after the map.
  constructor(canvas, opts) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.opts = opts || {};
    this.scene = null;
    this.cx = 0; this.cy = 0; this.scale = 4; // pixels per metre
    canvas.addEventListener("wheel", (e) => {
      e.preventDefault();
      const [wx, wy] = this.toWorld(e.offsetX, e.offsetY);
      const f = Math.exp(-e.deltaY * 0.0015);
      this.scale = Math.min(80, Math.max(0.2, this.scale * f));
      const [sx, sy] = this.toScreen(wx, wy); // keep the point under the cursor fixed
      this.cx += (sx - e.offsetX) / this.scale;
      this.cy -= (sy - e.offsetY) / this.scale;
      this.draw();
    }, { passive: false });
  }
  setScene(scene) {
    this.scene = scene;
    const ci = scene.current_index, sdc = scene.sdc_index;
    const p = scene.agents.position[sdc][ci];
    this.cx = p[0]; this.cy = p[1];
    this.scale = Math.min(this.canvas.width, this.canvas.height) / 120;
    this.draw();
  }
  toScreen(x, y) {
    return [(x - this.cx) * this.scale + this.canvas.width / 2, this.canvas.height / 2 - (y - this.cy) * this.scale];
  }
  toWorld(sx, sy) {
    return [(sx - this.canvas.width / 2) / this.scale + this.cx, (this.canvas.height / 2 - sy) / this.scale + this.cy];
  }
  pan(dxPix, dyPix) { this.cx -= dxPix / this.scale; this.cy += dyPix / this.scale; this.draw(); }
  polyline(pts, color, width, dash) {
    const c = this.ctx;
    c.beginPath();
    pts.forEach((p, i) => { const [x, y] = this.toScreen(p[0], p[1]); if (i) c.lineTo(x, y); else c.moveTo(x, y); });
    c.strokeStyle = color; c.lineWidth = width; c.setLineDash(dash || []); c.stroke(); c.setLineDash([]);
  }
  drawMap() {
    const c = this.ctx;
    c.fillStyle = "#f4f4f4"; c.fillRect(0, 0, this.canvas.width, this.canvas.height);
    if (!this.scene) return;
    for (const f of this.scene.map) {
      if (f.kind === "crosswalk" || f.kind === "speed_bump" || f.kind === "driveway") {
        c.beginPath();
        f.points.forEach((p, i) => { const [x, y] = this.toScreen(p[0], p[1]); if (i) c.lineTo(x, y); else c.moveTo(x, y); });
        c.closePath(); c.fillStyle = f.kind === "crosswalk" ? "#c8c8ff" : "#e0e0e0"; c.fill();
      }
    }
    for (const f of this.scene.map) {
      if (f.kind === "lane") this.polyline(f.points, "#b0b0b0", 1);
      else if (f.kind === "road_edge") this.polyline(f.points, "#202020", 1.6);
      else if (f.kind === "road_line") this.polyline(f.points, f.subtype >= 4 ? "#d4a000" : "#8a8a8a", 1, [6, 4]);
      else if (f.kind === "stop_sign") {
        const [x, y] = this.toScreen(f.points[0][0], f.points[0][1]);
        c.fillStyle = "#c00000"; c.beginPath(); c.arc(x, y, 4, 0, 2 * Math.PI); c.fill();
      }
    }
  }
  box(x, y, h, len, wid, fill, stroke, lw) {
    const c = this.ctx, cs = Math.cos(h), sn = Math.sin(h);
    const pts = [[1, 1], [-1, 1], [-1, -1], [1, -1]].map(([a, b]) => {
      const lx = a * len / 2, ly = b * wid / 2;
      return this.toScreen(x + lx * cs - ly * sn, y + lx * sn + ly * cs);
    });
    c.beginPath(); pts.forEach(([px, py], i) => (i ? c.lineTo(px, py) : c.moveTo(px, py))); c.closePath();
    c.fillStyle = fill; c.fill(); c.strokeStyle = stroke; c.lineWidth = lw || 1; c.stroke();
  }
  draw() {
    this.drawMap();
    if (this.opts.onDraw) this.opts.onDraw(this.ctx, this);
  }
}

// Agent poses at timeline step `step` (0 .. num_steps-1 over log history + simulated future).
// traj: {position [A][T][2], heading [A][T], valid [A][T]} (full timeline per scene agent).
function agentsAt(traj, step) {
  const out = [];
  for (let i = 0; i < traj.position.length; i++) {
    if (step < traj.valid[i].length && traj.valid[i][step]) out.push({ i, x: traj.position[i][step][0], y: traj.position[i][step][1], h: traj.heading[i][step] });
  }
  return out;
}
