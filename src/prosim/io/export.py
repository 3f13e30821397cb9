"""Write a :class:`~prosim.scene.Scene` for other simulators: ScenarioNet / MetaDrive and WOMD.

* :func:`to_scenarionet` -> a ScenarioNet ``ScenarioDescription`` dict (the layout of ScenarioNet's WOMD
  converter: per track ``position [T, 3]``, ``heading [T]``, ``velocity [T, 2]``, ``length / width / height
  [T, 1]``, ``valid [T]``, zeros at invalid steps; WOMD's type names; ``metadata`` with ``ts``,
  ``metadrive_processed``, ``coordinate``, ``sdc_id``, ``current_time_index``, ``tracks_to_predict``,
  ``objects_of_interest``, ``object_summary``; only native Python containers and numpy arrays, string keys), coordinates in the
  source frame (``coordinate = "waymo"``). ``extra`` (e.g. the prompts and the policy) goes into
  ``metadata["prosim"]`` as plain JSON-like values. :func:`write_scenarionet` pickles it as a single file
  or as a dataset directory (``sd_prosim_<id>.pkl`` + ``dataset_summary.pkl`` + ``dataset_mapping.pkl``).
* :func:`to_womd_scenario` -> a serialised ``waymo.open_dataset.Scenario`` (source frame, one state per step,
  ``dynamic_map_states`` per step, the map, SDC / tracks_to_predict / objects_of_interest);
  :func:`write_womd` writes it as a one-record TFRecord that :class:`prosim.io.womd.WomdScenarioReader`
  and Waymo's tools read.

Both read back through prosim's readers into the same scene arrays (tests/io/test_export.py).
"""

from __future__ import annotations

import math
import os
import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from prosim.errors import ConfigError
from prosim.scene import (
    AgentType,
    LaneType,
    MapFeatureKind,
    MapRelation,
    RoadEdgeType,
    RoadLineType,
    Scene,
    SignalState,
)
from prosim.utils.atomic import atomic_write_bytes

#: ScenarioNet / MetaDrive names of prosim's enums
_AGENT = {
    AgentType.VEHICLE: "VEHICLE",
    AgentType.PEDESTRIAN: "PEDESTRIAN",
    AgentType.CYCLIST: "CYCLIST",
    AgentType.OTHER: "OTHER",
}
_LANE = {
    LaneType.UNDEFINED: "LANE_UNKNOWN",
    LaneType.FREEWAY: "LANE_FREEWAY",
    LaneType.SURFACE_STREET: "LANE_SURFACE_STREET",
    LaneType.BIKE_LANE: "LANE_BIKE_LANE",
}
_EDGE = {
    RoadEdgeType.UNKNOWN: "ROAD_EDGE_UNKNOWN",
    RoadEdgeType.BOUNDARY: "ROAD_EDGE_BOUNDARY",
    RoadEdgeType.MEDIAN: "ROAD_EDGE_MEDIAN",
}
_POLY = {
    MapFeatureKind.CROSSWALK: "CROSSWALK",
    MapFeatureKind.SPEED_BUMP: "SPEED_BUMP",
    MapFeatureKind.DRIVEWAY: "DRIVEWAY",
}
_KMH = 1000.0 / 3600.0
_MPH = 1609.344 / 3600.0
#: ``version`` written into ScenarioNet files (the MetaDrive data version they follow)
SCENARIONET_VERSION = "MetaDrive v0.4.3"


def _plain(value: Any) -> Any:
    """JSON-like native Python values (numpy scalars -> int/float/bool, tuples kept as lists)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def _road_line_name(sub: int) -> str:
    try:
        return f"ROAD_LINE_{RoadLineType(sub).name}"
    except ValueError:
        return "ROAD_LINE_UNKNOWN"


def _object_summary(tid: str, kind: str, pos: np.ndarray, valid: np.ndarray) -> dict[str, Any]:
    """ScenarioNet's per-track ``metadata.object_summary`` entry (moving distance over valid steps, m)."""
    xy = pos[valid][:, :2].astype(np.float64)
    dist = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0
    run = 0
    for v in valid:
        if v:
            run += 1
        elif run:
            break
    return {
        "type": kind,
        "object_id": tid,
        "track_length": len(valid),
        "moving_distance": dist,
        "valid_length": int(valid.sum()),
        "continuous_valid_length": run,
    }


