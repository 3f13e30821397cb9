"""The parked-agent statistic of ``prosim eval`` (issue 16: parked agents stay within 0.2 m)."""

from __future__ import annotations

import numpy as np

from prosim.eval.control_pass import PARKED_LOG_RADIUS_M, ParkedTally, _gt_future
from prosim.synth.embedded import embedded_scenes


def _parked_and_moving(scene) -> tuple[np.ndarray, np.ndarray]:
    ci, t = scene.current_index, 80
    pos, val = scene.agents.position[:, ci : ci + t + 1, :2], scene.agents.valid[:, ci : ci + t + 1]
    still = np.linalg.norm(pos - pos[:, :1], axis=-1).max(-1) <= PARKED_LOG_RADIUS_M
    return np.flatnonzero(still & val.all(-1)), np.flatnonzero(~still & val.all(-1))


def test_parked_agents_are_found_in_the_log_and_their_drift_is_measured() -> None:
    scene = embedded_scenes().load(0)
    parked, moving = _parked_and_moving(scene)
    assert len(parked) >= 2 and len(moving) >= 2
    index = np.concatenate([parked[:2], moving[:2], [-1]])  # two parked, two moving, one padding slot
    ci = scene.current_index
    # two rollouts that replay the log: nothing drifts
    log = scene.agents.position[np.where(index >= 0, index, 0)][:, ci + 1 : ci + 81, :2]
    pred = np.repeat(log[None], 2, axis=0).astype(np.float64)
    valid = np.ones(pred.shape[:3], dtype=bool)
    valid[:, -1] = False
    gt, gv = _gt_future(scene, index, 80)
    tally = ParkedTally()
    tally.add(scene, index, gt, gv, pred, valid)
    assert tally.n == 2 and tally.drifted == 0 and tally.max_drift <= PARKED_LOG_RADIUS_M
    # one rollout moves the first parked agent by 0.5 m at one step: it drifted; the moving agents never count
    pred[1, 0, 40] += [0.3, 0.4]
    pred[:, 2:4] += 50.0
    again = ParkedTally()
    again.add(scene, index, gt, gv, pred, valid)
    assert again.n == 2 and again.drifted == 1 and abs(again.max_drift - 0.5) < PARKED_LOG_RADIUS_M
    # an invalid step does not count
    valid[1, 0, 40] = False
    masked = ParkedTally()
    masked.add(scene, index, gt, gv, pred, valid)
    assert masked.drifted == 0
    # merging is exact: counts add, the max is the max
    tally.merge(again)
    assert (tally.n, tally.drifted, tally.max_drift) == (4, 1, again.max_drift)
    r = tally.result()
    assert r["n"] == 4 and r["share_drifted"] == 0.25 and r["drift_limit_m"] == 0.2
    assert np.isnan(ParkedTally().result()["share_drifted"])


def test_prosim_eval_reports_parked_agents_for_the_unconditional_and_all_types_rollouts(tmp_path) -> None:
    import json

    from prosim.cli import main
    from prosim.synth.embedded import embedded_scenes_dir

    out = tmp_path / "ev"
    rc = main(
        [
            "eval", "--model", "const-velocity", "--data", str(embedded_scenes_dir()), "--max-scenes", "2",
            "--no-realism", "--conditions", "table1", "--out", str(out), "--no-progress",
        ]
    )  # fmt: skip
    assert rc == 0
    ctrl = json.loads((out / "summary.json").read_text())["models"]["const-velocity"]["controllability"]
    parked = ctrl["parked"]
    assert set(parked) == {"none", "goal+sketch+action+text"}
    assert parked["none"]["n"] > 0 and parked["none"]["max_drift_m"] < 0.2  # constant velocity keeps them
    assert "Parked agents" in (out / "summary.md").read_text()
