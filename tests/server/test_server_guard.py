"""The local server's guards (issue 13): Host and Origin checks, JSON-only writes, streamed body
limits, 4xx naming the field for malformed prompts, scene data inserted as text only."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from prosim.server import ServerConfig, create_app
from prosim.server.app import STATIC_DIR

LIMIT = 20_000
VERDICT = {
    "scenario_id": "s",
    "agent": "a",
    "tag": "Accelerate",
    "t_start": 0.0,
    "t_end": 1.0,
    "verdict": "Correct",
}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    db = tmp_path_factory.mktemp("qa") / "qa.sqlite"
    app = create_app(ServerConfig(qa_db=db, max_body_bytes=LIMIT))
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        yield c


def _count(client) -> int:
    return len(client.get("/api/qa/verdicts").json())


def test_cross_site_writes_are_refused(client) -> None:
    before = _count(client)
    r = client.post(
        "/api/qa/verdicts",
        content=str(VERDICT).replace("'", '"'),
        headers={"Content-Type": "text/plain", "Origin": "http://evil.example"},
    )
    assert r.status_code == 403 and "origin" in r.json()["detail"]
    r = client.post(
        "/api/qa/verdicts", content=str(VERDICT).replace("'", '"'), headers={"Content-Type": "text/plain"}
    )
    assert r.status_code == 415 and "content-type" in r.json()["detail"]
    r = client.post("/api/qa/verdicts", json=VERDICT, headers={"Origin": "null"})
    assert r.status_code == 403
    r = client.post("/api/qa/verdicts", json=VERDICT, headers={"Sec-Fetch-Site": "cross-site"})
    assert r.status_code == 403
    r = client.post(
        "/api/scenes/0/rollout",
        content=b"{}",
        headers={"Content-Type": "text/plain", "Origin": "http://evil.example"},
    )
    assert r.status_code == 403
    assert _count(client) == before
    r = client.post("/api/qa/verdicts", json=VERDICT, headers={"Origin": "http://127.0.0.1:8000"})
    assert r.status_code == 200 and _count(client) == before + 1


@pytest.mark.parametrize("host", ["evil.example", "evil.example:8000", "127.0.0.1.evil.example", ""])
def test_foreign_host_is_refused(client, host: str) -> None:
    r = client.get("/api/info", headers={"Host": host})
    assert r.status_code == 400 and "host" in r.json()["detail"]
    r = client.post("/api/qa/verdicts", json=VERDICT, headers={"Host": host})
    assert r.status_code == 400


def test_local_hosts_and_security_headers(client) -> None:
    for host in ("localhost:8000", "127.0.0.1", "[::1]:8000"):
        r = client.get("/api/info", headers={"Host": host})
        assert r.status_code == 200, host
    csp = client.get("/qa").headers["content-security-policy"]
    assert "script-src 'self'" in csp and "unsafe-inline" not in csp.split("script-src")[1].split(";")[0]


def test_streamed_body_is_cut_at_the_limit(client) -> None:
    """A chunked 100 MB upload, driven at the ASGI level so that the chunks the server pulls are
    counted: it answers 413 after pulling just over the limit."""
    import asyncio

    pulled = 0
    sent: list[dict] = []

    async def receive() -> dict:
        nonlocal pulled
        pulled += 1
        return {"type": "http.request", "body": b" " * 50_000, "more_body": pulled < 2000}

    async def send(message: dict) -> None:
        sent.append(message)

    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": "/api/qa/verdicts",
        "raw_path": b"/api/qa/verdicts",
        "query_string": b"",
        "root_path": "",
        "client": ("127.0.0.1", 1),
        "server": ("127.0.0.1", 8000),
        "headers": [
            (b"host", b"127.0.0.1:8000"),
            (b"content-type", b"application/json"),
            (b"transfer-encoding", b"chunked"),
        ],
    }
    asyncio.run(client.app(scope, receive, send))
    start = next(m for m in sent if m["type"] == "http.response.start")
    assert start["status"] == 413
    assert pulled * 50_000 <= LIMIT + 50_000, pulled  # stopped at the limit, not after 100 MB
    r = client.post(
        "/api/qa/verdicts", content=b"{" + b" " * LIMIT + b"}", headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 413


@pytest.mark.parametrize(
    "body, field",
    [
        ({"prompts": {"agents": 5}}, "prompts.agents"),
        ({"prompts": {"agents": [5]}}, "prompts.agents[0]"),
        ({"prompts": {"agents": [{"agent": "x", "sketch": 5}]}}, "prompts.agents[0].sketch"),
        ({"prompts": {"text": 5}}, "prompts.text"),
        ({"prompts": {"interactions": "x"}}, "prompts.interactions"),
        ({"prompts": 5}, "prompts"),
        ({"seed": "x"}, "seed"),
    ],
)
def test_malformed_rollout_bodies_are_400_naming_the_field(client, body, field: str) -> None:
    r = client.post("/api/scenes/0/rollout", json=body)
    assert r.status_code == 400, (r.status_code, r.text[:300])
    assert f"field {field}" in r.json()["detail"]


@pytest.mark.parametrize(
    "raw",
    [b'{"seed": ' + b"9" * 5000 + b"}", b"[" * 10_000 + b"]" * 10_000, b'{"a": "\xff"}', b"[1, 2]"],
    ids=["bigint", "deep", "non_utf8", "not_object"],
)
def test_malformed_json_is_400(client, raw: bytes) -> None:
    r = client.post("/api/scenes/0/rollout", content=raw, headers={"Content-Type": "application/json"})
    assert r.status_code == 400, (r.status_code, r.text[:300])
    assert len(r.json()["detail"]) < 300


def test_verdict_errors_do_not_echo_big_input(client) -> None:
    r = client.post("/api/qa/verdicts", json={**VERDICT, "tag": ["x"] * 2000})
    assert r.status_code == 400 and "field tag" in r.json()["detail"] and len(r.json()["detail"]) < 400


def test_pages_insert_scene_data_as_text_only() -> None:
    for js in sorted(Path(STATIC_DIR).glob("*.js")):
        code = js.read_text()
        assert not re.search(r"\.(innerHTML|outerHTML)\s*[+]?=|insertAdjacentHTML|document\.write", code), (
            js.name
        )


def test_unwritable_qa_db_is_a_clean_error(tmp_path: Path) -> None:
    from prosim.errors import ConfigError

    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(ConfigError, match="qa_db"):  # works as root too, unlike a read-only folder
        create_app(ServerConfig(qa_db=blocker / "qa.sqlite"))