def to_scenarionet(
    scene: Scene, extra: Mapping[str, Any] | None = None, dataset: str = "prosim"
) -> dict[str, Any]:
    """The ScenarioNet ``ScenarioDescription`` dict of ``scene`` (see the module doc)."""
    if not scene.scenario_id:
        raise ConfigError(
            "the scene has no scenario id; ScenarioNet files are keyed by it", field="scenario_id"
        )
    ag = scene.agents
    t = ag.num_steps
    origin = np.asarray(scene.frame.origin, dtype=np.float64)
    tracks: dict[str, Any] = {}
    summaries: dict[str, Any] = {}
    for i, tid in enumerate(ag.ids):
        v = ag.valid[i]
        pos = np.where(v[:, None], ag.position[i].astype(np.float64) + origin, 0.0).astype(np.float32)
        kind = _AGENT.get(AgentType(int(ag.types[i])), "OTHER")
        state = {
            "position": pos,
            "heading": np.where(v, ag.heading[i], 0.0).astype(np.float32),
            "velocity": np.where(v[:, None], ag.velocity[i], 0.0).astype(np.float32),
            "length": np.where(v, ag.size[i, :, 0], 0.0).astype(np.float32)[:, None],
            "width": np.where(v, ag.size[i, :, 1], 0.0).astype(np.float32)[:, None],
            "height": np.where(v, ag.size[i, :, 2], 0.0).astype(np.float32)[:, None],
            "valid": v.copy(),
        }
        tracks[tid] = {
            "type": kind,
            "state": state,
            "metadata": {
                "track_length": t,
                "type": kind,
                "object_id": tid,
                "original_id": tid,
                "dataset": dataset,
            },
        }
        summaries[tid] = _object_summary(tid, kind, pos, v)
    rm = scene.map
    fid = [str(int(x)) for x in rm.feature_ids]
    features: dict[str, Any] = {}
    for f in range(rm.num_features):
        kind = MapFeatureKind(int(rm.kinds[f]))
        pts = rm.polyline(f).astype(np.float64) + origin
        sub = int(rm.subtypes[f])
        if kind == MapFeatureKind.LANE:
            feat: dict[str, Any] = {
                "type": _LANE.get(LaneType(sub), "LANE_UNKNOWN") if sub in set(LaneType) else "LANE_UNKNOWN",
                "polyline": pts,
            }
            for key, rel in (
                ("entry_lanes", MapRelation.ENTRY),
                ("exit_lanes", MapRelation.EXIT),
                ("left_neighbor", MapRelation.LEFT_NEIGHBOR),
                ("right_neighbor", MapRelation.RIGHT_NEIGHBOR),
            ):
                feat[key] = [fid[int(j)] for j in rm.neighbors(f, rel)]
            speed = float(rm.speed_limit[f])
            if math.isfinite(speed):
                feat["speed_limit_kmh"] = speed / _KMH
                feat["speed_limit_mph"] = speed / _MPH
        elif kind == MapFeatureKind.ROAD_LINE:
            feat = {"type": _road_line_name(sub), "polyline": pts}
        elif kind == MapFeatureKind.ROAD_EDGE:
            feat = {
                "type": _EDGE.get(RoadEdgeType(sub), "ROAD_EDGE_UNKNOWN")
                if sub in set(RoadEdgeType)
                else "ROAD_EDGE_UNKNOWN",
                "polyline": pts,
            }
        elif kind == MapFeatureKind.STOP_SIGN:
            feat = {
                "type": "STOP_SIGN",
                "position": pts[0],
                "lane": [fid[int(j)] for j in rm.neighbors(f, MapRelation.STOP_CONTROLS)],
            }
        else:
            feat = {"type": _POLY[kind], "polygon": pts}
        features[fid[f]] = feat
    dyn: dict[str, Any] = {}
    sig = scene.signals
    for k in range(sig.num_lanes):
        lane = str(int(sig.lane_ids[k]))
        names = [f"LANE_STATE_{SignalState(int(s)).name}" for s in sig.states[k]]
        dyn[lane] = {
            "type": "TRAFFIC_LIGHT",
            "lane": lane,
            "stop_point": sig.stop_points[k].astype(np.float64) + origin,
            "state": {"object_state": names},
            "metadata": {"track_length": t, "type": "TRAFFIC_LIGHT", "object_id": lane, "dataset": dataset},
        }
    ttp = {
        ag.ids[int(i)]: {
            "track_index": int(i),
            "track_id": ag.ids[int(i)],
            "difficulty": 0,
            "object_type": _AGENT.get(AgentType(int(ag.types[int(i)])), "OTHER"),
        }
        for i in scene.tracks_to_predict
    }
    meta: dict[str, Any] = {
        "ts": (np.arange(t) * scene.dt).astype(np.float64),
        "metadrive_processed": False,
        "coordinate": "waymo",
        "dataset": dataset,
        "scenario_id": scene.scenario_id,
        "id": scene.scenario_id,
        "source_file": str(scene.source.path),
        "track_length": t,
        "current_time_index": scene.current_index,
        "sdc_id": scene.sdc_id,
        "sdc_track_index": scene.sdc_index,
        "tracks_to_predict": ttp,
        "objects_of_interest": [ag.ids[int(i)] for i in scene.objects_of_interest],
        "sample_rate": scene.dt,
        "object_summary": summaries,
        "prosim": _plain(dict(extra or {})),
    }
    return {
        "id": scene.scenario_id,
        "version": SCENARIONET_VERSION,
        "length": t,
        "tracks": tracks,
        "dynamic_map_states": dyn,
        "map_features": features,
        "metadata": meta,
    }


