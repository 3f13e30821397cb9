"""The one policy registry: every name ``--model`` (``prosim simulate``, ``eval``, ``serve``, ``demo``), the
Python API (:func:`prosim.api.load_policy`) and the Gymnasium env accept, and what each name means.

A policy spec is one of

* a baseline name or alias (:data:`BASELINE_ALIASES`): ``log-replay``, ``const-velocity``, ``idm``;
* ``default`` or ``prosim`` (:data:`SHIPPED_NAMES`): the shipped checkpoint (:func:`default_checkpoint`);
* ``untrained``: a freshly initialised small model (smoke tests only; weights seeded);
* a checkpoint file (``.safetensors``) or a training run directory holding ``model.safetensors``.

Names are matched case-insensitively with ``_`` read as ``-``. :func:`resolve` turns a spec into a
:class:`PolicyInfo` without loading anything; :func:`load_policy` also builds the policy. Importing this
module is cheap (no torch): :mod:`prosim.sim` and :mod:`prosim.model` are imported when a policy is built.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

from prosim.errors import ConfigError

#: Environment variable naming a checkpoint to use as ``"default"`` (overrides the packaged one).
MODEL_ENV = "PROSIM_MODEL"


class Baseline(str, Enum):
    """Rule-based policies selectable by name wherever a model is accepted."""

    LOG_REPLAY = "log-replay"
    CONST_VELOCITY = "const-velocity"
    IDM = "idm"


class PolicyKind(str, Enum):
    """What a spec resolved to (:attr:`PolicyInfo.kind`; baselines use their :class:`Baseline` value)."""

    CHECKPOINT = "checkpoint"
    UNTRAINED = "untrained"
    LOG_REPLAY = Baseline.LOG_REPLAY.value
    CONST_VELOCITY = Baseline.CONST_VELOCITY.value
    IDM = Baseline.IDM.value


#: every accepted spelling of a baseline (after lower-casing and ``_`` -> ``-``) -> the baseline
BASELINE_ALIASES: dict[str, Baseline] = {
    **{b.value: b for b in Baseline},
    "log": Baseline.LOG_REPLAY,
    "logreplay": Baseline.LOG_REPLAY,
    "cv": Baseline.CONST_VELOCITY,
    "constvel": Baseline.CONST_VELOCITY,
    "const-vel": Baseline.CONST_VELOCITY,
    "constant-velocity": Baseline.CONST_VELOCITY,
}
#: names of the shipped checkpoint (reported as ``prosim``)
SHIPPED_NAMES: tuple[str, ...] = ("default", "prosim")
#: the randomly initialised model
UNTRAINED = "untrained"
#: checkpoint file stems too generic to name a model in tables (the parent directory is prepended)
_GENERIC_STEMS = frozenset({"model", "checkpoint", "last", "best", "final", "weights"})


@dataclass(frozen=True)
class PolicyInfo:
    """What a policy spec resolved to.

    Attributes:
        spec: the spec as given.
        kind: a :class:`PolicyKind` value (``"checkpoint"``, ``"untrained"`` or a baseline's name).
        path: the checkpoint file (checkpoints only).
        label: a human-readable description, shown in titles and logs (it says plainly when the
            policy is untrained or a baseline that ignores prompts).
        follows_prompts: whether the policy reads prompts at all (baselines do not).
        supports_text: whether the policy reads text prompts (a model with a text module; never a
            baseline). Known only once a checkpoint is loaded: :func:`resolve` leaves it False for them.
        name: the short name used in evaluation tables: the baseline's name, ``prosim`` for the shipped
            checkpoint, ``untrained``, or a checkpoint's stem (``runs/s1/model.safetensors`` -> ``s1-model``).
    """

    spec: str
    kind: str
    path: Path | None
    label: str
    follows_prompts: bool
    supports_text: bool
    name: str = ""


def models_dir() -> Path:
    """``prosim/assets/models/`` inside the installed package (where the default checkpoint lives)."""
    return Path(__file__).resolve().parent / "assets" / "models"


def checkpoint_file(path: Path) -> Path | None:
    """``path`` itself if it is a file, ``path/model.safetensors`` for a run directory, else None."""
    if path.is_file():
        return path
    if path.is_dir() and (path / "model.safetensors").is_file():
        return path / "model.safetensors"
    return None


def default_checkpoint() -> Path | None:
    """The checkpoint used for ``"default"`` / ``"prosim"``, or None when none is installed.

    Order: ``$PROSIM_MODEL`` (a file, or a training run directory holding ``model.safetensors``);
    ``prosim/assets/models/default.safetensors``; ``prosim/assets/models/default/model.safetensors``
    (where ``scripts/train_default.sh`` ships it); the alphabetically first ``*.safetensors`` anywhere
    under ``prosim/assets/models/``.
    """
    env = os.environ.get(MODEL_ENV)
    if env:
        p = checkpoint_file(Path(env).expanduser())
        if p is None:
            raise ConfigError(
                f"{MODEL_ENV} names {env}, which is neither a checkpoint file nor a directory with "
                "model.safetensors",
                field=MODEL_ENV,
            )
        return p
    d = models_dir()
    for candidate in (d / "default.safetensors", d / "default" / "model.safetensors"):
        if candidate.is_file():
            return candidate
    found = sorted(d.rglob("*.safetensors")) if d.is_dir() else []
    return found[0] if found else None


def _key(spec: str | os.PathLike[str]) -> str:
    return str(spec).strip().lower().replace("_", "-")


def is_shipped(spec: str | os.PathLike[str]) -> bool:
    """Whether ``spec`` names the shipped checkpoint (``default`` / ``prosim``)."""
    return _key(spec) in SHIPPED_NAMES


def names() -> list[str]:
    """Every policy name the registry accepts (aliases included; paths aside), sorted."""
    return sorted({*BASELINE_ALIASES, *SHIPPED_NAMES, UNTRAINED})


def _checkpoint_name(path: Path) -> str:
    name = path.stem
    if name.lower() in _GENERIC_STEMS and path.resolve().parent.name:
        name = f"{path.resolve().parent.name}-{name}"  # runs/s1/model.safetensors -> "s1-model"
    return name


def _choices() -> str:
    return f"{', '.join(b.value for b in Baseline)}, {', '.join(SHIPPED_NAMES)} or {UNTRAINED}"


def resolve(spec: str | os.PathLike[str], field: str = "model") -> PolicyInfo:
    """What ``spec`` names, without loading a checkpoint (``supports_text`` is known only after loading).

    Raises :class:`ConfigError` naming ``field`` (the caller's option, e.g. ``--model``) for an unknown
    name or a missing path, and when no shipped checkpoint is installed for ``default`` / ``prosim``.
    """
    text = str(spec).strip()
    low = _key(text)
    base = BASELINE_ALIASES.get(low)
    if base is not None:
        return PolicyInfo(
            text, base.value, None, f"{base.value} baseline (ignores prompts)", False, False, base.value
        )
    if low == UNTRAINED:
        return PolicyInfo(
            text,
            PolicyKind.UNTRAINED.value,
            None,
            "UNTRAINED ProSim model (random weights, smoke test only)",
            True,
            False,
            UNTRAINED,
        )
    if low in SHIPPED_NAMES:
        path = default_checkpoint()
        if path is None:
            raise ConfigError(
                f"no default checkpoint is installed (looked in {models_dir()} and ${MODEL_ENV}); "
                f"pass --model CKPT or a baseline ({', '.join(b.value for b in Baseline)})",
                field=field,
            )
        return PolicyInfo(
            text,
            PolicyKind.CHECKPOINT.value,
            path,
            f"ProSim (shipped checkpoint {path.name})",
            True,
            False,
            "prosim",
        )
    found = checkpoint_file(Path(text).expanduser())
    if found is None:
        raise ConfigError(
            f"model {text!r} is neither a baseline nor a policy name ({_choices()}) nor a checkpoint "
            "file (or a run directory with model.safetensors)",
            field=field,
        )
    name = _checkpoint_name(found)
    return PolicyInfo(text, PolicyKind.CHECKPOINT.value, found, f"ProSim {name}", True, False, name)


def build(info: PolicyInfo, device: str = "cpu", seed: int = 0) -> tuple[Any, PolicyInfo]:
    """The policy :func:`resolve` described, in eval mode on ``device``, with ``supports_text`` filled in.

    ``seed`` seeds the initial weights of ``untrained``. A file that is not a ProSim checkpoint raises
    :class:`prosim.errors.FormatError` naming it.
    """
    from dataclasses import replace

    if info.kind in {b.value for b in Baseline}:
        from prosim.sim.baselines import ConstantVelocity, LogReplay
        from prosim.sim.idm import IDM

        cls = {Baseline.LOG_REPLAY: LogReplay, Baseline.CONST_VELOCITY: ConstantVelocity, Baseline.IDM: IDM}
        return cls[Baseline(info.kind)](), info
    import torch

    from prosim.model import ModelConfig, ProSimModel

    if info.kind == PolicyKind.UNTRAINED.value:
        torch.manual_seed(int(seed))
        model = ProSimModel(ModelConfig(hidden_dim=64, encoder_layers=2)).eval().to(device)
    else:
        assert info.path is not None
        model = ProSimModel.load(info.path, map_location=device).eval()
    return model, replace(info, supports_text=model.generator.text is not None)


def load_policy(
    spec: str | os.PathLike[str] = "default", device: str = "cpu", seed: int = 0, field: str = "model"
) -> tuple[Any, PolicyInfo]:
    """:func:`resolve` then :func:`build`: ``(policy, PolicyInfo)`` for ``spec`` (see the module doc)."""
    return build(resolve(spec, field), device=device, seed=seed)


__all__ = [
    "BASELINE_ALIASES",
    "MODEL_ENV",
    "SHIPPED_NAMES",
    "UNTRAINED",
    "Baseline",
    "PolicyInfo",
    "PolicyKind",
    "build",
    "checkpoint_file",
    "default_checkpoint",
    "is_shipped",
    "load_policy",
    "models_dir",
    "names",
    "resolve",
]
