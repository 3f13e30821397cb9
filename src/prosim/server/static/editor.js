// The prompt editor: select agents, click goals, drag sketches, add tags, type text, run, play, export;
// pause a rollout at a re-plan time, edit the prompts from there on (a prompt schedule entry) and continue.
"use strict";

const MAX_SKETCH = 16;
const state = {
  info: null, sceneIndex: 0, scene: null, mode: "select", selected: null, step: 0,
  prompts: {},        // agent index -> {goal: {x, y, t}, sketch: [[x, y], ...], actions: [{tag, t_start, t_end}]}
  text: "", rollout: null, traj: null, playing: null, drag: null, lastPrompts: null,
  editAt: null,       // null: editing the start prompts; else seconds after the current step of the change
  changes: {},        // seconds -> {agent index -> prompts as in .prompts, times after the change}
};
const canvas = $("map");
const view = new MapView(canvas, { onDraw: drawOverlay });

function colorOf(i) {
  const keys = promptedAgents();
  const k = keys.indexOf(i);
  return k < 0 ? UNPROMPTED : PROMPT_COLORS[k % PROMPT_COLORS.length];
}

function textAgents() {
  const out = new Set();
  const re = /<A_?(\d+)>|<ego>/g;
  let m;
  while ((m = re.exec(state.text)) !== null) out.add(m[1] === undefined ? state.scene.sdc_index : Number(m[1]));
  return out;
}

function promptedAgents() {
  const s = new Set(Object.keys(state.prompts).map(Number).filter((i) => hasPrompt(state.prompts[i])));
  if (state.scene) textAgents().forEach((i) => s.add(i));
  return [...s].sort((a, b) => a - b);
}

function hasPrompt(p) { return p && (p.goal || (p.sketch && p.sketch.length) || (p.actions && p.actions.length)); }

function agentEntries(set, keepEmpty) {
  const agents = [];
  for (const i of Object.keys(set).map(Number).sort((a, b) => a - b)) {
    const p = set[i];
    if (!hasPrompt(p) && !keepEmpty) continue;
    const a = { agent: state.scene.agents.ids[i] };
    if (p.goal) a.goal = p.goal;
    if (p.sketch && p.sketch.length) a.sketch = { points: p.sketch };
    if (p.actions && p.actions.length) a.actions = p.actions;
    agents.push(a);
  }
  return agents;
}

function buildPrompts() {
  const out = { version: "1.0", scenario_id: state.scene.scenario_id, agents: agentEntries(state.prompts, false), interactions: [], text: state.text.trim() || null };
  // a change entry replaces the agent's prompts from its time on (an agent cleared there has none)
  const schedule = Object.keys(state.changes).map(Number).sort((a, b) => a - b)
    .map((at) => ({ at, mode: "replace", agents: agentEntries(state.changes[at.toFixed(1)], true) }))
    .filter((e) => e.agents.length);
  if (schedule.length) out.schedule = schedule;
  return out;
}

function timeline() { return state.traj || state.scene.agents; }

function drawOverlay(ctx, v) {
  if (!state.scene) return;
  const sc = state.scene;
  if (state.drag && state.drag.kind === "sketch") {
    for (const q of state.drag.points) {
      const [x, y] = v.toScreen(q[0], q[1]);
      ctx.fillStyle = "#555"; ctx.fillRect(x - 1.5, y - 1.5, 3, 3);
    }
  }
  const traj = timeline();
  const lo = Math.max(0, state.step - 30);
  for (const a of agentsAt(traj, state.step)) {  // trails
    const pts = [];
    for (let t = lo; t <= state.step; t++) if (traj.valid[a.i][t]) pts.push(traj.position[a.i][t]);
    if (pts.length > 1) v.polyline(pts, colorOf(a.i), 1);
  }
  const prompted = new Set(promptedAgents());
  for (const a of agentsAt(traj, state.step)) {
    const [len, wid] = sc.agents.size[a.i];
    const sel = a.i === state.selected;
    v.box(a.x, a.y, a.h, len, wid, colorOf(a.i), sel ? "#000" : (a.i === sc.sdc_index ? "#000" : "#303030"), sel ? 3 : 1);
  }
  // prompts on top of the boxes: goal crosses, sketch dots
  const sets = [state.prompts, ...Object.values(state.changes)];
  for (const [set, i] of sets.flatMap((set) => Object.keys(set).map((i) => [set, Number(i)]))) {
    const p = set[i], col = colorOf(i);
    if (p.sketch) for (const q of p.sketch) {
      const [x, y] = v.toScreen(q[0], q[1]);
      ctx.fillStyle = col; ctx.beginPath(); ctx.arc(x, y, 3, 0, 2 * Math.PI); ctx.fill();
    }
    if (p.goal) {
      const [x, y] = v.toScreen(p.goal.x, p.goal.y);
      ctx.beginPath();
      ctx.moveTo(x - 7, y - 7); ctx.lineTo(x + 7, y + 7); ctx.moveTo(x + 7, y - 7); ctx.lineTo(x - 7, y + 7);
      ctx.strokeStyle = "#fff"; ctx.lineWidth = 6; ctx.stroke();  // halo, visible over a box of the same colour
      ctx.strokeStyle = col; ctx.lineWidth = 3; ctx.stroke();
    }
  }
  for (const a of agentsAt(traj, state.step)) {
    const sel = a.i === state.selected;
    if (prompted.has(a.i) || sel || a.i === sc.sdc_index || v.scale > 6) {
      const [x, y] = v.toScreen(a.x, a.y);
      ctx.fillStyle = "#111"; ctx.font = "11px sans-serif";
      ctx.fillText(a.i === sc.sdc_index ? `ego (A_${a.i})` : `A_${a.i}`, x + 6, y - 6);
    }
  }
}

