"""The wording-robustness set (tests/data/free_wording.yaml) and its evaluation (prosim.eval.text_set)."""

from __future__ import annotations

import collections
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from prosim.errors import FormatError, PromptValidationError
from prosim.eval.text_set import (
    CONDITIONS,
    TextSetConfig,
    check_entry,
    evaluate_text_set,
    load_entry_scene,
    load_text_set,
    scene_path,
    template_text,
)
from prosim.labels import LabelConfig, label_scene, score_rollout
from prosim.labels.labeler import horizon_steps
from prosim.labels.text import describe_prompts

FREE_SET = Path(__file__).resolve().parents[1] / "data" / "free_wording.yaml"


@pytest.fixture(scope="module")
def entries():
    return load_text_set(FREE_SET)


def _embedded(entries):
    return [e for e in entries if scene_path(e.scene, ".") is None]


def _real(entries):
    return [e for e in entries if scene_path(e.scene, ".") is not None]


def _scenes(entries, root):
    out = {}
    for e in entries:
        if e.scene not in out:
            out[e.scene] = load_entry_scene(e.scene, root)
    return out


def test_free_set_is_large_varied_and_on_real_and_embedded_scenes(entries) -> None:
    assert len(entries) >= 100
    assert len({e.id for e in entries}) == len(entries)
    assert len({e.text for e in entries}) == len(entries)
    feats = collections.Counter(f for e in entries for f in e.features)
    for f, n in {
        "synonym": 30,
        "relative-time": 30,
        "multi-agent": 30,
        "ego": 15,
        "word-order": 10,
        "interaction": 15,
    }.items():
        assert feats[f] >= n, (f, feats[f])
    assert len({e.scene for e in _real(entries)}) >= 5 and len(_real(entries)) >= 50
    assert len({e.scene for e in _embedded(entries)}) >= 3 and len(_embedded(entries)) >= 30
    # references: <ego> and both <A3> / <A_3> spellings appear; relative times are in words, not numbers only
    assert sum("<ego>" in e.text for e in entries) >= 15
    assert any(re.search(r"<A_\d+>", e.text) for e in entries)
    assert (
        sum(
            bool(re.search(r"couple|roughly|about|almost|shortly|right away|at once", e.text))
            for e in entries
        )
        >= 20
    )


def _check_against_ground_truth(entries, scenes) -> None:
    for e in entries:
        scene = scenes[e.scene]
        check_entry(e, scene)  # prompt valid, every referenced agent exists and is simulated, same agents
        cur = scene.current_index
        w = horizon_steps(scene, 8.0) - 1
        sl = slice(cur + 1, cur + 1 + w)
        rep = score_rollout(
            scene,
            e.prompt,
            scene.agents.position[:, sl, :2],
            scene.agents.heading[:, sl],
            scene.agents.valid[:, sl],
        )
        # every tag is scored and the logged behaviour follows it: the pairing is plausible for its scene
        assert len(rep.scores) == e.num_tags and rep.skipped == 0, e.id
        assert all(s.passed for s in rep.scores), (e.id, [(s.tag, round(s.value, 2)) for s in rep.scores])


def test_free_set_fits_the_embedded_scenes(entries) -> None:
    sub = _embedded(entries)
    _check_against_ground_truth(sub, _scenes(sub, "."))


@pytest.mark.data
def test_free_set_fits_the_real_scenes(entries, data_root: Path) -> None:
    sub = _real(entries)
    missing = sorted(
        {str(scene_path(e.scene, data_root)) for e in sub if not scene_path(e.scene, data_root).exists()}
    )
    assert not missing, f"text-set scenes missing under {data_root}: {missing}"
    _check_against_ground_truth(sub, _scenes(sub, data_root))


def _norm(text: str) -> str:
    return " ".join(text.lower().rstrip(".").split())


def test_no_free_sentence_is_generated_by_the_labeler(entries) -> None:
    """The labeler's families were designed after, and independently of, the free set: no free sentence
    appears verbatim among the generated sentences of its scene (20 seeds of the scene text and 20 template
    wordings of each entry's own prompt)."""
    sub = _embedded(entries)
    scenes = _scenes(sub, ".")
    free = {_norm(e.text) for e in entries}
    seen = 0
    for scene in scenes.values():
        for seed in range(20):
            p = label_scene(scene, LabelConfig(seed=seed))
            for line in p.sentences():
                seen += 1
                assert _norm(line) not in free, line
    for e in sub:
        for seed in range(20):
            for s in describe_prompts(scenes[e.scene], e.prompt, np.random.default_rng(seed)):
                seen += 1
                assert _norm(s.text) not in free, s.text
    assert seen > 2000


