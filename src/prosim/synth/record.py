"""Run one SUMO simulation (libsumo) and cut WOMD-like scenes out of it.

After a warm-up, every vehicle and person is recorded at 10 Hz; each window of ``91`` steps
(``current_index`` 10: 1.1 s of history, 8 s of future) becomes one :class:`prosim.scene.Scene`
centred on an automatically chosen SDC (a moving car near one of the network's main junctions),
holding every agent that comes within ``radius`` metres of it.

Conversions from SUMO:

* SUMO reports a vehicle's *front bumper*; the box centre is shifted back by half the length along
  the heading.
* SUMO angles are degrees clockwise from north; scene headings are radians counter-clockwise from +x:
  ``heading = pi/2 - radians(angle)``.
* Velocity is the speed along the heading (SUMO's angle already follows lateral motion).
* Sizes come from the vType (libsumo reports no length / width for pedestrians on crossings and
  walking areas).
* Teleports (SUMO's jam resolution) make a vehicle vanish and reappear elsewhere; the recording
  splits such tracks and keeps the part that contains the current step.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from prosim.config import check_ints, check_numbers
from prosim.errors import ProsimError
from prosim.scene import SYNTHETIC_FORMAT, AgentType, Scene, SceneSource, make_scene
from prosim.synth.demand import Demand
from prosim.synth.mapconv import SumoMap, signal_state_table
from prosim.synth.networks import PARKING_VCLASS, Network
from prosim.synth.sumo_env import SumoError, binary, libsumo

log = logging.getLogger(__name__)

_VEHICLE_CLASSES = {
    "passenger",
    "truck",
    "bus",
    "motorcycle",
    "delivery",
    "trailer",
    "coach",
    "evehicle",
    "taxi",
    "emergency",
    "moped",
    PARKING_VCLASS,
}
_SDC_CLASSES = {"passenger"}


@dataclass(frozen=True)
class RecordConfig:
    """How scenes are cut out of a simulation.

    Attributes:
        warmup_s: simulated seconds before the first window (the network fills up).
        windows: scenes (time windows) per simulation.
        stride_steps: steps between the starts of consecutive windows (100 = 10 s, windows disjoint).
        history_steps: steps up to and including the current one (11: ``current_index`` 10).
        future_steps: steps after the current one (80: 8 s).
        dt: seconds per step (SUMO's ``--step-length``).
        radius: metres; agents that come this close to the SDC's current position are recorded.
        map_radius: metres; map features whose bounding box comes this close are kept.
        sdc_search_radius: metres around a network centre in which the SDC is chosen.
        max_tracks_to_predict: SDC included.
        heading_smoothing: half-width in steps of the centred moving average applied to the headings of
            vehicles and cyclists (SUMO snaps a vehicle's angle to the lane direction, so it kinks where a
            junction's turn path meets the next lane; a body's heading does not). 0 disables it.
    """

    warmup_s: float = 100.0
    windows: int = 4
    stride_steps: int = 100
    history_steps: int = 11
    future_steps: int = 80
    dt: float = 0.1
    radius: float = 120.0
    map_radius: float = 150.0
    sdc_search_radius: float = 45.0
    max_tracks_to_predict: int = 8
    heading_smoothing: int = 2

    @property
    def window_steps(self) -> int:
        return self.history_steps + self.future_steps

    @property
    def record_steps(self) -> int:
        return (self.windows - 1) * self.stride_steps + self.window_steps

    @property
    def end_s(self) -> float:
        return self.warmup_s + self.record_steps * self.dt + 1.0


@dataclass(frozen=True)
class EventConfig:
    """Scripted manoeuvres injected into a SUMO simulation (``prosim synth --events``).

    SUMO's drivers brake gently, change lanes over the whole ``--lanechange.duration`` and walk at about
    1.3 m/s, so a corpus of plain SUMO logs holds almost no hard stop, brisk lane change or jogging
    pedestrian; the behaviour a triggered prompt of an AV test asks for (``examples/scenarios``). With
    events, each recorded window gets, at random steps of its future part, these manoeuvres by agents
    near the window's network centre (the recording's SDC is chosen there):

    Attributes:
        brakes: hard stops per window: a vehicle faster than ``brake_min_speed`` brakes to a stand at a
            deceleration drawn from ``brake_decel`` (m/s^2), holds still for ``hold_s`` seconds and drives
            on (most holds outlast the window: the log then ends at the stop, so its labelled goal is the
            stop point, as a triggered "brake to a stop here" prompt asks). Its followers see the raised
            deceleration (SUMO's car-following model accounts for it).
        brake_decel: (low, high) m/s^2. brake_min_speed: m/s. hold_s: (low, high) seconds.
        lane_changes: lane changes per window requested of a vehicle on a multi-lane road (to a
            neighbouring lane; SUMO performs it when the gap is safe).
        lc_duration: (low, high) seconds: the simulation's lane-change duration is drawn from this range
            instead of the plain corpus's 2.5-4.5 s (sublane models: the vehicle's lateral speed is raised
            so that a 3.2 m lane takes as long).
        joggers: pedestrians per window whose walking speed is raised to one drawn from ``jog_speed``.
        jog_speed: (low, high) m/s.
        radius: metres from the window's centre within which agents are picked (the SDC is chosen within
            45 m of it, and an agent of a manoeuvre in the window's future is made a track to predict, ahead
            of the others, when it is within the usual 60 m of the SDC).
        first_step, last_step: the steps after the window's current step between which events start.
    """

    brakes: int = 3
    brake_decel: tuple[float, float] = (4.5, 8.0)
    brake_min_speed: float = 5.0
    hold_s: tuple[float, float] = (2.0, 10.0)
    lane_changes: int = 2
    lc_duration: tuple[float, float] = (1.2, 2.5)
    joggers: int = 2
    jog_speed: tuple[float, float] = (2.0, 3.5)
    radius: float = 40.0
    first_step: int = 5
    last_step: int = 45

    def __post_init__(self) -> None:
        for name in ("brake_decel", "hold_s", "lc_duration", "jog_speed"):
            lo, hi = getattr(self, name)
            if not 0.0 < lo <= hi:
                raise ProsimError(
                    f"events.{name} must be (low, high) with 0 < low <= high, got ({lo}, {hi})",
                    field=f"events.{name}",
                )
        check_ints(
            self, ("brakes", "lane_changes", "joggers", "first_step", "last_step"), minimum=0, prefix="events"
        )
        check_numbers(self, positive=("radius",), non_negative=("brake_min_speed",), prefix="events")
        if not self.first_step <= self.last_step:
            raise ProsimError(
                f"events: expected first_step <= last_step, got {self.first_step}, {self.last_step}",
                field="events.first_step",
            )


@dataclass
class _Event:
    step: int  # recording step at which it starts
    kind: Literal["brake", "lane", "jog"]
    centre: np.ndarray
    value: float  # deceleration m/s^2 | lane-change direction draw | walking speed m/s
    hold_steps: int = 0


class _EventDriver:
    """Applies :class:`EventConfig` manoeuvres during :func:`simulate`'s recording loop (libsumo calls)."""

    def __init__(
        self,
        ls: Any,
        events: EventConfig,
        config: RecordConfig,
        centres: np.ndarray,
        rng: np.random.Generator,
        sublane: bool,
        lc_duration: float,
    ):
        self.ls, self.tc = ls, ls.constants  # the libsumo module of the running simulation
        self.cfg = events
        self.sublane, self.lc_duration = sublane, lc_duration
        self.rng = rng
        self.dt = config.dt
        self.pending: list[_Event] = []
        cur = config.history_steps - 1
        for w in range(config.windows):
            centre = np.asarray(centres[w % len(centres)], dtype=np.float64)
            base = w * config.stride_steps + cur
            kinds: tuple[tuple[Literal["brake", "lane", "jog"], int], ...] = (
                ("brake", events.brakes),
                ("lane", events.lane_changes),
                ("jog", events.joggers),
            )
            for kind, count in kinds:
                for _ in range(count):
                    step = base + int(rng.integers(events.first_step, events.last_step + 1))
                    if kind == "brake":
                        value = float(rng.uniform(*events.brake_decel))
                        hold = int(round(rng.uniform(*events.hold_s) / config.dt))
                    elif kind == "jog":
                        value, hold = float(rng.uniform(*events.jog_speed)), 0
                    else:
                        value, hold = float(rng.uniform()), 0
                    self.pending.append(_Event(step, kind, centre, value, hold))
        self.pending.sort(key=lambda e: e.step)
        self.releases: list[tuple[int, str, float]] = []  # (step, vehicle, decel to restore)
        self.busy: set[str] = set()
        self.applied: list[tuple[str, int]] = []  # (agent id as recorded, step)

    def _pick(
        self,
        results: dict[str, dict[int, Any]],
        centre: np.ndarray,
        ok: Callable[[str, dict[int, Any]], bool],
    ) -> str | None:
        """A random agent of ``results`` (subscription results) within ``radius`` of ``centre`` passing ``ok``."""
        cand = []
        for sid, r in results.items():
            if sid in self.busy:
                continue
            x, y = r[self.tc.VAR_POSITION]
            if math.hypot(x - centre[0], y - centre[1]) <= self.cfg.radius and ok(sid, r):
                cand.append(sid)
        if not cand:
            return None
        return sorted(cand)[int(self.rng.integers(0, len(cand)))]

    def step(
        self, step: int, vehicles: dict[str, dict[int, Any]], persons: dict[str, dict[int, Any]]
    ) -> None:
        """Release the brakes that are due and start the events due at recording step ``step`` (``vehicles``,
        ``persons``: this step's subscription results)."""
        ls = self.ls
        while self.releases and self.releases[0][0] <= step:
            _, vid, decel = self.releases.pop(0)
            try:
                ls.vehicle.setSpeed(vid, -1.0)
                ls.vehicle.setDecel(vid, decel)
            except Exception:  # the vehicle left the network meanwhile
                pass
        while self.pending and self.pending[0].step <= step:
            ev = self.pending.pop(0)
            try:
                self._apply(ev, step, vehicles, persons)
            except Exception as err:  # libsumo's TraCIException: a refused request is not an error here
                log.debug("event %s at step %d not applied: %s", ev.kind, step, err)

    def _apply(
        self, ev: _Event, step: int, vehicles: dict[str, dict[int, Any]], persons: dict[str, dict[int, Any]]
    ) -> None:
        ls, tc = self.ls, self.tc
        if ev.kind == "jog":
            pid = self._pick(persons, ev.centre, lambda sid, r: True)
            if pid is not None:
                ls.person.setSpeed(pid, ev.value)
                self.busy.add(pid)
                self.applied.append(("p:" + pid, step))
            return
        if ev.kind == "brake":
            vid = self._pick(
                vehicles,
                ev.centre,
                lambda sid, r: (
                    r[tc.VAR_SPEED] >= self.cfg.brake_min_speed
                    and not ls.vehicle.getRoadID(sid).startswith(":")
                ),
            )
            if vid is None:
                return
            decel = float(ls.vehicle.getDecel(vid))
            ls.vehicle.setDecel(vid, max(decel, ev.value))
            ls.vehicle.setEmergencyDecel(vid, max(float(ls.vehicle.getEmergencyDecel(vid)), ev.value + 1.0))
            ls.vehicle.setSpeed(vid, 0.0)
            stop_steps = int(math.ceil(vehicles[vid][tc.VAR_SPEED] / ev.value / self.dt))
            self.releases.append((step + stop_steps + ev.hold_steps, vid, decel))
            self.releases.sort()
            self.busy.add(vid)
            self.applied.append((vid, step))
            return

        def multi_lane(sid: str, r: dict[int, Any]) -> bool:
            road = ls.vehicle.getRoadID(sid)
            return r[tc.VAR_SPEED] >= 3.0 and not road.startswith(":") and ls.edge.getLaneNumber(road) > 1

        vid = self._pick(vehicles, ev.centre, multi_lane)
        if vid is None:
            return
        lanes = ls.edge.getLaneNumber(ls.vehicle.getRoadID(vid))
        idx = ls.vehicle.getLaneIndex(vid)
        target = idx + (1 if (ev.value < 0.5 and idx + 1 < lanes) or idx == 0 else -1)
        if self.sublane:
            ls.vehicle.setMaxSpeedLat(vid, 3.2 / self.lc_duration)
        ls.vehicle.changeLane(vid, target, 3.0)
        self.busy.add(vid)
        self.applied.append((vid, step))


