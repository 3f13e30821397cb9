"""Scene sources: one adapter per raw format, plus the native cache.

Use :func:`open_source` (random access to a file's scenes), :func:`load_scene` (one scene, with an
optional ``#scenario_id``) or :func:`iter_scenes`.
"""

from prosim.io.registry import (
    SceneReader,
    adapters,
    detect_format,
    expand_sources,
    iter_scenes,
    load_scene,
    open_source,
    register,
    split_fragment,
)

__all__ = [
    "SceneReader",
    "adapters",
    "detect_format",
    "expand_sources",
    "iter_scenes",
    "load_scene",
    "open_source",
    "register",
    "split_fragment",
]
