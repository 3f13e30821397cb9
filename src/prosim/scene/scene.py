"""The scene model: one immutable, validated representation of a driving scene.

Every loader (WOMD, trajdata, ScenarioNet, GPUDrive, AV2, SUMO synthesis, the native cache) produces a
:class:`Scene`; every consumer (labels, batching, model, metrics, rendering) reads one.

Conventions
-----------
* Units: metres, radians, seconds, m/s.
* Shapes: ``A`` agents, ``T`` steps, ``F`` map features, ``P`` map points, ``E`` map edges,
  ``L`` signalised lanes.
* Frame: all coordinates are in the *scene frame* = the source's global frame translated by
  ``-frame.origin`` (the SDC's position at ``current_index`` for numerical precision in float32).
  ``frame.origin`` (float64) maps back: ``source_xyz = scene_xyz + origin``. The scene frame is not
  rotated, so headings are the source's headings.
* Headings are wrapped to (-pi, pi].
* Arrays are read-only numpy arrays; build a modified scene with :func:`dataclasses.replace`.
* Invalid agent steps hold zeros (never NaN) in every per-step field.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from prosim.errors import SceneValidationError
from prosim.scene.types import AgentType, MapFeatureKind, MapRelation, SignalState

DEFAULT_DT = 0.1
WOMD_CURRENT_INDEX = 10


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap radians to (-pi, pi]. Works elementwise on any shape."""
    a = np.asarray(angle)
    wrapped = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    return wrapped.astype(a.dtype, copy=False) if a.dtype.kind == "f" else wrapped


def _frozen(array: Any, dtype: Any, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """Convert to a read-only contiguous array of ``dtype`` and check its shape (None = any)."""
    arr = np.ascontiguousarray(np.asarray(array), dtype=dtype)
    if arr.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, arr.shape)):
        want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
        raise SceneValidationError(f"expected shape {want}, got {list(arr.shape)}", field=name)
    if arr.flags.writeable:
        arr = arr.copy() if arr.base is not None and not arr.flags.owndata else arr
        arr.flags.writeable = False
    return arr


def _check_finite(arr: np.ndarray, name: str, ids: tuple[str, ...] | None = None) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = np.argwhere(bad)[0]
        where = f"{name}[{', '.join(str(int(i)) for i in idx)}]"
        agent = f" (agent id {ids[int(idx[0])]!r})" if ids is not None and len(ids) > int(idx[0]) else ""
        raise SceneValidationError(
            f"non-finite value {arr[tuple(idx)]!r}{agent}; expected finite numbers", field=where
        )


@dataclass(frozen=True, eq=False)
class Agents:
    """Per-agent tracks.

    Attributes:
        ids: ``A`` string ids, unique (the source's track ids as strings).
        types: ``[A]`` int8 :class:`AgentType` values.
        position: ``[A, T, 3]`` float32 box centre (x, y, z) in metres, scene frame.
        heading: ``[A, T]`` float32 yaw in radians, counter-clockwise from +x, wrapped to (-pi, pi].
        velocity: ``[A, T, 2]`` float32 (vx, vy) in m/s, scene frame.
        size: ``[A, T, 3]`` float32 box (length, width, height) in metres.
        valid: ``[A, T]`` bool; False where the source has no observation. Invalid steps hold zeros.
    """

    ids: tuple[str, ...]
    types: np.ndarray
    position: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    size: np.ndarray
    valid: np.ndarray

    def __post_init__(self) -> None:
        ids = tuple(str(i) for i in self.ids)
        object.__setattr__(self, "ids", ids)
        n = len(ids)
        if len(set(ids)) != n:
            seen: set[str] = set()
            dup = next(i for i in ids if i in seen or seen.add(i))  # type: ignore[func-returns-value]
            raise SceneValidationError(f"duplicate agent id {dup!r}; ids must be unique", field="agents.ids")
        types = _frozen(self.types, np.int8, "agents.types", (n,))
        allowed = np.array([t.value for t in AgentType], dtype=np.int8)
        if not np.isin(types, allowed).all():
            bad = int(np.flatnonzero(~np.isin(types, allowed))[0])
            raise SceneValidationError(
                f"agent {ids[bad]!r} has type {int(types[bad])}; expected one of "
                f"{[f'{t.value}={t.name}' for t in AgentType]}",
                field=f"agents.types[{bad}]",
            )
        object.__setattr__(self, "types", types)
        position = _frozen(self.position, np.float32, "agents.position", (n, None, 3))
        t = position.shape[1]
        object.__setattr__(self, "position", position)
        heading = np.asarray(self.heading, dtype=np.float32)
        _frozen(heading, np.float32, "agents.heading", (n, t))
        _check_finite(heading, "agents.heading", ids)
        object.__setattr__(
            self, "heading", _frozen(wrap_angle(heading), np.float32, "agents.heading", (n, t))
        )
        object.__setattr__(self, "velocity", _frozen(self.velocity, np.float32, "agents.velocity", (n, t, 2)))
        object.__setattr__(self, "size", _frozen(self.size, np.float32, "agents.size", (n, t, 3)))
        object.__setattr__(self, "valid", _frozen(self.valid, np.bool_, "agents.valid", (n, t)))
        for name in ("position", "velocity", "size"):
            _check_finite(getattr(self, name), f"agents.{name}", ids)
        if (self.size < 0).any():
            raise SceneValidationError(
                "negative box size; expected length, width, height >= 0", field="agents.size"
            )

    @property
    def num_agents(self) -> int:
        return len(self.ids)

    @property
    def num_steps(self) -> int:
        return int(self.position.shape[1])

    def index_of(self, agent_id: str) -> int:
        """Index of the agent with id ``agent_id``; raises a clear error for unknown ids."""
        try:
            return self.ids.index(str(agent_id))
        except ValueError:
            raise SceneValidationError(
                f"unknown agent id {agent_id!r}; the scene has {len(self.ids)} agents", field="agent"
            ) from None

    def counts_by_type(self) -> dict[str, int]:
        """Number of agents of each :class:`AgentType`, keyed by lower-case name."""
        return {t.name.lower(): int((self.types == t.value).sum()) for t in AgentType}


