"""The embedded default scenes: a small SUMO-synthesised set shipped inside the package.

They live in ``prosim/assets/scenes/`` in the native-cache format and are read with
:class:`prosim.io.cache.NativeDataset`, so the demo, the tutorials and the core tests work without
SUMO (or any real data) installed. ``scripts/make_embedded_scenes.sh`` regenerates them.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from prosim.errors import ProsimError

if TYPE_CHECKING:
    from prosim.io.cache import NativeDataset


def embedded_scenes_dir() -> Path:
    """The directory of the embedded native cache (inside the installed package)."""
    return Path(__file__).resolve().parents[1] / "assets" / "scenes"


def embedded_scenes() -> NativeDataset:
    """A :class:`prosim.io.cache.NativeDataset` over the embedded scenes (no SUMO needed)."""
    from prosim.io.cache import NativeDataset

    path = embedded_scenes_dir()
    if not (path / "manifest.json").is_file():
        raise ProsimError(
            "the embedded scenes are missing from this installation (reinstall prosim)", path=path
        )
    return NativeDataset(path)
