"""Goals due before the horizon: how a model follows a goal at 1.5-6 s, and what its agents do afterwards.

    python scripts/early_goals.py DATA MODEL [MODEL ...] [--stops]

Per scene of ``DATA`` (any source prosim reads; seeded per scene), up to 8 agents valid over the whole 8 s
horizon that move at least 3 m get a goal at their logged position at a random step 15-60 (1.5-6 s). With
``--stops`` the agents are those moving at >= 3 m/s now that come to a stop (below 0.5 m/s to the end of the
horizon) at a step 15-60, and the goal is where and when they stop. Every model rolls out the scenes with and
without these goals (temperature 0, seed 0). Printed per model: agents, mean distance to the goal at its time
and the share within 2 m (the prompt-following scorer's radius), and the prompted agents' ADE to the goal
time, after it and at the last step, with the goal and without any prompt (metres).
"""

from __future__ import annotations

import argparse

import numpy as np

import prosim.api as ps
from prosim.io.registry import open_source
from prosim.sim import SimConfig, Simulator

HORIZON = 80


def early_goals(scene, index: int, stops: bool) -> dict[int, tuple[int, float, float]]:
    """``{agent index: (goal step 1..80 after the current one, x, y)}`` for ``scene``."""
    rng = np.random.default_rng([7, index])
    ci = scene.current_index
    end = ci + HORIZON + 1
    valid = scene.agents.valid[:, ci:end]
    if valid.shape[1] < HORIZON + 1:
        return {}
    pos = scene.agents.position[:, ci:end, :2]
    speed = np.linalg.norm(scene.agents.velocity[:, ci:end, :2], axis=-1)
    ok = valid.all(axis=1) & (np.linalg.norm(pos[:, -1] - pos[:, 0], axis=-1) >= 3.0)
    still_after = np.flip(np.cumprod(np.flip(speed < 0.5, axis=1), axis=1), axis=1).astype(bool)
    stop = np.where(still_after[:, 15:61].any(axis=1), 15 + still_after[:, 15:61].argmax(axis=1), -1)
    if stops:
        ok &= (speed[:, 0] >= 3.0) & (stop > 0)
    agents = rng.permutation(np.flatnonzero(ok))[:8]
    out = {}
    for a in agents:
        k = int(stop[a]) if stops else int(rng.integers(15, 61))
        out[int(a)] = (k, float(pos[a, k, 0]), float(pos[a, k, 1]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("data")
    ap.add_argument("models", nargs="+")
    ap.add_argument("--stops", action="store_true", help="goals where the logged agent comes to a stop")
    args = ap.parse_args()
    reader = open_source(args.data)
    scenes = [reader.load(i) for i in range(len(reader))]
    goals = [early_goals(sc, i, args.stops) for i, sc in enumerate(scenes)]
    for spec in args.models:
        policy, _ = ps.load_policy(spec)
        sim = Simulator(policy, SimConfig(temperature=0.0))
        rows: dict[str, list[float]] = {
            k: [] for k in ("dist", "to", "after", "last", "u_to", "u_after", "u_last")
        }
        for s0 in range(0, len(scenes), 4):
            chunk, gl = scenes[s0 : s0 + 4], goals[s0 : s0 + 4]
            prompts = [
                ps.prompts(sc, goals={a: (x, y, k * sc.dt) for a, (k, x, y) in g.items()})
                for sc, g in zip(chunk, gl)
            ]
            with_goal = sim.rollout(chunk, prompts, seed=0)
            without = sim.rollout(chunk, None, seed=0)
            for b, sc in enumerate(chunk):
                ci = sc.current_index
                for a, (k, x, y) in gl[b].items():
                    gt = sc.agents.position[a, ci + 1 : ci + 1 + HORIZON, :2]
                    for r, prefix in ((with_goal, ""), (without, "u_")):
                        p = r.position[b, 0, int(np.flatnonzero(r.agent_index[b] == a)[0]), :HORIZON]
                        err = np.linalg.norm(p - gt, axis=-1)
                        rows[prefix + "to"].append(float(err[:k].mean()))
                        rows[prefix + "after"].append(float(err[k:].mean()))
                        rows[prefix + "last"].append(float(err[-1]))
                        if not prefix:
                            rows["dist"].append(float(np.hypot(p[k - 1, 0] - x, p[k - 1, 1] - y)))
        d = np.asarray(rows["dist"])
        m = {k: float(np.mean(v)) for k, v in rows.items()}
        print(
            f"{spec}: {len(d)} agents; goal distance {m['dist']:.3f} m, within 2 m {100 * (d <= 2).mean():.1f} %; "
            f"ADE to the goal time / after it / last step: with the goal {m['to']:.3f} / {m['after']:.3f} / "
            f"{m['last']:.3f} m, without prompts {m['u_to']:.3f} / {m['u_after']:.3f} / {m['u_last']:.3f} m"
        )


if __name__ == "__main__":
    main()