function redraw() {
  view.draw();
  const t = (state.step - state.scene.current_index) * state.scene.dt;
  $("time-label").textContent = `t = ${t >= 0 ? "+" : ""}${t.toFixed(1)} s`;
  $("timeline").value = state.step;
}

function renderPromptList() {
  const ul = $("prompt-list");
  ul.replaceChildren();
  for (const i of Object.keys(state.prompts).map(Number).sort((a, b) => a - b)) {
    const p = state.prompts[i];
    if (!hasPrompt(p)) continue;
    const li = document.createElement("li");
    li.style.color = colorOf(i);
    const parts = [];
    if (p.goal) parts.push(`goal (${p.goal.x.toFixed(1)}, ${p.goal.y.toFixed(1)}) @ ${p.goal.t}s`);
    if (p.sketch && p.sketch.length) parts.push(`sketch ${p.sketch.length} pts`);
    (p.actions || []).forEach((a) => parts.push(`${a.tag} ${a.t_start}-${a.t_end}s`));
    li.textContent = `A_${i} (${state.scene.agents.ids[i]}): ${parts.join("; ")}`;
    ul.appendChild(li);
  }
  if (state.text.trim()) { const li = document.createElement("li"); li.textContent = `text: ${state.text.trim()}`; ul.appendChild(li); }
  for (const key of Object.keys(state.changes).sort((a, b) => Number(a) - Number(b))) {
    for (const i of Object.keys(state.changes[key]).map(Number).sort((a, b) => a - b)) {
      const p = state.changes[key][i], parts = [];
      if (p.goal) parts.push(`goal (${p.goal.x.toFixed(1)}, ${p.goal.y.toFixed(1)}) @ +${p.goal.t}s`);
      if (p.sketch && p.sketch.length) parts.push(`sketch ${p.sketch.length} pts`);
      (p.actions || []).forEach((a) => parts.push(`${a.tag} +${a.t_start}-${a.t_end}s`));
      const li = document.createElement("li");
      li.className = "change"; li.style.color = colorOf(i);
      li.textContent = `from ${key} s: A_${i} (${state.scene.agents.ids[i]}): ${parts.join("; ") || "no prompts"}`;
      ul.appendChild(li);
    }
  }
}

function setStatus(msg, err) { const s = $("status"); s.textContent = msg; s.className = err ? "err" : "muted"; }

function selectAgent(i) { state.selected = i; $("selected").textContent = i === null ? "none" : `A_${i} (${state.scene.agents.ids[i]})`; redraw(); }

function agentAtScreen(sx, sy) {
  const [wx, wy] = view.toWorld(sx, sy);
  let best = null, bestD = Math.max(2.5, 8 / view.scale);
  for (const a of agentsAt(timeline(), state.step)) {
    const d = Math.hypot(a.x - wx, a.y - wy);
    if (d < bestD) { best = a.i; bestD = d; }
  }
  return best;
}

