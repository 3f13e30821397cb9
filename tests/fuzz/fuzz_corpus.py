"""Corpus generator of the CLI-level fuzz run (issue 13): mutated inputs for every reader, the
native cache, prompt files and the local server.

:func:`generate` writes ``n`` cases under ``out`` (one folder per case) and returns their
descriptions ``{"id", "target", "path" | "request"}``. Seeds are small synthetic inputs built here
plus, when ``data_root`` (``PROSIM_TEST_DATA``) is given, copies of real files (in ``out`` only;
nothing is written into the data folder or the repository). Mutations are structural (a value
replaced by another type, a huge or negative number, a deep nest, a long string; a key deleted; a
list emptied or repeated) or byte-level (flips, truncation, inserted and duplicated chunks), plus
the fixed hostile cases of :mod:`hostile_pickles`. Everything is seeded: the same ``(n, seed)``
gives the same corpus.
"""

from __future__ import annotations

import copy
import json
import pickle
import random
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from hostile_pickles import hostile_pickles

#: Fuzz targets and their share of the cases.
TARGETS: dict[str, float] = {
    "gpudrive": 0.16,
    "scenarionet": 0.14,
    "trajdata": 0.08,
    "av2": 0.08,
    "womd": 0.08,
    "cache": 0.14,
    "prompts": 0.16,
    "server": 0.16,
}
_BIG = "__PROSIM_FUZZ_BIGINT__"
_DEEP = "__PROSIM_FUZZ_DEEP__"


# ------------------------------------------------------------------------------------ mutations
def _odd_values(rng: random.Random) -> list[Any]:
    return [
        None,
        True,
        False,
        0,
        -1,
        2**31,
        -(2**63),
        2**40,
        1e308,
        -1e-308,
        float("nan"),
        float("inf"),
        "",
        "x" * rng.choice([1, 300, 70_000]),
        "<img src=x onerror=alert(1)>",
        "\u202e\u0000\ud7ff",
        [],
        {},
        [1, 2, 3],
        {"a": 1},
        _BIG,
        _DEEP,
        [[[[[]]]]],
        "-10000",
        -10000.0,
        [None] * 5,
        {"x": "y", "y": 1, "z": None},
        3.5,
        "NaN",
    ]


def _copy1(v: Any) -> Any:
    return dict(v) if isinstance(v, dict) else list(v) if isinstance(v, list) else v


def mutate_structure(rng: random.Random, value: Any, count: int | None = None) -> Any:
    """A copy of JSON-like ``value`` with 1-4 structural mutations, each at the end of a random walk
    from the root (containers on the walk are copied, the rest is shared with ``value``)."""
    root = _copy1(value)
    for _ in range(count or rng.randint(1, 4)):
        parent, key, cur = None, None, root
        while isinstance(cur, (dict, list)) and cur and (parent is None or rng.random() < 0.8):
            k = rng.choice(list(cur)) if isinstance(cur, dict) else rng.randrange(len(cur))
            child = _copy1(cur[k])
            cur[k] = child
            parent, key, cur = cur, k, child
        if parent is None:
            return rng.choice(_odd_values(rng))
        op = rng.random()
        if op < 0.55:
            parent[key] = rng.choice(_odd_values(rng))
        elif op < 0.7 and isinstance(parent, dict):
            del parent[key]
        elif op < 0.8 and isinstance(parent[key], list):
            parent[key] = parent[key] * rng.choice([0, 2, 50])
        elif op < 0.9 and isinstance(parent[key], (int, float)) and not isinstance(parent[key], bool):
            parent[key] = parent[key] * rng.choice([-1, 10**6, 0]) + rng.choice([0, 1, -1])
        elif isinstance(parent, dict):
            parent[rng.choice(["extra", "__class__", "1", "objects", "metadata"])] = rng.choice(
                _odd_values(rng)
            )
        else:
            parent[key] = str(parent[key])
    return root


def dumps_json(value: Any) -> bytes:
    """JSON text of a mutated value (placeholders become a 5,000-digit integer / a 5,000-deep nest)."""
    text = json.dumps(value)
    return text.replace(f'"{_BIG}"', "9" * 5000).replace(f'"{_DEEP}"', "[" * 5000 + "]" * 5000).encode()