@dataclass
class Recording:
    """Raw tracks of a simulation, network frame.

    Attributes:
        ids: ``N`` SUMO ids (persons prefixed ``p:``). types: ``[N]`` AgentType. vclass: ``N`` SUMO classes.
        front: ``[N, S, 2]`` front-bumper positions. angle: ``[N, S]`` SUMO degrees.
        speed: ``[N, S]`` m/s. lat_speed: ``[N, S]`` m/s to the left (sublane; diagnostics only).
        size: ``[N, 3]`` (length, width, height) metres.
        present: ``[N, S]`` bool. tls: id -> ``[S, links]`` uint8 SUMO state characters.
        events: ``(agent id, recording step)`` of each scripted manoeuvre applied (:class:`EventConfig`).
    """

    ids: list[str]
    types: np.ndarray
    vclass: list[str]
    front: np.ndarray
    angle: np.ndarray
    speed: np.ndarray
    lat_speed: np.ndarray
    size: np.ndarray
    present: np.ndarray
    tls: dict[str, np.ndarray]
    events: tuple[tuple[str, int], ...] = ()


def _sumo_args(net: Network, demand: Demand, seed: int, end: float, lc_duration: float) -> list[str]:
    args = [
        str(binary("sumo")),
        "-n",
        str(net.net_file),
        "-r",
        ",".join(str(p) for p in demand.route_files),
        "-a",
        str(demand.additional),
        "--step-length",
        "0.1",
        "--seed",
        str(seed % (2**31)),
        "--begin",
        "0",
        "--end",
        f"{end:.1f}",
        "--no-step-log",
        "true",
        "--no-warnings",
        "true",
        "--duration-log.disable",
        "true",
        "--time-to-teleport",
        "90",
        "--collision.action",
        "warn",
        "--collision.check-junctions",
        "true",
        "--max-depart-delay",
        "15",
        "--threads",
        "1",
        "--pedestrian.model",
        "striping",
        "--ignore-route-errors",
        "true",
        "--xml-validation",
        "never",
    ]
    if demand.sublane:
        args += ["--lateral-resolution", "0.8"]
    else:
        args += ["--lanechange.duration", f"{lc_duration:.2f}"]
    return args


