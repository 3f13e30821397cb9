"""Read a ``prosim export --format womd`` TFRecord with Waymo's own classes and compare it with the source.

Run with the waymo-open-dataset venv's python (``scripts/check_official_wosac.sh``); never imports prosim.

usage: python official_womd_export.py --exported OUT.tfrecord --original SOURCE.tfrecord

Checks, with ``tf.data.TFRecordDataset`` + ``scenario_pb2.Scenario`` (Waymo's reader) on both files: same
scenario id, current step and SDC; every exported track is a source track (same id and type) whose states up
to the current step are the log's; the sim agents (``submission_specs.get_sim_agent_ids``) are the same; the
map features and the traffic-light states up to the current step are the source's; one state per timestamp.
Prints one JSON object; exits 1 when a check fails.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import tensorflow as tf
from waymo_open_dataset.protos import scenario_pb2
from waymo_open_dataset.utils.sim_agents import submission_specs


def read(path: str) -> scenario_pb2.Scenario:
    recs = [r.numpy() for r in tf.data.TFRecordDataset(path)]
    assert len(recs) == 1, f"{path}: {len(recs)} records, expected 1"
    return scenario_pb2.Scenario.FromString(recs[0])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--exported", required=True)
    ap.add_argument("--original", required=True)
    args = ap.parse_args()
    ex, og = read(args.exported), read(args.original)
    problems: list[str] = []
    ci = og.current_time_index
    if ex.scenario_id != og.scenario_id:
        problems.append(f"scenario id {ex.scenario_id} != {og.scenario_id}")
    if ex.current_time_index != ci:
        problems.append(f"current_time_index {ex.current_time_index} != {ci}")
    if ex.tracks[ex.sdc_track_index].id != og.tracks[og.sdc_track_index].id:
        problems.append("SDC differs")
    by_id = {t.id: t for t in og.tracks}
    for t in ex.tracks:
        if len(t.states) != len(ex.timestamps_seconds):
            problems.append(
                f"track {t.id}: {len(t.states)} states for {len(ex.timestamps_seconds)} timestamps"
            )
        o = by_id.get(t.id)
        if o is None or o.object_type != t.object_type:
            problems.append(f"track {t.id} is not a source track of the same type")
            continue
        for s in range(ci + 1):
            a, b = t.states[s], o.states[s]
            dh = abs((a.heading - b.heading + math.pi) % (2 * math.pi) - math.pi)  # prosim wraps to (-pi, pi]
            if a.valid != b.valid or (
                a.valid
                and (abs(a.center_x - b.center_x) > 1e-2 or abs(a.center_y - b.center_y) > 1e-2 or dh > 1e-4)
            ):
                problems.append(f"track {t.id} step {s} differs from the log")
                break
    sim_ex = sorted(submission_specs.get_sim_agent_ids(ex, submission_specs.ChallengeType.SIM_AGENTS))
    sim_og = sorted(submission_specs.get_sim_agent_ids(og, submission_specs.ChallengeType.SIM_AGENTS))
    if sim_ex != sim_og:
        problems.append(f"sim agents differ: {len(sim_ex)} vs {len(sim_og)}")
    if sorted(f.id for f in ex.map_features) != sorted(f.id for f in og.map_features):
        problems.append("map feature ids differ")
    for s in range(ci + 1):
        a = sorted((x.lane, x.state) for x in ex.dynamic_map_states[s].lane_states)
        b = sorted((x.lane, x.state) for x in og.dynamic_map_states[s].lane_states)
        if a != b:
            problems.append(f"traffic lights differ at step {s}")
            break
    moved = sum(1 for t in ex.tracks if t.id in sim_ex and t.states[-1].valid)
    print(
        json.dumps(
            {
                "exported": args.exported,
                "reader": "waymo_open_dataset scenario_pb2 + tf.data",
                "scenario_id": ex.scenario_id,
                "tracks": len(ex.tracks),
                "source_tracks": len(og.tracks),
                "steps": len(ex.timestamps_seconds),
                "sim_agents": len(sim_ex),
                "sim_agents_valid_at_last_step": moved,
                "map_features": len(ex.map_features),
                "check": "passed" if not problems else "failed",
                "problems": problems[:10],
            }
        )
    )
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
