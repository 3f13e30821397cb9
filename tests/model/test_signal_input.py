"""The Policy's traffic-signal input (``ModelConfig.signal_input``)."""

from __future__ import annotations

import torch

from prosim.model import ProSimModel
from prosim.model.synthetic import synthetic_batch, tiny_model_config
from prosim.scene.types import SignalState

SMALL = dict(future_steps=30, replan_every=10)
HISTORY = 11  # synthetic_batch's history steps


def _pair() -> tuple[ProSimModel, ProSimModel]:
    """The same weights without and with the signal input (its embeddings as initialised)."""
    torch.manual_seed(0)
    plain = ProSimModel(tiny_model_config(**SMALL)).eval()
    signal = ProSimModel(tiny_model_config(**SMALL, signal_input=True)).eval()
    missing, unexpected = signal.load_state_dict(plain.state_dict(), strict=False)
    assert missing == ["policy.signal_kv"] and not unexpected
    return plain, signal


def test_signal_input_starts_as_the_model_without_it() -> None:
    """Zero-initialised: a checkpoint fine-tuned with the signal input starts from its own rollouts."""
    plain, signal = _pair()
    b = synthetic_batch(2, 5, 40, segment_points=6, prompt_fraction=0.5, seed=2)
    b.map_signal[:] = int(SignalState.STOP)
    with torch.no_grad():
        ro_plain, ro_signal = plain.rollout(b, 1, temperature=0.0), signal.rollout(b, 1, temperature=0.0)
    assert signal.policy.signal_kv is not None and float(signal.policy.signal_kv.detach().abs().max()) == 0.0
    assert torch.equal(ro_plain.position, ro_signal.position)
    assert plain.policy.signal_kv is None


def test_each_replan_reads_the_signals_at_its_own_step() -> None:
    """A light green only at the third re-plan's current step changes that re-plan and no earlier."""
    plain, signal = _pair()
    with torch.no_grad():
        signal.policy.signal_kv[:, int(SignalState.GO)] = 1.0  # only GO changes the keys / values
    b = synthetic_batch(1, 5, 40, segment_points=6, seed=4)
    b.map_signal[:] = int(SignalState.STOP)
    b.map_signal[:, :, HISTORY - 1 + 20] = int(SignalState.GO)
    with torch.no_grad():
        ref, ro = plain.rollout(b, 1, temperature=0.0), signal.rollout(b, 1, temperature=0.0)
    assert torch.equal(ref.position[..., :20, :], ro.position[..., :20, :])
    assert float((ref.position[..., 20:, :] - ro.position[..., 20:, :]).abs().max()) > 1e-4


def test_signal_now_indexes_each_row_and_is_unknown_past_the_window() -> None:
    _, signal = _pair()
    b = synthetic_batch(1, 3, 12, segment_points=6, seed=1)
    t = b.map_signal.shape[2]
    b.map_signal[:] = torch.arange(t, dtype=torch.int8).remainder(9)[None, None]
    ctx = signal.prepare(b, 3)
    assert ctx.map_signal is not None and ctx.signal_now == HISTORY - 1
    now = signal._signal_now(ctx, torch.tensor([0, 10, t]))
    assert now[0].eq((HISTORY - 1) % 9).all() and now[1].eq((HISTORY + 9) % 9).all()
    assert now[2].eq(int(SignalState.UNKNOWN)).all()


def test_teacher_forced_windows_train_the_signal_embeddings() -> None:
    from prosim.train.module import teacher_forced_windows

    _, signal = _pair()
    signal.train()
    b = synthetic_batch(2, 4, 30, segment_points=6, seed=5)
    b.map_signal[:, :, :25] = int(SignalState.STOP)
    ctx, state, target = teacher_forced_windows(signal, b, HISTORY)
    out = signal.policy_step(ctx, state)
    out.mean.square().sum().backward()
    assert signal.policy.signal_kv is not None and signal.policy.signal_kv.grad is not None
    assert float(signal.policy.signal_kv.grad[:, int(SignalState.STOP)].abs().max()) > 0.0