def simulate(
    net: Network,
    demand: Demand,
    seed: int,
    config: RecordConfig,
    lc_duration: float,
    events: EventConfig | None = None,
    event_rng: np.random.Generator | None = None,
) -> Recording:
    """Run SUMO for ``config.end_s`` seconds and record the last ``config.record_steps`` steps.

    ``events`` (with its own ``event_rng``) injects scripted manoeuvres during the recording
    (:class:`EventConfig`).
    """
    ls = libsumo()
    tc = ls.constants
    vvars = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_SPEED_LAT, tc.VAR_TYPE]
    pvars = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_TYPE]
    try:
        ls.start(_sumo_args(net, demand, seed, config.end_s, lc_duration))
    except Exception as err:  # libsumo raises its own TraCIException / FatalTraCIError
        raise SumoError(f"sumo failed to start: {err}", path=net.net_file.parent) from None
    rows: dict[str, int] = {}
    vtype_of: list[str] = []
    rec: list[tuple[int, int, float, float, float, float, float]] = []
    tls_ids = list(ls.trafficlight.getIDList())
    tls_states: dict[str, list[str]] = {t: [] for t in tls_ids}
    driver = None
    if events is not None:
        driver = _EventDriver(
            ls,
            events,
            config,
            net.centres,
            event_rng or np.random.default_rng(seed),
            demand.sublane,
            lc_duration,
        )
    try:
        ls.simulationStep(config.warmup_s)
        for vid in ls.vehicle.getIDList():
            ls.vehicle.subscribe(vid, vvars)
        for pid in ls.person.getIDList():
            ls.person.subscribe(pid, pvars)
        for step in range(config.record_steps):
            ls.simulationStep()
            for vid in ls.simulation.getDepartedIDList():
                ls.vehicle.subscribe(vid, vvars)
            for pid in ls.simulation.getDepartedPersonIDList():
                ls.person.subscribe(pid, pvars)
            vehicles, persons = ls.vehicle.getAllSubscriptionResults(), ls.person.getAllSubscriptionResults()
            for prefix, results in (("", vehicles), ("p:", persons)):
                for sid, r in results.items():
                    key = prefix + sid
                    row = rows.get(key)
                    if row is None:
                        row = rows[key] = len(rows)
                        vtype_of.append(r[tc.VAR_TYPE])
                    x, y = r[tc.VAR_POSITION]
                    rec.append(
                        (step, row, x, y, r[tc.VAR_ANGLE], r[tc.VAR_SPEED], r.get(tc.VAR_SPEED_LAT, 0.0))
                    )
            for t in tls_ids:
                tls_states[t].append(ls.trafficlight.getRedYellowGreenState(t))
            if driver is not None:
                driver.step(step, vehicles, persons)
        type_info = {}
        for tid in sorted(set(vtype_of)):
            type_info[tid] = (
                ls.vehicletype.getVehicleClass(tid),
                ls.vehicletype.getLength(tid),
                ls.vehicletype.getWidth(tid),
                ls.vehicletype.getHeight(tid),
            )
    except Exception as err:  # libsumo's TraCIException / FatalTraCIError
        raise SumoError(f"sumo failed during the simulation: {err}", path=net.net_file.parent) from None
    finally:
        ls.close()
    n, s = len(rows), config.record_steps
    data = np.array(rec, dtype=np.float64).reshape(-1, 7)
    st, rw = data[:, 0].astype(np.int64), data[:, 1].astype(np.int64)
    ok = (np.abs(data[:, 2]) < 1e6) & (np.abs(data[:, 3]) < 1e6)
    front = np.zeros((n, s, 2))
    angle = np.zeros((n, s))
    speed = np.zeros((n, s))
    lat = np.zeros((n, s))
    present = np.zeros((n, s), bool)
    st, rw, data = st[ok], rw[ok], data[ok]
    front[rw, st] = data[:, 2:4]
    angle[rw, st] = data[:, 4]
    speed[rw, st] = np.maximum(data[:, 5], 0.0)
    lat[rw, st] = data[:, 6]
    present[rw, st] = True
    ids = list(rows)
    vclass = [type_info[t][0] for t in vtype_of]
    size = np.array([type_info[t][1:] for t in vtype_of], dtype=np.float64).reshape(n, 3)
    types = np.array(
        [
            AgentType.PEDESTRIAN
            if i.startswith("p:") or c == "pedestrian"
            else AgentType.CYCLIST
            if c == "bicycle"
            else AgentType.VEHICLE
            if c in _VEHICLE_CLASSES
            else AgentType.OTHER
            for i, c in zip(ids, vclass)
        ],
        dtype=np.int8,
    )
    tls = {}
    for t, states in tls_states.items():
        width = max((len(x) for x in states), default=0)
        tls[t] = np.frombuffer(
            "".join(x.ljust(width, "O") for x in states).encode("ascii"), dtype=np.uint8
        ).reshape(len(states), width)
    applied = tuple(driver.applied) if driver is not None else ()
    present = end_at_impossible_stops(types, speed, present, config.dt)
    return Recording(ids, types, vclass, front, angle, speed, lat, size, present, tls, applied)