def mutate_bytes(rng: random.Random, data: bytes) -> bytes:
    """``data`` with 1-8 byte-level mutations."""
    b = bytearray(data)
    for _ in range(rng.randint(1, 8)):
        if not b:
            b += bytes(rng.randrange(256) for _ in range(16))
        op = rng.random()
        i = rng.randrange(len(b))
        if op < 0.5:
            b[i] ^= 1 << rng.randrange(8)
        elif op < 0.6:
            del b[i:]
        elif op < 0.75:
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
        elif op < 0.85:
            j = rng.randrange(len(b))
            b[i:i] = b[j : j + rng.randint(1, 256)]
        else:
            b[i] = rng.choice([0x00, 0xFF, 0x7F, 0x80])
    return bytes(b)


# ------------------------------------------------------------------------------------ seeds
def _synthetic_gpudrive(rng: random.Random) -> dict:
    t = 20
    objs = []
    for k in range(3):
        objs.append(
            {
                "position": [{"x": float(i + k), "y": float(k), "z": 0.0} for i in range(t)],
                "velocity": [{"x": 1.0, "y": 0.0} for _ in range(t)],
                "heading": [0.0] * t,
                "valid": [True] * t,
                "width": 2.0,
                "length": 4.5,
                "height": 1.5,
                "type": ["vehicle", "pedestrian", "cyclist"][k],
                "id": 10 + k,
                "goalPosition": {"x": 1.0, "y": 2.0},
                "mark_as_expert": False,
            }
        )
    roads = [
        {
            "geometry": [{"x": float(i), "y": -2.0} for i in range(10)],
            "type": "road_edge",
            "id": 1,
            "map_element_id": 15,
        },
        {"geometry": [{"x": float(i), "y": 0.0} for i in range(10)], "type": "lane", "id": 2},
    ]
    return {
        "name": "tfrecord-00000-of-00001_0.json",
        "scenario_id": "synthetic0",
        "objects": objs,
        "roads": roads,
        "tl_states": {"2": {"state": ["green"] * t, "x": [1.0], "y": [0.0]}},
        "metadata": {
            "sdc_track_index": 0,
            "tracks_to_predict": [{"track_index": 1, "difficulty": 1}],
            "objects_of_interest": [10, 11],
        },
    }


def _synthetic_scenarionet() -> dict:
    t = 20
    state = {
        "position": np.zeros((t, 3)),
        "heading": np.zeros(t),
        "velocity": np.zeros((t, 2)),
        "valid": np.ones(t),
        "length": np.full(t, 4.0),
        "width": np.full(t, 2.0),
        "height": np.ones(t),
    }
    return {
        "id": "sn0",
        "version": "1",
        "length": t,
        "dynamic_map_states": {
            "5": {
                "type": "TRAFFIC_LIGHT",
                "lane": 5,
                "stop_point": np.zeros(3),
                "state": {"object_state": ["LANE_STATE_GO"] * t},
            }
        },
        "map_features": {
            "5": {
                "type": "LANE_SURFACE_STREET",
                "polyline": np.zeros((4, 3)),
                "entry_lanes": [],
                "exit_lanes": ["6"],
                "left_neighbor": [],
                "right_neighbor": [],
            },
            "7": {"type": "ROAD_EDGE_BOUNDARY", "polyline": np.ones((3, 3))},
        },
        "metadata": {
            "sdc_id": "a",
            "dataset": "waymo",
            "scenario_id": "sn0",
            "current_time_index": 10,
            "tracks_to_predict": {"b": {}},
            "objects_of_interest": ["a"],
            "sample_rate": 0.1,
        },
        "tracks": {
            "a": {"type": "VEHICLE", "state": state, "metadata": {}},
            "b": {"type": "PEDESTRIAN", "state": copy.deepcopy(state), "metadata": {}},
        },
    }


