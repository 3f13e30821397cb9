"""Template text: valid references and times, parses back; the LLM backend over a fake server."""

from __future__ import annotations

import json
import re
import threading
from http.server import BaseHTTPRequestHandler, HTTPServer
from typing import ClassVar

import labels_synth as S
import numpy as np
import pytest

from prosim.errors import ProsimError
from prosim.labels import LabelConfig, TextMode, generate_text, label_scene, parse_sentence
from prosim.labels.labeler import scene_rng
from prosim.labels.llm import LLMTextGenerator, build_user_message, filter_sentences
from prosim.scene import AgentType


def _scene():
    tracks = [
        S.straight(10.0, x0=15.0),
        S.straight(10.0),
        S.turn(1),
        S.lane_change(1, y0=0.0, v=10.0),
        (np.tile([60.0, 9.0], (S.T, 1)), np.zeros(S.T)),
        S.from_speed(np.clip(10 - 2.5 * np.clip(S.times(), 0, None), 0, None), x0=-60.0),
    ]
    types = [1, 1, 1, 3, int(AgentType.PEDESTRIAN), 1]
    return S.scene(tracks, S.two_lane_map(), types=types)


def test_about_20_diverse_sentences_that_parse_back() -> None:
    sc = _scene()
    p = label_scene(sc, LabelConfig(text=TextMode.NONE))
    ok = total = 0
    kinds: set[str] = set()
    for seed in range(20):
        sents = generate_text(sc, p, scene_rng(sc, seed), horizon=8.0, num_sentences=20)
        assert 15 <= len(sents) <= 20
        for s in sents:
            kinds.add(s.kind)
            q = parse_sentence(s.text, sc, 8.0)
            total += 1
            ok += q is not None and q.same_content(s)
    assert ok / total >= 0.95
    assert kinds == {"action", "interaction", "scene"}


def test_text_names_only_existing_agents_and_times_within_horizon() -> None:
    sc = _scene()
    p = label_scene(sc)
    p.validate_for(sc)
    assert p.text and len(p.sentences()) >= 15
    for line in p.sentences():
        for m in re.finditer(r"(\d+\.\d)\s*(?:s\b|seconds)", line):
            assert float(m.group(1)) <= 8.0, line
    # temporal transitions and multi-agent relations are there across seeds
    texts = "\n".join(label_scene(sc, LabelConfig(seed=s)).text for s in range(5))
    assert "then" in texts and " and <" in texts


def test_grammar_examples() -> None:
    sc = _scene()
    cases = {
        "Let <A1> accelerate from 1.0 s to 4.5 s.": [("Accelerate", ("101",), 1.0, 4.5)],
        '3. "<ego> keeps its lane and drives straight throughout the scenario."': [
            ("KeepLane", ("100",), 0.0, 8.0),
            ("Straight", ("100",), 0.0, 8.0),
        ],
        "Instruct the cyclist <A_3> to change to the left lane between 3.2 and 5.8 seconds, then keep its lane after 5.9 seconds.": [
            ("LeftLaneChange", ("103",), 3.2, 5.8),
            ("KeepLane", ("103",), 5.9, 8.0),
        ],
        "Have <A1> and <A2> stay parked for the first 2.0 seconds.": [
            ("Parked", ("101",), 0.0, 2.0),
            ("Parked", ("102",), 0.0, 2.0),
        ],
        "<A1> follows <ego> for the whole 8.0 seconds.": [("Following", ("101", "100"), 0.0, 8.0)],
        "Let <A5> yield to <A2> from 2.0 s until the end.": [("Yielding", ("105", "102"), 2.0, 8.0)],
    }
    for text, want in cases.items():
        q = parse_sentence(text, sc)
        assert q is not None, text
        assert sorted(t.key() for t in q.tags) == sorted(want), text
    assert parse_sentence("The weather is nice.", sc) is None
    assert parse_sentence("Let <A99> stop until 3.0 s.", sc) is None
    q = parse_sentence("The scene has 5 vehicles, 1 pedestrian and 1 cyclist.", sc)
    assert q is not None and dict(q.properties) == {"vehicles": 5, "pedestrians": 1, "cyclists": 1}


