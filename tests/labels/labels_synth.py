"""Analytic trajectories and tiny maps for the labeler tests (10 Hz, 1.1 s history + 8 s future)."""

from __future__ import annotations

import numpy as np

from prosim.scene import (
    AgentType,
    LaneType,
    MapBuilder,
    MapFeatureKind,
    MapRelation,
    Scene,
    SceneSource,
    make_scene,
)

DT = 0.1
CUR = 10
T = 91
LANE_W = 3.7


def times() -> np.ndarray:
    """``[T]`` seconds relative to the current step (history negative)."""
    return (np.arange(T) - CUR) * DT


def straight(v: float = 10.0, y: float = 0.0, x0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    t = times()
    x = x0 + v * t
    return np.stack([x, np.full(T, y)], -1), np.zeros(T)


def from_speed(speed: np.ndarray, x0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Straight along +x with speed profile ``speed [T]`` (m/s); position 0 at the current step."""
    x = np.concatenate([[0.0], np.cumsum((speed[1:] + speed[:-1]) / 2 * DT)])
    x = x - x[CUR] + x0
    return np.stack([x, np.zeros(T)], -1), np.zeros(T)


def turn(direction: int, v: float = 8.0, t0: float = 2.0, dur: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Straight, then a 90° arc (left: +1, right: -1) from ``t0`` lasting ``dur`` s, then straight."""
    t = times()
    omega = direction * (np.pi / 2) / dur
    yaw = np.clip(t - t0, 0, dur) * omega
    vx, vy = v * np.cos(yaw), v * np.sin(yaw)
    x = np.concatenate([[0.0], np.cumsum((vx[1:] + vx[:-1]) / 2 * DT)])
    y = np.concatenate([[0.0], np.cumsum((vy[1:] + vy[:-1]) / 2 * DT)])
    return np.stack([x - x[CUR], y - y[CUR]], -1), yaw


def lane_change(
    direction: int = 1, v: float = 10.0, t0: float = 3.0, dur: float = 3.0, y0: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    t = times()
    u = np.clip((t - t0) / dur, 0, 1)
    y = y0 + direction * LANE_W * (1 - np.cos(np.pi * u)) / 2
    dy = direction * LANE_W * np.pi / (2 * dur) * np.sin(np.pi * u) * ((t > t0) & (t < t0 + dur))
    return np.stack([v * t, y], -1), np.arctan2(dy, v)


def two_lane_map(builder: MapBuilder | None = None, length: float = 400.0) -> MapBuilder:
    """Two parallel lanes along +x (id 1 at y=0, id 2 at y=3.7, the left one), with neighbor edges."""
    b = builder or MapBuilder()
    xs = np.linspace(-100, length, 60)
    b.add(1, MapFeatureKind.LANE, np.stack([xs, np.zeros_like(xs)], -1), int(LaneType.SURFACE_STREET))
    b.add(2, MapFeatureKind.LANE, np.stack([xs, np.full_like(xs, LANE_W)], -1), int(LaneType.SURFACE_STREET))
    b.connect(1, 2, MapRelation.LEFT_NEIGHBOR)
    b.connect(2, 1, MapRelation.RIGHT_NEIGHBOR)
    return b


def scene(
    tracks: list[tuple[np.ndarray, np.ndarray]],
    builder: MapBuilder | None = None,
    types: list[int] | None = None,
    scenario_id: str = "synthetic",
    valid: np.ndarray | None = None,
) -> Scene:
    pos = np.stack([p for p, _ in tracks]).astype(np.float64)
    head = np.stack([h for _, h in tracks])
    n = pos.shape[0]
    vel = np.gradient(pos, DT, axis=1)
    return make_scene(
        scenario_id=scenario_id,
        agent_ids=[str(100 + i) for i in range(n)],
        agent_types=np.array(types or [int(AgentType.VEHICLE)] * n),
        position=pos,
        heading=head,
        velocity=vel,
        size=np.tile([4.5, 2.0, 1.5], (n, 1)),
        valid=np.ones((n, T), bool) if valid is None else valid,
        current_index=CUR,
        sdc_index=0,
        source=SceneSource("synthetic", "memory"),
        frame_name="test",
        map_builder=builder,
        origin=np.zeros(3),
    )


def crossing(v: float = 8.0, x: float = 20.0, t_cross: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Northbound along x = ``x``, crossing y = 0 at ``t_cross`` s."""
    t = times()
    y = v * (t - t_cross)
    return np.stack([np.full(T, x), y], -1), np.full(T, np.pi / 2)


def label(sc: Scene, **kw):  # -> (actions per agent id, interactions)
    from prosim.labels import LabelConfig, TextMode, label_scene

    p = label_scene(sc, LabelConfig(text=TextMode.NONE, **kw))
    acts = {a.agent: sorted((t.tag.value, t.t_start, t.t_end) for t in a.actions) for a in p.agents}
    inter = sorted((i.tag.value, i.agents, i.t_start, i.t_end) for i in p.interactions)
    return acts, inter, p


def assert_tags(
    got: list[tuple[str, float, float]], want: list[tuple[str, float, float]], tol: float = 0.5
) -> None:
    """Same tags (as a multiset of names) with every bound within ``tol`` seconds."""
    assert sorted(g[0] for g in got) == sorted(w[0] for w in want), f"got {got}, want {want}"
    remaining = list(got)
    for name, t0, t1 in want:
        cands = [g for g in remaining if g[0] == name and abs(g[1] - t0) <= tol and abs(g[2] - t1) <= tol]
        assert cands, f"{name} [{t0}, {t1}] not matched within {tol} s in {got}"
        remaining.remove(cands[0])
