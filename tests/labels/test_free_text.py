"""The free-wording reader (:mod:`prosim.labels.free_text`).

The sentences here are its development set, written for it; the wording-robustness set
(``tests/data/free_wording.yaml``) is only measured, never used to write the reader's patterns.
"""

from __future__ import annotations

import pytest

from prosim.labels.free_text import read_free_sentence
from prosim.labels.text import interpret_text, parse_sentence
from prosim.prompts import ScenePrompts
from prosim.sim import ConstantVelocity, Simulator
from prosim.synth.embedded import embedded_scenes


@pytest.fixture(scope="module")
def scene():
    return embedded_scenes().load(3)


def _read(sentence: str, scene) -> list[tuple] | None:  # type: ignore[no-untyped-def]
    """(tag, agent indices (the SDC as "ego"), t0, t1) of what the reader reads, in its order."""
    got = read_free_sentence(sentence, scene)
    if got is None:
        return None
    ids = list(scene.agents.ids)
    name = {a: ("ego" if a == scene.sdc_id else ids.index(a)) for a in ids}
    return [
        (t.tag, tuple(name[a] for a in t.agents), round(t.t_start, 2), round(t.t_end, 2)) for t in got.tags
    ]


CASES = [
    # synonyms and relative times
    (
        "after a couple of seconds <A3> should hang a left, then pull over",
        [("LeftTurn", (3,), 2.0, 5.0), ("Stopping", (3,), 5.0, 8.0)],
    ),
    ("I want <A2> to take the next right", [("RightTurn", (2,), 0.0, 8.0)]),
    ("<A3> is going to turn left in about three seconds", [("LeftTurn", (3,), 3.0, 8.0)]),
    (
        "Could <A4> drift over to the right lane around the 3 second mark?",
        [("RightLaneChange", (4,), 3.0, 8.0)],
    ),
    ("<A1> moves over a lane to the left", [("LeftLaneChange", (1,), 0.0, 8.0)]),
    ("<A7> needs to cruise at a steady pace the whole time", [("KeepSpeed", (7,), 0.0, 8.0)]),
    ("keep <A4> at its current speed", [("KeepSpeed", (4,), 0.0, 8.0)]),
    ("<A3>, please pick up the pace for a few seconds", [("Accelerate", (3,), 0.0, 3.0)]),
    ("Towards the end, <A2> brakes to a halt.", [("Stopping", (2,), 6.0, 8.0)]),
    ("In the last 2.5 seconds <A5> comes to a complete stop", [("Stopping", (5,), 5.5, 8.0)]),
    ("halfway through, <A1> changes lanes to the right", [("RightLaneChange", (1,), 4.0, 8.0)]),
    ("Before the 3 second mark, <A1> accelerates", [("Accelerate", (1,), 0.0, 3.0)]),
    ("once it's 2 s in, <A1> should begin slowing", [("Decelerate", (1,), 2.0, 8.0)]),
    ("<A6> and <A7> stay where they are", [("Parked", (6,), 0.0, 8.0), ("Parked", (7,), 0.0, 8.0)]),
    ("<A_3> makes a right", [("RightTurn", (3,), 0.0, 8.0)]),
    # negation
    ("Make sure <A1> doesn't change lanes", [("KeepLane", (1,), 0.0, 8.0)]),
    ("<A9> doesn't stop", None),
    # sequences: stated durations, equal shares of what is left, reversed order
    (
        "<A2> accelerates for two seconds, then keeps its speed for three seconds, then decelerates",
        [("Accelerate", (2,), 0.0, 2.0), ("KeepSpeed", (2,), 2.0, 5.0), ("Decelerate", (2,), 5.0, 8.0)],
    ),
    (
        "<A7> brakes, then turns left, and finally speeds up",
        [("Decelerate", (7,), 0.0, 2.67), ("LeftTurn", (7,), 2.67, 5.33), ("Accelerate", (7,), 5.33, 8.0)],
    ),
    (
        "<A9> slows a little, waits a moment, and then sets off again",
        [("Decelerate", (9,), 0.0, 2.67), ("Stopping", (9,), 2.67, 5.33), ("Accelerate", (9,), 5.33, 8.0)],
    ),
    (
        "<A6> waits until second 4 before turning right",
        [("Stopping", (6,), 0.0, 4.0), ("RightTurn", (6,), 4.0, 8.0)],
    ),
    ("<A1> turns right after slowing down", [("Decelerate", (1,), 0.0, 4.0), ("RightTurn", (1,), 4.0, 8.0)]),
    ("After slowing down, <A1> turns right", [("Decelerate", (1,), 0.0, 4.0), ("RightTurn", (1,), 4.0, 8.0)]),
    (
        "For the opening two seconds <A3> holds steady, after which it changes into the right lane",
        [("KeepSpeed", (3,), 0.0, 2.0), ("RightLaneChange", (3,), 2.0, 8.0)],
    ),
    # several agents, the SDC
    (
        "<A1> and <A2> both slow down while <ego> keeps going straight",
        [("Decelerate", (1,), 0.0, 8.0), ("Decelerate", (2,), 0.0, 8.0), ("Straight", ("ego",), 0.0, 8.0)],
    ),
    (
        "<ego> accelerates while <A1> and <A2> slow down",
        [("Accelerate", ("ego",), 0.0, 8.0), ("Decelerate", (1,), 0.0, 8.0), ("Decelerate", (2,), 0.0, 8.0)],
    ),
    ("<A3> speeds up; <A4> slows down", [("Accelerate", (3,), 0.0, 8.0), ("Decelerate", (4,), 0.0, 8.0)]),
    (
        "<A2> stops; two seconds later, <A3> stops too",
        [("Stopping", (2,), 0.0, 8.0), ("Stopping", (3,), 2.0, 8.0)],
    ),
    # interactions, either voice
    ("<A4> is to stay behind <A2> for the first 3 s", [("Following", (4, 2), 0.0, 3.0)]),
    ("<A8> tails <A3> the entire time", [("Following", (8, 3), 0.0, 8.0)]),
    ("<A3> gets overtaken by <A5> between 2 and 6 seconds", [("ByPassing", (5, 3), 2.0, 6.0)]),
    ("<A2> yields to <ego>", [("Yielding", (2, "ego"), 0.0, 8.0)]),
    ("<A3> lets <A8> go first", [("Yielding", (3, 8), 0.0, 8.0)]),
    ("<A4> cuts in front of <A1> three seconds in", [("CutsIn", (4, 1), 3.0, 8.0)]),
    ("<A1> drives next to <A2> for four seconds", [("ParallelDriving", (1, 2), 0.0, 4.0)]),
    ("<A6> overtakes <A5> and then cuts back in front of it", [("Overtakes", (6, 5), 0.0, 8.0)]),
    # nothing to read
    ("There are 12 vehicles in the scene", None),
    ("<A3> does a U-turn", None),
]