def test_a_sentence_without_a_time_states_its_tags_over_the_whole_horizon() -> None:
    sc = _scene()
    cases = {
        "<A1> keeps its lane.": [("KeepLane", ("101",), 0.0, 8.0)],
        "Have <A1> and <A2> stay parked.": [("Parked", ("101",), 0.0, 8.0), ("Parked", ("102",), 0.0, 8.0)],
        "<A1> follows <ego>.": [("Following", ("101", "100"), 0.0, 8.0)],
    }
    for text, want in cases.items():
        q = parse_sentence(text, sc)
        assert q is not None and sorted(t.key() for t in q.tags) == sorted(want), text
    assert parse_sentence("<A1> keeps its lane.", sc, horizon=5.0).tags[0].t_end == 5.0
    # a transition needs its times; a sentence the grammar does not cover stays unread
    assert parse_sentence("Let <A1> turn left and then stop.", sc) is None
    assert parse_sentence("Please make <A1> dance.", sc) is None


class _FakeLLM(BaseHTTPRequestHandler):
    reply = ""
    seen: ClassVar[list[dict]] = []

    def do_POST(self) -> None:
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        _FakeLLM.seen.append({"path": self.path, **body})
        out = json.dumps(
            {"choices": [{"message": {"role": "assistant", "content": _FakeLLM.reply}}]}
        ).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(out)))
        self.end_headers()
        self.wfile.write(out)

    def log_message(self, *args: object) -> None:
        pass


def test_llm_backend_speaks_openai_chat_and_filters() -> None:
    sc = _scene()
    _FakeLLM.reply = (
        "Here are the 20 commands for the simulation:\n\n"
        '1. "Let <A1> follow <ego> throughout the scenario."\n'
        '2. "Make <A42> turn left."\n'
        '3. "Command <A3> to accelerate after 40 seconds."\n'
        '4. "This is a quiet scene with most agents keeping their lanes."\n'
    )
    server = HTTPServer(("127.0.0.1", 0), _FakeLLM)
    th = threading.Thread(target=server.serve_forever, daemon=True)
    th.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}"
        p = label_scene(sc, LabelConfig(text=TextMode.LLM, llm_base_url=url, llm_model="tiny"))
    finally:
        server.shutdown()
    req = _FakeLLM.seen[-1]
    assert req["path"] == "/v1/chat/completions" and req["model"] == "tiny"
    assert (
        req["messages"][0]["role"] == "system" and "20 different sentences" in req["messages"][0]["content"]
    )
    assert (
        "Agent Behavior:" in req["messages"][1]["content"] and "Start:0.0s" in req["messages"][1]["content"]
    )
    assert p.sentences() == [
        "Let <A1> follow <ego> throughout the scenario.",
        "This is a quiet scene with most agents keeping their lanes.",
    ]
    p.validate_for(sc)


def test_llm_errors_are_clear() -> None:
    gen = LLMTextGenerator("http://127.0.0.1:9", timeout_s=2.0)
    sc = _scene()
    with pytest.raises(ProsimError, match="cannot reach the LLM server"):
        gen.generate(sc, label_scene(sc, LabelConfig(text=TextMode.NONE)))


def test_llm_user_message_lists_agents_by_type() -> None:
    sc = _scene()
    msg = build_user_message(sc, label_scene(sc, LabelConfig(text=TextMode.NONE)))
    assert "Vehicle Agents:" in msg and "Pedestrian Agents:" in msg and "Cyclist Agents:" in msg
    assert "<ego>" in msg and "<A4>" in msg
    assert filter_sentences('1. "<A4> stands still."\n2. "<A9> runs."', sc, 8.0) == ["<A4> stands still."]


# ------------------------------------------------------------------------------------------ wording variety
def _embedded_labelled(n: int = 6):
    from prosim.synth.embedded import embedded_scenes

    ds = embedded_scenes()
    out = []
    for i in range(n):
        sc = ds.load(i)
        out.append((sc, label_scene(sc, LabelConfig(text=TextMode.NONE))))
    return out


