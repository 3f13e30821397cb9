"""Where the real test/benchmark scenes live: one setting, ``PROSIM_TEST_DATA``.

Defaults to ``../shared/data`` relative to the project root (the checkout), i.e. a sibling
``shared/data`` folder. These files are never shipped or committed: their licences are non-commercial.
"""

from __future__ import annotations

import os
from pathlib import Path

_PROJECT_ROOT = Path(__file__).resolve().parents[3]


def test_data_root() -> Path:
    """The real-data root: ``$PROSIM_TEST_DATA`` or ``<project>/../shared/data``."""
    env = os.environ.get("PROSIM_TEST_DATA")
    if env:
        return Path(env)
    return (_PROJECT_ROOT.parent / "shared" / "data").resolve()
