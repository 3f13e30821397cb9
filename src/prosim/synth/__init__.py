"""Scene synthesis with Eclipse SUMO (optional extra ``prosim[sumo]``) and the embedded default scenes.

* :func:`embedded_scenes` -- the small scene set shipped with prosim (works without SUMO).
* :func:`synthesize` / :func:`synthesize_to_cache` -- generate scenes with SUMO (``prosim synth``).
* :func:`corpus_stats` -- behaviour statistics of a corpus (``prosim synth --stats DIR``).

Modules: ``networks`` (templates), ``demand`` (vehicle types, routes, parked cars), ``record``
(simulation and scene cutting), ``mapconv`` (SUMO network -> map features), ``generate`` (jobs,
workers, cache, resume), ``stats``. Importing this package does not import SUMO.
"""

from __future__ import annotations

from typing import Any

from prosim.synth.embedded import embedded_scenes, embedded_scenes_dir

__all__ = [
    "embedded_scenes",
    "embedded_scenes_dir",
    "synthesize",
    "synthesize_to_cache",
    "SynthConfig",
    "corpus_stats",
    "sumo_available",
]


def __getattr__(name: str) -> Any:
    if name in ("synthesize", "synthesize_to_cache", "SynthConfig"):
        from prosim.synth import generate

        return getattr(generate, name)
    if name == "corpus_stats":
        from prosim.synth.stats import corpus_stats

        return corpus_stats
    if name == "sumo_available":
        from prosim.synth.sumo_env import sumo_available

        return sumo_available
    raise AttributeError(name)
