"""The padded tensor batch produced by :func:`prosim.batch.collate`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import torch

from prosim.batch.window import TimeWindow
from prosim.errors import SceneValidationError


@dataclass(frozen=True, eq=False)
class SceneBatch:
    """A batch of ``B`` scenes as padded torch tensors with masks.

    Frame: every position is in its scene's **scene frame** (metres; the origin is the SDC at
    ``current_index``, axes not rotated; ``origin`` maps back to the source frame). Headings are
    radians in (-pi, pi]. Time: ``T = history_steps + future_steps`` steps, window step
    ``history_steps - 1`` is the scene's ``current_index``; ``source_step`` gives the scene step of
    every window step (-1 outside the source, where everything is invalid).

    Agents (``A`` slots; slot 0 is the SDC; padding slots have ``agent_mask`` False, index -1):
        agent_pos ``[B, A, T, 2]`` float32 x, y (m). agent_heading ``[B, A, T]`` float32 (rad).
        agent_vel ``[B, A, T, 2]`` float32 (m/s). agent_valid ``[B, A, T]`` bool.
        agent_size ``[B, A, 3]`` float32 length, width, height (m) at the valid step nearest to
        ``current_index``. agent_type ``[B, A]`` int64 :class:`prosim.scene.AgentType` (0 = padding).
        agent_mask ``[B, A]`` bool. agent_index ``[B, A]`` int64 index into ``scene.agents``.
        agent_predict ``[B, A]`` bool, True for the scene's tracks_to_predict.
        sdc_slot ``[B]`` int64 (always 0).

    Map (``S`` segments of ``P`` points; see :mod:`prosim.batch.mapseg`):
        map_points ``[B, S, P, 2]`` float32 x, y (m). map_point_mask ``[B, S, P]`` bool.
        map_type ``[B, S]`` int64 :class:`prosim.batch.MapTokenType` (0 = padding).
        map_mask ``[B, S]`` bool. map_feature_index ``[B, S]`` int64 index into ``scene.map``
        (-1 padding). map_signal ``[B, S, T]`` int8 :class:`prosim.scene.SignalState` of the lane's
        traffic signal at each window step (0 = UNKNOWN: no signal, not a lane, or outside the source).

    Prompts (all zeros / False / None without prompts; times are seconds after ``current_index``):
        goal ``[B, A, 3]`` float32 (x, y, t). goal_mask ``[B, A]`` bool.
        sketch ``[B, A, Ns, 2]`` float32 (x, y). sketch_mask ``[B, A, Ns]`` bool.
        action ``[B, A, Na]`` int64 index into :data:`prosim.batch.ACTION_TAGS`.
        action_time ``[B, A, Na, 2]`` float32 (t_start, t_end). action_mask ``[B, A, Na]`` bool.
        text: ``B`` strings (or None) with ``<A_i>`` rewritten to batch slots ``<A_slot>``
        (``<ego>`` kept; it is slot 0). text_agent_slots: ``B`` lists of the slots the text names,
        in order of appearance.
        interaction ``[B, Ni]`` int64 index into :data:`prosim.batch.INTERACTION_TAGS`;
        interaction_slots ``[B, Ni, 2]`` int64 agent slots ``(a, b)`` of ``Tag(a, b)``;
        interaction_time ``[B, Ni, 2]`` float32 (t_start, t_end); interaction_mask ``[B, Ni]`` bool.
        ``Ni`` is the most interactions of a scene in the batch (0 without any); None in a batch built
        without them (e.g. :func:`prosim.model.synthetic.synthetic_batch`).

    Scene-level:
        scenario_ids: ``B`` ids (or None). origin ``[B, 3]`` float64 scene-frame origin in the source
        frame. dt ``[B]`` float32 seconds per step. source_step ``[B, T]`` int64.
        window: the :class:`prosim.batch.TimeWindow` the batch was cut with (``T = window.num_steps``,
        window step ``window.history_steps - 1`` is the current step, ``window.dt`` = every scene's dt).
    """

    agent_pos: torch.Tensor
    agent_heading: torch.Tensor
    agent_vel: torch.Tensor
    agent_valid: torch.Tensor
    agent_size: torch.Tensor
    agent_type: torch.Tensor
    agent_mask: torch.Tensor
    agent_index: torch.Tensor
    agent_predict: torch.Tensor
    sdc_slot: torch.Tensor
    map_points: torch.Tensor
    map_point_mask: torch.Tensor
    map_type: torch.Tensor
    map_mask: torch.Tensor
    map_feature_index: torch.Tensor
    map_signal: torch.Tensor
    goal: torch.Tensor
    goal_mask: torch.Tensor
    sketch: torch.Tensor
    sketch_mask: torch.Tensor
    action: torch.Tensor
    action_time: torch.Tensor
    action_mask: torch.Tensor
    origin: torch.Tensor
    dt: torch.Tensor
    source_step: torch.Tensor
    window: TimeWindow
    scenario_ids: list[str | None] = field(default_factory=list)
    text: list[str | None] = field(default_factory=list)
    text_agent_slots: list[list[int]] = field(default_factory=list)
    interaction: torch.Tensor | None = None
    interaction_slots: torch.Tensor | None = None
    interaction_time: torch.Tensor | None = None
    interaction_mask: torch.Tensor | None = None

    # ------------------------------------------------------------------ sizes
    @property
    def batch_size(self) -> int:
        return int(self.agent_pos.shape[0])

    def __len__(self) -> int:
        return self.batch_size

    @property
    def num_agents(self) -> int:
        """``A``, agent slots per scene."""
        return int(self.agent_pos.shape[1])

    @property
    def num_steps(self) -> int:
        """``T``, window steps."""
        return int(self.agent_pos.shape[2])

    @property
    def num_segments(self) -> int:
        """``S``, map segment slots per scene."""
        return int(self.map_points.shape[1])

    @property
    def device(self) -> torch.device:
        return self.agent_pos.device

    def tensors(self) -> dict[str, torch.Tensor]:
        """All tensor fields by name."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if isinstance(getattr(self, f.name), torch.Tensor)
        }

    # ---------------------------------------------------------------- methods
    def to(self, device: torch.device | str, non_blocking: bool = False) -> SceneBatch:
        """A copy with every tensor on ``device`` (lists are shared)."""
        moved: dict[str, Any] = {
            k: v.to(device, non_blocking=non_blocking) for k, v in self.tensors().items()
        }
        return dataclasses.replace(self, **moved)

    def to_dtype(self, dtype: torch.dtype) -> SceneBatch:
        """A copy with the float32 fields cast to ``dtype`` (``origin`` stays float64), e.g. float64 checks."""
        cast: dict[str, Any] = {k: v.to(dtype) for k, v in self.tensors().items() if v.dtype == torch.float32}
        return dataclasses.replace(self, **cast)

    def pin_memory(self) -> SceneBatch:
        """A copy with every tensor in pinned memory (for ``DataLoader(pin_memory=True)``)."""
        pinned: dict[str, Any] = {k: v.pin_memory() for k, v in self.tensors().items()}
        return dataclasses.replace(self, **pinned)

    def validate(self, float_dtype: torch.dtype = torch.float32) -> None:
        """Check shapes, dtypes, the time window and padding invariants; raises :class:`SceneValidationError`.

        ``float_dtype``: the dtype expected of the float32 fields (``torch.float64`` for a batch cast with
        :meth:`to_dtype`; ``origin`` stays float64).
        """
        b, a, t = (int(s) for s in self.agent_pos.shape[:3])
        s, p = (int(x) for x in self.map_points.shape[1:3])
        ns, na = int(self.sketch.shape[2]), int(self.action.shape[2])
        spec: dict[str, tuple[tuple[int, ...], torch.dtype]] = {
            "agent_pos": ((b, a, t, 2), torch.float32),
            "agent_heading": ((b, a, t), torch.float32),
            "agent_vel": ((b, a, t, 2), torch.float32),
            "agent_valid": ((b, a, t), torch.bool),
            "agent_size": ((b, a, 3), torch.float32),
            "agent_type": ((b, a), torch.int64),
            "agent_mask": ((b, a), torch.bool),
            "agent_index": ((b, a), torch.int64),
            "agent_predict": ((b, a), torch.bool),
            "sdc_slot": ((b,), torch.int64),
            "map_points": ((b, s, p, 2), torch.float32),
            "map_point_mask": ((b, s, p), torch.bool),
            "map_type": ((b, s), torch.int64),
            "map_mask": ((b, s), torch.bool),
            "map_feature_index": ((b, s), torch.int64),
            "map_signal": ((b, s, t), torch.int8),
            "goal": ((b, a, 3), torch.float32),
            "goal_mask": ((b, a), torch.bool),
            "sketch": ((b, a, ns, 2), torch.float32),
            "sketch_mask": ((b, a, ns), torch.bool),
            "action": ((b, a, na), torch.int64),
            "action_time": ((b, a, na, 2), torch.float32),
            "action_mask": ((b, a, na), torch.bool),
            "origin": ((b, 3), torch.float64),
            "dt": ((b,), torch.float32),
            "source_step": ((b, t), torch.int64),
        }
        for name, (shape, dtype) in spec.items():
            if dtype is torch.float32:
                dtype = float_dtype
            value = getattr(self, name)
            if tuple(value.shape) != shape or value.dtype != dtype:
                raise SceneValidationError(
                    f"expected {list(shape)} {dtype}, got {list(value.shape)} {value.dtype}", field=name
                )
        if t != self.window.num_steps:
            raise SceneValidationError(
                f"the window has {t} steps but batch.window says {self.window.num_steps} "
                f"(history {self.window.history_steps} + future {self.window.future_steps})",
                field="window",
            )
        if b and bool((self.dt.double() - float(self.window.dt)).abs().gt(1e-6).any()):
            raise SceneValidationError(
                f"dt {self.dt.tolist()} disagrees with batch.window.dt {self.window.dt}", field="dt"
            )
        for name in ("scenario_ids", "text", "text_agent_slots"):
            if len(getattr(self, name)) != b:
                raise SceneValidationError(
                    f"expected {b} entries, got {len(getattr(self, name))}", field=name
                )
        if b and not bool(self.agent_mask[torch.arange(b), self.sdc_slot].all()):
            raise SceneValidationError("the SDC slot is a padding slot", field="sdc_slot")
        pad = ~self.agent_mask
        if bool((self.agent_index[pad] != -1).any()) or bool(self.agent_valid[pad].any()):
            raise SceneValidationError(
                "padding agent slots must have index -1 and no valid step", field="agent_mask"
            )
        if bool((self.agent_valid & ~self.agent_mask[..., None]).any()):
            raise SceneValidationError("valid steps on a padding slot", field="agent_valid")
        if bool((self.map_point_mask & ~self.map_mask[..., None]).any()):
            raise SceneValidationError("real points on a padding segment", field="map_point_mask")
        if bool((self.map_mask & ~self.map_point_mask[..., 0]).any()):
            raise SceneValidationError("a segment without its first point", field="map_point_mask")
        if bool((self.map_feature_index[~self.map_mask] != -1).any()):
            raise SceneValidationError(
                "padding segments must have feature index -1", field="map_feature_index"
            )
        for name, mask in (
            ("goal", self.goal_mask),
            ("sketch", self.sketch_mask),
            ("action", self.action_mask),
        ):
            if bool((mask.reshape(b, a, -1).any(-1) & ~self.agent_mask).any()):
                raise SceneValidationError("a prompt on a padding agent slot", field=f"{name}_mask")
        if self.interaction is not None:
            ni = int(self.interaction.shape[1]) if self.interaction.dim() == 2 else -1
            for name, (shape, dtype) in {
                "interaction": ((b, ni), torch.int64),
                "interaction_slots": ((b, ni, 2), torch.int64),
                "interaction_time": ((b, ni, 2), torch.float32),
                "interaction_mask": ((b, ni), torch.bool),
            }.items():
                value = getattr(self, name)
                dtype = float_dtype if dtype is torch.float32 else dtype
                if value is None or tuple(value.shape) != shape or value.dtype != dtype:
                    raise SceneValidationError(
                        f"expected {list(shape)} {dtype}, got "
                        f"{None if value is None else (list(value.shape), value.dtype)}",
                        field=name,
                    )
            assert self.interaction_slots is not None and self.interaction_mask is not None
            sl = self.interaction_slots
            m = self.interaction_mask[..., None].expand(b, ni, 2)
            bi = torch.arange(b, device=sl.device)[:, None, None].expand(b, ni, 2)
            out_of_range = ((sl < 0) | (sl >= a))[m]
            if bool(out_of_range.any()) or not bool(
                self.agent_mask[bi[m], sl[m].clamp(0, max(a - 1, 0))].all()
            ):
                raise SceneValidationError(
                    "an interaction names a slot out of range or a padding slot", field="interaction_slots"
                )
        for i, slots in enumerate(self.text_agent_slots):
            for slot in slots:
                if not (0 <= slot < a) or not bool(self.agent_mask[i, slot]):
                    raise SceneValidationError(
                        f"text names slot {slot}, which is not a real agent", field=f"text_agent_slots[{i}]"
                    )

    def __repr__(self) -> str:
        return (
            f"SceneBatch(B={self.batch_size}, A={self.num_agents}, T={self.num_steps}, "
            f"S={self.num_segments}, P={int(self.map_points.shape[2])}, device={self.device})"
        )
