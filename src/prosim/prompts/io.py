"""Read and write :class:`~prosim.prompts.ScenePrompts` as JSON (``.json``) or YAML (``.yaml``/``.yml``)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from prosim.errors import PromptValidationError
from prosim.prompts.schema import ScenePrompts
from prosim.utils.atomic import atomic_write_text

JSON_SUFFIXES = (".json",)
YAML_SUFFIXES = (".yaml", ".yml")


@dataclass(frozen=True)
class PromptFileLimits:
    """Limits on a prompt file, checked before its content is validated.

    Attributes:
        max_bytes: largest file read, bytes.
        max_depth: deepest nesting of mappings / lists.
        max_nodes: most values in the document, a YAML alias counted every time it is used (what
            the document expands to), so an alias bomb is refused before it is expanded.
    """

    max_bytes: int = 4 << 20
    max_depth: int = 32
    max_nodes: int = 1_000_000


#: The limits :func:`load_prompts` applies unless given others.
DEFAULT_PROMPT_LIMITS = PromptFileLimits()


def _short(text: str, limit: int = 200) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_yaml_nodes(root: Any, limits: PromptFileLimits, path: Path) -> None:
    """Refuse a composed YAML node graph that nests too deeply, holds an alias cycle or expands past
    ``limits.max_nodes`` (aliases are shared nodes here; iterative, linear in the distinct nodes)."""
    import yaml

    def kids(node: Any) -> list[Any]:
        if isinstance(node, yaml.MappingNode):
            return [n for pair in node.value for n in pair]
        if isinstance(node, yaml.SequenceNode):
            return list(node.value)
        return []

    done: dict[int, int] = {}
    on_path = {id(root)}
    stack: list[list[Any]] = [[root, kids(root), 0, 1]]
    while stack:
        frame = stack[-1]
        node, children, i = frame[0], frame[1], frame[2]
        if i < len(children):
            frame[2] = i + 1
            child = children[i]
            if id(child) in done:
                frame[3] += done[id(child)]
            elif id(child) in on_path:
                raise PromptValidationError(
                    "YAML alias refers to a node that contains it (a cycle)", path=path
                )
            elif isinstance(child, yaml.ScalarNode):
                frame[3] += 1
            else:
                if len(stack) >= limits.max_depth:
                    raise PromptValidationError(f"nested deeper than {limits.max_depth} levels", path=path)
                on_path.add(id(child))
                stack.append([child, kids(child), 0, 1])
            if frame[3] > limits.max_nodes:
                raise PromptValidationError(
                    f"document expands to more than {limits.max_nodes} values "
                    "(YAML aliases counted each time they are used)",
                    path=path,
                )
            continue
        stack.pop()
        on_path.discard(id(node))
        done[id(node)] = frame[3]
        if stack:
            stack[-1][3] += frame[3]
            if stack[-1][3] > limits.max_nodes:
                raise PromptValidationError(
                    f"document expands to more than {limits.max_nodes} values "
                    "(YAML aliases counted each time they are used)",
                    path=path,
                )


def _check_plain(data: Any, limits: PromptFileLimits, path: Path) -> None:
    """Mapping keys must be strings and nesting within ``limits.max_depth`` (iterative)."""
    stack: list[tuple[Any, str, int]] = [(data, "", 1)]
    while stack:
        value, where, depth = stack.pop()
        if isinstance(value, dict):
            items = list(value.items())
        elif isinstance(value, list):
            items = [(f"[{i}]", v) for i, v in enumerate(value)]
        else:
            continue
        if depth > limits.max_depth:
            raise PromptValidationError(
                f"nested deeper than {limits.max_depth} levels", path=path, field=where or None
            )
        for key, v in items:
            if isinstance(value, dict) and not isinstance(key, str):
                raise PromptValidationError(
                    f"mapping key of type {type(key).__name__}; expected a text key such as 'agents'",
                    path=path,
                    field=where or None,
                )
            sub = f"{where}{key}" if key.startswith("[") else (f"{where}.{key}" if where else key)
            stack.append((v, sub, depth + 1))


def _kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in JSON_SUFFIXES:
        return "json"
    if suffix in YAML_SUFFIXES:
        return "yaml"
    raise PromptValidationError(
        f"unknown prompt file suffix {suffix!r}; expected .json, .yaml or .yml", path=path
    )


def _drop_none(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _drop_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_drop_none(v) for v in value]
    return value


def prompts_to_dict(prompts: ScenePrompts) -> dict[str, Any]:
    """Plain JSON-compatible dict (tags as their string names, tuples as lists). ``schedule``,
    ``triggers`` and ``scene`` are written only when set; trigger conditions list only their keys."""
    data = prompts.model_dump(mode="json")
    for key in ("schedule", "triggers"):
        if not data.get(key):
            data.pop(key, None)
    for key in ("scene", "description"):
        if data.get(key) is None:
            data.pop(key, None)
    for trig in data.get("triggers", ()):
        trig["when"] = _drop_none(trig["when"])
        if trig.get("name") is None:
            trig.pop("name", None)
    return data


def prompts_from_dict(data: Any) -> ScenePrompts:
    """Validate a dict (as written by :func:`prompts_to_dict`)."""
    if not isinstance(data, dict):
        raise PromptValidationError(f"expected a mapping of prompt fields, got {type(data).__name__}")
    return ScenePrompts.model_validate(data)


def save_prompts(prompts: ScenePrompts, path: str | os.PathLike[str]) -> Path:
    """Write ``prompts`` atomically; the format follows the suffix (.json / .yaml / .yml)."""
    p = Path(path)
    data = prompts_to_dict(prompts)
    if _kind(p) == "json":
        text = json.dumps(data, indent=2) + "\n"
    else:
        import yaml

        text = yaml.safe_dump(data, sort_keys=False)
    atomic_write_text(p, text)
    return p


def load_prompts(
    path: str | os.PathLike[str], limits: PromptFileLimits = DEFAULT_PROMPT_LIMITS
) -> ScenePrompts:
    """Read prompts written by :func:`save_prompts` (or by hand); errors name the file and field.

    The file is checked against ``limits`` (size, nesting depth, YAML alias expansion) before its
    content is validated, and error messages never repeat more than a short piece of the input.
    """
    p = Path(path)
    kind = _kind(p)
    try:
        with open(p, "rb") as handle:
            raw = handle.read(limits.max_bytes + 1)
    except OSError as err:
        raise PromptValidationError(f"cannot read prompt file: {err.strerror or err}", path=p) from None
    if len(raw) > limits.max_bytes:
        raise PromptValidationError(f"prompt file is larger than {limits.max_bytes} bytes", path=p)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise PromptValidationError(f"not UTF-8 text (bad byte at offset {err.start})", path=p) from None
    import yaml

    try:
        if kind == "json":
            data = json.loads(text)
        else:
            loader = yaml.SafeLoader(text)
            try:
                node = loader.get_single_node()
                if node is not None:
                    _check_yaml_nodes(node, limits, p)
                data = None if node is None else loader.construct_document(node)
            finally:
                loader.dispose()
    except PromptValidationError:
        raise
    except RecursionError:
        raise PromptValidationError(f"not valid {kind.upper()}: nested too deeply", path=p) from None
    except (ValueError, yaml.YAMLError) as err:
        why = (
            "an integer with too many digits" if "integer string conversion" in str(err) else _short(str(err))
        )
        raise PromptValidationError(f"not valid {kind.upper()}: {why}", path=p) from None
    _check_plain(data, limits, p)
    try:
        return prompts_from_dict(data)
    except PromptValidationError as err:
        raise err.with_context(path=p) from None