def _to_plain(value: Any) -> Any:
    """JSON-like copy of a ScenarioDescription (arrays become lists), for structural mutation."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, dict):
        return {str(k): _to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [_to_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _real_values(value: Any) -> Any:
    """The placeholders as Python values (a 50-digit integer, a deep nest) for a pickle."""
    if value == _BIG:
        return 10**50
    if value == _DEEP:
        nest: list = []
        for _ in range(3000):
            nest = [nest]
        return nest
    if isinstance(value, dict):
        return {k: _real_values(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_real_values(v) for v in value]
    return value


def _from_plain(value: Any) -> Any:
    """Lists of numbers back to arrays (so the mutated pickle looks like a real one)."""
    if isinstance(value, dict):
        return {k: _from_plain(v) for k, v in value.items()}
    if isinstance(value, list):
        if value and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
            return np.asarray(value, dtype=np.float64)
        if value and all(
            isinstance(x, list)
            and x
            and all(isinstance(y, (int, float)) and not isinstance(y, bool) for y in x)
            for x in value
        ):
            try:
                return np.asarray(value, dtype=np.float64)
            except ValueError:
                return value
        return [_from_plain(v) for v in value]
    return value


def _prompts_seed() -> dict:
    return {
        "version": "1.0",
        "agents": [
            {
                "agent": "0",
                "goal": {"x": 5.0, "y": 1.0, "t": 4.0},
                "sketch": {"points": [[0.0, 0.0], [3.0, 0.5], [6.0, 1.0]]},
                "actions": [{"tag": "Accelerate", "t_start": 0.0, "t_end": 2.0}],
            }
        ],
        "interactions": [{"tag": "Following", "agents": ["0", "1"], "t_start": 0.0, "t_end": 3.0}],
        "text": "<A0> follows <A1> and speeds up",
    }


class _Seeds:
    """The seed inputs of every target (built once per corpus)."""

    def __init__(self, out: Path, data_root: Path | None) -> None:
        self.out = out
        self.data = data_root if data_root is not None and data_root.is_dir() else None
        self.gpudrive = [_synthetic_gpudrive(random.Random(0))]
        self.scenarionet = [_to_plain(_synthetic_scenarionet())]
        if self.data:
            small = self.data / "gpudrive_json" / "tfrecord-00002-of-01000_407.json"
            noct = self.data / "womd_json" / "tfrecord-00060-of-01000_450.json"
            for p in (small, noct):
                if p.is_file():
                    d = json.loads(p.read_text())
                    d["roads"] = d["roads"][:40]  # keep the layout, not the whole map: mutations stay fast
                    self.gpudrive.append(d)
            pkl = self.data / "scenarionet" / "nuscenes_2" / "0.pkl"
            if pkl.is_file():
                from prosim.io.safe_pickle import restricted_load

                sd = restricted_load(pkl)
                sd["map_features"] = dict(list(sd["map_features"].items())[:40])
                self.scenarionet.append(_to_plain(sd))
        self.trajdata: Path | None = None
        self.av2: Path | None = None
        self.womd: list[bytes] = []
        if self.data:
            env = self.data / "prosim_demo" / "trajdata_cache" / "waymo_train"
            if (env / "scene_4").is_dir():
                self.trajdata = out / "_seed_trajdata" / "waymo_train"
                (self.trajdata / "maps").mkdir(parents=True, exist_ok=True)
                shutil.copytree(env / "scene_4", self.trajdata / "scene_4", dirs_exist_ok=True)
                shutil.copy(env / "maps" / "waymo_train_4.pb", self.trajdata / "maps")
                shutil.copy(env / "scenes_list.dill", self.trajdata)
            av2 = (
                next((p for p in sorted((self.data / "av2").glob("*")) if p.is_dir()), None)
                if (self.data / "av2").is_dir()
                else None
            )
            if av2 is not None:
                self.av2 = out / "_seed_av2" / av2.name
                shutil.copytree(av2, self.av2, dirs_exist_ok=True)
            tf = self.data / "womd" / "womd_scenario_input.tfrecord"
            if tf.is_file():
                from prosim.io.tfrecord import iter_records

                self.womd = list(iter_records(tf))[:1]
        self.cache = self._build_cache()

    def _build_cache(self) -> Path:
        import prosim.api as ps
        from prosim.io.cache import CacheWriter

        path = self.out / "_seed_cache"
        if not (path / "manifest.json").is_file():
            with CacheWriter(path, shard_size=2) as w:
                for name in ("embedded#0", "embedded#1", "embedded#2"):
                    w.add(ps.load_scene(name))
        return path


# ------------------------------------------------------------------------------------ case makers
def _case_gpudrive(rng: random.Random, seeds: _Seeds, case: Path) -> dict:
    seed = rng.choice(seeds.gpudrive)
    path = case / "scene.json"
    if rng.random() < 0.7:
        path.write_bytes(dumps_json(mutate_structure(rng, seed)))
    else:
        path.write_bytes(mutate_bytes(rng, json.dumps(seed).encode()))
    return {"path": str(path)}


def _case_scenarionet(rng: random.Random, seeds: _Seeds, case: Path) -> dict:
    path = case / "sd_fuzz.pkl"
    r = rng.random()
    if r < 0.15:
        path.write_bytes(rng.choice(list(hostile_pickles().values())))
    elif r < 0.7:
        value = _real_values(mutate_structure(rng, rng.choice(seeds.scenarionet)))
        try:
            data = pickle.dumps(_from_plain(value), protocol=rng.choice([2, 4, 5]))
        except RecursionError:  # the deep nest: written by hand below
            data = b"\x80\x02" + b"]" * 3000 + b"a" * 2999 + b"."
        path.write_bytes(data)
    else:
        path.write_bytes(
            mutate_bytes(rng, pickle.dumps(_from_plain(rng.choice(seeds.scenarionet)), protocol=4))
        )
    return {"path": str(path)}


def _case_trajdata(rng: random.Random, seeds: _Seeds, case: Path) -> dict:
    if seeds.trajdata is None:
        return _case_scenarionet(rng, seeds, case)
    env = case / "waymo_train"
    shutil.copytree(seeds.trajdata, env)
    scene = env / "scene_4"
    r = rng.random()
    if r < 0.2:
        target = scene / "scene_metadata_dt0.10.dill"
        target.write_bytes(rng.choice(list(hostile_pickles().values())))
    elif r < 0.45:
        target = rng.choice([scene / "scene_metadata_dt0.10.dill", env / "scenes_list.dill"])
        target.write_bytes(mutate_bytes(rng, target.read_bytes()))
    elif r < 0.75:
        import pyarrow as pa
        from pyarrow import feather

        name = rng.choice(["tls_data_dt0.10.feather", "agent_data_dt0.10.feather"])
        table = feather.read_table(scene / name)
        col = rng.randrange(table.num_columns)
        arr = table.column(col).to_pylist()
        if arr:
            k = rng.randrange(len(arr))
            choice = (
                rng.choice([2**40, -1, 10**9, None, 0])
                if not isinstance(arr[k], str)
                else rng.choice(["", "x" * 1000, None, "1_2_3"])
            )
            arr[k] = choice
            try:
                table = table.set_column(
                    col, table.schema.field(col).name, pa.array(arr, table.schema.field(col).type)
                )
            except (pa.ArrowException, OverflowError, TypeError):
                table = table.set_column(col, table.schema.field(col).name, pa.array([str(x) for x in arr]))
        feather.write_feather(table, scene / name)
    else:
        target = rng.choice([env / "maps" / "waymo_train_4.pb", scene / "agent_data_dt0.10.feather"])
        target.write_bytes(mutate_bytes(rng, target.read_bytes()))
    return {"path": str(env)}


def _case_av2(rng: random.Random, seeds: _Seeds, case: Path) -> dict:
    if seeds.av2 is None:
        return _case_gpudrive(rng, seeds, case)
    d = case / seeds.av2.name
    shutil.copytree(seeds.av2, d)
    maps = sorted(d.glob("log_map_archive_*.json"))
    if maps and rng.random() < 0.6:
        m = maps[0]
        m.write_bytes(dumps_json(mutate_structure(rng, json.loads(m.read_text()))))
    else:
        target = rng.choice(sorted(d.iterdir()))
        target.write_bytes(mutate_bytes(rng, target.read_bytes()))
    return {"path": str(d)}


def _case_womd(rng: random.Random, seeds: _Seeds, case: Path) -> dict:
    from prosim.io.tfrecord import write_tfrecord

    path = case / "scenario.tfrecord"
    if not seeds.womd:
        path.write_bytes(mutate_bytes(rng, b"\x00" * 64))
    elif rng.random() < 0.8:  # payload mutated, CRCs recomputed: reaches the proto parser
        write_tfrecord(path, [mutate_bytes(rng, seeds.womd[0])])
    else:
        write_tfrecord(path, seeds.womd)
        path.write_bytes(mutate_bytes(rng, path.read_bytes()))
    return {"path": str(path)}


def _case_cache(rng: random.Random, seeds: _Seeds, case: Path) -> dict:
    import struct

    from prosim.io.cache import _Encoded, _finalize, _pad, _read_sidecar, _write_shard

    out = case / "cache"
    r = rng.random()
    if r < 0.5:  # a record's header mutated, every checksum made consistent again
        (out / "shards").mkdir(parents=True)
        sides = []
        for k in range(2):
            side = _read_sidecar(seeds.cache, k)
            assert side is not None
            data = (seeds.cache / "shards" / f"{side['name']}.bin").read_bytes()
            items = []
            for e in side["entries"]:
                rec = data[e["offset"] : e["offset"] + e["length"]]
                if rng.random() < 0.5:
                    (hlen,) = struct.unpack_from("<I", rec, 4)
                    base = 8 + hlen + _pad(8 + hlen)
                    header = mutate_structure(rng, json.loads(rec[8 : 8 + hlen]))
                    head = dumps_json(header)
                    prefix = b"PSR1" + struct.pack("<I", len(head)) + head
                    rec = prefix + b"\0" * _pad(len(prefix)) + rec[base:]
                items.append(_Encoded(e["position"], e["scenario_id"], rec, e["summary"]))
            sides.append(_write_shard(out, k, items))
        _finalize(out, 2, sides)
    else:
        shutil.copytree(seeds.cache, out)
        which = rng.choice(
            ["manifest.json", "index.parquet", "shards/shard-00000.bin", "shards/shard-00001.json"]
        )
        target = out / which
        if which == "manifest.json" and rng.random() < 0.7:
            target.write_bytes(dumps_json(mutate_structure(rng, json.loads(target.read_text()))))
        elif which == "index.parquet" and rng.random() < 0.6:
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pq.read_table(target)
            col = rng.randrange(table.num_columns)
            arr = table.column(col).to_pylist()
            k = rng.randrange(len(arr))
            arr[k] = (
                rng.choice([None, -1, 2**40, "x", 0])
                if not isinstance(arr[k], str)
                else rng.choice(["", "zzz", None, "{}"])
            )
            try:
                table = table.set_column(
                    col, table.schema.field(col).name, pa.array(arr, table.schema.field(col).type)
                )
            except (pa.ArrowException, OverflowError, TypeError):
                table = table.set_column(col, table.schema.field(col).name, pa.array([str(x) for x in arr]))
            pq.write_table(table, target)
        else:
            target.write_bytes(mutate_bytes(rng, target.read_bytes()))
    return {"path": str(out)}


def _hostile_prompt_texts() -> list[tuple[str, bytes]]:
    bomb = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, 10):
        bomb.append(f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]")
    return [
        ("bomb.yaml", "\n".join(bomb).encode()),
        ("cycle.yaml", b"a: &x [1, *x]\n"),
        ("deep.json", b"[" * 100_000 + b"]" * 100_000),
        ("deep.yaml", b"[" * 100_000 + b"]" * 100_000),
        ("intkey.yaml", b"1: 2\n"),
        ("ref.json", b'{"text": "<A' + b"9" * 5000 + b'>"}'),
        ("bad.json", b'{"text": "\xff"}'),
        ("tags.yaml", b"!!python/object:os.system {}\n"),
    ]


def _case_prompts(rng: random.Random, seeds: _Seeds, case: Path) -> dict:
    r = rng.random()
    if r < 0.1:
        name, data = rng.choice(_hostile_prompt_texts())
        path = case / name
        path.write_bytes(data)
        return {"path": str(path)}
    value = mutate_structure(rng, _prompts_seed())
    if rng.random() < 0.5:
        import yaml

        path = case / "prompts.yaml"
        try:
            text = yaml.safe_dump(json.loads(dumps_json(value).decode()))
        except (ValueError, RecursionError):
            text = dumps_json(value).decode()
        data = text.encode()
    else:
        path = case / "prompts.json"
        data = dumps_json(value)
    if rng.random() < 0.2:
        data = mutate_bytes(rng, data)
    path.write_bytes(data)
    return {"path": str(path)}


def _case_server(rng: random.Random, seeds: _Seeds, case: Path) -> dict:
    r = rng.random()
    headers = {"content-type": "application/json"}
    if rng.random() < 0.15:
        headers = rng.choice(
            [
                {"content-type": "text/plain"},
                {"content-type": "application/json", "origin": "http://evil.example"},
                {"content-type": "application/json", "host": "evil.example"},
                {},
            ]
        )
    if r < 0.55:
        body = {"prompts": mutate_structure(rng, _prompts_seed()), "seed": 0, "num_rollouts": 1}
        if rng.random() < 0.3:
            body = mutate_structure(rng, body)
        return {
            "request": {
                "method": "POST",
                "url": "/api/scenes/0/rollout",
                "headers": headers,
                "body": dumps_json(body).decode("latin-1"),
            }
        }
    if r < 0.85:
        body = mutate_structure(
            rng,
            {
                "scenario_id": "s",
                "agent": "a",
                "tag": "Accelerate",
                "t_start": 0.0,
                "t_end": 1.0,
                "verdict": "Correct",
            },
        )
        raw = dumps_json(body)
        if rng.random() < 0.2:
            raw = mutate_bytes(rng, raw)
        return {
            "request": {
                "method": "POST",
                "url": "/api/qa/verdicts",
                "headers": headers,
                "body": raw.decode("latin-1"),
            }
        }
    url = rng.choice(
        [
            "/api/scenes/-1",
            "/api/scenes/99999",
            "/api/scenes?offset=-5",
            "/api/scenes?limit=0",
            "/api/scenes/0/labels?seed=-1",
            "/api/rollouts/../../etc/passwd/video.mp4",
            "/api/qa/verdicts?scenario_id=" + "x" * 5000,
            "/api/scenes/abc",
            "/static/../app.py",
            "/api/scenes/" + "9" * 5000,
        ]
    )
    return {"request": {"method": "GET", "url": url, "headers": headers, "body": ""}}


_MAKERS: dict[str, Callable[[random.Random, _Seeds, Path], dict]] = {
    "gpudrive": _case_gpudrive,
    "scenarionet": _case_scenarionet,
    "trajdata": _case_trajdata,
    "av2": _case_av2,
    "womd": _case_womd,
    "cache": _case_cache,
    "prompts": _case_prompts,
    "server": _case_server,
}


def generate(
    n: int, out: Path, seed: int = 0, data_root: Path | None = None, targets: dict[str, float] | None = None
) -> list[dict]:
    """Write ``n`` cases under ``out``; return their descriptions (also written to ``out/cases.jsonl``)."""
    out.mkdir(parents=True, exist_ok=True)
    shares = targets or TARGETS
    seeds = _Seeds(out, data_root)
    names = list(shares)
    counts = [int(n * shares[t] / sum(shares.values())) for t in names]
    for i in range(n - sum(counts)):
        counts[i % len(counts)] += 1
    cases: list[dict] = []
    for target, count in zip(names, counts):
        rng = random.Random(f"{seed}:{target}")
        for k in range(count):
            case = out / f"{target}-{k:05d}"
            case.mkdir(exist_ok=True)
            cases.append({"id": case.name, "target": target, **_MAKERS[target](rng, seeds, case)})
    with open(out / "cases.jsonl", "w") as fh:
        fh.writelines(json.dumps(c) + "\n" for c in cases)
    return cases


__all__ = ["TARGETS", "dumps_json", "generate", "mutate_bytes", "mutate_structure"]