@pytest.mark.data
def test_no_free_sentence_is_generated_on_the_real_scenes(entries, data_root: Path) -> None:
    sub = _real(entries)
    scenes = _scenes(sub, data_root)
    free = {_norm(e.text) for e in entries}
    for scene in scenes.values():
        for seed in range(5):
            for line in label_scene(scene, LabelConfig(seed=seed)).sentences():
                assert _norm(line) not in free, line
    for e in sub:
        for seed in range(5):
            for s in describe_prompts(scenes[e.scene], e.prompt, np.random.default_rng(seed)):
                assert _norm(s.text) not in free, s.text


def test_template_text_states_exactly_the_prompt(entries) -> None:
    from prosim.labels import parse_sentence

    sub = _embedded(entries)
    scenes = _scenes(sub, ".")
    for e in sub:
        text = template_text(e, scenes[e.scene], seed=0, horizon=8.0)
        assert text == template_text(e, scenes[e.scene], seed=0, horizon=8.0)  # seeded
        got = sorted(
            t.key() for line in text.splitlines() for t in parse_sentence(line, scenes[e.scene]).tags
        )
        want = sorted(
            [
                (t.tag.value, (a.agent,), round(t.t_start, 1), round(t.t_end, 1))
                for a in e.prompt.agents
                for t in a.actions
            ]
            + [
                (i.tag.value, tuple(i.agents), round(i.t_start, 1), round(i.t_end, 1))
                for i in e.prompt.interactions
            ]
        )
        assert got == want, e.id


# ------------------------------------------------------------------------------------------ bad input
def _write(tmp_path: Path, doc) -> Path:
    p = tmp_path / "set.yaml"
    p.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc))
    return p


def _entry(**kw):
    e = {
        "id": "x1",
        "scene": "embedded#2",
        "text": "<A3> keeps its speed.",
        "prompt": {
            "agents": [{"agent": "flow2.19", "actions": [{"tag": "KeepSpeed", "t_start": 0.0, "t_end": 8.0}]}]
        },
    }
    e.update(kw)
    return e


def test_bad_text_sets_name_the_entry_and_field(tmp_path: Path) -> None:
    cases = [
        ("entries: [", "not valid YAML"),
        ({"entries": {}}, "list `entries`"),
        ({"entries": [{"id": "a"}]}, "missing `scene`"),
        ({"entries": [_entry(), _entry()]}, "appears twice"),
        (
            {
                "entries": [
                    _entry(
                        prompt={
                            "agents": [
                                {"agent": "flow2.19", "actions": [{"tag": "Fly", "t_start": 0, "t_end": 1}]}
                            ]
                        }
                    )
                ]
            },
            "unknown tag",
        ),
        ({"entries": [_entry(prompt={"agents": []})]}, "no action or interaction tag"),
        ({"version": 2, "entries": [_entry()]}, "version"),
    ]
    for doc, want in cases:
        with pytest.raises(FormatError) as info:
            load_text_set(_write(tmp_path, doc))
        assert want in str(info.value) and "set.yaml" in str(info.value), (want, str(info.value))
    with pytest.raises(FormatError, match=r"entries\[0\]\.prompt\.agents\[0\]\.actions\[0\]\.tag"):
        load_text_set(
            _write(
                tmp_path,
                {
                    "entries": [
                        _entry(
                            prompt={
                                "agents": [
                                    {"agent": "a", "actions": [{"tag": "Fly", "t_start": 0, "t_end": 1}]}
                                ]
                            }
                        )
                    ]
                },
            )
        )


def test_check_entry_rejects_mismatched_agents(tmp_path: Path) -> None:
    scene = load_entry_scene("embedded#2", ".")
    ok = load_text_set(_write(tmp_path, {"entries": [_entry()]}))[0]
    check_entry(ok, scene)
    for text, want in (
        ("<A3> keeps its speed behind <A4>.", "names agents"),
        ("Everyone keeps their speed.", "does not name"),
        ("<A99> keeps its speed.", "has 14 agents"),
    ):
        bad = load_text_set(_write(tmp_path, {"entries": [_entry(text=text)]}))[0]
        with pytest.raises(PromptValidationError, match=want):
            check_entry(bad, scene)
    wrong = load_text_set(
        _write(
            tmp_path,
            {
                "entries": [
                    _entry(
                        prompt={
                            "agents": [
                                {
                                    "agent": "nobody",
                                    "actions": [{"tag": "KeepSpeed", "t_start": 0, "t_end": 8}],
                                }
                            ]
                        }
                    )
                ]
            },
        )
    )[0]
    with pytest.raises(PromptValidationError, match="x1: unknown agent 'nobody'"):
        check_entry(wrong, scene)


