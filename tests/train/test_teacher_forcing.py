"""Teacher-forced and self-forced re-plan windows and their winner-takes-all loss."""

from __future__ import annotations

import torch

from prosim.model import ProSimModel
from prosim.model.config import HeadKind
from prosim.model.synthetic import synthetic_batch, tiny_model_config
from prosim.scene import frames
from prosim.train.losses import window_loss
from prosim.train.module import teacher_forced_windows

CFG = dict(  # on top of tiny_model_config
    future_steps=30,
    replan_every=10,
    head=HeadKind.MIXTURE,
    mixture_modes=3,
    plan_horizon=20,
)


def test_windows_hold_the_logged_history_and_future_in_the_start_frame() -> None:
    torch.manual_seed(0)
    m = ProSimModel(tiny_model_config(**CFG))
    b = synthetic_batch(2, 4, 10, segment_points=6, future_steps=30, seed=1)
    ctx, st, tg = teacher_forced_windows(m, b, 11)
    assert st.position.shape == (2 * 3, 4, 11, 2) and tg["xy"].shape == (6, 4, 20, 2)
    assert st.step.tolist() == [0, 10, 20, 0, 10, 20]
    assert torch.allclose(tg["window_start_s"], torch.tensor([0.0, 10.0, 20.0]) * m.config.dt)
    for bi in range(2):
        for j in range(3):
            row = bi * 3 + j
            start = 11 + 10 * j
            assert torch.equal(st.position[row], b.agent_pos[bi, :, start - 11 : start])
            n = min(20, 41 - start)  # steps left in the log
            p0, h0 = b.agent_pos[bi, :, start - 1], b.agent_heading[bi, :, start - 1]
            want = frames.to_local(b.agent_pos[bi, :, start : start + n], p0[:, None], h0[:, None])
            assert torch.allclose(tg["xy"][row, :, :n], want, atol=1e-5)
            assert bool(tg["valid"][row, :, :n].all()) and not bool(tg["valid"][row, :, n:].any())
    # the velocities after the current step are finite differences of the positions, as in the closed loop
    fd = (b.agent_pos[0, :, 20] - b.agent_pos[0, :, 19]) / 0.1
    assert torch.allclose(st.velocity[1, :, -1], fd, atol=1e-4)


def test_self_forced_windows_start_from_the_rollout() -> None:
    torch.manual_seed(0)
    m = ProSimModel(tiny_model_config(**CFG)).eval()
    b = synthetic_batch(1, 3, 10, segment_points=6, future_steps=30, seed=2)
    with torch.no_grad():
        ro = m.rollout(b, 1, temperature=0.0)
    _, st, tg = teacher_forced_windows(m, b, 11, start_from=ro)
    assert torch.equal(st.position[0], b.agent_pos[0, :, :11])  # window 0: the logged history
    assert torch.equal(
        st.position[1, :, -1], ro.position[0, 0, :, 9]
    )  # window 1 starts where the model drove
    p0, h0 = ro.position[0, 0, :, 9], ro.heading[0, 0, :, 9]
    want = frames.to_local(b.agent_pos[0, :, 21:41], p0[:, None], h0[:, None])  # ... towards the log
    assert torch.allclose(tg["xy"][1], want, atol=1e-4)


def test_window_loss_picks_the_best_mode_and_learns() -> None:
    torch.manual_seed(0)
    n, a, modes, k = 2, 3, 3, 5
    target = torch.cumsum(torch.rand(n, a, k, 2), -2)
    mean = torch.zeros(n, a, modes, k, 3)
    mean[:, :, 1, :, :2] = torch.diff(target, dim=-2, prepend=torch.zeros(n, a, 1, 2))  # mode 1 is exact
    logits = torch.zeros(n, a, modes, requires_grad=True)
    out = window_loss(
        mean,
        torch.zeros_like(mean),
        logits,
        target,
        torch.zeros(n, a, k),
        torch.ones(n, a, k, dtype=torch.bool),
    )
    assert float(out.ade) < 1e-6
    out.total.backward()
    assert logits.grad is not None and bool((logits.grad[..., 1] < 0).all())  # pushes towards the best mode
    # a masked step does not count
    valid = torch.ones(n, a, k, dtype=torch.bool)
    valid[..., -1] = False
    bad = target.clone()
    bad[..., -1, :] += 100.0
    assert float(window_loss(mean, torch.zeros_like(mean), None, bad, torch.zeros(n, a, k), valid).ade) < 1e-5


