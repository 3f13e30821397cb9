"""The editor's JSON API through fastapi's TestClient: scenes, rollouts, videos, QA verdicts, 4xx errors."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest
from fastapi.testclient import TestClient

import prosim.api as ps
from prosim.cli.commands.demo import pick_agents
from prosim.server import ServerConfig, create_app

# a moving vehicle near the SDC of embedded#13, valid until the end (veh_17 in the shipped scenes)
AGENT = ps.load_scene("embedded#13").agents.ids[pick_agents(ps.load_scene("embedded#13"))[0]]


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    db = tmp_path_factory.mktemp("qa") / "qa.sqlite"
    app = create_app(ServerConfig(qa_db=db, max_body_bytes=20_000, max_sketch_points=16))
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        c.db = db
        yield c


def test_info_and_scenes(client):
    info = client.get("/api/info").json()
    assert info["num_scenes"] >= 10 and "Accelerate" in info["action_tags"]
    assert info["verdicts"] == ["Correct", "Wrong Action", "Wrong Time", "Wrong Agent", "Need Attention"]
    assert "IDM" in info["policy"] or "ProSim" in info["policy"]
    scenes = client.get("/api/scenes?limit=3").json()
    assert [s["index"] for s in scenes] == [0, 1, 2] and scenes[0]["scenario_id"].startswith("sumo-")
    s = client.get("/api/scenes/13").json()
    a = s["agents"]
    assert len(a["ids"]) == len(a["position"]) == len(a["valid"]) and len(a["position"][0]) == s["num_steps"]
    assert {f["kind"] for f in s["map"]} >= {"lane", "road_edge"}
    assert client.get("/").status_code == 200 and "prompt editor" in client.get("/").text
    assert client.get("/qa").status_code == 200


def test_rollout_with_prompts_and_video(client):
    s = client.get("/api/scenes/13").json()
    i = s["agents"]["ids"].index(AGENT)
    ci = s["current_index"]
    x, y = s["agents"]["position"][i][-1]
    prompts = {
        "agents": [
            {
                "agent": AGENT,
                "goal": {"x": x, "y": y, "t": 8.0},
                "actions": [{"tag": "Accelerate", "t_start": 0.0, "t_end": 3.0}],
            }
        ],
        "text": f"<A_{i}> speeds up.",
    }
    r = client.post("/api/scenes/13/rollout", json={"prompts": prompts, "seed": 1})
    assert r.status_code == 200, r.text
    body = r.json()
    slot = body["agent_index"].index(i)
    pos = np.asarray(body["position"])  # [M, A, T, 2]
    assert pos.shape[0] == 1 and pos.shape[2] == 80
    start = np.asarray(s["agents"]["position"][i][ci])
    assert np.linalg.norm(pos[0, slot, -1] - [x, y]) < np.linalg.norm(start - [x, y])  # moved toward the goal
    again = client.post("/api/scenes/13/rollout", json={"prompts": prompts, "seed": 1}).json()
    assert again["position"] == body["position"]  # deterministic per seed
    v = client.get(body["video_url"])
    assert v.status_code == 200 and v.headers["content-type"] == "video/mp4" and len(v.content) > 10_000
    p = client.get(body["prompts_url"]).json()
    assert p["agents"][0]["agent"] == AGENT and p["text"] == f"<A_{i}> speeds up."
    # a schedule: the same rollout up to the change at 3 s, the exported prompts record it
    sched = {
        **prompts,
        "schedule": [{"at": 3.0, "agents": [{"agent": AGENT, "goal": {"x": 0.0, "y": 0.0, "t": 2.0}}]}],
    }
    r2 = client.post("/api/scenes/13/rollout", json={"prompts": sched, "seed": 1}).json()
    pos2 = np.asarray(r2["position"])
    assert np.array_equal(pos2[:, :, :30], pos[:, :, :30]) and not np.array_equal(pos2[0, slot], pos[0, slot])
    assert client.get(r2["prompts_url"]).json()["schedule"][0]["at"] == 3.0


@pytest.mark.parametrize(
    "payload,status,needle",
    [
        (
            {"prompts": {"agents": [{"agent": "nobody", "goal": {"x": 0, "y": 0, "t": 8}}]}},
            400,
            "agents[0].agent",
        ),
        ({"prompts": {"agents": [{"agent": AGENT, "goal": {"x": 0, "y": 0, "t": 99}}]}}, 400, "goal.t"),
        (
            {
                "prompts": {
                    "agents": [{"agent": AGENT, "actions": [{"tag": "Fly", "t_start": 0, "t_end": 1}]}]
                }
            },
            400,
            "tag",
        ),
        (
            {"prompts": {"agents": [{"agent": AGENT, "sketch": {"points": [[i, i] for i in range(40)]}}]}},
            400,
            "sketch.points",
        ),
        ({"prompts": {"text": "<A_999> stops."}}, 400, "999"),
        (  # a schedule entry must fall on a re-plan time
            {
                "prompts": {
                    "schedule": [{"at": 2.5, "agents": [{"agent": AGENT, "goal": {"x": 0, "y": 0, "t": 1}}]}]
                }
            },
            400,
            "schedule[0].at",
        ),
        (
            {
                "prompts": {
                    "schedule": [
                        {
                            "at": 2.0,
                            "agents": [{"agent": AGENT, "sketch": {"points": [[i, i] for i in range(40)]}}],
                        }
                    ]
                }
            },
            400,
            "schedule[0].agents[0].sketch.points",
        ),
        ({"seed": -1}, 400, "seed"),
        ({"num_rollouts": 50}, 400, "num_rollouts"),
        ({"bogus": 1}, 400, "bogus"),
        ({"prompts": [1, 2]}, 400, "prompts"),
    ],
)
def test_rollout_rejects_bad_input(client, payload, status, needle):
    r = client.post("/api/scenes/13/rollout", json=payload)
    assert r.status_code == status, r.text
    assert needle in r.json()["detail"] and "\n" not in r.json()["detail"]


def test_limits_and_missing(client):
    big = {"prompts": {"text": "x" * 30_000}}
    assert client.post("/api/scenes/13/rollout", json=big).status_code == 413
    assert (
        client.post(
            "/api/scenes/13/rollout", content=b"{not json", headers={"content-type": "application/json"}
        ).status_code
        == 400
    )
    assert client.get("/api/scenes/9999").status_code == 404
    assert client.get("/api/rollouts/deadbeef/video.mp4").status_code == 404
    assert client.get("/api/scenes?limit=100000").status_code == 422


def test_qa_verdicts_roundtrip_and_stats(client):
    labels = client.get("/api/scenes/13/labels").json()
    tags = [(a["agent"], t) for a in labels["agents"] for t in a["actions"]]
    assert len(tags) >= 3
    sid = labels["scenario_id"]
    verdicts = ["Correct", "Wrong Time", "Correct"]
    for (agent, t), v in zip(tags, verdicts):
        r = client.post(
            "/api/qa/verdicts",
            json={
                "scenario_id": sid,
                "agent": agent,
                "tag": t["tag"],
                "t_start": t["t_start"],
                "t_end": t["t_end"],
                "verdict": v,
            },
        )
        assert r.status_code == 200, r.text
    got = client.get(f"/api/qa/verdicts?scenario_id={sid}").json()
    assert [g["verdict"] for g in got[-3:]] == verdicts
    with sqlite3.connect(client.db) as db:
        rows = db.execute("SELECT agent, tag, verdict FROM verdicts WHERE scenario_id = ?", (sid,)).fetchall()
    assert (tags[1][0], tags[1][1]["tag"], "Wrong Time") in rows
    stats = client.get("/api/qa/stats").json()
    assert stats["total"] >= 3
    for d in stats["per_tag"].values():
        assert d["accuracy"] == pytest.approx(d["correct"] / d["n"])
    bad = {
        "scenario_id": sid,
        "agent": "a",
        "tag": "Accelerate",
        "t_start": 0,
        "t_end": 1,
        "verdict": "Maybe",
    }
    r = client.post("/api/qa/verdicts", json=bad)
    assert r.status_code == 400 and "verdict" in r.json()["detail"]
    r = client.post("/api/qa/verdicts", json={**bad, "verdict": "Correct", "t_end": -1})
    assert r.status_code == 400 and "t_end" in r.json()["detail"]
    r = client.post("/api/qa/verdicts", json={**bad, "verdict": "Correct", "tag": "Jump"})
    assert r.status_code == 400 and "tag" in r.json()["detail"]


def test_data_option_and_serve_cli(tmp_path, capsys):
    from prosim.cli import main
    from prosim.synth.embedded import embedded_scenes_dir

    app = create_app(
        ServerConfig(data=str(embedded_scenes_dir()), model="const-velocity", qa_db=tmp_path / "q.sqlite")
    )
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        info = c.get("/api/info").json()
        assert info["source"] == str(embedded_scenes_dir()) and "const-velocity" in info["policy"]
        assert c.post("/api/scenes/7/rollout", json={}).status_code == 200
    assert main(["serve", "--port", "0"]) == 2
    assert "field port" in capsys.readouterr().err
    assert main(["serve", "--model", "nonsense", "--qa-db", str(tmp_path / "x.sqlite")]) == 2


def test_serve_binds_to_localhost_by_default():
    from prosim.cli import build_parser

    args = build_parser().parse_args(["serve"])
    assert args.host == "127.0.0.1" and args.port == 8000 and args.data is None


def test_rollout_reports_which_sentences_the_grammar_read(client):
    """The shipped model reads text through the sentence grammar as well: the rollout says, per sentence,
    which tags it read (None: the sentence reaches the model through its text module only)."""
    s = client.get("/api/scenes/13").json()
    i = s["agents"]["ids"].index(AGENT)
    template, free = f"<A{i}> keeps its lane during the whole scene.", f"please make <A{i}> dance"
    r = client.post("/api/scenes/13/rollout", json={"prompts": {"text": f"{template}\n{free}"}})
    assert r.status_code == 200, r.text
    reading = r.json()["text_reading"]
    assert [x["sentence"] for x in reading] == [template, free]
    assert reading[0]["tags"] == [{"tag": "KeepLane", "agents": [AGENT], "t_start": 0.0, "t_end": 8.0}]
    assert reading[1]["tags"] is None
    assert client.post("/api/scenes/13/rollout", json={}).json()["text_reading"] is None  # no text