#: m/s^2: a vehicle whose speed drops faster than this within one step has been stopped dead by SUMO (its
#: emergency stop when even ``emergencyDecel``, 9 m/s^2 here, cannot avoid a conflict; seen after scripted
#: hard stops: 7 -> 0 m/s in 0.1 s), which no real vehicle does.
MAX_VEHICLE_DECEL = 12.0


def end_at_impossible_stops(
    types: np.ndarray, speed: np.ndarray, present: np.ndarray, dt: float, limit: float = MAX_VEHICLE_DECEL
) -> np.ndarray:
    """``present [N, S]`` with each vehicle's track ended at its first step whose speed drop from the step
    before exceeds ``limit`` m/s^2 (``speed [N, S]`` m/s, ``types [N]`` :class:`AgentType`); the track up to
    there is kept, as a log whose agent leaves the sensor range."""
    both = present[:, 1:] & present[:, :-1]
    jump = both & ((speed[:, :-1] - speed[:, 1:]) > limit * dt) & (types == AgentType.VEHICLE)[:, None]
    if not jump.any():
        return present
    first = np.where(jump.any(axis=1), jump.argmax(axis=1) + 1, present.shape[1])
    return present & (np.arange(present.shape[1])[None, :] < first[:, None])


def _keep_segment(
    valid: np.ndarray, pos: np.ndarray, speed: np.ndarray, current: int, dt: float
) -> np.ndarray:
    """Invalidate track parts separated from the current step's part by a jump (a teleport).

    ``valid`` ``[N, T]``, ``pos`` ``[N, T, 2]``, ``speed`` ``[N, T]``. A jump is a step between two
    valid observations that moves farther than ``(max speed) * dt * 1.5 + 1 m``; tracks are also split
    at gaps in validity. Returns the new ``[N, T]`` mask.
    """
    n, t = valid.shape
    step = np.linalg.norm(np.diff(pos, axis=1), axis=2)
    vmax = np.maximum(speed[:, 1:], speed[:, :-1])
    cont = valid[:, 1:] & valid[:, :-1] & (step <= vmax * dt * 1.5 + 1.0)
    # segment id increases at every break (a step that is not continuous with the previous one)
    breaks = np.concatenate([np.ones((n, 1), bool), ~cont], axis=1)
    seg = np.cumsum(breaks, axis=1)
    anchor = np.where(valid[:, current], current, np.argmax(valid, axis=1))
    # for agents invalid at the current step keep their longest segment
    keep_seg = seg[np.arange(n), anchor].copy()
    not_cur = ~valid[:, current]
    if not_cur.any():
        for i in np.flatnonzero(not_cur):
            segs = seg[i][valid[i]]
            if segs.size:
                vals, counts = np.unique(segs, return_counts=True)
                keep_seg[i] = vals[np.argmax(counts)]
    return valid & (seg == keep_seg[:, None])


