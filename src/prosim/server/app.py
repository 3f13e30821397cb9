"""The web editor's back end (FastAPI): scenes, closed-loop rollouts, videos, and the action-tag QA store.

Pages (plain HTML/JS/CSS from ``prosim/server/static``, no build step):

* ``/``: the prompt editor (pick a scene, pan/zoom, select agents, goal clicks, sketch drags, action
  tags with time ranges, text with ``<A_i>`` autocomplete, run, play/scrub, export; "pause here & edit"
  stops at the next re-plan time, the prompts edited then form a ``schedule`` entry, "continue" re-runs
  the rollout with it, identical up to the pause for the same seed).
* ``/qa``: the action-tag QA tool (plays each labelled tag highlighted, records a verdict per tag).

JSON API (all under ``/api``; errors are ``{"detail": "..."}`` with a 4xx status):

==========================================  ======  ================================================
path                                        method  what
==========================================  ======  ================================================
``/api/info``                               GET     policy label, action tags, verdict names, limits
``/api/scenes?offset=&limit=``              GET     ``[{index, scenario_id}]``
``/api/scenes/{i}``                         GET     map polylines, agents (ids, types, sizes, poses)
``/api/scenes/{i}/labels``                  GET     the labeler's prompts for scene ``i`` (for QA)
``/api/scenes/{i}/rollout``                 POST    ``{prompts, seed, num_rollouts}`` -> rollout
``/api/rollouts/{id}/video.mp4``            GET     rollout 0 rendered with its prompts (MP4)
``/api/rollouts/{id}/prompts.json``         GET     the prompts the rollout ran with
``/api/qa/verdicts``                        POST    ``{scenario_id, agent, tag, t_start, t_end, verdict}``
``/api/qa/verdicts?scenario_id=``           GET     recorded verdicts
``/api/qa/stats``                           GET     per-tag-type counts and accuracy
==========================================  ======  ================================================

Guards (:mod:`prosim.server.guard`): a ``Host`` outside ``allowed_hosts`` gets 400; a write (POST)
from a foreign ``Origin`` 403, one that is not ``application/json`` 415.

Limits (:class:`ServerConfig`): request bodies over ``max_body_bytes`` (declared or streamed) get 413;
prompts are checked against the scene (unknown agents, bad times, too many sketch points: 400 naming the
field); at most ``max_rollouts`` rollouts per request; the last ``keep_rollouts`` rollouts are kept in memory.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import sqlite3
import tempfile
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np
from fastapi import Request  # module level: FastAPI resolves the string annotations against these globals

from prosim.errors import ConfigError, ProsimError
from prosim.prompts.schema import shown
from prosim.scene import AgentType, MapFeatureKind, Scene
from prosim.server.guard import LOCAL_HOSTS, RequestGuard
from prosim.server.validation import check_prompt_shape, parse_json_object

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parent / "static"


class Verdict(str, Enum):
    """QA verdicts for one action tag (paper Appendix B.4)."""

    CORRECT = "Correct"
    WRONG_ACTION = "Wrong Action"
    WRONG_TIME = "Wrong Time"
    WRONG_AGENT = "Wrong Agent"
    NEED_ATTENTION = "Need Attention"


@dataclass(frozen=True)
class ServerConfig:
    """Settings of the web editor.

    Attributes:
        data: scene source (any path ``prosim.io.open_source`` reads, e.g. a native cache directory or a
            WOMD TFRecord); None = the embedded SUMO scenes.
        model: policy spec for rollouts (``prosim.api.load_policy``); ``"default"`` falls back to the IDM
            baseline, clearly labelled, when no trained checkpoint is installed.
        qa_db: SQLite file for QA verdicts (created if missing).
        max_body_bytes: largest accepted request body.
        max_rollouts: most rollouts per request.
        keep_rollouts: rollouts kept in memory for video export.
        max_sketch_points: most points in one route sketch.
        max_text_chars: longest text prompt.
        cache_scenes: scenes kept loaded.
        device: torch device.
        allowed_hosts: host names the ``Host`` header may name (DNS-rebinding guard; see
            :mod:`prosim.server.guard`, which also refuses cross-origin and non-JSON writes).
    """

    data: str | None = None
    model: str = "default"
    qa_db: Path = Path("prosim_qa.sqlite")
    max_body_bytes: int = 256_000
    max_rollouts: int = 4
    keep_rollouts: int = 16
    max_sketch_points: int = 64
    max_text_chars: int = 2000
    cache_scenes: int = 8
    device: str = "cpu"
    allowed_hosts: tuple[str, ...] = LOCAL_HOSTS


class QAStore:
    """Verdicts in SQLite: table ``verdicts(id, created, scenario_id, agent, tag, t_start, t_end, verdict, note)``."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self._connect() as db:
                db.execute(
                    "CREATE TABLE IF NOT EXISTS verdicts (id INTEGER PRIMARY KEY AUTOINCREMENT, created REAL "
                    "NOT NULL, scenario_id TEXT NOT NULL, agent TEXT NOT NULL, tag TEXT NOT NULL, t_start REAL "
                    "NOT NULL, t_end REAL NOT NULL, verdict TEXT NOT NULL, note TEXT NOT NULL DEFAULT '')"
                )
        except (OSError, sqlite3.Error) as err:
            raise ConfigError(
                f"cannot open the QA database ({type(err).__name__}: {err}); pass a writable --qa-db file",
                path=self.path,
                field="qa_db",
            ) from None

    def _connect(self) -> sqlite3.Connection:
        return sqlite3.connect(self.path, timeout=10.0)

    def add(
        self,
        scenario_id: str,
        agent: str,
        tag: str,
        t_start: float,
        t_end: float,
        verdict: Verdict,
        note: str = "",
    ) -> int:
        try:
            with self._connect() as db:
                cur = db.execute(
                    "INSERT INTO verdicts (created, scenario_id, agent, tag, t_start, t_end, verdict, "
                    "note) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                    (time.time(), scenario_id, agent, tag, t_start, t_end, verdict.value, note),
                )
                return int(cur.lastrowid)
        except sqlite3.OperationalError as err:  # read-only file, full disk, locked too long
            raise ProsimError(f"cannot record the verdict: {err}", path=self.path) from None

    def list(self, scenario_id: str | None = None) -> list[dict[str, Any]]:
        q = "SELECT id, created, scenario_id, agent, tag, t_start, t_end, verdict, note FROM verdicts"
        args: tuple[Any, ...] = ()
        if scenario_id is not None:
            q, args = q + " WHERE scenario_id = ?", (scenario_id,)
        with self._connect() as db:
            rows = db.execute(q + " ORDER BY id", args).fetchall()
        keys = ("id", "created", "scenario_id", "agent", "tag", "t_start", "t_end", "verdict", "note")
        return [dict(zip(keys, r)) for r in rows]

    def stats(self) -> dict[str, Any]:
        """``{"per_tag": {tag: {"n", "correct", "accuracy", "verdicts": {verdict: n}}}, "total", "accuracy"}``."""
        with self._connect() as db:
            rows = db.execute("SELECT tag, verdict, COUNT(*) FROM verdicts GROUP BY tag, verdict").fetchall()
        per: dict[str, dict[str, Any]] = {}
        for tag, verdict, n in rows:
            d = per.setdefault(tag, {"n": 0, "correct": 0, "verdicts": {v.value: 0 for v in Verdict}})
            d["n"] += n
            d["verdicts"][verdict] = d["verdicts"].get(verdict, 0) + n
            if verdict == Verdict.CORRECT.value:
                d["correct"] += n
        for d in per.values():
            d["accuracy"] = d["correct"] / d["n"] if d["n"] else None
        total = sum(d["n"] for d in per.values())
        correct = sum(d["correct"] for d in per.values())
        return {
            "per_tag": dict(sorted(per.items())),
            "total": total,
            "accuracy": correct / total if total else None,
        }


