"""Warnings that recur once per scene, logged once per run with a count.

A per-scene condition (a text truncated, a scene without road edges) is worth one line, not one line per
scene: :func:`warn_counted` logs its first occurrence (saying that further ones are counted) and counts the
rest; :func:`log_counted_summary` logs one line per kind with its count (the CLI calls it when a command
ends) and starts a new count. Thread-safe; the counts are per process.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

_lock = threading.Lock()
#: key -> [count, logger, summary line (``%d`` = the count)]
_counts: dict[str, list[Any]] = {}


def warn_counted(logger: logging.Logger, key: str, summary: str, msg: str, *args: Any) -> bool:
    """Log ``msg % args`` as a warning the first time ``key`` occurs in this run; count every occurrence.

    Args:
        logger: the logger of the module that warns.
        key: what kind of warning this is (one count per key).
        summary: the end-of-run line, with one ``%d`` for the count (e.g. ``"%d scene texts were truncated"``).
        msg, args: the first occurrence's message (``logging`` style).

    Returns:
        True when this call logged (the first occurrence since the last summary).
    """
    with _lock:
        entry = _counts.get(key)
        first = entry is None
        if first:
            _counts[key] = [1, logger, summary]
        else:
            entry[0] += 1
    if first:
        logger.warning(msg + " (logged once; further cases are counted and summarised at the end)", *args)
    return first


def counted_warnings() -> dict[str, int]:
    """Occurrences of each key since the last :func:`log_counted_summary`."""
    with _lock:
        return {k: int(v[0]) for k, v in _counts.items()}


def log_counted_summary() -> dict[str, int]:
    """Log one warning per key (``summary % count``) and reset the counts; returns the counts logged."""
    with _lock:
        items = list(_counts.items())
        _counts.clear()
    for _, (count, logger, summary) in items:
        logger.warning(summary, count)
    return {k: int(v[0]) for k, v in items}


__all__ = ["counted_warnings", "log_counted_summary", "warn_counted"]
