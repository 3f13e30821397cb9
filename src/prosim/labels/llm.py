"""Optional LLM text backend: any OpenAI-compatible chat server (llama.cpp ``llama-server``, vLLM, ...).

It sends the paper's labeling instruction (Appendix B.3) — agents by type and their tags with
intervals — to ``POST {base_url}/v1/chat/completions`` (``urllib``, no extra dependency), and keeps
only returned sentences that name existing agents (``<A{i}>`` / ``<ego>``) and state no time beyond
the horizon. Intervals are given to the model in seconds (not steps), so it cannot say "after 40
seconds" of an 8-second clip.
"""

from __future__ import annotations

import json
import logging
import re
import urllib.error
import urllib.request
from typing import Any

from prosim.errors import ProsimError
from prosim.prompts import AGENT_REF_PATTERN, ScenePrompts, agent_ref
from prosim.scene import AgentType, Scene

log = logging.getLogger(__name__)

SYSTEM_PROMPT = """You write commands for a traffic simulation. You get the agents of a driving scenario \
(by type) and their behaviours: action tags and agent-to-agent tags, each with a start and end time in \
seconds. Write {n} different sentences, each describing agent behaviour or scenario properties in natural \
language. Refer to agents only by their names exactly as given (e.g. <A3>, <ego>); never invent agents. \
Include: 1) temporal transitions of an agent's behaviour (e.g. "Let <A1> change to the left lane and then \
make a left turn."); 2) scenario properties (e.g. "This is a busy scene with most agents accelerating."); \
3) relations between agents (e.g. "Let <A1>, <A2>, <A3> keep their own lanes simultaneously."). Times are \
seconds within a {horizon:.1f}-second scenario; never mention a time beyond {horizon:.1f} seconds. Answer \
with one numbered, quoted sentence per line."""

_TYPE_TITLE = {
    int(AgentType.VEHICLE): "Vehicle Agents",
    int(AgentType.PEDESTRIAN): "Pedestrian Agents",
    int(AgentType.CYCLIST): "Cyclist Agents",
    int(AgentType.OTHER): "Other Agents",
}
_TIME_RE = re.compile(r"(\d+(?:\.\d+)?)\s*(?:s\b|sec\b|secs\b|seconds?\b)")


def build_user_message(scene: Scene, prompts: ScenePrompts) -> str:
    """The structured scene description of the paper's instruction format, with times in seconds."""
    index = {a: i for i, a in enumerate(scene.agents.ids)}
    refs = {a.agent: agent_ref(index[a.agent], scene.sdc_index) for a in prompts.agents if a.agent in index}
    lines = []
    groups: dict[int, list[str]] = {}
    for a in prompts.agents:
        if a.agent in refs:
            groups.setdefault(int(scene.agents.types[index[a.agent]]), []).append(refs[a.agent])
    for t, names in sorted(groups.items()):
        lines += [f"{_TYPE_TITLE.get(t, 'Agents')}:", f"    {names}"]
    lines += ["", "Agent to Agent:"]
    for it in prompts.interactions:
        a, b = (refs.get(x, x) for x in it.agents)
        lines.append(
            f"    {it.tag.value} - Agent:{a}, Agent:{b}, Start:{it.t_start:.1f}s, End:{it.t_end:.1f}s"
        )
    lines += ["", "Agent Behavior:"]
    rows = [
        (tag.tag.value, refs[a.agent], tag.t_start, tag.t_end)
        for a in prompts.agents
        if a.agent in refs
        for tag in a.actions
    ]
    for name, r, t0, t1 in sorted(rows):
        lines.append(f"    {name} - Agent:{r}, Start:{t0:.1f}s, End:{t1:.1f}s")
    return "\n".join(lines)


def filter_sentences(reply: str, scene: Scene, horizon: float) -> list[str]:
    """Clean an LLM reply into sentences that only name existing agents and times within the horizon."""
    out = []
    for line in reply.splitlines():
        s = re.sub(r"^\s*\d+[.)]\s*", "", line).strip().strip('"').strip()
        if not s or s.lower().startswith("here are") or "<" not in s and not s.endswith("."):
            continue
        bad = [m.group(0) for m in re.finditer(r"<[^>]*>", s) if not AGENT_REF_PATTERN.fullmatch(m.group(0))]
        bad += [
            m.group(0)
            for m in AGENT_REF_PATTERN.finditer(s)
            if m.group(1) and int(m.group(1)) >= scene.num_agents
        ]
        if bad:
            log.info("dropping LLM sentence naming unknown agents %s: %s", bad, s)
            continue
        if any(float(m.group(1)) > horizon + 1e-6 for m in _TIME_RE.finditer(s)):
            log.info("dropping LLM sentence with a time beyond %.1f s: %s", horizon, s)
            continue
        out.append(s)
    return out


class LLMTextGenerator:
    """Client of an OpenAI-compatible ``/v1/chat/completions`` endpoint at ``base_url``."""

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8080",
        model: str = "local",
        timeout_s: float = 60.0,
        temperature: float = 0.8,
        top_p: float = 0.9,
    ) -> None:
        self.url = (
            base_url.rstrip("/")
            + ("" if base_url.rstrip("/").endswith("/v1") else "/v1")
            + "/chat/completions"
        )
        self.model = model
        self.timeout_s = timeout_s
        self.temperature = temperature
        self.top_p = top_p

    def request(self, messages: list[dict[str, str]], seed: int = 0) -> str:
        body = json.dumps(
            {
                "model": self.model,
                "messages": messages,
                "temperature": self.temperature,
                "top_p": self.top_p,
                "seed": int(seed),
                "max_tokens": 2048,
            }
        ).encode("utf-8")
        req = urllib.request.Request(
            self.url, data=body, headers={"Content-Type": "application/json"}, method="POST"
        )
        try:
            with urllib.request.urlopen(req, timeout=self.timeout_s) as resp:
                data: Any = json.loads(resp.read().decode("utf-8"))
        except urllib.error.HTTPError as err:
            raise ProsimError(f"LLM server answered HTTP {err.code}: {err.reason}", path=self.url) from None
        except (urllib.error.URLError, TimeoutError, OSError) as err:
            reason = getattr(err, "reason", err)
            raise ProsimError(
                f"cannot reach the LLM server ({reason}); start an OpenAI-compatible server "
                f"or use --text template",
                path=self.url,
            ) from None
        except json.JSONDecodeError:
            raise ProsimError("LLM server reply is not JSON", path=self.url) from None
        try:
            return str(data["choices"][0]["message"]["content"])
        except (KeyError, IndexError, TypeError):
            raise ProsimError("LLM server reply has no choices[0].message.content", path=self.url) from None

    def generate(
        self,
        scene: Scene,
        prompts: ScenePrompts,
        *,
        horizon: float = 8.0,
        num_sentences: int = 20,
        seed: int = 0,
    ) -> str:
        """Sentences for ``scene`` (newline-separated), filtered by :func:`filter_sentences`."""
        messages = [
            {"role": "system", "content": SYSTEM_PROMPT.format(n=num_sentences, horizon=horizon)},
            {"role": "user", "content": build_user_message(scene, prompts)},
        ]
        return "\n".join(filter_sentences(self.request(messages, seed), scene, horizon)[:num_sentences])