@dataclass(frozen=True, eq=False)
class RoadMap:
    """Typed map polylines, stored flat (CSR) for fast caching and batching.

    Feature ``f`` owns points ``points[point_offsets[f]:point_offsets[f+1]]``.

    Attributes:
        feature_ids: ``[F]`` int64 source ids (WOMD ``MapFeature.id``; synthetic sources number them).
        kinds: ``[F]`` int8 :class:`MapFeatureKind`.
        subtypes: ``[F]`` int8 lane type / road-line type / road-edge type (see ``types.SUBTYPE_ENUM``),
            0 for kinds without a subtype.
        points: ``[P, 3]`` float32 (x, y, z) in metres, scene frame. Lanes, road lines and road edges
            are ordered polylines (WOMD orients road edges with the road on the left); crosswalks,
            speed bumps and driveways are polygons (not closed: the last point is not repeated);
            stop signs are a single point.
        point_offsets: ``[F + 1]`` int64, non-decreasing, ``point_offsets[0] == 0``,
            ``point_offsets[-1] == P``.
        speed_limit: ``[F]`` float32 lane speed limit in m/s, NaN where unknown or not a lane.
        edges: ``[E, 2]`` int32 ``(src, dst)`` feature indices of lane connectivity and stop-sign
            control, with ``edge_relations[E]`` int8 :class:`MapRelation`.
    """

    feature_ids: np.ndarray
    kinds: np.ndarray
    subtypes: np.ndarray
    points: np.ndarray
    point_offsets: np.ndarray
    speed_limit: np.ndarray
    edges: np.ndarray
    edge_relations: np.ndarray

    def __post_init__(self) -> None:
        fids = _frozen(self.feature_ids, np.int64, "map.feature_ids", (None,))
        f = fids.shape[0]
        object.__setattr__(self, "feature_ids", fids)
        kinds = _frozen(self.kinds, np.int8, "map.kinds", (f,))
        if f and (kinds.min() < 0 or kinds.max() > max(MapFeatureKind)):
            raise SceneValidationError("unknown map feature kind", field="map.kinds")
        object.__setattr__(self, "kinds", kinds)
        object.__setattr__(self, "subtypes", _frozen(self.subtypes, np.int8, "map.subtypes", (f,)))
        points = _frozen(self.points, np.float32, "map.points", (None, 3))
        _check_finite(points, "map.points")
        object.__setattr__(self, "points", points)
        offsets = _frozen(self.point_offsets, np.int64, "map.point_offsets", (f + 1,))
        if offsets[0] != 0 or offsets[-1] != points.shape[0] or (np.diff(offsets) < 0).any():
            raise SceneValidationError(
                f"point offsets must start at 0, end at {points.shape[0]} and not decrease",
                field="map.point_offsets",
            )
        object.__setattr__(self, "point_offsets", offsets)
        object.__setattr__(
            self, "speed_limit", _frozen(self.speed_limit, np.float32, "map.speed_limit", (f,))
        )
        edges = _frozen(np.asarray(self.edges).reshape(-1, 2), np.int32, "map.edges", (None, 2))
        if edges.size and (edges.min() < 0 or edges.max() >= f):
            raise SceneValidationError(f"edge endpoint outside [0, {f})", field="map.edges")
        object.__setattr__(self, "edges", edges)
        rel = _frozen(self.edge_relations, np.int8, "map.edge_relations", (edges.shape[0],))
        if rel.size and (rel.min() < 0 or rel.max() > max(MapRelation)):
            raise SceneValidationError("unknown map relation", field="map.edge_relations")
        object.__setattr__(self, "edge_relations", rel)

    @classmethod
    def empty(cls) -> RoadMap:
        return cls(
            np.zeros(0, np.int64),
            np.zeros(0, np.int8),
            np.zeros(0, np.int8),
            np.zeros((0, 3)),
            np.zeros(1, np.int64),
            np.zeros(0, np.float32),
            np.zeros((0, 2), np.int32),
            np.zeros(0, np.int8),
        )

    @property
    def num_features(self) -> int:
        return int(self.feature_ids.shape[0])

    def polyline(self, index: int) -> np.ndarray:
        """``[n, 3]`` points of feature ``index`` (a read-only view)."""
        return self.points[self.point_offsets[index] : self.point_offsets[index + 1]]

    def indices_of(self, kind: MapFeatureKind) -> np.ndarray:
        """``[n]`` indices of the features of ``kind``."""
        return np.flatnonzero(self.kinds == int(kind))

    def polylines_of(self, kind: MapFeatureKind) -> list[np.ndarray]:
        """The ``[n, 3]`` points of every feature of ``kind`` (read-only views), in feature order."""
        return [self.polyline(int(i)) for i in self.indices_of(kind)]

    def neighbors(self, index: int, relation: MapRelation) -> np.ndarray:
        """Feature indices ``dst`` with an edge ``(index, dst)`` of ``relation``."""
        sel = (self.edges[:, 0] == index) & (self.edge_relations == int(relation))
        return self.edges[sel, 1]

    def counts_by_kind(self) -> dict[str, int]:
        """Number of features of each :class:`MapFeatureKind`, keyed by lower-case name."""
        return {k.name.lower(): int((self.kinds == k.value).sum()) for k in MapFeatureKind}


