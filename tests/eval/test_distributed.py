"""``prosim eval`` over several ranks (prosim.eval.distributed): the merged summary is the single-process one."""

from __future__ import annotations

import json
import math
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

from prosim.cli import main
from prosim.errors import FormatError
from prosim.eval.distributed import RANK_DIR, Shard, evaluate_sharded, rank_file, shard_prompt_pools
from prosim.eval.runner import EvalConfig, build_prompt_pools, evaluate, resolve_policy
from prosim.synth.embedded import embedded_scenes, embedded_scenes_dir
from prosim.utils.exact_sum import ExactSum

#: the embedded scenes with the fewest agents (9 to 17)
SMALL = (7, 2, 15, 11, 14)
#: wall-clock fields of ``runtime`` (they measure this machine's speed, not the evaluation)
_CLOCK = ("seconds", "scenes_per_s", "scene_rollouts_per_s", "agent_steps_per_s")


@pytest.fixture(autouse=True)
def _one_thread(single_torch_thread):
    yield


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained ProSim model with the tiny built-in text LM: stochastic rollouts that read every prompt
    type, so a chunk that got another seed or another prompt would change the numbers."""
    pytest.importorskip("peft")
    import torch

    from prosim.model import ProSimModel
    from prosim.model.synthetic import tiny_model_config

    torch.manual_seed(0)
    cfg = tiny_model_config(text={"lm_path": "builtin:tiny", "max_agents": 64, "max_text_tokens": 24})
    path = tmp_path_factory.mktemp("model") / "tiny.safetensors"
    ProSimModel(cfg).save(path)
    return path


def _without_clock(summary: dict) -> dict:
    """``summary`` without what legitimately differs between 1 and N ranks: the wall-clock fields of every
    ``runtime`` part (``_CLOCK``) and ``runtime.ranks`` (the world size itself)."""
    out = json.loads(json.dumps(summary))
    for ev in out["models"].values():
        rt = ev["runtime"]
        rt.pop("ranks")
        for part in ("realism", "controllability", "total"):
            for key in _CLOCK:
                rt[part].pop(key)
    return out


def test_exact_sums_do_not_depend_on_order_or_grouping() -> None:
    rng = random.Random(0)
    terms = [rng.uniform(-1, 1) * 10 ** rng.randint(-8, 8) for _ in range(2000)]
    one = ExactSum(terms)
    left, right = ExactSum(terms[:700]), ExactSum(reversed(terms[700:]))
    right.merge(left)
    assert one.value() == right.value() == math.fsum(terms)
    assert sum(terms) != math.fsum(terms)  # plain float addition would not have matched
    assert ExactSum(one.partials()).value() == one.value()  # the JSON form rebuilds it


def test_ranks_in_one_process_merge_to_the_single_process_evaluation(tmp_path: Path) -> None:
    """Two ranks simulated in this process (rank 1 first, no barrier needed): chunk seeds, pooled ADE,
    prompt following, prompt counts and realism merge to exactly the numbers of :func:`evaluate`."""
    data = embedded_scenes()
    scenes = [data.load(i) for i in SMALL]
    config = EvalConfig(
        rollouts=2,
        batch_size=2,
        conditions="table1",
        prompt_ratios=(0.25, 0.5),
        interactions=True,
        progress=False,
    )
    spec = resolve_policy("idm", "cpu")
    single = evaluate(spec, scenes, config, "embedded", build_prompt_pools(scenes, config.seed)).to_dict()
    for r in (1, 0):
        shard = Shard(r, 2)
        pools = shard_prompt_pools(scenes, config, shard)
        assert sorted(pools) == ([0, 1, 4] if r == 0 else [2, 3])  # chunks 0 and 2 / chunk 1
        merged = evaluate_sharded(spec, scenes, config, "embedded", tmp_path, shard, pools)
        assert (merged is None) == (r == 1)
    assert merged is not None
    got = merged.to_dict()
    assert got["runtime"]["ranks"] == 2 and single["runtime"]["ranks"] == 1
    assert _without_clock({"models": {"idm": got}}) == _without_clock({"models": {"idm": single}})
    assert not (tmp_path / RANK_DIR).exists()  # the ranks' files are gone after the merge


def test_rank_results_of_another_run_are_named(tmp_path: Path) -> None:
    data = embedded_scenes()
    scenes = [data.load(i) for i in range(3)]
    config = EvalConfig(rollouts=2, batch_size=2, controllability=False, progress=False)
    spec = resolve_policy("const-velocity", "cpu")
    other = EvalConfig(rollouts=2, batch_size=2, controllability=False, progress=False, seed=7)
    assert evaluate_sharded(spec, scenes, other, "", tmp_path, Shard(1, 2)) is None  # a stale rank 1 file
    with pytest.raises(FormatError, match="rank results of another run: config") as err:
        evaluate_sharded(spec, scenes, config, "", tmp_path, Shard(0, 2))
    assert str(rank_file(tmp_path, spec.name, 1, 2)) in str(err.value)
    rank_file(tmp_path, spec.name, 1, 2).unlink()
    with pytest.raises(FormatError, match="rank 1 of 2 left no results"):
        evaluate_sharded(spec, scenes, config, "", tmp_path, Shard(0, 2))


def _eval_args(model: Path, out: Path) -> list[str]:
    return [
        "eval",
        "--model",
        str(model),
        "--data",
        str(embedded_scenes_dir()),
        "--max-scenes",
        "3",
        "-b",
        "2",
        "-M",
        "2",
        "--conditions",
        "table1",
        "--prompts",
        "25,50",
        "--control-temperature",
        "1",  # sampled controllability rollouts: a chunk with another seed would change the ADE
        "--no-progress",
        "--out",
        str(out),
    ]


@pytest.mark.distributed
def test_cli_two_gloo_ranks_write_the_summary_of_one_process(tiny_model: Path, tmp_path: Path) -> None:
    """3 scenes in 2 chunks (rank 0: chunk 0, rank 1: chunk 1, the shorter) on 2 Lightning DDP ranks on gloo
    (an uneven split, rank 0 with two chunks, is the in-process test above)."""
    one, two = tmp_path / "one", tmp_path / "two"
    assert main(_eval_args(tiny_model, one)) == 0
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path), OMP_NUM_THREADS="1")
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "prosim",
            *_eval_args(tiny_model, two),
            "--devices",
            "2",
            "--accelerator",
            "cpu",
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.count("\nwrote ") == 1  # only rank 0 reports (and writes)
    a, b = (json.loads((d / "summary.json").read_text()) for d in (one, two))
    assert b["models"]["tiny"]["runtime"]["ranks"] == 2 and a["models"]["tiny"]["runtime"]["ranks"] == 1
    ctrl = a["models"]["tiny"]["controllability"]
    assert ctrl["prompt_quantity"] and ctrl["text_tokens"]["50"]["scenes"] == 3  # every part is exercised
    assert _without_clock(a) == _without_clock(b)
    files = sorted(p.name for p in one.iterdir())
    assert files == sorted(p.name for p in two.iterdir())  # no rank files left behind
    for name in files:
        if name.endswith(".png") or name == "realism_scenes.json":
            assert (one / name).read_bytes() == (two / name).read_bytes(), name
    md_one, md_two = ((d / "summary.md").read_text().splitlines() for d in (one, two))
    parts = ("realism", "controllability", "total")
    runtime_rows = [k for k, x in enumerate(md_one) if x.startswith(tuple(f"| tiny | {p} | " for p in parts))]
    assert len(runtime_rows) == 3 and len(md_one) == len(md_two)
    assert [x for k, x in enumerate(md_one) if k not in runtime_rows] == [
        x for k, x in enumerate(md_two) if k not in runtime_rows
    ]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--devices", "0"], "--devices '0' must be a positive number of processes per node"),
        (["--devices", "two"], "--devices 'two' must be a positive number"),
        (["--num-nodes", "0"], "--num-nodes 0 must be at least 1"),
        (["--num-nodes", "2"], "--num-nodes 2 needs a cluster launcher"),
    ],
)
@pytest.mark.parametrize("command", ["eval", "submit"])
def test_bad_scale_out_values_get_one_line_and_exit_2(
    command: str, extra: list[str], message: str, tmp_path: Path, capsys, monkeypatch
) -> None:
    for var in list(os.environ):
        if var.startswith(("SLURM_", "TORCHELASTIC_", "LSB_")) or var in (
            "MASTER_ADDR",
            "NODE_RANK",
            "WORLD_SIZE",
        ):
            monkeypatch.delenv(var)
    args = ["--model", "const-velocity", "--data", str(embedded_scenes_dir()), "--out", str(tmp_path / "o")]
    if command == "submit":
        args += ["--account-name", "me@lab.org", "--method-name", "m"]
    assert main([command, *args, *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()
