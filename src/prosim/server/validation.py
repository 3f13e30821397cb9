"""Checks of request bodies before they reach the prompt schema: every problem is a 4xx naming the
field (``field prompts.agents[2].sketch.points: ...``), never a 500."""

from __future__ import annotations

import json
from typing import Any

from starlette.exceptions import HTTPException


def parse_json_object(raw: bytes) -> dict[str, Any]:
    """The JSON object in a request body (empty body: ``{}``).

    Raises:
        HTTPException: 400 for invalid JSON, nesting too deep, an integer with too many digits, or
            a document that is not an object.
    """
    try:
        data = json.loads(raw or b"{}")
    except RecursionError:
        raise HTTPException(400, "request body is nested too deeply") from None
    except UnicodeDecodeError:
        raise HTTPException(400, "request body is not UTF-8 text") from None
    except json.JSONDecodeError as err:
        raise HTTPException(
            400, f"request body is not valid JSON: {err.msg} at line {err.lineno} column {err.colno}"
        ) from None
    except ValueError as err:  # e.g. an integer with more digits than Python converts
        why = "an integer has too many digits" if "integer string conversion" in str(err) else str(err)[:120]
        raise HTTPException(400, f"request body is not valid JSON: {why}") from None
    if not isinstance(data, dict):
        raise HTTPException(400, "request body must be a JSON object")
    return data


def check_prompt_shape(raw: Any, max_text_chars: int, max_sketch_points: int) -> None:
    """Structural checks of a request's ``prompts`` object (types, text length, sketch points);
    the schema (:func:`prosim.prompts.prompts_from_dict`) checks the rest.

    Raises:
        HTTPException: 400 naming the field.
    """
    if not isinstance(raw, dict):
        raise HTTPException(400, "field prompts: expected a JSON object (prosim.prompts schema)")
    text = raw.get("text")
    if text is not None and not isinstance(text, str):
        raise HTTPException(400, f"field prompts.text: expected a string or null, got {type(text).__name__}")
    if isinstance(text, str) and len(text) > max_text_chars:
        raise HTTPException(400, f"field prompts.text: {len(text)} characters; the limit is {max_text_chars}")
    for name in ("agents", "interactions"):
        value = raw.get(name)
        if value is not None and not isinstance(value, list):
            raise HTTPException(400, f"field prompts.{name}: expected a list, got {type(value).__name__}")
    entries: list[tuple[str, Any]] = [(f"agents[{k}]", a) for k, a in enumerate(raw.get("agents") or [])]
    for name in ("schedule", "triggers"):  # prompt changes during the rollout carry agent entries too
        value = raw.get(name)
        if value is None:
            continue
        if not isinstance(value, list):
            raise HTTPException(400, f"field prompts.{name}: expected a list, got {type(value).__name__}")
        for k, e in enumerate(value):
            agents = e.get("agents") if isinstance(e, dict) else None
            if isinstance(agents, list):
                entries += [(f"{name}[{k}].agents[{j}]", a) for j, a in enumerate(agents)]
    for where, a in entries:
        if not isinstance(a, dict):
            raise HTTPException(400, f"field prompts.{where}: expected an object, got {type(a).__name__}")
        sketch = a.get("sketch")
        if sketch is None:
            continue
        if not isinstance(sketch, dict):
            raise HTTPException(
                400,
                f"field prompts.{where}.sketch: expected an object with points, got {type(sketch).__name__}",
            )
        pts = sketch.get("points")
        if isinstance(pts, list) and len(pts) > max_sketch_points:
            raise HTTPException(
                400,
                f"field prompts.{where}.sketch.points: {len(pts)} points; the limit is {max_sketch_points}",
            )
