"""The official ProSim-Instruct-520k release layout, read and written.

Layout under a root folder (as in the authors' loader, ``Ariostgx/ProSim``)::

    tag_prompts/<split>_v_action/tags/<n % 100>/scene_<n>.json
        a JSON list of strings, one per tag: ``"Accelerate(1465 at 10-35)"`` (one agent) or
        ``"Following(1465, 1470 at 12-60)"`` (two agents); ``s-e`` are 10 Hz step indices of the full
        WOMD scenario (the current step is ``scene_ts``, 10 for WOMD). A ``Temporal`` suffix on the
        tag name is ignored on reading. The SDC is written ``ego``.
    text_prompts/<split>/<variant>/<n % 100>/scene_<n>_<ts>_<te>_output.txt
        ``Here are the 20 commands ...`` then numbered, quoted sentences; agents appear as ``<xxxxx>``,
        the first five characters of the track id (``<ego>`` for the SDC).

``<split>`` is e.g. ``waymo_train`` / ``waymo_val`` for tags and ``train`` / ``val`` for text; ``n``
is the scene's index in its split. Our times are seconds after the current step, so a tag step ``k``
reads as ``(k - scene_ts) * dt`` seconds. Goal points and route sketches are not part of the release
(they are derived from the trajectories). Official ``Overtaking`` tags read as ``ByPassing``.
Five-character prefixes can collide for long track ids; the reader then takes the first matching agent.
"""

from __future__ import annotations

import json
import logging
import os
import re
from pathlib import Path

from prosim.errors import FormatError, PromptValidationError
from prosim.prompts import (
    AGENT_REF_PATTERN,
    ActionTag,
    ActionType,
    AgentPrompts,
    InteractionTag,
    InteractionType,
    ScenePrompts,
)
from prosim.scene import Scene
from prosim.utils.atomic import atomic_write_text

log = logging.getLogger(__name__)

TEXT_VARIANT = "70b_0.8_0.9_action_prompt_v2"
SDC_NAME = "ego"
PREFIX_LEN = 5
_TAG_RE = re.compile(r"^\s*([A-Za-z]+?)(?:Temporal)?\s*\(\s*(.+?)\s+at\s+(-?\d+)\s*-\s*(-?\d+)\s*\)\s*$")


def tag_path(root: str | os.PathLike[str], split: str, n: int) -> Path:
    """``root/tag_prompts/<split>_v_action/tags/<n%100>/scene_<n>.json``."""
    return Path(root) / "tag_prompts" / f"{split}_v_action" / "tags" / str(n % 100) / f"scene_{n}.json"


def text_path(
    root: str | os.PathLike[str], split: str, n: int, ts: int = 10, te: int = 90, variant: str = TEXT_VARIANT
) -> Path:
    """``root/text_prompts/<split>/<variant>/<n%100>/scene_<n>_<ts>_<te>_output.txt``."""
    return Path(root) / "text_prompts" / split / variant / str(n % 100) / f"scene_{n}_{ts}_{te}_output.txt"


def _name(agent: str, scene: Scene | None) -> str:
    return SDC_NAME if scene is not None and agent == scene.sdc_id else agent


def _agent(name: str, scene: Scene | None) -> str:
    return scene.sdc_id if scene is not None and name == SDC_NAME else name


def format_tag(tag: str, agents: tuple[str, ...], start: int, end: int) -> str:
    """``Tag(a at s-e)`` / ``Tag(a, b at s-e)``."""
    return f"{tag}({', '.join(agents)} at {start}-{end})"


def parse_tag(text: str) -> tuple[str, tuple[str, ...], int, int]:
    """``"Following(a, b at 3-40)"`` -> ``("Following", ("a", "b"), 3, 40)``."""
    m = _TAG_RE.match(text)
    if not m:
        raise FormatError(f"tag {text!r} is not of the form Tag(agent at s-e) or Tag(a, b at s-e)")
    agents = tuple(a.strip() for a in m.group(2).split(","))
    return m.group(1), agents, int(m.group(3)), int(m.group(4))


def prompts_to_tag_strings(
    prompts: ScenePrompts, scene: Scene | None = None, *, scene_ts: int = 10, dt: float = 0.1
) -> list[str]:
    """All action and interaction tags of ``prompts`` as official strings."""
    out = []

    def step(t: float) -> int:
        return scene_ts + round(t / dt)

    for ap in prompts.agents:
        for tag in ap.actions:
            out.append(
                format_tag(tag.tag.value, (_name(ap.agent, scene),), step(tag.t_start), step(tag.t_end))
            )
    for it in prompts.interactions:
        out.append(
            format_tag(
                it.tag.value, tuple(_name(a, scene) for a in it.agents), step(it.t_start), step(it.t_end)
            )
        )
    return out


def tags_from_strings(
    strings: list[str],
    scene: Scene | None = None,
    *,
    scene_ts: int = 10,
    dt: float = 0.1,
    horizon: float = 8.0,
    path: str | os.PathLike[str] | None = None,
) -> tuple[dict[str, list[ActionTag]], list[InteractionTag]]:
    """Parse official tag strings into action tags per agent id and interaction tags (intervals are
    clipped to ``[0, horizon]``; tags wholly outside are dropped)."""
    actions: dict[str, list[ActionTag]] = {}
    inter: list[InteractionTag] = []
    for i, s in enumerate(strings):
        try:
            name, agents, a, b = parse_tag(s)
        except FormatError as err:
            raise FormatError(err.message, path=path, field=f"[{i}]") from None
        t0 = max(0.0, round((a - scene_ts) * dt, 6))
        t1 = min(horizon, round((b - scene_ts) * dt, 6))
        if t1 < t0:
            continue
        ids = tuple(_agent(x, scene) for x in agents)
        try:
            if len(ids) == 1:
                actions.setdefault(ids[0], []).append(ActionTag(tag=ActionType(name), t_start=t0, t_end=t1))
            elif len(ids) == 2:
                inter.append(InteractionTag(tag=InteractionType(name), agents=ids, t_start=t0, t_end=t1))
            else:
                raise FormatError(
                    f"tag {s!r} names {len(ids)} agents; expected 1 or 2", path=path, field=f"[{i}]"
                )
        except ValueError:
            raise PromptValidationError(f"unknown tag {name!r} in {s!r}", path=path, field=f"[{i}]") from None
    return actions, inter