function resample(points, n) {  // evenly spaced along the drawn path, at most n points
  if (points.length <= 1) return points;
  const cum = [0];
  for (let k = 1; k < points.length; k++) cum.push(cum[k - 1] + Math.hypot(points[k][0] - points[k - 1][0], points[k][1] - points[k - 1][1]));
  const total = cum[cum.length - 1];
  const count = Math.min(n, Math.max(2, Math.round(total / 2)));
  const out = [];
  for (let j = 0; j < count; j++) {
    const s = total * j / (count - 1);
    let k = 1; while (k < cum.length - 1 && cum[k] < s) k++;
    const f = cum[k] === cum[k - 1] ? 0 : (s - cum[k - 1]) / (cum[k] - cum[k - 1]);
    out.push([+(points[k - 1][0] + f * (points[k][0] - points[k - 1][0])).toFixed(2), +(points[k - 1][1] + f * (points[k][1] - points[k - 1][1])).toFixed(2)]);
  }
  return out;
}

function editing() {  // the prompt set being edited: the start prompts or the change at state.editAt
  if (state.editAt === null) return state.prompts;
  const key = state.editAt.toFixed(1);
  if (!state.changes[key]) state.changes[key] = {};
  return state.changes[key];
}
function promptOf(i) { const set = editing(); if (!set[i]) set[i] = { actions: [] }; return set[i]; }

// ------------------------------------------------------------------ mouse
canvas.addEventListener("contextmenu", (e) => e.preventDefault());
canvas.addEventListener("mousedown", (e) => {
  const pan = e.button === 2 || e.button === 1 || e.shiftKey;
  if (pan) { state.drag = { kind: "pan", x: e.offsetX, y: e.offsetY }; return; }
  if (state.mode === "sketch" && state.selected !== null) {
    state.drag = { kind: "sketch", points: [view.toWorld(e.offsetX, e.offsetY)] };
  } else {
    state.drag = { kind: "click", x: e.offsetX, y: e.offsetY, x0: e.offsetX, y0: e.offsetY, moved: false };
  }
});
canvas.addEventListener("mousemove", (e) => {
  const d = state.drag;
  if (!d) return;
  if (d.kind === "pan" || (d.kind === "click" && state.mode === "select")) {
    if (d.kind === "click" && Math.hypot(e.offsetX - d.x0, e.offsetY - d.y0) < 4) return;
    view.pan(e.offsetX - d.x, e.offsetY - d.y); d.x = e.offsetX; d.y = e.offsetY; d.moved = true;
  } else if (d.kind === "sketch") {
    d.points.push(view.toWorld(e.offsetX, e.offsetY)); redraw();
  }
});
window.addEventListener("mouseup", (e) => {
  const d = state.drag;
  state.drag = null;
  if (!d || !state.scene) return;
  if (d.kind === "sketch") {
    if (d.points.length >= 2) {
      promptOf(state.selected).sketch = resample(d.points, MAX_SKETCH);
      renderPromptList();
    }
    redraw();
  } else if (d.kind === "click" && !d.moved && e.target === canvas) {
    if (state.mode === "goal") {
      if (state.selected === null) { setStatus("select an agent first", true); return; }
      const [x, y] = view.toWorld(e.offsetX, e.offsetY);
      promptOf(state.selected).goal = { x: +x.toFixed(2), y: +y.toFixed(2), t: Number($("goal-t").value) };
      renderPromptList(); redraw();
    } else {
      selectAgent(agentAtScreen(e.offsetX, e.offsetY));
    }
  }
});

document.querySelectorAll("button.mode").forEach((b) => b.addEventListener("click", () => {
  state.mode = b.dataset.mode;
  document.querySelectorAll("button.mode").forEach((x) => x.classList.toggle("active", x === b));
}));

$("clear-agent").addEventListener("click", () => { if (state.selected !== null) { delete editing()[state.selected]; renderPromptList(); redraw(); } });

$("add-tag").addEventListener("click", () => {
  if (state.selected === null) { setStatus("select an agent first", true); return; }
  const t0 = Number($("tag-start").value), t1 = Number($("tag-end").value);
  if (!(t1 >= t0)) { setStatus("the tag's end must not be before its start", true); return; }
  promptOf(state.selected).actions.push({ tag: $("tag-type").value, t_start: t0, t_end: t1 });
  renderPromptList(); redraw();
});

