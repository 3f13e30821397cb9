"""The declared train / held-out split of the real WOMD JSON corpus (../shared/data/womd_json_corpus).

Usage: python scripts/womd_split.py CORPUS_DIR {train,heldout,nocturne}   -> one file path per line on stdout.

Scenes are identified by their scenario id; files without one (the older Nocturne layout) and repeated
ids are left out of both sides, so no scene can be on both. The ids are ranked by SHA-1 and the first 40
are held out: the list is committed as docs/splits/womd_json_corpus_heldout.txt, and this script refuses
to run if the corpus gives a different held-out set. The scenes under ../shared/data/womd,
womd_json and gpudrive_json are never trained on either (they are evaluation data).

``nocturne`` lists the files without an id (57 in the shared corpus): never trained on, so a WOMD set for
choosing between training variants without touching the held-out side; with no id to check, they may
repeat scenes of either side, so they are not a test set.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

HELD_OUT = 40
LIST = Path(__file__).resolve().parents[1] / "docs" / "splits" / "womd_json_corpus_heldout.txt"


def main(corpus: str, side: str) -> int:
    ids: dict[str, list[Path]] = {}
    no_id: list[Path] = []
    for path in sorted(Path(corpus).rglob("*.json")):
        # the file's own scenario_id field: the loader falls back to the file name for Nocturne-era
        # files, which is not an id that could be checked against other sources
        sid = json.loads(path.read_text()).get("scenario_id")
        if sid not in (None, "", "None"):
            ids.setdefault(str(sid), []).append(path)
        else:
            no_id.append(path)
    if side == "nocturne":
        for path in no_id:
            print(path)
        return 0
    unique = {sid: paths[0] for sid, paths in ids.items() if len(paths) == 1}
    ranked = sorted(unique, key=lambda s: hashlib.sha1(s.encode()).hexdigest())
    held = ranked[:HELD_OUT]
    if LIST.is_file():
        declared = [
            line.split()[0] for line in LIST.read_text().splitlines() if line and not line.startswith("#")
        ]
        if declared != held:
            print(f"error: {corpus} gives a held-out set that differs from {LIST}", file=sys.stderr)
            return 2
    chosen = held if side == "heldout" else ranked[HELD_OUT:]
    for sid in chosen:
        print(unique[sid])
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[2] not in ("train", "heldout", "nocturne"):
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    sys.exit(main(sys.argv[1], sys.argv[2]))