# ---------------------------------------------------------------------------------------------- text
def text_to_official(text: str, scene: Scene) -> str:
    """Our ``<A{i}>`` references -> ``<xxxxx>`` five-character track-id prefixes (``<ego>`` kept)."""

    def sub(m: re.Match[str]) -> str:
        if m.group(2):
            return "<ego>"
        i = int(m.group(1))
        aid = scene.agents.ids[i]
        return "<ego>" if i == scene.sdc_index else f"<{aid[:PREFIX_LEN].lower()}>"

    return AGENT_REF_PATTERN.sub(sub, text)


def text_from_official(text: str, scene: Scene) -> str:
    """``<xxxxx>`` prefixes -> ``<A{i}>`` (``<ego>`` kept). Sentences naming an agent the scene lacks
    are dropped (logged)."""
    prefixes: dict[str, int] = {}
    for i, aid in enumerate(scene.agents.ids):
        prefixes.setdefault(aid[:PREFIX_LEN].lower(), i)

    def sub(m: re.Match[str]) -> str:
        name = m.group(1).lower()
        if name == SDC_NAME:
            return "<ego>"
        if name in prefixes:
            return "<ego>" if prefixes[name] == scene.sdc_index else f"<A{prefixes[name]}>"
        return m.group(0)

    out = []
    for line in text.splitlines():
        names = [n.lower() for n in re.findall(r"<([A-Za-z0-9]+)>", line)]
        missing = [n for n in names if n != SDC_NAME and n not in prefixes]
        new = re.sub(r"<([A-Za-z0-9]+)>", sub, line)
        if missing:
            log.info("dropping official sentence naming unknown agents %s: %s", missing, line)
            continue
        out.append(new)
    return "\n".join(out)


def format_text_file(sentences: list[str]) -> str:
    """The official text file body: a header line and numbered quoted sentences."""
    lines = [f"Here are the {len(sentences)} commands for the simulation:", ""]
    lines += [f'{i + 1}. "{s}"' for i, s in enumerate(sentences)]
    return "\n".join(lines) + "\n"


def parse_text_file(body: str) -> list[str]:
    """Sentences of an official text file (numbering, quotes and the header removed)."""
    out = []
    for line in body.splitlines():
        line = re.sub(r"^\s*\d+\.\s*", "", line).strip()
        if not line or line.startswith("Here are"):
            continue
        out.append(line.replace('"', "").strip())
    return out


# ---------------------------------------------------------------------------------------------- files
def write_official(
    root: str | os.PathLike[str],
    n: int,
    prompts: ScenePrompts,
    scene: Scene,
    *,
    split: str = "waymo_train",
    text_split: str | None = None,
    variant: str = TEXT_VARIANT,
    horizon_steps: int = 80,
) -> tuple[Path, Path | None]:
    """Write the tags (and text, if any) of scene number ``n`` in the official layout (atomically).

    Returns the tag file and the text file (None without text)."""
    ts = scene.current_index
    tags = prompts_to_tag_strings(prompts, scene, scene_ts=ts, dt=scene.dt)
    tp = tag_path(root, split, n)
    atomic_write_text(tp, json.dumps(tags))
    xp = None
    if prompts.text:
        sentences = [text_to_official(s, scene) for s in prompts.sentences()]
        xp = text_path(root, text_split or split.split("_")[-1], n, ts, ts + horizon_steps, variant)
        atomic_write_text(xp, format_text_file(sentences))
    return tp, xp


def read_official(
    root: str | os.PathLike[str],
    n: int,
    scene: Scene,
    *,
    split: str = "waymo_train",
    text_split: str | None = None,
    variant: str = TEXT_VARIANT,
    horizon: float = 8.0,
) -> ScenePrompts:
    """Read scene number ``n``'s official tags and text as :class:`ScenePrompts` for ``scene``
    (agent names resolved against it; missing files give empty prompts)."""
    ts = scene.current_index
    tp = tag_path(root, split, n)
    strings: list[str] = []
    if tp.exists():
        try:
            strings = json.loads(tp.read_text(encoding="utf-8"))
        except json.JSONDecodeError as err:
            raise FormatError(f"not valid JSON: {err.msg} at line {err.lineno}", path=tp) from None
        if not isinstance(strings, list) or not all(isinstance(s, str) for s in strings):
            raise FormatError("expected a JSON list of tag strings", path=tp)
    actions, inter = tags_from_strings(strings, scene, scene_ts=ts, dt=scene.dt, horizon=horizon, path=tp)
    text = None
    folder = text_path(root, text_split or split.split("_")[-1], n, ts, 0, variant).parent
    files = sorted(folder.glob(f"scene_{n}_*_output.txt")) if folder.exists() else []
    if files:
        sentences = parse_text_file(files[0].read_text(encoding="utf-8"))
        text = text_from_official("\n".join(sentences), scene) or None
    ids = scene.agents.ids
    order = [a for a in ids if a in actions] + [a for a in actions if a not in set(ids)]
    agents = tuple(AgentPrompts(agent=a, actions=tuple(actions[a])) for a in order)
    return ScenePrompts(scenario_id=scene.scenario_id, agents=agents, interactions=tuple(inter), text=text)