def cut_scenes(
    recording: Recording,
    smap: SumoMap,
    net: Network,
    config: RecordConfig,
    rng: np.random.Generator,
    scenario_prefix: str,
    source_path: str,
) -> list[Scene]:
    """Cut ``config.windows`` scenes out of ``recording``; windows without a usable SDC are skipped."""
    rec = recording
    heading_all = heading_from_sumo(rec.angle)
    scenes: list[Scene] = []
    links = smap.links
    for w in range(config.windows):
        t0 = w * config.stride_steps
        sl = slice(t0, t0 + config.window_steps)
        cur = config.history_steps - 1
        present = rec.present[:, sl]
        head = heading_all[:, sl]
        front = rec.front[:, sl]
        speed = rec.speed[:, sl]
        valid = _keep_segment(present, box_centre(front, head, rec.size[:, None, 0]), speed, cur, config.dt)
        wheeled = rec.types != AgentType.PEDESTRIAN
        head = np.where(wheeled[:, None], smooth_heading(head, valid, config.heading_smoothing), head)
        cos, sin = np.cos(head), np.sin(head)
        centre_pos = box_centre(front, head, rec.size[:, None, 0])
        centre = net.centres[w % len(net.centres)]
        is_sdc_class = np.array([c in _SDC_CLASSES for c in rec.vclass], bool)
        cand = is_sdc_class & valid.all(axis=1) & (speed[:, cur] >= 2.0)
        dist_c = np.linalg.norm(centre_pos[:, cur] - centre, axis=1)
        near = cand & (dist_c <= config.sdc_search_radius)
        if not near.any():
            near = cand & (dist_c <= 2 * config.sdc_search_radius)
        if not near.any():
            log.debug("%s window %d: no moving car near a centre; skipped", scenario_prefix, w)
            continue
        order = np.flatnonzero(near)[np.argsort(dist_c[near], kind="stable")]
        sdc = int(order[int(rng.integers(0, min(3, len(order))))])
        origin = centre_pos[sdc, cur]
        d = np.linalg.norm(centre_pos - origin, axis=2)
        within = (valid & (d <= config.radius)).any(axis=1)
        within[sdc] = True
        idx = np.flatnonzero(within)
        # SDC first, then by distance at the current (or first valid) step
        first = np.where(valid[idx, cur], cur, np.argmax(valid[idx], axis=1))
        dist0 = d[idx, first]
        dist0[idx == sdc] = -1.0
        idx = idx[np.argsort(dist0, kind="stable")]
        v = valid[idx]
        # SUMO's angle already turns with lateral (lane-change / sublane) motion, so the velocity is the
        # speed along the heading (adding the lateral speed again would double-count it)
        spd = speed[idx]
        vel = np.stack([spd * cos[idx], spd * sin[idx]], axis=-1)
        # tracks to predict: moving agents well observed in the future, nearest to the SDC
        moving = (spd * v).max(axis=1) > 1.0
        future_ok = v[:, cur] & (v[:, cur + 1 :].mean(axis=1) >= 0.8)
        ok = moving & future_ok & (d[idx, cur] <= 60.0)
        ok[0] = True
        ttp = np.flatnonzero(ok)
        if rec.events:  # agents of a scripted manoeuvre in this window's future come first (after the SDC)
            in_window = {a for a, step in rec.events if t0 + cur < step < t0 + config.window_steps}
            scripted = np.array([rec.ids[i] in in_window for i in idx[ttp]], bool)
            scripted[0] = False
            ttp = np.concatenate([ttp[:1], ttp[scripted], ttp[1:][~scripted[1:]]])
        ttp = ttp[: config.max_tracks_to_predict]
        mb, kept = smap.builder(origin, config.map_radius)
        sig_ids, sig_states, sig_stops = None, None, None
        sel = [k for k, link in enumerate(links) if link[2] in kept and link[0] in rec.tls]
        if sel:
            table = signal_state_table(np.array([links[k][3] for k in sel]))
            chars = np.stack(
                [
                    rec.tls[links[k][0]][sl, links[k][1]]
                    if links[k][1] < rec.tls[links[k][0]].shape[1]
                    else np.full(config.window_steps, ord("O"), np.uint8)
                    for k in sel
                ]
            )
            sig_states = table[np.arange(len(sel))[:, None], chars]
            sig_ids = np.array([links[k][2] for k in sel], np.int64)
            sig_stops = np.array([[*links[k][4], 0.0] for k in sel], np.float64)
        sid = f"{scenario_prefix}-w{w}"
        try:
            scene = make_scene(
                scenario_id=sid,
                agent_ids=[rec.ids[i] for i in idx],
                agent_types=rec.types[idx],
                position=centre_pos[idx],
                heading=head[idx],
                velocity=vel,
                size=np.broadcast_to(rec.size[idx][:, None, :], (len(idx), config.window_steps, 3)),
                valid=v,
                current_index=cur,
                sdc_index=0,
                source=SceneSource(SYNTHETIC_FORMAT, source_path, w),
                frame_name="sumo_network",
                map_builder=mb,
                signal_lane_ids=sig_ids,
                signal_states=sig_states,
                signal_stop_points=sig_stops,
                tracks_to_predict=ttp.tolist(),
                dt=config.dt,
            )
        except ProsimError as err:
            raise SumoError(f"could not build scene {sid}: {err}") from None
        scenes.append(scene)
    return scenes


