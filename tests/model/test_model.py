"""ProSim model: shapes, masks, determinism, invariance, gradients, persistence, error rules."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from prosim.errors import ConfigError, FormatError, PromptValidationError
from prosim.model import HeadKind, ModelConfig, PolicyState, PromptAggregation, ProSimModel
from prosim.model.synthetic import synthetic_batch, tiny_model_config

SMALL = dict(encoder_layers=2, future_steps=20, replan_every=10)  # on top of tiny_model_config


def small(**kw) -> ModelConfig:
    return tiny_model_config(**{**SMALL, **kw})


def model(seed: int = 0, **kw) -> ProSimModel:
    torch.manual_seed(seed)
    return ProSimModel(small(**kw)).eval()


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_rollout_shapes_and_masks() -> None:
    m = model()
    b = synthetic_batch(2, 6, 30, segment_points=8, prompt_fraction=0.5, seed=1)
    b.agent_mask[1, 4:] = False  # padding slots
    b.agent_valid[0, 2, 10] = False  # not valid at the current step -> not driven
    b.goal_mask[0, 2] = False
    b.sketch_mask[0, 2] = False
    b.action_mask[0, 2] = False
    with torch.no_grad():
        r = m.rollout(b, num_rollouts=3, generator=gen(0))
    assert r.position.shape == (2, 3, 6, 20, 2)
    assert r.heading.shape == (2, 3, 6, 20)
    assert r.valid.shape == (2, 3, 6, 20)
    assert torch.isfinite(r.position).all()
    assert not r.valid[1, :, 4:].any() and not r.valid[0, :, 2].any()
    assert r.valid[0, :, 0].all()
    # an agent that is not driven does not move
    assert torch.allclose(r.position[1, :, 5], r.position[1, :, 5, :1].expand(-1, 20, -1))
    # plan() API used by the Simulator
    ctx = m.prepare(b, num_rollouts=3, generator=gen(0))
    assert ctx.pi.shape == (6, 6, 32) and ctx.controlled.shape == (6, 6)
    assert m.plan(ctx, ctx.initial).shape == (6, 6, 10, 3)
    # rollouts start next to the current pose (small first step)
    cur = b.agent_pos[:, :, 10].unsqueeze(1)
    assert ((r.position[:, :, :, 0] - cur).norm(dim=-1)[r.valid[..., 0]] < 5.0).all()


def test_plan_accepts_windows_without_velocity() -> None:
    m = model()
    b = synthetic_batch(1, 4, 20, segment_points=6)
    ctx = m.prepare(b, 1, gen(0), temperature=0.0)
    st0 = ctx.initial
    with torch.no_grad():
        a = m.plan(ctx, st0)
        b2 = m.plan(ctx, PolicyState(st0.position, st0.heading, st0.valid, None, 0))
    assert a.shape == b2.shape == (1, 4, 10, 3)
    assert torch.isfinite(b2).all()


def test_determinism_by_seed() -> None:
    m = model()
    b = synthetic_batch(1, 5, 25, segment_points=6, prompt_fraction=0.6, seed=3)
    with torch.no_grad():
        r1 = m.rollout(b, 2, gen(7)).position
        r2 = m.rollout(b, 2, gen(7)).position
        r3 = m.rollout(b, 2, gen(8)).position
    assert torch.equal(r1, r2)
    assert not torch.allclose(r1, r3)
    assert not torch.allclose(r1[:, 0], r1[:, 1])  # the M samples differ
    with torch.no_grad():
        z1 = m.rollout(b, 2, gen(1), temperature=0.0).position
        z2 = m.rollout(b, 2, gen(2), temperature=0.0).position
    assert torch.equal(z1, z2)  # temperature 0: the seed does not matter
    # ... and the M rollouts agree (to float rounding: rows of one batched matmul may round differently)
    assert torch.allclose(z1[:, 0], z1[:, 1], atol=1e-5, rtol=0)


def _transform(batch, theta: float, tx: float, ty: float):
    c, s = math.cos(theta), math.sin(theta)
    rot = torch.tensor([[c, -s], [s, c]], dtype=torch.float64)
    shift = torch.tensor([tx, ty], dtype=torch.float64)

    def pts(x):
        return x @ rot.T + shift

    tb = dataclasses.replace(
        batch,
        agent_pos=pts(batch.agent_pos),
        agent_vel=batch.agent_vel @ rot.T,
        agent_heading=batch.agent_heading + theta,
        map_points=pts(batch.map_points),
        goal=torch.cat([pts(batch.goal[..., :2]), batch.goal[..., 2:]], -1),
        sketch=pts(batch.sketch),
    )
    tb.validate(float_dtype=batch.agent_pos.dtype)
    return tb, rot, shift


@settings(max_examples=6, deadline=None)
@given(
    theta=st.floats(-math.pi, math.pi),
    tx=st.floats(-500, 500),
    ty=st.floats(-500, 500),
    seed=st.integers(0, 3),
)
def test_rollout_invariant_to_rigid_transform(theta: float, tx: float, ty: float, seed: int) -> None:
    m = model(
        seed=seed, kinematic=bool(seed % 2), knn_agents=3 * (seed // 2), heading_from_motion=seed in (1, 2)
    ).double()
    b = synthetic_batch(1, 5, 24, segment_points=6, prompt_fraction=0.7, seed=seed, dtype=torch.float64)
    tb, rot, shift = _transform(b, theta, tx, ty)
    with torch.no_grad():
        r = m.rollout(b, 2, gen(seed))
        rt = m.rollout(tb, 2, gen(seed))
    expected = r.position @ rot.T + shift
    assert torch.equal(r.valid, rt.valid)
    err = (expected - rt.position).norm(dim=-1)[r.valid]
    assert float(err.max()) < 1e-3
    dh = torch.remainder(rt.heading - r.heading - theta + math.pi, 2 * math.pi) - math.pi
    assert float(dh[r.valid].abs().max()) < 1e-6


def test_gradients_flow_through_every_replan() -> None:
    m = model(head=HeadKind.GAUSSIAN)
    m.train()
    b = synthetic_batch(1, 6, 30, segment_points=6, prompt_fraction=1.0, seed=2)
    r = m.rollout(b, 1, gen(0))
    for out in r.outputs:
        out.delta.retain_grad()
    loss = r.position[..., -1, :].pow(2).sum()
    loss.backward()
    for i, out in enumerate(r.outputs):  # the final positions depend on every re-plan
        assert out.delta.grad is not None and out.delta.grad.abs().sum() > 0, f"re-plan {i}"
    groups = {
        "encoder.map": m.encoder.map_encoder,
        "encoder.agent": m.encoder.agent_encoder,
        "encoder.layers": m.encoder.layers,
        "generator.queries": m.generator.query_mlp,
        "generator.layers": m.generator.cross_layers,
        "prompt.goal": m.generator.prompts.goal,
        "prompt.sketch": m.generator.prompts.sketch,
        "prompt.action": m.generator.prompts.action,
        "policy": m.policy.layers,
    }
    for name, mod in groups.items():
        total = sum(float(p.grad.abs().sum()) for p in mod.parameters() if p.grad is not None)
        assert total > 0, name


@pytest.mark.parametrize("agents", [1, 128])
def test_one_and_many_agents(agents: int) -> None:
    m = model()
    b = synthetic_batch(1, agents, 40, segment_points=6, prompt_fraction=0.3, seed=agents)
    with torch.no_grad():
        r = m.rollout(b, 1, gen(0))
    assert r.position.shape == (1, 1, agents, 20, 2)
    assert torch.isfinite(r.position).all() and r.valid.all()


@pytest.mark.parametrize("agg", list(PromptAggregation))
@pytest.mark.parametrize("head", list(HeadKind))
def test_aggregations_and_heads(agg: PromptAggregation, head: HeadKind) -> None:
    m = model(aggregation=agg, head=head, mixture_modes=3)
    b = synthetic_batch(1, 4, 20, segment_points=6, prompt_fraction=1.0, seed=5)
    with torch.no_grad():
        base = m.generate(b, m.encode(b))
        b.goal_mask[:] = False
        b.sketch_mask[:] = False
        b.action_mask[:] = False
        none = m.generate(b, m.encode(b))
        r = m.rollout(b, 2, gen(0))
    assert not torch.allclose(base, none)  # prompts change the policy tokens
    assert torch.isfinite(r.position).all()
    if head is HeadKind.MIXTURE:
        assert r.outputs[0].mode_logits.shape == (2, 4, 3)


def test_prompt_on_agent_invalid_at_current_step_raises() -> None:
    m = model()
    b = synthetic_batch(1, 4, 20, segment_points=6, prompt_fraction=1.0)
    b.agent_valid[0, 3, 10] = False
    with pytest.raises(PromptValidationError, match=r"agent slot 3.*not valid at the current step"):
        m.rollout(b, 1, gen(0))


def test_text_requires_text_module() -> None:
    m = model()
    b = synthetic_batch(1, 4, 20, segment_points=6, text=True)
    with pytest.raises(ConfigError, match="text module"):
        m.rollout(b, 1, gen(0))
    m.rollout(
        dataclasses.replace(b, text=[None], text_agent_slots=[[]]), 1, gen(0)
    )  # no text: the LM is skipped


def test_text_module_is_added_to_policy_tokens() -> None:
    calls = []

    class FakeText(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.w = torch.nn.Parameter(torch.ones(()))

        def forward(self, q_rho, agent_mask, texts, sdc_slot=None):
            calls.append(list(texts))
            out = torch.zeros_like(q_rho)
            for i, t in enumerate(texts):
                if t:
                    out[i] = self.w * agent_mask[i].unsqueeze(-1)
            return out

    torch.manual_seed(0)
    m = ProSimModel(small(), text_module=FakeText()).eval()
    b = synthetic_batch(2, 4, 20, segment_points=6, text=True)
    b = dataclasses.replace(b, text=["<A1> stops.", None], text_agent_slots=[[1], []])
    with torch.no_grad():
        pi = m.generate(b, m.encode(b))
        b2 = dataclasses.replace(b, text=[None, None], text_agent_slots=[[], []])
        pi0 = m.generate(b2, m.encode(b2))
    assert len(calls) == 1  # the LM runs only for a batch with text
    assert torch.allclose(pi[0] - pi0[0], torch.ones_like(pi[0]))
    assert torch.equal(pi[1], pi0[1])


def test_save_load_roundtrip(tmp_path) -> None:
    m = model(aggregation=PromptAggregation.ATTENTION)
    path = tmp_path / "m.safetensors"
    m.save(path)
    m2 = ProSimModel.load(path).eval()
    assert m2.config == m.config
    b = synthetic_batch(1, 3, 15, segment_points=6, prompt_fraction=1.0)
    with torch.no_grad():
        assert torch.equal(m.rollout(b, 1, gen(0)).position, m2.rollout(b, 1, gen(0)).position)
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(FormatError, match="bad.safetensors"):
        ProSimModel.load(bad)


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="heads"):
        ModelConfig(hidden_dim=30, heads=8)
    with pytest.raises(ConfigError, match="aggregation"):
        ModelConfig(aggregation="median")
    with pytest.raises(ConfigError, match="unknown"):
        ModelConfig.from_dict({"hidden": 3})
    with pytest.raises(ConfigError, match="knn_agents"):
        ModelConfig(knn_agents=-1)
    cfg = ModelConfig(aggregation="mean", head="mixture")
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.aggregation is PromptAggregation.MEAN


def test_paper_sized_defaults() -> None:
    cfg = ModelConfig()
    assert (cfg.hidden_dim, cfg.encoder_layers, cfg.heads, cfg.knn, cfg.replan_every, cfg.future_steps) == (
        128,
        6,
        8,
        32,
        10,
        80,
    )
    assert cfg.kinematic is False


def test_cpu_encoder_chunking_matches_one_pass(monkeypatch) -> None:
    import prosim.model.encoder as enc

    m = model()
    b = synthetic_batch(3, 5, 30, segment_points=6, seed=4)
    with torch.no_grad():
        full = m.encode(b)
        monkeypatch.setattr(enc, "CPU_CHUNK_PAIRS", 1)  # one scene per chunk
        chunked = m.encode(b)
    for k, v in full.__dict__.items():
        assert torch.allclose(v.float(), getattr(chunked, k).float(), atol=1e-5), k
