"""The official ProSim-Instruct-520k layout: strings, paths, and round trips."""

from __future__ import annotations

import json
from pathlib import Path

import labels_synth as S
import pytest

from prosim.errors import FormatError
from prosim.labels import LabelConfig, label_scene, read_official, write_official
from prosim.labels.official import format_tag, parse_tag, parse_text_file, tag_path, text_path


def _scene():
    return S.scene(
        [S.straight(10.0, x0=15.0), S.straight(10.0), S.turn(1), S.lane_change(1, y0=0.0)], S.two_lane_map()
    )


def test_tag_strings() -> None:
    assert format_tag("Accelerate", ("1465",), 10, 35) == "Accelerate(1465 at 10-35)"
    assert format_tag("Following", ("ego", "71f1c"), 12, 60) == "Following(ego, 71f1c at 12-60)"
    assert parse_tag("Following(ego, 71f1c at 12-60)") == ("Following", ("ego", "71f1c"), 12, 60)
    assert parse_tag("AccelerateTemporal(1465 at 10-35)") == ("Accelerate", ("1465",), 10, 35)
    with pytest.raises(FormatError):
        parse_tag("Accelerate 1465 10-35")


def test_paths_follow_the_release() -> None:
    assert tag_path("R", "waymo_train", 1234) == Path(
        "R/tag_prompts/waymo_train_v_action/tags/34/scene_1234.json"
    )
    assert text_path("R", "train", 7) == Path(
        "R/text_prompts/train/70b_0.8_0.9_action_prompt_v2/7/scene_7_10_90_output.txt"
    )


def test_round_trip(tmp_path: Path) -> None:
    sc = _scene()
    p = label_scene(sc, LabelConfig(seed=1))
    tp, xp = write_official(tmp_path, 4321, p, sc)
    assert tp == tag_path(tmp_path, "waymo_train", 4321) and xp is not None and xp.exists()
    strings = json.loads(tp.read_text())
    assert all(isinstance(s, str) for s in strings)
    assert any(s.startswith("Following(ego, ") or ", ego at" in s for s in strings)  # the SDC is "ego"
    assert all(s.split(" at ")[1].rstrip(")").split("-")[0].isdigit() for s in strings)
    body = xp.read_text()
    assert body.startswith("Here are the") and '1. "' in body and "<A" not in body
    back = read_official(tmp_path, 4321, sc)
    assert back.interactions == p.interactions
    for ap in p.agents:
        got = back.for_agent(ap.agent)
        assert (got.actions if got else ()) == ap.actions
    assert back.text == p.text
    assert len(parse_text_file(body)) == len(p.sentences())


def test_reads_official_style_files(tmp_path: Path) -> None:
    sc = _scene()  # agent ids 100..103, SDC 100
    tp = tag_path(tmp_path, "waymo_val", 5)
    tp.parent.mkdir(parents=True)
    tp.write_text(
        json.dumps(
            [
                "Parked(101 at 10-90)",
                "Overtaking(102, ego at 30-65)",
                "KeepSpeed(103 at 0-40)",
                "Stopping(101 at 95-99)",
            ]
        )
    )
    xp = text_path(tmp_path, "val", 5)
    xp.parent.mkdir(parents=True)
    xp.write_text(
        'Here are the 3 commands for the simulation:\n\n1. "<ego> overtakes <102>."\n'
        '2. "<999> turns."\n3. "Let <101> stay parked."\n'
    )
    p = read_official(tmp_path, 5, sc, split="waymo_val")
    assert p.for_agent("101").actions[0].t_start == 0.0 and p.for_agent("101").actions[0].t_end == 8.0
    assert p.for_agent("103").actions[0].t_start == 0.0 and p.for_agent("103").actions[
        0
    ].t_end == pytest.approx(3.0)
    assert len(p.for_agent("101").actions) == 1  # the tag wholly after the horizon is dropped
    it = p.interactions[0]
    assert it.tag.value == "ByPassing" and it.agents == ("102", "100")
    assert p.text == "<ego> overtakes <A2>.\nLet <A1> stay parked."
    p.validate_for(sc)


def test_bad_official_file(tmp_path: Path) -> None:
    sc = _scene()
    tp = tag_path(tmp_path, "waymo_train", 1)
    tp.parent.mkdir(parents=True)
    tp.write_text('{"not": "a list"}')
    with pytest.raises(FormatError, match="list of tag strings"):
        read_official(tmp_path, 1, sc)
    tp.write_text('["Accelerate(101)"]')
    with pytest.raises(FormatError) as info:
        read_official(tmp_path, 1, sc)
    assert str(tp) in str(info.value) and info.value.field == "[0]"
