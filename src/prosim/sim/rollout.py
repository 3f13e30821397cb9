"""The result of a closed-loop rollout, as numpy arrays, with a versioned ``.npz`` file format.

File format (``Rollout.save``; ``numpy.savez_compressed``, no pickled objects, written atomically):

==================  ==================  =======  =================================================
key                 shape               dtype    meaning
==================  ==================  =======  =================================================
``format``          ``[]``              str      ``"prosim.rollout"``
``format_version``  ``[]``              int64    :data:`FORMAT_VERSION`
``position``        ``[B, M, A, T, 2]`` float32  x, y (m), scene frame, future steps 1..T
``heading``         ``[B, M, A, T]``    float32  yaw (rad), wrapped to (-pi, pi]
``velocity``        ``[B, M, A, T, 2]`` float32  vx, vy (m/s), finite differences (see below)
``z``               ``[B, M, A, T]``    float32  box-centre height (m), scene frame
``valid``           ``[B, M, A, T]``    bool     the agent exists at that step
``agent_ids``       ``[B, A]``          str      scene agent ids ("" for padding slots)
``agent_index``     ``[B, A]``          int64    index into ``scene.agents`` (-1 padding)
``agent_type``      ``[B, A]``          int8     :class:`prosim.scene.AgentType` (0 padding)
``agent_size``      ``[B, A, 3]``       float32  length, width, height (m)
``agent_mask``      ``[B, A]``          bool     real agent slots
``simulated``       ``[B, A]``          bool     slots valid at the current step (the sim agents;
                                                 optional: derived as "valid at some step")
``controller``      ``[B, A]``          int8     :class:`prosim.sim.Controller` of each slot
``sdc_slot``        ``[B]``             int64    slot of the SDC
``scenario_ids``    ``[B]``             str      ("" where the source has none)
``origin``          ``[B, 3]``          float64  scene-frame origin in the source frame
``current_index``   ``[B]``             int64    the scene step that step 0 of ``T`` follows
``dt``              ``[]``              float64  seconds per step
``seed``            ``[]``              int64    the rollout seed
==================  ==================  =======  =================================================

Rules: an agent that is not valid at the scene's current step is not simulated (``valid`` False at
every step). Simulated agents are valid at every step, except log-replayed agents at log gaps with
:attr:`~prosim.sim.LogGap.INVALID`. Invalid steps hold zeros in every per-step array (never NaN).
``velocity[t] = (p[t] - p[t-1]) / dt`` with ``p[-1]`` the pose at the current step; where ``t-1`` is
invalid the forward difference ``(p[t+1] - p[t]) / dt`` is used, and 0 where neither exists.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from prosim.errors import FormatError
from prosim.scene import Scene
from prosim.utils.atomic import atomic_write

FORMAT_NAME = "prosim.rollout"
FORMAT_VERSION = 1

_PER_STEP = ("position", "heading", "velocity", "z", "valid")
_PER_SLOT = ("agent_ids", "agent_index", "agent_type", "agent_size", "agent_mask", "simulated", "controller")
_PER_SCENE = ("sdc_slot", "scenario_ids", "origin", "current_index")
_DTYPES = {
    "position": np.float32,
    "heading": np.float32,
    "velocity": np.float32,
    "z": np.float32,
    "valid": np.bool_,
    "agent_index": np.int64,
    "agent_type": np.int8,
    "agent_size": np.float32,
    "agent_mask": np.bool_,
    "simulated": np.bool_,
    "controller": np.int8,
    "sdc_slot": np.int64,
    "origin": np.float64,
    "current_index": np.int64,
}


@dataclass(frozen=True, eq=False)
class Rollout:
    """``M`` closed-loop rollouts of ``B`` scenes with ``A`` agent slots over ``T`` future steps.

    See the module docstring for every field's shape, dtype, unit and the validity rules. Frame: each
    scene's scene frame (source = scene + ``origin``); time: step ``t`` is ``current_index + 1 + t``.
    """

    position: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    z: np.ndarray
    valid: np.ndarray
    agent_ids: np.ndarray
    agent_index: np.ndarray
    agent_type: np.ndarray
    agent_size: np.ndarray
    agent_mask: np.ndarray
    controller: np.ndarray
    sdc_slot: np.ndarray
    scenario_ids: np.ndarray
    origin: np.ndarray
    current_index: np.ndarray
    dt: float
    seed: int = 0
    simulated: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.simulated is None:  # not given: the slots that are valid somewhere
            object.__setattr__(
                self,
                "simulated",
                np.asarray(self.agent_mask, bool) & np.asarray(self.valid, bool).any(axis=(1, 3)),
            )
        self.check()

    # ------------------------------------------------------------------ sizes
    @property
    def num_scenes(self) -> int:
        return int(self.position.shape[0])

    @property
    def num_rollouts(self) -> int:
        return int(self.position.shape[1])

    @property
    def num_agents(self) -> int:
        return int(self.position.shape[2])

    @property
    def num_steps(self) -> int:
        return int(self.position.shape[3])

    def source_position(self) -> np.ndarray:
        """``[B, M, A, T, 3]`` float64 (x, y, z) in each scene's source frame (zeros where invalid)."""
        xyz = np.concatenate([self.position, self.z[..., None]], -1).astype(np.float64)
        out = xyz + self.origin[:, None, None, None, :]
        return np.where(self.valid[..., None], out, 0.0)

    def scene_agent_ids(self, b: int) -> list[str]:
        """Ids of the simulated agents of scene ``b`` (valid at the current step), in slot order."""
        simulated = self.simulated
        assert simulated is not None  # set by __post_init__
        return [str(self.agent_ids[b, a]) for a in np.flatnonzero(simulated[b])]

    # ------------------------------------------------------------------ validation
    def check(self, path: str | os.PathLike[str] | None = None) -> None:
        """Check shapes, dtypes and values; raises a one-line :class:`FormatError` naming the field."""
        pos = np.asarray(self.position)
        if pos.ndim != 5 or pos.shape[-1] != 2:
            raise FormatError(f"expected [B, M, A, T, 2], got {list(pos.shape)}", path=path, field="position")
        b, m, a, t = pos.shape[:4]
        want = {
            "heading": (b, m, a, t),
            "velocity": (b, m, a, t, 2),
            "z": (b, m, a, t),
            "valid": (b, m, a, t),
            "agent_ids": (b, a),
            "agent_index": (b, a),
            "agent_type": (b, a),
            "agent_size": (b, a, 3),
            "agent_mask": (b, a),
            "simulated": (b, a),
            "controller": (b, a),
            "sdc_slot": (b,),
            "scenario_ids": (b,),
            "origin": (b, 3),
            "current_index": (b,),
        }
        for name, shape in want.items():
            arr = np.asarray(getattr(self, name))
            if arr.shape != shape:
                if name in _PER_SLOT and arr.ndim >= 2 and arr.shape[0] == b and arr.shape[1] != a:
                    raise FormatError(
                        f"{name} has {arr.shape[1]} agent slots but position has {a}; the "
                        "agent count does not match",
                        path=path,
                        field=name,
                    )
                raise FormatError(
                    f"expected shape {list(shape)} (from position [B={b}, M={m}, A={a}, T={t}]), "
                    f"got {list(arr.shape)}",
                    path=path,
                    field=name,
                )
        for name, dtype in _DTYPES.items():
            arr = np.asarray(getattr(self, name))
            if dtype is np.bool_ and arr.dtype != np.bool_:
                raise FormatError(f"expected bool, got {arr.dtype}", path=path, field=name)
            if dtype is not np.bool_ and not np.can_cast(arr.dtype, dtype, casting="same_kind"):
                raise FormatError(f"expected {np.dtype(dtype)}, got {arr.dtype}", path=path, field=name)
        for name in ("position", "heading", "velocity", "z"):
            arr = np.asarray(getattr(self, name))
            if not np.isfinite(arr).all():
                idx = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
                raise FormatError(
                    f"non-finite value at {list(idx)}; expected finite numbers", path=path, field=name
                )
        simulated = self.simulated
        assert simulated is not None  # set by __post_init__
        if (self.valid & ~simulated[:, None, :, None]).any():
            raise FormatError(
                "valid steps on a slot that is not simulated (padding, or invalid at the current step)",
                path=path,
                field="valid",
            )
        if (simulated & ~self.agent_mask).any():
            raise FormatError("a padding slot is marked simulated", path=path, field="simulated")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise FormatError(f"dt {self.dt} must be a positive number of seconds", path=path, field="dt")

    def check_scenes(self, scenes: Sequence[Scene], require_all: bool = True) -> None:
        """Check that this rollout belongs to ``scenes`` (same order).

        Raises :class:`FormatError` when the scene count, a scenario id or an agent id does not match,
        or (``require_all``) when a scene agent valid at the current step is not in the rollout.
        """
        if len(scenes) != self.num_scenes:
            raise FormatError(
                f"rollout has {self.num_scenes} scenes, got {len(scenes)}", field="scenario_ids"
            )
        for b, scene in enumerate(scenes):
            sid = str(self.scenario_ids[b])
            if sid and scene.scenario_id is not None and sid != scene.scenario_id:
                raise FormatError(
                    f"scene {b} is {scene.scenario_id!r} but the rollout is for {sid!r}",
                    field=f"scenario_ids[{b}]",
                )
            ids = [str(i) for i, ok in zip(self.agent_ids[b], self.agent_mask[b]) if ok]
            sim_ids = set(self.scene_agent_ids(b))
            unknown = [i for i in ids if i not in scene.agents.ids]
            if unknown:
                raise FormatError(
                    f"scene {b} ({scene.scenario_id}) has no agent {unknown[0]!r}; agent ids do not match",
                    field=f"agent_ids[{b}]",
                )
            if require_all:
                live = [
                    scene.agents.ids[i] for i in np.flatnonzero(scene.agents.valid[:, scene.current_index])
                ]
                missing = sorted(set(live) - sim_ids)
                if missing:
                    raise FormatError(
                        f"scene {b} ({scene.scenario_id}) has {len(live)} agents valid at the "
                        f"current step but the rollout simulates {len(sim_ids)} (missing "
                        f"{missing[0]!r})",
                        field=f"agent_ids[{b}]",
                    )

    # ------------------------------------------------------------------ I/O
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the ``.npz`` file (format in the module docstring) atomically; returns the path."""
        target = Path(path)
        arrays: dict[str, Any] = {
            "format": np.array(FORMAT_NAME),
            "format_version": np.array(FORMAT_VERSION, np.int64),
            "dt": np.array(self.dt, np.float64),
            "seed": np.array(self.seed, np.int64),
        }
        for name in _PER_STEP + _PER_SLOT + _PER_SCENE:
            arr = np.asarray(getattr(self, name))
            arrays[name] = arr.astype(str) if name in ("agent_ids", "scenario_ids") else arr
        with atomic_write(target, "wb") as handle:
            np.savez_compressed(handle, **arrays)
        return target

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Rollout:
        """Read and validate a file written by :meth:`save`.

        Raises:
            FormatError: unreadable or corrupt file, another format or version, a missing field, wrong
                shapes or dtypes, or an agent count that does not match between fields.
        """
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except FileNotFoundError:
            raise FormatError("rollout file not found", path=p) from None
        except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError, zipfile.LargeZipFile) as err:
            raise FormatError(f"not a readable rollout .npz ({type(err).__name__}: {err})", path=p) from None
        if str(arrays.get("format", "")) != FORMAT_NAME:
            raise FormatError(
                f"not a prosim rollout file (format field is {str(arrays.get('format'))!r}, "
                f"expected {FORMAT_NAME!r})",
                path=p,
                field="format",
            )
        version = int(arrays.get("format_version", -1))
        if version != FORMAT_VERSION:
            raise FormatError(
                f"rollout format version {version}; this prosim reads version {FORMAT_VERSION}",
                path=p,
                field="format_version",
            )
        missing = [
            k for k in _PER_STEP + _PER_SLOT + _PER_SCENE + ("dt",) if k not in arrays and k != "simulated"
        ]
        if missing:
            raise FormatError(f"missing field (has {sorted(arrays)})", path=p, field=missing[0])
        fields = {k: arrays[k] for k in _PER_STEP + _PER_SLOT + _PER_SCENE if k in arrays}
        if "simulated" not in fields:
            fields["simulated"] = np.asarray(fields["agent_mask"]).astype(bool) & np.asarray(
                fields["valid"]
            ).astype(bool).any(axis=(1, 3))
        for name in ("agent_ids", "scenario_ids"):
            if fields[name].dtype.kind != "U":
                raise FormatError(f"expected strings, got {fields[name].dtype}", path=p, field=name)
        try:
            out = cls.__new__(cls)
            for k, v in fields.items():
                object.__setattr__(out, k, v)
            object.__setattr__(out, "dt", float(arrays["dt"]))
            object.__setattr__(out, "seed", int(arrays.get("seed", 0)))
            out.check(path=p)
        except FormatError:
            raise
        except (TypeError, ValueError) as err:
            raise FormatError(f"malformed rollout field: {err}", path=p) from None
        for name, dtype in _DTYPES.items():
            object.__setattr__(out, name, np.asarray(getattr(out, name)).astype(dtype, copy=False))
        return out


def finite_difference_velocity(
    position: np.ndarray, valid: np.ndarray, start: np.ndarray, dt: float
) -> np.ndarray:
    """Velocities ``[..., T, 2]`` m/s of ``position [..., T, 2]`` (rule in the module docstring).

    Args:
        position: future positions; valid: ``[..., T]``; start: ``[..., 2]`` pose at the current step
            (treated as valid wherever ``valid[..., 0]`` could use it).
    """
    prev = np.concatenate([start[..., None, :], position[..., :-1, :]], -2)
    prev_ok = np.concatenate([np.ones_like(valid[..., :1]), valid[..., :-1]], -1)
    back = (position - prev) / dt
    nxt = np.concatenate([position[..., 1:, :], position[..., -1:, :]], -2)
    next_ok = np.concatenate([valid[..., 1:], np.zeros_like(valid[..., :1])], -1)
    fwd = (nxt - position) / dt
    vel = np.where((valid & prev_ok)[..., None], back, np.where((valid & next_ok)[..., None], fwd, 0.0))
    return vel.astype(np.float32)