# ------------------------------------------------------------------------------------------ evaluation
def _small(entries, n=4):
    return [e for e in entries if e.scene == "embedded#2"][:n]


def test_a_policy_without_text_scores_the_same_in_every_condition(entries, single_torch_thread) -> None:
    from prosim.sim import IDM

    rep = evaluate_text_set(IDM(), _small(entries), ".", TextSetConfig(batch_size=3), name="idm")
    assert rep["num_entries"] == 4 and rep["skipped_entries"] == 0
    assert set(rep["summary"]) == set(CONDITIONS)
    for r in rep["entries"]:
        assert r["free"]["passed"] == r["template"]["passed"] == r["unconditional"]["passed"]
        assert r["free"]["mean_score"] == pytest.approx(r["unconditional"]["mean_score"])
        assert r["free"]["tokens"] is None and r["template"]["grammar_reads"]
    assert any("no text module" in n for n in rep["notes"])
    for r in rep["entries"]:  # the free-wording reader only adds to what the grammar reads
        assert r["grammar_reads_free"] <= r["reader_reads_free"] <= r["reader_reads_free_tags"]
    keys = ("grammar_reads_free", "reader_reads_free", "reader_reads_free_tags")
    for key in keys:
        assert rep[key] == pytest.approx(np.mean([r[key] for r in rep["entries"]]))
    for c in CONDITIONS:
        s = rep["summary"][c]
        assert s["pass_rate"] == pytest.approx(np.mean([r[c]["passed"] for r in rep["entries"]]))
        tags = sum(r[c]["tags"] for r in rep["entries"])
        assert s["tag_pass_rate"] == pytest.approx(sum(r[c]["tags_passed"] for r in rep["entries"]) / tags)


def test_missing_data_is_skipped_with_a_note(entries, tmp_path: Path, single_torch_thread) -> None:
    from prosim.sim import ConstantVelocity

    sub = _small(entries, 1) + [e for e in entries if scene_path(e.scene, ".") is not None][:2]
    rep = evaluate_text_set(ConstantVelocity(), sub, tmp_path, TextSetConfig())
    assert rep["num_entries"] == 1 and rep["skipped_entries"] == 2
    assert any("missing" in n and str(tmp_path) in n for n in rep["notes"])


@pytest.mark.slow
def test_text_model_reads_free_and_template_text(entries, single_torch_thread) -> None:
    pytest.importorskip("peft")
    import torch

    from prosim.model import ProSimModel
    from prosim.model.synthetic import tiny_model_config

    torch.manual_seed(0)
    model = ProSimModel(
        tiny_model_config(text={"lm_path": "builtin:tiny", "max_agents": 64, "max_text_tokens": 24})
    ).eval()
    sub = _small(entries, 3)
    rep = evaluate_text_set(model, sub, ".", TextSetConfig(batch_size=4))
    again = evaluate_text_set(model, sub, ".", TextSetConfig(batch_size=4))
    assert json.dumps(rep["summary"]) == json.dumps(again["summary"])  # deterministic
    for r in rep["entries"]:
        assert r["free"]["tokens"] > 5 and r["template"]["tokens"] > 5
        assert r["free"]["truncated"] == (r["free"]["tokens"] > 24)
    tok = rep["tokens"]
    assert tok["template"]["truncated"] == sum(r["template"]["truncated"] for r in rep["entries"])
    assert rep["max_text_tokens"] == 24


def test_cli_text_set_only(entries, tmp_path: Path) -> None:
    doc = yaml.safe_load(FREE_SET.read_text())
    doc["entries"] = [e for e in doc["entries"] if e["scene"] == "embedded#13"][:3]
    small = _write(tmp_path, doc)
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "prosim",
        "eval",
        "--model",
        "idm",
        "--text-set",
        str(small),
        "--out",
        str(out),
        "--json",
    ]
    r = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)["text_set"]["idm"]
    assert summary["num_entries"] == 3 and set(summary["summary"]) == set(CONDITIONS)
    full = json.loads((out / "text_set.json").read_text())
    assert len(full["models"]["idm"]["entries"]) == 3
    assert "Text following" in (out / "text_set.md").read_text()
    r = subprocess.run(
        [sys.executable, "-m", "prosim", "eval", "--model", "idm", "--out", str(out)],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 2 and "--text-set" in r.stderr and "Traceback" not in r.stderr
    bad = _write(tmp_path, {"entries": [_entry(text="<A99> keeps its speed.")]})
    r = subprocess.run(
        [sys.executable, "-m", "prosim", "eval", "--model", "idm", "--text-set", str(bad), "--out", str(out)],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 2 and "x1" in r.stderr and "Traceback" not in r.stderr