def scenarionet_file_name(scenario_id: str, dataset: str = "prosim") -> str:
    """``sd_prosim_<id>.pkl`` (ScenarioNet's ``sd_<dataset>_<version>_<id>.pkl`` without a version)."""
    return f"sd_{dataset}_{scenario_id}.pkl"


def write_scenarionet(scenario: dict[str, Any], out: str | os.PathLike[str]) -> Path:
    """Pickle ``scenario`` to ``out`` (a ``.pkl`` file) or into the dataset directory ``out`` (with
    ``dataset_summary.pkl`` and ``dataset_mapping.pkl`` listing it; other scenarios there are kept). Atomic."""
    p = Path(out)
    blob = pickle.dumps(scenario, protocol=4)
    if p.suffix == ".pkl":
        atomic_write_bytes(p, blob)
        return p
    if p.exists() and not p.is_dir():
        raise ConfigError("exists and is not a directory", path=p, field="--out")
    p.mkdir(parents=True, exist_ok=True)
    name = scenarionet_file_name(str(scenario["id"]), str(scenario["metadata"].get("dataset", "prosim")))
    atomic_write_bytes(p / name, blob)
    summary: dict[str, Any] = {}
    mapping: dict[str, str] = {}
    if (p / "dataset_summary.pkl").is_file():
        from prosim.io.safe_pickle import restricted_load

        summary = dict(restricted_load(p / "dataset_summary.pkl"))
        if (p / "dataset_mapping.pkl").is_file():
            mapping = dict(restricted_load(p / "dataset_mapping.pkl"))
    meta = {k: v for k, v in scenario["metadata"].items() if k != "ts"}
    summary[name] = meta
    mapping[name] = ""
    atomic_write_bytes(p / "dataset_summary.pkl", pickle.dumps(summary, protocol=4))
    atomic_write_bytes(p / "dataset_mapping.pkl", pickle.dumps(mapping, protocol=4))
    return p / name


