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
from dataclasses import dataclass

import numpy as np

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


@dataclass
class Recording:
    """Raw tracks of a simulation, network frame.

    Attributes:
        ids: ``N`` SUMO ids (persons prefixed ``p:``). types: ``[N]`` AgentType. vclass: ``N`` SUMO classes.
        front: ``[N, S, 2]`` front-bumper positions. angle: ``[N, S]`` SUMO degrees.
        speed: ``[N, S]`` m/s. lat_speed: ``[N, S]`` m/s to the left (sublane; diagnostics only).
        size: ``[N, 3]`` (length, width, height) metres.
        present: ``[N, S]`` bool. tls: id -> ``[S, links]`` uint8 SUMO state characters.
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


def simulate(net: Network, demand: Demand, seed: int, config: RecordConfig, lc_duration: float) -> Recording:
    """Run SUMO for ``config.end_s`` seconds and record the last ``config.record_steps`` steps."""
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
            for prefix, results in (
                ("", ls.vehicle.getAllSubscriptionResults()),
                ("p:", ls.person.getAllSubscriptionResults()),
            ):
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
    return Recording(ids, types, vclass, front, angle, speed, lat, size, present, tls)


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
        ttp = np.flatnonzero(ok)[: config.max_tracks_to_predict]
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
    "Recording",
    "simulate",
    "cut_scenes",
    "heading_from_sumo",
    "box_centre",
    "smooth_heading",
]
