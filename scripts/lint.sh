#!/usr/bin/env bash
# Exactly the static checks CI runs before the tests (the README's test command calls this script, and
# .ci/run runs that command): ruff's lint rules, ruff's formatter in check mode, and mypy on the typed core.
# Settings live in pyproject.toml ([tool.ruff], [tool.mypy]). Exits non-zero on the first failing check.
set -euo pipefail
cd "$(dirname "$0")/.."
echo "+ ruff check src tests scripts"
python -m ruff check src tests scripts
echo "+ ruff format --check src tests scripts"
python -m ruff format --check src tests scripts
echo "+ mypy (files from pyproject.toml)"
python -m mypy