def _r(x: np.ndarray, nd: int = 2) -> Any:
    return np.round(np.asarray(x, np.float64), nd).tolist()


def scene_json(scene: Scene) -> dict[str, Any]:
    """The scene for the browser: map polylines and all agents' logged poses (scene frame, metres)."""
    rm = scene.map
    features = []
    for f in range(rm.num_features):
        pts = rm.polyline(f)[:, :2]
        if len(pts) == 0:
            continue
        features.append(
            {
                "kind": MapFeatureKind(int(rm.kinds[f])).name.lower(),
                "subtype": int(rm.subtypes[f]),
                "points": _r(pts, 2),
            }
        )
    ag = scene.agents
    ci = scene.current_index
    first = ag.valid.argmax(1)  # agents invalid now: their first valid size
    size = np.where(ag.valid[:, ci, None], ag.size[:, ci, :2], ag.size[np.arange(len(ag.ids)), first, :2])

    return {
        "scenario_id": scene.scenario_id,
        "dt": scene.dt,
        "current_index": ci,
        "num_steps": scene.num_steps,
        "sdc_index": int(scene.sdc_index),
        "map": features,
        "agents": {
            "ids": list(ag.ids),
            "types": [AgentType(int(t)).name.lower() for t in ag.types],
            "size": _r(np.maximum(size, 0.3), 2),
            "position": _r(ag.position[..., :2], 2),
            "heading": _r(ag.heading, 3),
            "valid": ag.valid.astype(bool).tolist(),
        },
    }