// ------------------------------------------------------------------ text with <A_i> autocomplete
const ta = $("text"), ac = $("autocomplete");
let acItems = [], acActive = 0;
function acQuery() {
  const upto = ta.value.slice(0, ta.selectionStart);
  const m = /<(A_?\d*|e|eg|ego)?$/.exec(upto);
  return m ? { start: upto.length - m[0].length, typed: m[0] } : null;
}
function acUpdate() {
  state.text = ta.value;
  const q = acQuery();
  if (!q || !state.scene) { ac.hidden = true; renderPromptList(); redraw(); return; }
  const sc = state.scene, ci = sc.current_index;
  const items = [{ token: "<ego>", label: `<ego>  SDC (${sc.agents.ids[sc.sdc_index]})` }];
  for (let i = 0; i < sc.agents.ids.length; i++) {
    if (!sc.agents.valid[i][ci]) continue;
    items.push({ token: `<A_${i}>`, label: `<A_${i}>  ${sc.agents.types[i]} ${sc.agents.ids[i]}` });
  }
  const typed = q.typed.replace("_", "");
  acItems = items.filter((it) => it.token.replace("_", "").startsWith(typed)).slice(0, 50);
  acActive = 0;
  ac.replaceChildren();
  acItems.forEach((it, k) => {
    const li = document.createElement("li"); li.textContent = it.label; li.dataset.token = it.token;
    if (k === 0) li.classList.add("active");
    li.addEventListener("mousedown", (e) => { e.preventDefault(); acInsert(it.token); });
    ac.appendChild(li);
  });
  ac.hidden = acItems.length === 0;
  renderPromptList(); redraw();
}
function acInsert(token) {
  const q = acQuery();
  if (!q) return;
  const before = ta.value.slice(0, q.start), after = ta.value.slice(ta.selectionStart);
  ta.value = before + token + after;
  const pos = before.length + token.length;
  ta.setSelectionRange(pos, pos);
  ac.hidden = true;
  state.text = ta.value; renderPromptList(); redraw();
}
ta.addEventListener("input", acUpdate);
ta.addEventListener("keydown", (e) => {
  if (ac.hidden || !acItems.length) return;
  if (e.key === "ArrowDown" || e.key === "ArrowUp") {
    e.preventDefault();
    acActive = (acActive + (e.key === "ArrowDown" ? 1 : acItems.length - 1)) % acItems.length;
    [...ac.children].forEach((li, k) => li.classList.toggle("active", k === acActive));
  } else if (e.key === "Enter" || e.key === "Tab") {
    e.preventDefault(); acInsert(acItems[acActive].token);
  } else if (e.key === "Escape") { ac.hidden = true; }
});
ta.addEventListener("blur", () => { ac.hidden = true; });

// ------------------------------------------------------------------ run, timeline, export
async function runRollout(startStep) {
  const prompts = buildPrompts();
  const body = { prompts: prompts.agents.length || prompts.text || prompts.schedule ? prompts : null, seed: Number($("seed").value) || 0, num_rollouts: 1 };
  setStatus("running closed-loop rollout ...");
  $("run").disabled = true; $("continue").disabled = true;
  try {
    const r = await postJSON(`/api/scenes/${state.sceneIndex}/rollout`, body);
    state.rollout = r; state.lastPrompts = body.prompts;
    // full timeline: log up to the current step, then the simulated future (rollout 0)
    const sc = state.scene, ci = sc.current_index, T = r.position[0][0].length;
    const A = sc.agents.ids.length;
    const traj = { position: [], heading: [], valid: [] };
    for (let i = 0; i < A; i++) {
      traj.position.push(sc.agents.position[i].slice(0, ci + 1).concat(Array.from({ length: T }, (_, t) => sc.agents.position[i][Math.min(ci + 1 + t, sc.num_steps - 1)])));
      traj.heading.push(sc.agents.heading[i].slice(0, ci + 1).concat(Array.from({ length: T }, (_, t) => sc.agents.heading[i][Math.min(ci + 1 + t, sc.num_steps - 1)])));
      traj.valid.push(sc.agents.valid[i].slice(0, ci + 1).concat(Array.from({ length: T }, (_, t) => ci + 1 + t < sc.num_steps && sc.agents.valid[i][ci + 1 + t])));
    }
    r.agent_index.forEach((ai, slot) => {
      if (ai < 0) return;
      for (let t = 0; t < T; t++) {
        traj.position[ai][ci + 1 + t] = r.position[0][slot][t];
        traj.heading[ai][ci + 1 + t] = r.heading[0][slot][t];
        traj.valid[ai][ci + 1 + t] = r.valid[0][slot][t];
      }
    });
    state.traj = traj;
    $("timeline").max = ci + T;
    state.step = startStep === undefined ? ci : startStep;
    $("play").disabled = false; $("pause-edit").disabled = false;
    const link = $("export-video");
    link.href = r.video_url; link.classList.remove("disabled");
    setStatus(`rollout ready in ${r.seconds.toFixed(1)} s (${r.policy})` + textReadingNote(r.text_reading));
    document.body.dataset.rollout = r.rollout_id;
    redraw();
  } catch (err) {
    setStatus(err.message, true);
  } finally {
    $("run").disabled = false; $("continue").disabled = state.editAt === null;
  }
}
$("run").addEventListener("click", () => runRollout());

