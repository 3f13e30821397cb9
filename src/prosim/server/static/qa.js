// The action-tag QA tool: play each labelled tag with its agent highlighted, record a verdict per tag.
"use strict";

const qa = { info: null, sceneIndex: 0, scene: null, tags: [], current: -1, step: 0, playing: null, verdicts: {} };
const view = new MapView($("map"), { onDraw: drawOverlay });

function tagStep(t) { return qa.scene.current_index + Math.round(t / qa.scene.dt); }

function drawOverlay(ctx, v) {
  if (!qa.scene) return;
  const sc = qa.scene, tag = qa.tags[qa.current];
  const hi = tag ? sc.agents.ids.indexOf(tag.agent) : -1;
  const active = tag && qa.step >= tagStep(tag.t_start) && qa.step <= tagStep(tag.t_end);
  if (hi >= 0) {  // the tagged agent's path over the tag's time span
    const pts = [];
    for (let t = tagStep(tag.t_start); t <= Math.min(tagStep(tag.t_end), sc.num_steps - 1); t++) if (sc.agents.valid[hi][t]) pts.push(sc.agents.position[hi][t]);
    if (pts.length > 1) v.polyline(pts, "#ff9800", 4);
  }
  for (const a of agentsAt(sc.agents, qa.step)) {
    const [len, wid] = sc.agents.size[a.i];
    const isHi = a.i === hi;
    v.box(a.x, a.y, a.h, len, wid, isHi ? (active ? "#d62728" : "#1f77b4") : UNPROMPTED, isHi ? "#000" : "#303030", isHi ? 3 : 1);
    if (isHi || a.i === sc.sdc_index) {
      const [x, y] = v.toScreen(a.x, a.y);
      ctx.fillStyle = "#111"; ctx.font = "12px sans-serif";
      ctx.fillText(isHi ? `A_${a.i} ${tag.tag}` : "ego", x + 6, y - 6);
    }
  }
}

function redraw() {
  view.draw();
  const t = (qa.step - qa.scene.current_index) * qa.scene.dt;
  $("time-label").textContent = `t = ${t >= 0 ? "+" : ""}${t.toFixed(1)} s`;
  $("timeline").value = qa.step;
  const tag = qa.tags[qa.current];
  $("current-tag").textContent = tag ? `${tag.agent}: ${tag.tag} from ${tag.t_start} s to ${tag.t_end} s` + ((qa.step >= tagStep(tag.t_start) && qa.step <= tagStep(tag.t_end)) ? "  (active now)" : "") : "";
}

function setStatus(msg, err) { const s = $("status"); s.textContent = msg; s.className = err ? "err" : "muted"; }

function stop() { if (qa.playing) { clearInterval(qa.playing); qa.playing = null; } }

function playTag(k) {
  stop();
  qa.current = k;
  [...document.querySelectorAll("#tags tbody tr")].forEach((tr, j) => tr.classList.toggle("current", j === k));
  const tag = qa.tags[k];
  const i = qa.scene.agents.ids.indexOf(tag.agent);
  if (i >= 0 && qa.scene.agents.valid[i][qa.scene.current_index]) {
    const p = qa.scene.agents.position[i][qa.scene.current_index]; view.cx = p[0]; view.cy = p[1];
  }
  qa.step = Math.max(0, tagStep(tag.t_start) - 5);
  const end = Math.min(qa.scene.num_steps - 1, tagStep(tag.t_end) + 5);
  qa.playing = setInterval(() => { if (qa.step >= end) { stop(); return; } qa.step += 1; redraw(); }, 1000 * qa.scene.dt);
  redraw();
}

async function record(k, verdict) {
  const tag = qa.tags[k];
  try {
    await postJSON("/api/qa/verdicts", { scenario_id: qa.scene.scenario_id, agent: tag.agent, tag: tag.tag, t_start: tag.t_start, t_end: tag.t_end, verdict });
    qa.verdicts[k] = verdict;
    renderTags();
    await loadStats();
    setStatus(`recorded "${verdict}" for ${tag.agent} ${tag.tag}`);
  } catch (err) { setStatus(err.message, true); }
}

