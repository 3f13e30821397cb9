"""Configs: base + override YAML, dotted overrides, and strict keys and types."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import pytest

from prosim.config import ConfigError, from_dict, load_config, parse_overrides, to_dict


class Mode(enum.Enum):
    FAST = "fast"
    SLOW = "slow"


@dataclass(frozen=True)
class Optim:
    lr: float = 1e-3
    warmup_steps: int = 2500


@dataclass(frozen=True)
class Experiment:
    name: str = "base"
    mode: Mode = Mode.FAST
    optim: Optim = field(default_factory=Optim)
    devices: int | str = 1
    layers: tuple[int, ...] = (1, 2)


def test_base_and_override_files(tmp_path):
    (tmp_path / "base.yaml").write_text("name: base\noptim:\n  lr: 0.001\n  warmup_steps: 10\n")
    (tmp_path / "exp.yaml").write_text("base: base.yaml\nname: exp\noptim:\n  lr: 1.0e-4\n")
    cfg = load_config(Experiment, tmp_path / "exp.yaml", ["optim.warmup_steps=5", "mode=slow", "layers=[3]"])
    assert cfg == Experiment(name="exp", mode=Mode.SLOW, optim=Optim(lr=1e-4, warmup_steps=5), layers=(3,))
    assert to_dict(cfg)["mode"] == "slow"


def test_misspelt_key_is_an_error_naming_it(tmp_path):
    (tmp_path / "bad.yaml").write_text("optim:\n  lrr: 0.1\n")
    with pytest.raises(ConfigError, match=r"bad.yaml, field optim.lrr: unknown key"):
        load_config(Experiment, tmp_path / "bad.yaml")
    with pytest.raises(ConfigError, match="field optim.warmup_steps: expected an integer"):
        load_config(Experiment, None, ["optim.warmup_steps=1.5"])
    with pytest.raises(ConfigError, match="is not one of"):
        from_dict(Experiment, {"mode": "medium"})


def test_union_and_override_parsing():
    assert from_dict(Experiment, {"devices": "auto"}).devices == "auto"
    assert parse_overrides(["a.b=1", "a.c=x"]) == {"a": {"b": 1, "c": "x"}}
    with pytest.raises(ConfigError, match="not key=value"):
        parse_overrides(["novalue"])


def test_self_inheritance_is_refused(tmp_path):
    (tmp_path / "loop.yaml").write_text("base: loop.yaml\n")
    with pytest.raises(ConfigError, match="inherits from itself"):
        load_config(Experiment, tmp_path / "loop.yaml")