def heading_from_sumo(angle_deg: np.ndarray) -> np.ndarray:
    """SUMO degrees clockwise from north -> radians counter-clockwise from +x, wrapped to (-pi, pi]."""
    a = np.pi / 2 - np.radians(np.asarray(angle_deg, dtype=np.float64))
    return np.pi - np.mod(np.pi - a, 2 * math.pi)


def smooth_heading(heading: np.ndarray, valid: np.ndarray, half_width: int) -> np.ndarray:
    """Centred moving average of unwrapped headings over valid steps.

    ``heading`` ``[N, T]`` radians, ``valid`` ``[N, T]``; each valid step averages the valid steps
    within ``half_width`` of it. Invalid steps are returned unchanged. Vectorised over agents.
    """
    if half_width <= 0 or heading.shape[1] < 2:
        return heading
    h = np.where(valid, heading, 0.0)
    # unwrap along time across valid steps: integrate wrapped differences between valid neighbours
    idx = np.where(valid, np.arange(h.shape[1])[None, :], 0)
    np.maximum.accumulate(idx, axis=1, out=idx)  # last valid step at or before t
    prev = np.take_along_axis(h, idx, axis=1)
    d = np.zeros_like(h)
    d[:, 1:] = np.where(valid[:, 1:], np.pi - np.mod(np.pi - (h[:, 1:] - prev[:, :-1]), 2 * np.pi), 0.0)
    first = np.argmax(valid, axis=1)
    base = h[np.arange(h.shape[0]), first]
    d[np.arange(h.shape[0]), first] = 0.0
    un = base[:, None] + np.cumsum(np.where(valid, d, 0.0), axis=1)
    w = valid.astype(np.float64)
    k = 2 * half_width + 1
    pad = ((0, 0), (half_width + 1, half_width))
    cs = np.cumsum(np.pad(un * w, pad), axis=1)
    cw = np.cumsum(np.pad(w, pad), axis=1)
    num = cs[:, k:] - cs[:, :-k]
    den = cw[:, k:] - cw[:, :-k]
    out = num / np.maximum(den, 1e-9)
    return np.where(valid & (den > 0), np.pi - np.mod(np.pi - out, 2 * np.pi), heading)


def box_centre(front: np.ndarray, heading: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Box centre from SUMO's front-bumper position: ``front - length / 2 * (cos, sin)(heading)``.

    ``front`` ``[..., 2]`` metres, ``heading`` ``[...]`` radians, ``length`` broadcastable to ``heading``.
    """
    return front - 0.5 * np.asarray(length)[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)


__all__ = [
    "RecordConfig",
    "EventConfig",
    "Recording",
    "simulate",
    "end_at_impossible_stops",
    "cut_scenes",
    "heading_from_sumo",
    "box_centre",
    "smooth_heading",
]