function cell(tr, text) {  // a <td> holding text (never parsed as HTML)
  const td = document.createElement("td");
  td.textContent = String(text);
  tr.appendChild(td);
  return td;
}

function renderTags() {
  const tb = $("tags").querySelector("tbody");
  tb.replaceChildren();
  qa.tags.forEach((tag, k) => {
    const tr = document.createElement("tr");
    if (k === qa.current) tr.classList.add("current");
    const i = qa.scene.agents.ids.indexOf(tag.agent);
    for (const text of [`A_${i} ${tag.agent}`, tag.tag, `${tag.t_start}\u2013${tag.t_end}`]) cell(tr, text);  // scene data: text only
    const td = document.createElement("td"); td.className = "verdicts";
    for (const v of qa.info.verdicts) {
      const b = document.createElement("button"); b.textContent = v; b.dataset.verdict = v;
      if (qa.verdicts[k] === v) b.classList.add("chosen");
      b.addEventListener("click", (e) => { e.stopPropagation(); record(k, v); });
      td.appendChild(b);
    }
    tr.appendChild(td);
    tr.addEventListener("click", () => playTag(k));
    tb.appendChild(tr);
  });
}

async function loadStats() {
  const s = await api("/api/qa/stats");
  const tb = $("stats").querySelector("tbody");
  tb.replaceChildren();
  for (const [tag, d] of Object.entries(s.per_tag)) {
    const tr = document.createElement("tr");
    for (const text of [tag, d.n, d.correct, `${(100 * d.accuracy).toFixed(0)}%`]) cell(tr, text);
    tb.appendChild(tr);
  }
  const tr = document.createElement("tr");
  cell(tr, "all").style.fontWeight = "bold";
  for (const text of [s.total, "", s.accuracy === null ? "-" : (100 * s.accuracy).toFixed(0) + "%"]) cell(tr, text);
  tb.appendChild(tr);
}

async function loadScene(i) {
  stop();
  qa.sceneIndex = i; qa.current = -1; qa.verdicts = {};
  setStatus("loading scene and labels ...");
  qa.scene = await api(`/api/scenes/${i}`);
  const labels = await api(`/api/scenes/${i}/labels`);
  qa.tags = [];
  for (const a of labels.agents) for (const t of a.actions || []) qa.tags.push({ agent: a.agent, tag: t.tag, t_start: t.t_start, t_end: t.t_end });
  const done = await api(`/api/qa/verdicts?scenario_id=${encodeURIComponent(qa.scene.scenario_id)}`);
  qa.tags.forEach((tag, k) => {
    const hit = done.filter((d) => d.agent === tag.agent && d.tag === tag.tag && Math.abs(d.t_start - tag.t_start) < 1e-6);
    if (hit.length) qa.verdicts[k] = hit[hit.length - 1].verdict;
  });
  qa.step = qa.scene.current_index;
  $("timeline").max = qa.scene.num_steps - 1;
  view.setScene(qa.scene);
  renderTags();
  await loadStats();
  setStatus(`${qa.scene.scenario_id}: ${qa.tags.length} tags`);
  document.body.dataset.ready = "1";
}

$("timeline").addEventListener("input", (e) => { stop(); qa.step = Number(e.target.value); redraw(); });
$("play").addEventListener("click", () => playTag(Math.max(0, qa.current)));
let panFrom = null;
$("map").addEventListener("mousedown", (e) => { panFrom = [e.offsetX, e.offsetY]; });
$("map").addEventListener("mousemove", (e) => { if (panFrom) { view.pan(e.offsetX - panFrom[0], e.offsetY - panFrom[1]); panFrom = [e.offsetX, e.offsetY]; } });
window.addEventListener("mouseup", () => { panFrom = null; });

async function init() {
  qa.info = await api("/api/info");
  await initScenePicker(loadScene);
}
window.prosimQA = { qa, playTag, record };
init().catch((err) => setStatus(err.message, true));
