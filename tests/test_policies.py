"""The one policy registry (prosim.policies): every name it accepts means the same policy in the Python API,
``prosim simulate``, ``prosim eval``, ``prosim serve`` and the Gymnasium env."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

import prosim.api as ps
from prosim import policies
from prosim.cli import main
from prosim.errors import ConfigError


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A tiny checkpoint inside a run directory (``run/model.safetensors``)."""
    from prosim.model import ProSimModel
    from prosim.model.synthetic import tiny_model_config

    torch.manual_seed(0)
    cfg = tiny_model_config()
    run = tmp_path_factory.mktemp("policies") / "run"
    run.mkdir()
    ProSimModel(cfg).save(run / "model.safetensors")
    return run / "model.safetensors"


def _specs(checkpoint: Path) -> list[str]:
    return [*policies.names(), str(checkpoint), str(checkpoint.parent)]


def test_registry_names_cover_every_baseline_and_alias() -> None:
    names = policies.names()
    assert {"default", "prosim", "untrained", "log-replay", "const-velocity", "idm"} <= set(names)
    for alias in ("cv", "constvel", "const-vel", "constant-velocity", "log", "logreplay"):
        assert alias in names
    assert policies.resolve("CONST_VEL").kind == "const-velocity"  # case and '_' are normalised
    with pytest.raises(ConfigError, match="neither a baseline"):
        policies.resolve("no-such-policy")


def test_every_name_means_the_same_policy_at_every_entry_point(
    checkpoint: Path, monkeypatch, tmp_path, capsys
) -> None:
    from fastapi.testclient import TestClient

    from prosim.env import EnvConfig, ProsimAVEnv
    from prosim.eval.runner import resolve_policy
    from prosim.server import ServerConfig, create_app

    monkeypatch.setenv(policies.MODEL_ENV, str(checkpoint))  # the shipped checkpoint of this test
    for spec in _specs(checkpoint):
        ref_policy, ref = ps.load_policy(spec)
        # loading only fills in supports_text (known once a checkpoint is read)
        assert ref == dataclasses.replace(policies.resolve(spec), supports_text=ref.supports_text), spec
        # the report name is never the checkpoint's generic stem alone, and the shipped one is 'prosim'
        if policies.is_shipped(spec):
            assert ref.name == "prosim" and ref.path == checkpoint
        elif ref.kind == "checkpoint":
            assert ref.name == "run-model" and ref.path == checkpoint
        else:
            assert ref.name == ref.kind and not ref.supports_text
            assert ref.follows_prompts == (ref.kind == "untrained")
        # prosim eval --model
        ev = resolve_policy(spec)
        assert (ev.name, ev.uses_prompts, ev.supports_text) == (
            ref.name,
            ref.follows_prompts,
            ref.supports_text,
        )
        assert type(ev.policy) is type(ref_policy), spec
        # prosim simulate --model
        out = tmp_path / "r.npz"
        assert (
            main(["simulate", "--scene", "embedded#0", "--model", spec, "--steps", "2", "--out", str(out)])
            == 0
        )
        assert f"policy: {ref.label})" in capsys.readouterr().out, spec
        # prosim serve --model
        app = create_app(ServerConfig(model=spec, qa_db=tmp_path / "qa.sqlite"))
        assert app.state.policy_info == ref, spec
        with TestClient(app, base_url="http://127.0.0.1:8000") as client:
            info = client.get("/api/info").json()
        assert (info["policy"], info["follows_prompts"], info["supports_text"]) == (
            ref.label,
            ref.follows_prompts,
            ref.supports_text,
        )
        # the env
        env = ProsimAVEnv("embedded#0", config=EnvConfig(policy=spec))
        assert env.policy_info == ref and type(env.sim.policy) is type(ref_policy), spec


def test_unknown_names_fail_the_same_way_everywhere(tmp_path) -> None:
    from prosim.env import EnvConfig, ProsimAVEnv
    from prosim.eval.runner import resolve_policy
    from prosim.server import ServerConfig, create_app

    bad = "no-such-policy"
    for call in (
        lambda: ps.load_policy(bad),
        lambda: resolve_policy(bad),
        lambda: create_app(ServerConfig(model=bad, qa_db=tmp_path / "qa.sqlite")),
        lambda: ProsimAVEnv("embedded#0", config=EnvConfig(policy=bad)),
    ):
        with pytest.raises(ConfigError, match="neither a baseline nor a policy name"):
            call()
    assert main(["simulate", "--scene", "embedded#0", "--model", bad, "--out", str(tmp_path / "r.npz")]) == 2