@pytest.mark.parametrize(("sentence", "want"), CASES, ids=[c[0][:40] for c in CASES])
def test_the_reader_reads_free_wording(scene, sentence: str, want) -> None:  # type: ignore[no-untyped-def]
    assert _read(sentence, scene) == want


def test_an_unknown_agent_reads_as_nothing(scene) -> None:  # type: ignore[no-untyped-def]
    assert read_free_sentence(f"<A{scene.num_agents}> turns left", scene) is None


def test_the_horizon_bounds_every_time(scene) -> None:  # type: ignore[no-untyped-def]
    got = read_free_sentence("<A1> accelerates after 3 s, then stops for ten seconds", scene, horizon=5.0)
    assert got is not None and all(0.0 <= t.t_start < t.t_end <= 5.0 for t in got.tags)


def test_free_interpretation_adds_what_the_grammar_does_not_read(scene) -> None:  # type: ignore[no-untyped-def]
    free = "after a couple of seconds <A3> should hang a left, then pull over"
    assert parse_sentence(free, scene) is None
    prompts = ScenePrompts(scenario_id=scene.scenario_id, text=free)
    assert interpret_text(prompts, scene)[1].tags_added == 0  # the grammar alone
    out, reading = interpret_text(prompts, scene, free=True)
    assert reading.parsed == 1 and reading.tags_added == 2
    (a3,) = [a for a in out.agents if a.agent == scene.agents.ids[3]]
    assert [(t.tag.value, t.t_start, t.t_end) for t in a3.actions] == [
        ("LeftTurn", 2.0, 5.0),
        ("Stopping", 5.0, 8.0),
    ]


class _FreeReader(ConstantVelocity):
    text_interpretation = "free"


def test_the_simulator_hands_a_free_reading_policy_the_free_tags(scene) -> None:  # type: ignore[no-untyped-def]
    prompts = [ScenePrompts(scenario_id=scene.scenario_id, text="<A2> and <A4> both slow down")]
    batch = Simulator(_FreeReader()).collate([scene], prompts)
    assert int(batch.action_mask.sum()) == 2


def test_a_sentence_with_actions_and_interactions_adds_both(scene) -> None:  # type: ignore[no-untyped-def]
    text = "<A1> slows down and follows <A2> for the first 4 seconds"
    out, reading = interpret_text(ScenePrompts(scenario_id=scene.scenario_id, text=text), scene, free=True)
    assert reading.tags_added == 2
    ids = scene.agents.ids
    assert [(t.tag.value, t.t_end) for a in out.agents if a.agent == ids[1] for t in a.actions] == [
        ("Decelerate", 4.0)
    ]
    assert [(t.tag.value, t.agents) for t in out.interactions] == [("Following", (ids[1], ids[2]))]


def test_word_salad_reads_safely_within_the_horizon(scene) -> None:  # type: ignore[no-untyped-def]
    import random

    words = (
        "then and <A1> <A2> <ego> <A_3> <A999> R1 r0 it while after before slow stop turn left right lane "
        "change follow behind pass overtake yield a couple of seconds for the first 3 s until second 4 , ; "
        "half two 2.5 in the last between from to OVERTAKES_FULLY"
    ).split()
    rng = random.Random(0)
    for _ in range(300):
        got = read_free_sentence(" ".join(rng.choice(words) for _ in range(rng.randint(0, 30))), scene)
        for t in got.tags if got is not None else ():
            assert 0.0 <= t.t_start < t.t_end <= 8.0
            assert all(a in scene.agents.ids for a in t.agents)
    assert _read("<A1> follows R1", scene) is None  # a literal R1 is not an agent