@dataclass(frozen=True, eq=False)
class SignalStates:
    """Traffic-signal states per step per controlled lane (WOMD ``dynamic_map_states``).

    Attributes:
        lane_ids: ``[L]`` int64 source ids of the controlled lanes.
        lane_index: ``[L]`` int32 index of each lane in :class:`RoadMap`, -1 if the map lacks it.
        states: ``[L, T]`` int8 :class:`SignalState`; UNKNOWN (0) at steps without an observation.
        stop_points: ``[L, 3]`` float32 stop point (x, y, z) in metres, scene frame.
    """

    lane_ids: np.ndarray
    lane_index: np.ndarray
    states: np.ndarray
    stop_points: np.ndarray

    def __post_init__(self) -> None:
        ids = _frozen(self.lane_ids, np.int64, "signals.lane_ids", (None,))
        n = ids.shape[0]
        object.__setattr__(self, "lane_ids", ids)
        object.__setattr__(self, "lane_index", _frozen(self.lane_index, np.int32, "signals.lane_index", (n,)))
        states = _frozen(self.states, np.int8, "signals.states", (n, None))
        if states.size and (states.min() < 0 or states.max() > max(SignalState)):
            raise SceneValidationError(
                "unknown signal state; expected WOMD LaneState 0..8", field="signals.states"
            )
        object.__setattr__(self, "states", states)
        stops = _frozen(self.stop_points, np.float32, "signals.stop_points", (n, 3))
        _check_finite(stops, "signals.stop_points")
        object.__setattr__(self, "stop_points", stops)

    @classmethod
    def empty(cls, num_steps: int) -> SignalStates:
        return cls(
            np.zeros(0, np.int64),
            np.zeros(0, np.int32),
            np.zeros((0, num_steps), np.int8),
            np.zeros((0, 3), np.float32),
        )

    @property
    def num_lanes(self) -> int:
        return int(self.lane_ids.shape[0])

    @property
    def num_lanes_with_states(self) -> int:
        """Lanes with at least one known (non-UNKNOWN) state."""
        return int((self.states != SignalState.UNKNOWN).any(axis=1).sum()) if self.states.size else 0


#: ``SceneSource.format`` of the scenes :mod:`prosim.synth` simulates with SUMO (no reader of its own: they
#: are written to a native cache)
SYNTHETIC_FORMAT = "sumo"


