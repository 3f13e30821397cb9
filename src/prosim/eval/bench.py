"""Rollout-latency benchmark of the ProSim model (paper Appendix D, Tables A2-A4).

Every cell times a full closed-loop rollout of ``future_steps`` (80 = 8 s) for a batch of scenes:
Encoder + Generator once, then the Policy every k steps. One warm-up run, then the median of
``repeats`` (>= 5) timed runs. Scenes are synthetic tensors of realistic size
(:func:`prosim.model.synthetic.synthetic_batch`) unless a real scene is given for the target row.

Each cell reports the median wall-clock latency (``latency_s``, ``per_scene_s = latency_s / B``),
all timed runs, the median process CPU time (``cpu_s``: all threads together; on a shared machine it
is less sensitive to other jobs than wall time), FLOPs of one rollout and the peak memory.

Tables:
    ``batch_size``: batch 1/4/8/16 x 64 agents x {unconditional, prompts, prompts+text} at 50 %.
    ``num_agents``: batch 1 x agents 16/32/64/128/192/256 x the three conditions at 50 % (no agent limit:
    the cost growth from 128 to 256 agents is one of the checks).
    ``prompt_quantity``: batch 1 x 64 agents x prompt fraction 25-100 % x {prompts, prompts+text}.
    ``target``: batch 1, unconditional, the real demo scene (``data``) or ~60 agents / ~1500 segments.
"""

from __future__ import annotations

import logging
import platform
import resource
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import Enum
from typing import Any

import torch

from prosim.errors import ConfigError
from prosim.model import ModelConfig, ProSimModel
from prosim.model.synthetic import synthetic_batch

log = logging.getLogger(__name__)

#: performance targets of the issue (CPU, 2 cores)
TARGET_LATENCY_S = 0.6
TARGET_AGENT_GROWTH = 2.0
#: 128 -> 256 agents (issue 18: scenes of any size)
TARGET_AGENT_GROWTH_256 = 2.2
#: the tables of the grid, in order (``BenchSettings.tables``)
TABLES: tuple[str, ...] = ("batch_size", "num_agents", "prompt_quantity")
TARGET_BATCH16_RATIO = 1.0 / 3.0


class Condition(str, Enum):
    UNCONDITIONAL = "unconditional"
    PROMPTS = "prompts"
    PROMPTS_TEXT = "prompts+text"


