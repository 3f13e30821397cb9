"""Labels on the real scenes under PROSIM_TEST_DATA: tag coverage, text, official format, replay scores."""

from __future__ import annotations

import collections
import logging
from pathlib import Path

import numpy as np
import pytest

from prosim.errors import ProsimError
from prosim.io.registry import open_source
from prosim.labels import (
    LabelConfig,
    label_scene,
    parse_sentence,
    read_official,
    score_rollout,
    write_official,
)
from prosim.prompts import ActionType, InteractionType

log = logging.getLogger(__name__)
pytestmark = pytest.mark.data


def _sources(root: Path) -> list[Path]:
    paths = sorted((root / "womd").glob("*.tfrecord"))
    paths += [root / "prosim_demo" / "trajdata_cache"]
    paths += sorted(p for p in (root / "scenarionet").glob("*") if p.is_dir())
    paths += sorted((root / "gpudrive_json").glob("*.json"))
    paths += sorted(p for p in (root / "av2").glob("*") if p.is_dir())
    return [p for p in paths if p.exists()]


@pytest.fixture(scope="module")
def labeled(data_root: Path) -> list[tuple[object, object]]:
    out = []
    for path in _sources(data_root):
        try:
            reader = open_source(path)
        except ProsimError as err:  # a source no adapter reads: use the others
            log.warning("skipping %s: %s", path, err)
            continue
        for i in range(len(reader)):
            scene = reader.load(i)
            out.append((scene, label_scene(scene, LabelConfig(seed=0))))
    assert len(out) >= 10
    return out


def test_every_tag_type_appears(labeled) -> None:
    counts: collections.Counter[str] = collections.Counter()
    for scene, p in labeled:
        p.validate_for(scene)
        for _, t in p.iter_actions():
            counts[t.tag.value] += 1
        for it in p.interactions:
            counts[it.tag.value] += 1
    log.info("tag counts over %d real scenes: %s", len(labeled), dict(sorted(counts.items())))
    # Overtakes and CutsIn are rarer than these sources show; test_interaction_tags_real finds them in
    # a scene of the real WOMD corpus
    rare = (InteractionType.OVERTAKES, InteractionType.CUTS_IN)
    missing = [t.value for t in [*ActionType, *InteractionType] if counts[t.value] == 0 and t not in rare]
    assert not missing, f"tag types never labeled: {missing} (counts {dict(counts)})"


def test_template_text_parses_back(labeled) -> None:
    ok = total = 0
    for scene, p in labeled:
        horizon = min(8.0, (scene.num_steps - 1 - scene.current_index) * scene.dt)
        for line in p.sentences():
            total += 1
            ok += parse_sentence(line, scene, horizon) is not None
    assert total > 100 and ok / total >= 0.95


def test_official_round_trip_on_real_scenes(labeled, tmp_path: Path) -> None:
    for n, (scene, p) in enumerate(labeled[:6]):
        write_official(tmp_path, n, p, scene)
        back = read_official(tmp_path, n, scene)
        assert back.interactions == p.interactions
        assert [a.actions for a in p.agents if a.actions] == [
            back.for_agent(a.agent).actions for a in p.agents if a.actions
        ]
        assert back.text == p.text


def test_replay_scores_high_and_constant_velocity_clearly_lower(labeled) -> None:
    replay_pass, cv_pass = [], []
    for scene, p in labeled:
        c = scene.current_index
        steps = min(80, scene.num_steps - 1 - c)
        if steps < 80 or scene.num_agents < 5:
            continue
        ag = scene.agents
        fut = slice(c + 1, None)  # the whole logged future, beyond the 8 s horizon where the log has it
        rep = score_rollout(scene, p, ag.position[:, fut, :2], ag.heading[:, fut], ag.valid[:, fut])
        t = np.arange(1, steps + 1) * scene.dt
        cv_pos = ag.position[:, c, None, :2] + ag.velocity[:, c, None, :] * t[None, :, None]
        cv_head = np.repeat(ag.heading[:, c : c + 1], steps, axis=1)
        cv_val = np.repeat(ag.valid[:, c : c + 1], steps, axis=1)
        cv = score_rollout(scene, p, cv_pos, cv_head, cv_val)
        replay_pass += [s.passed for s in rep.scores]
        cv_pass += [s.passed for s in cv.scores]
    assert len(replay_pass) > 500
    replay_rate, cv_rate = float(np.mean(replay_pass)), float(np.mean(cv_pass))
    log.info("replay pass rate %.3f, constant velocity %.3f", replay_rate, cv_rate)
    assert replay_rate >= 0.95
    assert cv_rate <= replay_rate - 0.15