_FAMILIES = {
    "lead": re.compile(r"^(Let|Have|Make) "),
    "lead-to": re.compile(r"^(Instruct|Command|Direct|Ask|Tell|Get) .* to "),
    "modal": re.compile(r"> (needs to|need to|has to|have to|must) "),
    "third-person": re.compile(r"^(The \w+ )?<[^>]+> [a-z]+s "),
    "time-in-front": re.compile(
        r"^(From|Between|For|Until|Up|In|During|After|Starting|Once|Throughout)\b[^<]*, "
    ),
    "number-words": re.compile(r"\b(two|three|four|five|six|seven|eight)( and a half)? seconds"),
    "from-the-end": re.compile(r"for the last [\d.a-z ]+ seconds"),
    "group": re.compile(r"<[^>]+>(, <[^>]+>)* and <[^>]+> (both|all) "),
    "transition": re.compile(r", then |and then |, after which it |, and after that "),
}


def test_labeler_wording_is_varied_and_parses_back_completely() -> None:
    """Every generated sentence of 6 embedded scenes x 10 seeds parses back to its tags (100 %), every
    template family occurs, and the text is far from a few fixed templates."""
    total = 0
    texts: set[str] = set()
    seen = {k: 0 for k in _FAMILIES}
    verbs: set[str] = set()
    for sc, p in _embedded_labelled():
        for seed in range(10):
            for s in generate_text(sc, p, scene_rng(sc, seed), horizon=8.0, num_sentences=20):
                total += 1
                texts.add(s.text)
                q = parse_sentence(s.text, sc, 8.0)
                assert q is not None and q.same_content(s), s.text
                for k, pat in _FAMILIES.items():
                    seen[k] += bool(pat.search(s.text))
                verbs.add(re.sub(r"<[^>]+>|\d+\.\d|[A-Z]\w*", "", s.text)[:25])
    assert total >= 1000
    assert len(texts) / total > 0.9  # almost every sentence is worded differently
    assert all(n >= 10 for n in seen.values()), seen
    assert len(verbs) > 300


def test_labeler_text_is_seeded() -> None:
    sc, _ = _embedded_labelled(1)[0]
    a = label_scene(sc, LabelConfig(seed=3)).text
    assert a == label_scene(sc, LabelConfig(seed=3)).text
    assert a != label_scene(sc, LabelConfig(seed=4)).text


def test_describe_prompts_states_every_tag_once() -> None:
    from prosim.labels.text import describe_prompts

    for sc, p in _embedded_labelled(4):
        for seed in range(3):
            sents = describe_prompts(sc, p, np.random.default_rng(seed), horizon=8.0)
            got = sorted(t.key() for s in sents for t in parse_sentence(s.text, sc, 8.0).tags)
            want = sorted(
                [
                    (t.tag.value, (a.agent,), round(t.t_start, 1), round(t.t_end, 1))
                    for a in p.agents
                    for t in a.actions
                ]
                + [
                    (i.tag.value, tuple(i.agents), round(i.t_start, 1), round(i.t_end, 1))
                    for i in p.interactions
                ]
            )
            assert got == want


def test_new_grammar_examples() -> None:
    sc = _scene()
    cases = {
        "From 1.0 s to 4.5 s, <A1> needs to speed up.": [("Accelerate", ("101",), 1.0, 4.5)],
        "For the last two and a half seconds, tell the car <A2> to take a left turn.": [
            ("LeftTurn", ("102",), 5.5, 8.0)
        ],
        "<A1> and <A2> both remain parked once three seconds have elapsed.": [
            ("Parked", ("101",), 3.0, 8.0),
            ("Parked", ("102",), 3.0, 8.0),
        ],
        "The bicyclist <A_3> switches to the lane on its left in the window from 3.2 s to 5.8 s, after which "
        "it remains in its lane from 5.9 s onwards.": [
            ("LeftLaneChange", ("103",), 3.2, 5.8),
            ("KeepLane", ("103",), 5.9, 8.0),
        ],
        "Get <A5> to give <A2> the right of way from second 2.0 to second 4.0.": [
            ("Yielding", ("105", "102"), 2.0, 4.0)
        ],
        "During the whole scene, <A1> has to queue behind <ego>.": [("Following", ("101", "100"), 0.0, 8.0)],
    }
    for text, want in cases.items():
        q = parse_sentence(text, sc)
        assert q is not None, text
        assert sorted(t.key() for t in q.tags) == sorted(want), text
    assert parse_sentence("For the last ten seconds, <A1> stops.", sc) is None
    assert parse_sentence("<A1> kind of drifts around for the first 2.0 seconds.", sc) is None