def to_womd_scenario(scene: Scene) -> bytes:
    """The serialised ``waymo.open_dataset.Scenario`` of ``scene`` (source frame; see the module doc)."""
    from prosim.io.womd_proto import message_class

    if not scene.scenario_id:
        raise ConfigError("the scene has no scenario id; a WOMD Scenario needs one", field="scenario_id")
    msg = message_class("Scenario")()
    ag = scene.agents
    t = ag.num_steps
    origin = np.asarray(scene.frame.origin, dtype=np.float64)
    msg.scenario_id = scene.scenario_id
    msg.timestamps_seconds.extend((np.arange(t) * scene.dt).round(6).tolist())
    msg.current_time_index = scene.current_index
    msg.sdc_track_index = scene.sdc_index
    for i, tid in enumerate(ag.ids):
        try:
            n = int(tid)
        except ValueError:
            raise ConfigError(
                f"agent id {tid!r} is not an integer; WOMD track ids are int32", field=f"agents.ids[{i}]"
            ) from None
        tr = msg.tracks.add()
        tr.id = n
        tr.object_type = int(ag.types[i]) if int(ag.types[i]) in (1, 2, 3, 4) else 4
        v = ag.valid[i]
        pos = ag.position[i].astype(np.float64) + origin
        for s in range(t):
            st = tr.states.add()
            if not v[s]:
                st.valid = False
                continue
            st.center_x, st.center_y, st.center_z = (float(x) for x in pos[s])
            st.length, st.width, st.height = (float(x) for x in ag.size[i, s])
            st.heading = float(ag.heading[i, s])
            st.velocity_x, st.velocity_y = (float(x) for x in ag.velocity[i, s])
            st.valid = True
    for k in scene.tracks_to_predict:
        rp = msg.tracks_to_predict.add()
        rp.track_index = int(k)
    msg.objects_of_interest.extend(int(ag.ids[int(k)]) for k in scene.objects_of_interest)
    rm = scene.map
    for f in range(rm.num_features):
        kind = MapFeatureKind(int(rm.kinds[f]))
        mf = msg.map_features.add()
        mf.id = int(rm.feature_ids[f])
        pts = rm.polyline(f).astype(np.float64) + origin
        sub = int(rm.subtypes[f])

        def fill(repeated: Any, pts: np.ndarray = pts) -> None:
            for x, y, z in pts:
                mp = repeated.add()
                mp.x, mp.y, mp.z = float(x), float(y), float(z)

        if kind == MapFeatureKind.LANE:
            lane = mf.lane
            lane.type = sub
            speed = float(rm.speed_limit[f])
            if math.isfinite(speed):
                lane.speed_limit_mph = speed / _MPH
            fill(lane.polyline)
            lane.entry_lanes.extend(int(rm.feature_ids[j]) for j in rm.neighbors(f, MapRelation.ENTRY))
            lane.exit_lanes.extend(int(rm.feature_ids[j]) for j in rm.neighbors(f, MapRelation.EXIT))
            for j in rm.neighbors(f, MapRelation.LEFT_NEIGHBOR):
                lane.left_neighbors.add().feature_id = int(rm.feature_ids[j])
            for j in rm.neighbors(f, MapRelation.RIGHT_NEIGHBOR):
                lane.right_neighbors.add().feature_id = int(rm.feature_ids[j])
        elif kind == MapFeatureKind.ROAD_LINE:
            mf.road_line.type = sub
            fill(mf.road_line.polyline)
        elif kind == MapFeatureKind.ROAD_EDGE:
            mf.road_edge.type = sub
            fill(mf.road_edge.polyline)
        elif kind == MapFeatureKind.STOP_SIGN:
            x, y, z = pts[0]
            mf.stop_sign.position.x, mf.stop_sign.position.y, mf.stop_sign.position.z = (
                float(x),
                float(y),
                float(z),
            )
            mf.stop_sign.lane.extend(
                int(rm.feature_ids[j]) for j in rm.neighbors(f, MapRelation.STOP_CONTROLS)
            )
        else:
            fill(
                getattr(
                    mf,
                    {
                        MapFeatureKind.CROSSWALK: "crosswalk",
                        MapFeatureKind.SPEED_BUMP: "speed_bump",
                        MapFeatureKind.DRIVEWAY: "driveway",
                    }[kind],
                ).polygon
            )
    sig = scene.signals
    stops = sig.stop_points.astype(np.float64) + origin
    for s in range(t):
        dm = msg.dynamic_map_states.add()
        for k in range(sig.num_lanes):
            ls = dm.lane_states.add()
            ls.lane = int(sig.lane_ids[k])
            ls.state = int(sig.states[k, s])
            ls.stop_point.x, ls.stop_point.y, ls.stop_point.z = (float(v) for v in stops[k])
    return msg.SerializeToString()


def write_womd(scene: Scene, out: str | os.PathLike[str]) -> Path:
    """Write ``scene`` as a one-record WOMD Scenario TFRecord at ``out`` (atomic)."""
    from prosim.io.tfrecord import encode_record

    p = Path(out)
    atomic_write_bytes(p, encode_record(to_womd_scenario(scene)))
    return p


__all__ = ["SCENARIONET_VERSION", "to_scenarionet", "to_womd_scenario", "write_scenarionet", "write_womd"]