// ------------------------------------------------------------------ pause at t, edit, continue
function replanStep() { return state.info.replan_every || 10; }
function setEditAt(at) {
  state.editAt = at;
  $("edit-at").textContent = at === null ? "editing the prompts at the start"
    : `editing the prompts from t = +${at.toFixed(1)} s (times after the change); continue re-runs from there`;
  $("continue").disabled = at === null; $("edit-start").disabled = at === null;
  renderPromptList(); redraw();
}
$("pause-edit").addEventListener("click", () => {
  if (state.playing) $("play").click();
  const sc = state.scene, ci = sc.current_index, k = replanStep();
  // the change takes effect at a re-plan: the next one at or after the shown step (never the start)
  let steps = Math.max(k, Math.ceil((state.step - ci) / k) * k);
  const last = Number($("timeline").max) - ci - 1;
  if (steps > last) steps = Math.floor(last / k) * k;
  if (steps < k) { setStatus("the rollout is too short to change prompts during it", true); return; }
  state.step = ci + steps;
  setEditAt(+(steps * sc.dt).toFixed(1));
  setStatus(`paused at t = +${state.editAt.toFixed(1)} s: select agents and set their new prompts`);
});
$("continue").addEventListener("click", () => { if (state.editAt !== null) runRollout(state.scene.current_index + Math.round(state.editAt / state.scene.dt)); });
$("edit-start").addEventListener("click", () => setEditAt(null));

$("timeline").addEventListener("input", (e) => { state.step = Number(e.target.value); redraw(); });
$("play").addEventListener("click", () => {
  if (state.playing) { clearInterval(state.playing); state.playing = null; $("play").textContent = "\u25B6 play"; return; }
  if (state.step >= Number($("timeline").max)) state.step = state.scene.current_index;
  $("play").textContent = "\u275A\u275A pause";
  state.playing = setInterval(() => {
    if (state.step >= Number($("timeline").max)) { clearInterval(state.playing); state.playing = null; $("play").textContent = "\u25B6 play"; return; }
    state.step += 1; redraw();
  }, 1000 * state.scene.dt);
});

$("export-prompts").addEventListener("click", () => {
  const blob = new Blob([JSON.stringify(buildPrompts(), null, 2)], { type: "application/json" });
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob); a.download = `prompts-${state.scene.scenario_id}.json`; a.click();
  URL.revokeObjectURL(a.href);
});

async function loadScene(i) {
  state.sceneIndex = i; state.prompts = {}; state.selected = null; state.rollout = null; state.traj = null; state.text = "";
  state.changes = {}; state.editAt = null; $("pause-edit").disabled = true; $("continue").disabled = true; $("edit-start").disabled = true;
  ta.value = "";
  $("export-video").classList.add("disabled");
  $("play").disabled = true;
  setStatus("loading scene ...");
  state.scene = await api(`/api/scenes/${i}`);
  state.step = state.scene.current_index;
  $("timeline").max = state.scene.num_steps - 1;
  view.setScene(state.scene);
  selectAgent(null); renderPromptList(); redraw();
  setStatus(`${state.scene.scenario_id}: ${state.scene.agents.ids.length} agents`);
  document.body.dataset.scene = String(i);
}

async function init() {
  state.info = await api("/api/info");
  $("policy").textContent = `policy: ${state.info.policy}`;
  for (const t of state.info.action_tags) { const o = document.createElement("option"); o.value = o.textContent = t; $("tag-type").appendChild(o); }
  await initScenePicker(loadScene);
  document.body.dataset.ready = "1";
}

window.prosimEditor = { state, view, buildPrompts, selectAgent, loadScene, runRollout };
init().catch((err) => setStatus(err.message, true));

// which text sentences the model read as tags through the sentence grammar or the free-wording reader (the others reach it through its
// text module only); empty when the model does not read text that way
function textReadingNote(reading) {
  if (!reading || !reading.length) return "";
  const read = reading.filter((x) => x.tags).length;
  const unread = reading.filter((x) => !x.tags).map((x) => `"${x.sentence}"`);
  return ` · text: ${read} of ${reading.length} sentence(s) read as tags` +
    (unread.length ? `; text module only: ${unread.slice(0, 2).join(", ")}${unread.length > 2 ? " ..." : ""}` : "");
}