def test_window_loss_weighs_lateral_error_and_executed_steps() -> None:
    n, a, k = 1, 1, 8
    target = torch.zeros(n, a, k, 2)
    heading, valid = torch.zeros(n, a, k), torch.ones(n, a, k, dtype=torch.bool)

    def fit(dx: float, dy: float, first: bool, **weights: float) -> float:
        mean = torch.zeros(n, a, k, 3)  # per-step deltas: one step offsets the plan from then on
        start = 0 if first else 4
        mean[..., start, 0] = dx
        mean[..., start, 1] = dy
        ls = torch.zeros_like(mean)
        return float(window_loss(mean, ls, None, target, heading, valid, **weights).position_nll)

    huber = 0.5 * 0.3**2  # per step and axis (|error| 0.3 m < huber_delta); the mean is over k steps
    base = fit(0.0, 0.0, True)
    assert abs(fit(0.3, 0.0, True) - fit(0.0, 0.3, True)) < 1e-6  # isotropic by default
    assert abs(fit(0.0, 0.3, True, lateral_weight=4.0) - fit(0.0, 0.3, True) - 3 * huber) < 1e-5
    assert abs(fit(0.3, 0.0, True, lateral_weight=4.0) - fit(0.3, 0.0, True)) < 1e-6
    # an error from step 4 on: steps 4 and 5 are executed (executed_steps=6) and weigh 3, steps 6 and 7 weigh 1
    extra = fit(0.3, 0.0, False, executed_steps=6, executed_weight=3.0) - fit(0.3, 0.0, False)
    assert abs(extra - 2 * (3.0 - 1.0) * huber / k) < 1e-5
    assert fit(0.0, 0.0, True, lateral_weight=4.0, executed_steps=6, executed_weight=3.0) == base


def test_window_collision_and_offroad_losses_penalise_the_executed_plan() -> None:
    """``loss.window_collision`` adds the collision loss of the window plans to the optimised total, with a
    gradient into the Policy; with both weights 0 nothing is added."""
    import dataclasses

    from prosim.synth import embedded_scenes
    from prosim.train.config import load_train_config
    from prosim.train.data import Collator
    from prosim.train.module import _lightning_module

    scene = embedded_scenes().load(0)
    over = [
        "stage=stage1",
        "data.batch.max_agents=8",
        "model.plan_horizon=20",
        "trainer.rollout=teacher_forced",
    ]
    plain = load_train_config("smoke", over)
    safe = load_train_config("smoke", [*over, "loss.window_collision=10", "loss.window_offroad=1"])
    tb = Collator(plain.data.batch)([(scene, None)])
    b = tb.batch
    pos = b.agent_pos.clone()
    pos[:, 1] = pos[:, 0] + 0.3  # agent 1 drives inside agent 0
    valid = b.agent_valid.clone()
    valid[:, 1] = valid[:, 0]
    b = dataclasses.replace(b, agent_pos=pos, agent_heading=b.agent_heading.clone(), agent_valid=valid)
    b.agent_heading[:, 1] = b.agent_heading[:, 0]
    torch.manual_seed(0)
    m_plain = _lightning_module()(plain)
    m_safe = _lightning_module()(safe)
    m_safe.load_state_dict(m_plain.state_dict())
    base = m_plain.teacher_forced_losses(b, tb.edges)
    wl = m_safe.teacher_forced_losses(b, tb.edges)
    assert float(base.collision) == 0.0 and float(base.offroad) == 0.0
    assert float(wl.collision) > 0.0
    want = base.total + 10 * wl.collision + 1 * wl.offroad
    assert torch.allclose(wl.total, want, atol=1e-5)
    wl.total.backward()
    grad = m_safe.model.policy.head[-1].weight.grad
    assert grad is not None and float(grad.abs().sum()) > 0.0


def test_stop_gate_target_is_the_logs_own_motion_and_its_loss_trains_the_gate() -> None:
    from prosim.train.losses import stop_gate_loss

    torch.manual_seed(0)
    m = ProSimModel(tiny_model_config(**{**CFG, "head": HeadKind.GAUSSIAN}, stop_gate=True))
    b = synthetic_batch(1, 3, 10, segment_points=6, future_steps=30, seed=5)
    b.agent_pos[:, 0] = b.agent_pos[:, 0, :1]  # parked for the whole log
    b.agent_pos[:, 1, 21:] = b.agent_pos[:, 1, 20:21]  # moves, then stops for good after step 20
    _, _, tg = teacher_forced_windows(m, b, 11)
    motion = tg["log_motion"].view(3, 3)  # [window, agent]
    assert bool(tg["log_motion_valid"].all())
    assert float(motion[:, 0].max()) == 0.0
    assert float(motion[0, 1]) > 0.1 and float(motion[2, 1]) == 0.0  # window 2 covers steps 30..40
    # the BCE pulls the logits of the masked agents to their targets, and ignores the others
    logit = torch.zeros(2, 2, requires_grad=True)
    still = torch.tensor([[True, False], [True, True]])
    mask = torch.tensor([[True, True], [False, False]])
    opt = torch.optim.SGD([logit], lr=1.0)
    for _ in range(50):
        opt.zero_grad()
        stop_gate_loss(logit, still, mask).backward()
        opt.step()
    assert float(logit[0, 0]) > 2.0 and float(logit[0, 1]) < -2.0
    assert float(logit[1].abs().max()) == 0.0
    assert float(stop_gate_loss(logit, still, torch.zeros_like(mask))) == 0.0
