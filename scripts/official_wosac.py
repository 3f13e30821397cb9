"""Waymo's own checks of WOSAC submissions (run with the waymo-open-dataset venv's python, not prosim's).

Used by ``scripts/check_official_wosac.sh``. Never imports prosim: it reads the submission files with the
official ``sim_agents_submission_pb2`` classes, validates them with
``waymo_open_dataset.utils.sim_agents.submission_specs`` and scores them with
``waymo_open_dataset.wdl_limited.sim_agents_metrics.metrics`` against the Scenario protos of a TFRecord.

usage: python official_wosac.py --scenarios FILE.tfrecord [--validate] NAME=SUBMISSION...

``SUBMISSION`` is a ``.binproto`` file, a directory of ``submission.binproto-NNNNN-of-NNNNN`` shards or
their ``.tar.gz``. Prints one JSON object per submission on stdout.

Scores are computed once per scenario with the package's current (2025) config; the 2024 config differs
from it only in two meta-metric weights (``distance_to_road_edge`` 0.1 vs 0.05, ``traffic_light_violation``
0 vs 0.05; same histograms), so its meta-metric and buckets are re-weighted from the same likelihoods with
the package's own aggregation functions. Both are computed with this package's feature code (1.6.7).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tarfile

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import tensorflow as tf

# the metric is small per scenario; TF's default thread pools thrash a shared machine
tf.config.threading.set_intra_op_parallelism_threads(int(os.environ.get("WOSAC_TF_THREADS", "1")))
tf.config.threading.set_inter_op_parallelism_threads(int(os.environ.get("WOSAC_TF_THREADS", "1")))
from google.protobuf import text_format
from waymo_open_dataset.protos import scenario_pb2, sim_agents_metrics_pb2, sim_agents_submission_pb2
from waymo_open_dataset.utils.sim_agents import submission_specs
from waymo_open_dataset.wdl_limited.sim_agents_metrics import metrics

SHARD = re.compile(r"^submission\.binproto-(\d{5})-of-(\d{5})$")
#: header fields the current proto marks REQUIRED for a valid submission (besides the type)
REQUIRED = (
    "account_name",
    "unique_method_name",
    "uses_lidar_data",
    "uses_camera_data",
    "uses_public_model_pretraining",
    "num_model_parameters",
    "acknowledge_complies_with_closed_loop_requirement",
)


def blobs(path: str) -> list[tuple[str, bytes]]:
    if os.path.isdir(path):
        names = sorted(n for n in os.listdir(path) if SHARD.match(n))
        return [(os.path.join(path, n), open(os.path.join(path, n), "rb").read()) for n in names]
    if tarfile.is_tarfile(path):
        with tarfile.open(path, "r:*") as tar:
            return [
                (f"{path}:{m.name}", tar.extractfile(m).read())
                for m in tar.getmembers()
                if m.isfile() and SHARD.match(os.path.basename(m.name))
            ]
    return [(path, open(path, "rb").read())]


def load_config(challenge: str) -> sim_agents_metrics_pb2.SimAgentMetricsConfig:
    """The challenge's metric config from the package (``metrics.load_metrics_config`` opens a path relative to
    site-packages, so read the same textproto next to the module instead)."""
    name = (
        "challenge_2025_sim_agents_config.textproto"
        if challenge == "2025"
        else "challenge_2024_config.textproto"
    )
    cfg = sim_agents_metrics_pb2.SimAgentMetricsConfig()
    with open(os.path.join(os.path.dirname(metrics.__file__), name)) as fh:
        text_format.Parse(fh.read(), cfg)
    return cfg


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenarios", required=True)
    ap.add_argument(
        "--validate",
        action="store_true",
        help="run submission_specs validation + the header check instead of scoring",
    )
    ap.add_argument("submissions", nargs="+", metavar="NAME=PATH")
    args = ap.parse_args()
    scenarios = {}
    for rec in tf.data.TFRecordDataset(args.scenarios):
        sc = scenario_pb2.Scenario.FromString(rec.numpy())
        scenarios[sc.scenario_id] = sc
    configs = {c: load_config(c) for c in ("2024", "2025")}
    config = configs["2025"]
    for item in args.submissions:
        name, _, path = item.partition("=")
        out = {"name": name, "path": path, "package": "waymo-open-dataset-tf-2-12-0"}
        per = []
        problems = []
        n_shards = 0
        for where, data in blobs(path):
            n_shards += 1
            sub = sim_agents_submission_pb2.SimAgentsChallengeSubmission.FromString(data)
            if args.validate:
                if sub.submission_type != sub.SIM_AGENTS_SUBMISSION:
                    problems.append(f"{where}: submission_type is not SIM_AGENTS_SUBMISSION")
                for f in REQUIRED:
                    if not sub.HasField(f):
                        problems.append(f"{where}: required header field {f} is not set")
            for sr in sub.scenario_rollouts:
                sc = scenarios.get(sr.scenario_id)
                if sc is None:
                    problems.append(f"{where}: scenario {sr.scenario_id} is not in {args.scenarios}")
                    continue
                if args.validate:
                    try:
                        submission_specs.validate_scenario_rollouts(sr, sc)
                    except ValueError as err:
                        problems.append(f"{where}: scenario {sr.scenario_id}: {err}")
                    per.append(None)
                    continue
                m = metrics.compute_scenario_metrics_for_bundle(config, sc, sr)
                per.append(m)
        out["shards"] = n_shards
        out["scenarios"] = len(per)
        if args.validate:
            out["validation"] = "accepted" if not problems else "rejected"
        out["problems"] = problems
        if per and not args.validate:
            for ch, cfg in configs.items():
                scored = []
                for m in per:
                    m2 = sim_agents_metrics_pb2.SimAgentMetrics()
                    m2.CopyFrom(m)
                    m2.metametric = metrics._compute_metametric(cfg, m2)
                    scored.append(m2)
                agg = metrics.aggregate_scenario_metrics(scored)
                b = metrics.aggregate_metrics_to_buckets(cfg, agg)
                out[ch] = {
                    "composite": b.realism_meta_metric,
                    "kinematic": b.kinematic_metrics,
                    "interactive": b.interactive_metrics,
                    "map_based": b.map_based_metrics,
                    "min_ade": b.min_ade,
                }
        print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
