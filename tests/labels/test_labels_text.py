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
