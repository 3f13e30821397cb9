"""Read and write :class:`~prosim.prompts.ScenePrompts` as JSON (``.json``) or YAML (``.yaml``/``.yml``)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from prosim.errors import PromptValidationError
from prosim.prompts.schema import ScenePrompts
from prosim.utils.atomic import atomic_write_text

JSON_SUFFIXES = (".json",)
YAML_SUFFIXES = (".yaml", ".yml")


def _kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in JSON_SUFFIXES:
        return "json"
    if suffix in YAML_SUFFIXES:
        return "yaml"
    raise PromptValidationError(
        f"unknown prompt file suffix {suffix!r}; expected .json, .yaml or .yml", path=path
    )


def prompts_to_dict(prompts: ScenePrompts) -> dict[str, Any]:
    """Plain JSON-compatible dict (tags as their string names, tuples as lists)."""
    return prompts.model_dump(mode="json")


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


def load_prompts(path: str | os.PathLike[str]) -> ScenePrompts:
    """Read prompts written by :func:`save_prompts` (or by hand); errors name the file and field."""
    p = Path(path)
    kind = _kind(p)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise PromptValidationError(f"cannot read prompt file: {err.strerror}", path=p) from None
    import yaml

    try:
        data = json.loads(text) if kind == "json" else yaml.safe_load(text)
    except (ValueError, yaml.YAMLError) as err:
        raise PromptValidationError(
            f"not valid {kind.upper()}: {' '.join(str(err).split())}", path=p
        ) from None
    try:
        return prompts_from_dict(data)
    except PromptValidationError as err:
        raise err.with_context(path=p) from None