@dataclass(frozen=True)
class SceneSource:
    """Where a scene came from.

    Attributes:
        format: registered loader name (``womd``, ``trajdata``, ``scenarionet``, ...).
        path: the source file or directory.
        record: index of the scene inside ``path`` (e.g. the TFRecord record), if any.
    """

    format: str
    path: str
    record: int | None = None


@dataclass(frozen=True)
class SceneFrame:
    """The frame a scene's coordinates are expressed in.

    Attributes:
        name: the source's global frame (e.g. ``womd_global``, ``sumo_network``).
        origin: (x, y, z) float64 offset in metres: ``source = scene + origin``.
    """

    name: str
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, eq=False)
class Scene:
    """A driving scene: agents, map, signals and timing.

    Attributes:
        scenario_id: the source's scenario id, or None where the source has none.
        agents: :class:`Agents` with ``T = num_steps`` steps.
        map: :class:`RoadMap`.
        signals: :class:`SignalStates` with the same ``T``.
        current_index: last observed step (WOMD: 10, i.e. 1.1 s of history).
        dt: seconds per step (0.1 for 10 Hz).
        sdc_index: index of the self-driving car (ego) in ``agents``.
        tracks_to_predict: ``[K]`` int32 agent indices the source marks for prediction.
        objects_of_interest: ``[J]`` int32 agent indices the source marks as interesting.
        source: :class:`SceneSource`.
        frame: :class:`SceneFrame`.
        incomplete: reasons the source could not be read in full (empty when complete). A loader
            never returns a partly filled scene without saying so here.
    """

    scenario_id: str | None
    agents: Agents
    map: RoadMap
    signals: SignalStates
    current_index: int
    dt: float
    sdc_index: int
    tracks_to_predict: np.ndarray
    objects_of_interest: np.ndarray
    source: SceneSource
    frame: SceneFrame = field(default_factory=lambda: SceneFrame("unknown"))
    incomplete: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check cross-field consistency; raises :class:`SceneValidationError` naming the field."""
        n, t = self.agents.num_agents, self.agents.num_steps
        if n == 0:
            raise SceneValidationError("scene has no agents; expected at least the SDC", field="agents")
        if self.signals.states.shape[1] != t and self.signals.num_lanes:
            raise SceneValidationError(
                f"signal states have {self.signals.states.shape[1]} steps, agents have {t}",
                field="signals.states",
            )
        if not 0 <= int(self.current_index) < t:
            raise SceneValidationError(
                f"current_index {self.current_index} outside [0, {t})", field="current_index"
            )
        object.__setattr__(self, "current_index", int(self.current_index))
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise SceneValidationError(f"dt {self.dt} must be a positive number of seconds", field="dt")
        object.__setattr__(self, "dt", float(self.dt))
        if not 0 <= int(self.sdc_index) < n:
            raise SceneValidationError(f"sdc_index {self.sdc_index} outside [0, {n})", field="sdc_index")
        object.__setattr__(self, "sdc_index", int(self.sdc_index))
        for name in ("tracks_to_predict", "objects_of_interest"):
            arr = _frozen(
                np.asarray(getattr(self, name), dtype=np.int64).reshape(-1), np.int32, name, (None,)
            )
            if arr.size and (arr.min() < 0 or arr.max() >= n):
                raise SceneValidationError(f"agent index outside [0, {n})", field=name)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "incomplete", tuple(self.incomplete))

    @property
    def num_agents(self) -> int:
        return self.agents.num_agents

    @property
    def num_steps(self) -> int:
        return self.agents.num_steps

    @property
    def sdc_id(self) -> str:
        return self.agents.ids[self.sdc_index]

    def replace(self, **changes: Any) -> Scene:
        """A copy with ``changes`` applied (validated again)."""
        return dataclasses.replace(self, **changes)

    def summary(self) -> dict[str, Any]:
        """The per-scene facts printed by ``prosim inspect`` and stored in cache indexes."""
        return {
            "scenario_id": self.scenario_id,
            "format": self.source.format,
            "path": self.source.path,
            "record": self.source.record,
            "num_agents": self.num_agents,
            "agents_by_type": self.agents.counts_by_type(),
            "num_steps": self.num_steps,
            "dt": round(self.dt, 6),
            "current_index": self.current_index,
            "sdc_id": self.sdc_id,
            "map_features": self.map.counts_by_kind(),
            "lanes_with_signal_states": self.signals.num_lanes_with_states,
            "incomplete": list(self.incomplete),
        }