class _Scenes:
    """The scene source with a small LRU of loaded scenes (thread-safe)."""

    def __init__(self, data: str | None, keep: int) -> None:
        if data is None:
            from prosim.synth.embedded import embedded_scenes

            self.reader: Any = embedded_scenes()
            self.name = "embedded"
        else:
            from prosim.io import open_source

            self.reader = open_source(data)
            self.name = str(data)
        self.keep = keep
        self._cache: OrderedDict[int, Scene] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self.reader)

    def scenario_id(self, i: int) -> str:
        fn = getattr(self.reader, "scenario_id", None)
        if fn is not None:
            try:
                return str(fn(i))
            except Exception as err:  # noqa: BLE001 - readers without ids fall back to the index
                log.debug("no scenario id for scene %d: %s", i, err)
        return str(i)

    def get(self, i: int) -> Scene:
        if not 0 <= i < len(self):
            raise IndexError(i)
        with self._lock:
            if i in self._cache:
                self._cache.move_to_end(i)
                return self._cache[i]
        scene = self.reader.load(i)
        with self._lock:
            self._cache[i] = scene
            while len(self._cache) > self.keep:
                self._cache.popitem(last=False)
        return scene


def create_app(config: ServerConfig = ServerConfig()) -> Any:
    """Build the FastAPI application (see the module docstring for the routes)."""
    from fastapi import FastAPI, HTTPException, Query
    from fastapi.responses import FileResponse, JSONResponse, Response
    from fastapi.staticfiles import StaticFiles
    from starlette.concurrency import run_in_threadpool

    import prosim.api as ps
    from prosim.policies import is_shipped
    from prosim.prompts import ActionType, prompts_from_dict, prompts_to_dict
    from prosim.sim import SimConfig, Simulator

    scenes = _Scenes(config.data, config.cache_scenes)
    try:
        policy, info = ps.load_policy(config.model, device=config.device)
    except ConfigError:
        if not is_shipped(config.model):
            raise
        log.warning(
            "no trained checkpoint installed: the editor uses the IDM baseline (prompts are not followed)"
        )
        policy, info = ps.load_policy("idm")
        info = dataclasses.replace(
            info,
            spec=config.model,
            label="IDM baseline (no trained checkpoint installed: "
            "prompts are validated and drawn but not followed)",
        )
    sim = Simulator(policy, SimConfig(device=config.device))
    sim_lock = threading.Lock()
    qa = QAStore(config.qa_db)
    rollouts: OrderedDict[str, tuple[int, Any, Any]] = OrderedDict()

    app = FastAPI(title="prosim editor", docs_url="/api/docs", openapi_url="/api/openapi.json")
    app.add_middleware(RequestGuard, allowed_hosts=config.allowed_hosts, max_body_bytes=config.max_body_bytes)
    app.state.config = config
    app.state.policy_info = info  # what --model resolved to (prosim.policies.PolicyInfo)
    app.state.qa = qa

    @app.exception_handler(ProsimError)
    async def _prosim_error(_: Request, err: ProsimError) -> JSONResponse:
        return JSONResponse({"detail": str(err)}, status_code=400)

    async def read_json(request: Request) -> Any:
        # the RequestGuard middleware refuses over-long declared and streamed bodies (413)
        return parse_json_object(await request.body())

    def scene_of(i: int) -> Scene:
        try:
            return scenes.get(i)
        except IndexError:
            raise HTTPException(
                404, f"scene {i} does not exist; the source has {len(scenes)} scenes"
            ) from None

    def int_field(data: dict[str, Any], name: str, default: int, lo: int, hi: int) -> int:
        v = data.get(name, default)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise HTTPException(400, f"field {name}: expected an integer in [{lo}, {hi}], got {shown(v)}")
        return v

    # ------------------------------------------------------------------ pages
    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html")

    @app.get("/qa", include_in_schema=False)
    def qa_page() -> FileResponse:
        return FileResponse(STATIC_DIR / "qa.html")

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    # ------------------------------------------------------------------ scenes
    @app.get("/api/info")
    def api_info() -> dict[str, Any]:
        return {
            "policy": info.label,
            "follows_prompts": info.follows_prompts,
            "supports_text": info.supports_text,
            "source": scenes.name,
            "num_scenes": len(scenes),
            "action_tags": [a.value for a in ActionType],
            "verdicts": [v.value for v in Verdict],
            "horizon_s": sim.config.future_steps * sim.config.dt,
            "replan_every": sim.config.replan_every,
            "dt": sim.config.dt,
            "limits": {
                "max_body_bytes": config.max_body_bytes,
                "max_rollouts": config.max_rollouts,
                "max_sketch_points": config.max_sketch_points,
                "max_text_chars": config.max_text_chars,
            },
        }

    @app.get("/api/scenes")
    def api_scenes(
        offset: int = Query(0, ge=0), limit: int = Query(100, ge=1, le=1000)
    ) -> list[dict[str, Any]]:
        hi = min(len(scenes), offset + limit)
        return [{"index": i, "scenario_id": scenes.scenario_id(i)} for i in range(offset, hi)]

    @app.get("/api/scenes/{index}")
    def api_scene(index: int) -> dict[str, Any]:
        return scene_json(scene_of(index))

    @app.get("/api/scenes/{index}/labels")
    def api_labels(index: int, seed: int = Query(0, ge=0, le=2**31 - 1)) -> dict[str, Any]:
        from prosim.labels import LabelConfig, label_scene

        return prompts_to_dict(label_scene(scene_of(index), LabelConfig(seed=seed)))

    @app.post("/api/scenes/{index}/rollout")
    async def api_rollout(index: int, request: Request) -> dict[str, Any]:
        data = await read_json(request)
        scene = scene_of(index)
        unknown = sorted(set(data) - {"prompts", "seed", "num_rollouts"})
        if unknown:
            raise HTTPException(
                400, f"field {unknown[0]}: unknown field; expected prompts, seed, num_rollouts"
            )
        seed = int_field(data, "seed", 0, 0, 2**31 - 1)
        m = int_field(data, "num_rollouts", 1, 1, config.max_rollouts)
        prompts = None
        if data.get("prompts") is not None:
            raw = data["prompts"]
            check_prompt_shape(raw, config.max_text_chars, config.max_sketch_points)
            raw = {"scenario_id": scene.scenario_id, **raw}
            prompts = prompts_from_dict(raw).validate_for(
                scene, horizon=sim.config.future_steps * sim.config.dt
            )
        t0 = time.perf_counter()

        def _run() -> Any:
            with sim_lock:  # one rollout at a time; off the event loop so pages stay responsive
                ro = sim.rollout(
                    [scene],
                    None if prompts is None else [ps.usable_prompts(prompts, info)],
                    num_rollouts=m,
                    seed=seed,
                )
                return ro, (sim.last_text_readings or [None])[0]

        rollout, reading = await run_in_threadpool(_run)
        took = time.perf_counter() - t0
        rid = uuid.uuid4().hex[:12]
        rollouts[rid] = (index, prompts, rollout)
        while len(rollouts) > config.keep_rollouts:
            rollouts.popitem(last=False)
        return {
            "rollout_id": rid,
            "policy": info.label,
            "seconds": round(took, 3),
            "num_rollouts": m,
            "agent_index": rollout.agent_index[0].tolist(),
            "position": _r(rollout.position[0], 2),
            "heading": _r(rollout.heading[0], 3),
            "valid": rollout.valid[0].tolist(),
            "video_url": f"/api/rollouts/{rid}/video.mp4",
            "prompts_url": f"/api/rollouts/{rid}/prompts.json",
            "text_reading": text_reading(reading),
        }

    def text_reading(reading: Any) -> list[dict[str, Any]] | None:
        """Per sentence of the text, the tags the sentence grammar (or, with ``text.interpret: free``, the
        free-wording reader) read from it (None = not read as tags: it reaches the model through its text
        module only), from the Simulator's ``last_text_readings``; None when the model does not read text as
        tags (``text.interpret: none``) or there is no text."""
        if reading is None:
            return None
        return [
            {
                "sentence": line.strip(),
                "tags": None
                if tags is None
                else [
                    {"tag": t.tag, "agents": list(t.agents), "t_start": t.t_start, "t_end": t.t_end}
                    for t in tags
                ],
            }
            for line, tags in reading.lines
        ]

    def rollout_of(rid: str) -> tuple[int, Any, Any]:
        if rid not in rollouts:
            raise HTTPException(
                404,
                f"rollout {rid!r} is unknown or expired (the server keeps the last {config.keep_rollouts})",
            )
        return rollouts[rid]

    @app.get("/api/rollouts/{rid}/video.mp4")
    def api_video(rid: str) -> Response:
        index, prompts, rollout = rollout_of(rid)
        scene = scene_of(index)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "rollout.mp4"
            ps.render(scene, rollout, prompts, path, title=info.label, figsize=(6.0, 6.0), dpi=80)
            body = path.read_bytes()
        return Response(
            body,
            media_type="video/mp4",
            headers={"Content-Disposition": f'attachment; filename="prosim-{rid}.mp4"'},
        )

    @app.get("/api/rollouts/{rid}/prompts.json")
    def api_rollout_prompts(rid: str) -> Response:
        _, prompts, _ = rollout_of(rid)
        body = json.dumps(prompts_to_dict(prompts) if prompts is not None else None, indent=2)
        return Response(
            body,
            media_type="application/json",
            headers={"Content-Disposition": f'attachment; filename="prompts-{rid}.json"'},
        )

    # ------------------------------------------------------------------ QA
    @app.post("/api/qa/verdicts")
    async def api_add_verdict(request: Request) -> dict[str, Any]:
        data = await read_json(request)
        need = ("scenario_id", "agent", "tag", "t_start", "t_end", "verdict")
        for name in need:
            if name not in data:
                raise HTTPException(400, f"field {name}: missing")
        for name in ("scenario_id", "agent"):
            if not isinstance(data[name], str) or not 0 < len(data[name]) <= 200:
                raise HTTPException(
                    400, f"field {name}: expected a non-empty string of at most 200 characters"
                )
        try:
            tag = ActionType(data["tag"]).value
        except ValueError:
            raise HTTPException(
                400,
                f"field tag: unknown action tag {shown(data['tag'])}; expected one of "
                f"{[a.value for a in ActionType]}",
            ) from None
        try:
            verdict = Verdict(data["verdict"])
        except ValueError:
            raise HTTPException(
                400,
                f"field verdict: unknown verdict {shown(data['verdict'])}; expected one of "
                f"{[v.value for v in Verdict]}",
            ) from None
        times = []
        for name in ("t_start", "t_end"):
            v = data[name]
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not np.isfinite(v)
                or not 0 <= v <= 60
            ):
                raise HTTPException(400, f"field {name}: expected seconds in [0, 60], got {shown(v)}")
            times.append(float(v))
        if times[1] < times[0]:
            raise HTTPException(400, "field t_end: must not be before t_start")
        note = data.get("note", "")
        if not isinstance(note, str) or len(note) > 1000:
            raise HTTPException(400, "field note: expected a string of at most 1000 characters")
        vid = qa.add(data["scenario_id"], data["agent"], tag, times[0], times[1], verdict, note)
        return {"id": vid, "verdict": verdict.value}

    @app.get("/api/qa/verdicts")
    def api_verdicts(scenario_id: str | None = Query(None, max_length=200)) -> list[dict[str, Any]]:
        return qa.list(scenario_id)

    @app.get("/api/qa/stats")
    def api_stats() -> dict[str, Any]:
        return qa.stats()

    return app