@dataclass(frozen=True)
class BenchSettings:
    """What to run.

    Attributes:
        device: ``"cpu"`` or ``"cuda"``.
        quick: a reduced grid (2 points per axis, unconditional and the richest condition) on a
            128-segment map (CI smoke run, well under a minute on an idle 2-core CPU).
        repeats: timed runs per cell (median reported; at least 5).
        warmup: untimed runs per cell first.
        threads: torch intra-op threads on CPU (the issue's 2-core machine: 2).
        segments: map segments of the synthetic scenes.
        data: a scene spec for :func:`prosim.io.load_scene` (e.g. ``DIR#3``) for the target row.
        lm_path: the text module's LM (``TextConfig.lm_path``); None = SmolLM2-135M, quick default
            ``builtin:tiny``.
        text: include the with-text condition.
        flops: count FLOPs per rollout (one extra run per cell with ``torch.utils.flop_counter``).
        seed: scene and sampling seed.
        tables: which tables of :data:`TABLES` to run (empty = all); the target row always runs.
    """

    device: str = "cpu"
    quick: bool = False
    repeats: int = 5
    warmup: int = 1
    threads: int = 2
    segments: int = 1536
    data: str | None = None
    lm_path: str | None = None
    text: bool = True
    flops: bool = True
    seed: int = 0
    tables: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        unknown = sorted(set(self.tables) - set(TABLES))
        if unknown:
            raise ConfigError(
                f"unknown bench table {unknown[0]!r}; expected some of {list(TABLES)}", field="tables"
            )
        object.__setattr__(self, "tables", tuple(self.tables))


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _peak_memory_mb(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # process peak RSS (Linux: KiB)
    return kb / 1024.0 if sys.platform != "darwin" else kb / 2**20


def count_flops(fn: Callable[[], Any]) -> int:
    """FLOPs of one call of ``fn`` (matmul/conv/attention ops, as counted by FlopCounterMode)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def time_rollout(
    model: ProSimModel, batch: Any, settings: BenchSettings, device: torch.device
) -> dict[str, Any]:
    """Warm-up, then ``repeats`` timed rollouts; returns the cell's measurements."""
    gen = torch.Generator(device=device).manual_seed(settings.seed)

    def run() -> None:
        model.rollout(batch, 1, gen)

    with torch.inference_mode():
        for _ in range(settings.warmup):
            run()
        _sync(device)
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(device)
        times, cpu = [], []
        for _ in range(settings.repeats):
            _sync(device)
            t0, c0 = time.perf_counter(), time.process_time()
            run()
            _sync(device)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        flops = count_flops(run) if settings.flops else None
    b = int(batch.agent_pos.shape[0])
    med = statistics.median(times)
    return {
        "latency_s": round(med, 5),
        "per_scene_s": round(med / b, 5),
        "runs_s": [round(t, 5) for t in times],
        "cpu_s": round(statistics.median(cpu), 5),
        "flops": flops,
        "peak_memory_mb": round(_peak_memory_mb(device), 1),
    }


def _batch(b: int, a: int, s: int, cond: Condition, frac: float, seed: int, device: torch.device) -> Any:
    frac = 0.0 if cond is Condition.UNCONDITIONAL else frac
    batch = synthetic_batch(b, a, s, prompt_fraction=frac, text=cond is Condition.PROMPTS_TEXT, seed=seed)
    return batch.to(device)


def _real_batch(spec: str, device: torch.device) -> tuple[Any, dict[str, Any]]:
    from prosim.batch import collate
    from prosim.io.registry import load_scene

    scene = load_scene(spec)
    batch = collate([scene]).to(device)
    h = batch.window.history_steps
    info = {
        "scene": spec,
        "agents": int((batch.agent_mask & batch.agent_valid[:, :, h - 1]).sum()),
        "agent_slots": int(batch.agent_pos.shape[1]),
        "segments": int(batch.map_mask.sum()),
    }
    return batch, info


def run_benchmark(
    settings: BenchSettings = BenchSettings(), config: ModelConfig | None = None
) -> dict[str, Any]:
    """Run the grid and return one JSON-able dict (see the module docstring)."""
    if settings.repeats < 5:
        raise ConfigError(f"repeats must be at least 5, got {settings.repeats}", field="repeats")
    device = torch.device(settings.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda was requested but CUDA is not available", field="device")
    if device.type == "cpu":
        torch.set_num_threads(settings.threads)
    quick = settings.quick
    lm_path = settings.lm_path if settings.lm_path is not None else ("builtin:tiny" if quick else None)
    base = config or ModelConfig()
    text_error = None
    cfg = base
    if settings.text:
        text_opts = {"lm_path": lm_path}
        cfg = replace(base, text=text_opts)
    torch.manual_seed(settings.seed)
    try:
        model = ProSimModel(cfg)
    except Exception as err:  # the text module's LM may be unavailable: run the rest without it
        if not settings.text:
            raise
        text_error = f"{type(err).__name__}: {err}"
        log.warning("text module unavailable (%s); skipping the with-text condition", text_error)
        torch.manual_seed(settings.seed)
        model = ProSimModel(base)
        cfg = base
    model = model.to(device).eval()
    conds = [Condition.UNCONDITIONAL, Condition.PROMPTS]
    if settings.text and text_error is None:
        conds.append(Condition.PROMPTS_TEXT)
    segs = 128 if quick else settings.segments
    batches: tuple[int, ...]
    agents: tuple[int, ...]
    fracs: tuple[float, ...]
    if quick:  # two points per axis, two conditions: a smoke run, not the table
        batches, agents, fracs, mid_agents = (1, 4), (16, 64), (0.5, 1.0), 32
        conds = [conds[0], conds[-1]]
    else:
        batches, agents, fracs, mid_agents = (
            (1, 4, 8, 16),
            (16, 32, 64, 128, 192, 256),
            (0.25, 0.5, 0.75, 1.0),
            64,
        )
    run_tables = settings.tables or TABLES

    def cell(b: int, a: int, cond: Condition, frac: float) -> dict[str, Any]:
        batch = _batch(b, a, segs, cond, frac, settings.seed, device)
        t0 = time.perf_counter()
        res = time_rollout(model, batch, settings, device)
        row = {
            "batch": b,
            "agents": a,
            "segments": segs,
            "condition": cond.value,
            "prompt_fraction": 0.0 if cond is Condition.UNCONDITIONAL else frac,
            **res,
        }
        log.info("%s (%.1fs)", row, time.perf_counter() - t0)
        return row

    started = time.perf_counter()
    tables: dict[str, list[dict[str, Any]]] = {name: [] for name in TABLES if name in run_tables}
    if "batch_size" in tables:
        for b in batches:
            for cond in conds:
                tables["batch_size"].append(cell(b, mid_agents, cond, 0.5))
    if "num_agents" in tables:
        for a in agents:
            for cond in conds:
                tables["num_agents"].append(cell(1, a, cond, 0.5))
    if "prompt_quantity" in tables:
        for frac in fracs:
            for cond in conds:
                if cond is not Condition.UNCONDITIONAL:
                    tables["prompt_quantity"].append(cell(1, mid_agents, cond, frac))

    # the target row: real scene or a synthetic one of the same size
    if settings.data:
        tb, info = _real_batch(settings.data, device)
    else:
        tb = _batch(1, 60, segs if quick else 1500, Condition.UNCONDITIONAL, 0.0, settings.seed, device)
        info = {"scene": "synthetic", "agents": 60, "agent_slots": 60, "segments": int(tb.map_mask.sum())}
    target = {
        **info,
        "batch": 1,
        "condition": "unconditional",
        **time_rollout(model, tb, settings, device),
        "target_s": TARGET_LATENCY_S,
    }
    target["meets_target"] = target["latency_s"] <= TARGET_LATENCY_S

    def lat(table: str, **match: Any) -> float | None:
        for r in tables.get(table, []):
            if all(r[k] == v for k, v in match.items()):
                return r["latency_s"]
        return None

    unc = Condition.UNCONDITIONAL.value

    def growth(lo: int, hi: int) -> float | None:
        a, b = lat("num_agents", agents=lo, condition=unc), lat("num_agents", agents=hi, condition=unc)
        return round(b / a, 3) if a and b else None

    b_lo = lat("batch_size", batch=batches[0], condition=unc)
    b_hi = lat("batch_size", batch=batches[-1], condition=unc)
    ratio = (b_hi / batches[-1] / b_lo) if b_lo and b_hi else None
    top = 128 if 128 in agents else agents[-1]
    checks: dict[str, Any] = {
        f"agents_{agents[0]}_to_{top}_growth": growth(agents[0], top),
        "agents_growth_target": TARGET_AGENT_GROWTH,
    }
    if 256 in agents:
        checks["agents_128_to_256_growth"] = growth(128, 256)
        checks["agents_128_to_256_target"] = TARGET_AGENT_GROWTH_256
    checks[f"batch{batches[-1]}_per_scene_over_batch1"] = round(ratio, 3) if ratio else None
    checks["batch_ratio_target"] = round(TARGET_BATCH16_RATIO, 3)
    return {
        "benchmark": "prosim rollout latency (8 s rollout, Tables A2-A4 layout)",
        "device": _device_name(device),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "threads": torch.get_num_threads() if device.type == "cpu" else None,
        "quick": quick,
        "repeats": settings.repeats,
        "warmup": settings.warmup,
        "config": cfg.to_dict(),
        "parameters": model.num_parameters(),
        "text_error": text_error,
        "target": target,
        "tables": tables,
        "checks": checks,
        "elapsed_s": round(time.perf_counter() - started, 1),
        "caveat": (
            "CPU numbers come from a machine shared with other jobs; medians of "
            f"{settings.repeats} runs, peak memory is the process peak RSS on CPU"
        ),
    }


def _device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"cpu ({platform.processor() or platform.machine()})"


#: the Simulator settings timed by :func:`run_model_latency` (interleaved, in this order)
MODEL_LATENCY_SETTINGS: tuple[str, ...] = ("no guards", "collision guard", "as configured", "first rollout")
#: issue 16: a rollout of the shipped model within this factor of the guard-free rollout
MODEL_LATENCY_RATIO = 2.0


def run_model_latency(
    model: str = "default",
    scene: str = "embedded#3",
    repeats: int = 10,
    warmup: int = 2,
    threads: int = 1,
    seed: int = 0,
) -> dict[str, Any]:
    """Latency of one unconditional 8 s ``Simulator.rollout`` of a policy on one scene, the way users run it.

    Unlike the grid of :func:`run_benchmark` (the untrained paper-sized model through ``model.rollout``),
    this times the checkpoint ``model`` (a :func:`prosim.policies.resolve` spec) through the Simulator, so
    the rules its config turns on in ``ProSimModel.plan`` are included. Settings, interleaved round by round
    so that a change of machine load hits all of them alike: ``no guards`` (collision and road guard off),
    ``collision guard`` (on, road guard off), ``as configured`` (the checkpoint's own settings, its road
    field cached after the warm-up) and ``first rollout`` (the same, with the road-field cache emptied before
    each run: what a scene's first rollout costs). Each: ``warmup`` untimed rounds, then the median of
    ``repeats``.

    Returns:
        ``{"model", "scene", "agents", "threads", "device", "settings": {name: {"latency_s", "runs_s"}},
        "ratios": {name: latency / no-guards latency}, "target_ratio"}``.
    """
    from prosim.api import load_scene
    from prosim.model.road_guard import clear_road_field_cache
    from prosim.policies import load_policy
    from prosim.sim import SimConfig, Simulator

    if repeats < 1:
        raise ConfigError(f"expected repeats >= 1, got {repeats}", field="--repeats")
    if warmup < 0:
        raise ConfigError(f"expected warmup >= 0, got {warmup}", field="--warmup")
    torch.set_num_threads(threads)
    policy, info = load_policy(model, seed=seed)
    the_scene = load_scene(scene)
    own = SimConfig()
    sims = {
        "no guards": Simulator(policy, SimConfig(collision_guard=False, road_guard=False)),
        "collision guard": Simulator(policy, SimConfig(collision_guard=True, road_guard=False)),
        "as configured": Simulator(policy, own),
        "first rollout": Simulator(policy, own),
    }
    runs: dict[str, list[float]] = {name: [] for name in MODEL_LATENCY_SETTINGS}
    agents = 0
    with torch.inference_mode():
        for round_ in range(warmup + repeats):
            for name in MODEL_LATENCY_SETTINGS:
                if name == "first rollout":
                    clear_road_field_cache()
                t0 = time.perf_counter()
                out = sims[name].rollout([the_scene], num_rollouts=1, seed=seed)
                elapsed = time.perf_counter() - t0
                if round_ >= warmup:
                    runs[name].append(elapsed)
                agents = int(out.simulated[0].sum()) if out.simulated is not None else agents
    medians = {name: statistics.median(times) for name, times in runs.items()}
    base = medians["no guards"]
    return {
        "model": info.label,
        "scene": scene,
        "agents": agents,
        "threads": threads,
        "device": _device_name(torch.device("cpu")),
        "settings": {
            name: {"latency_s": round(medians[name], 5), "runs_s": [round(t, 5) for t in runs[name]]}
            for name in MODEL_LATENCY_SETTINGS
        },
        "ratios": {name: round(medians[name] / base, 3) for name in MODEL_LATENCY_SETTINGS},
        "target_ratio": MODEL_LATENCY_RATIO,
    }
