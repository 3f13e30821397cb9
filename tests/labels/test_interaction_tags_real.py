"""The Overtakes and CutsIn interaction tags on a real WOMD scene (from the corpus archive under
PROSIM_TEST_DATA): found where they happen, consistent with the geometry and with the other tags."""

from __future__ import annotations

import lzma
import tarfile
from pathlib import Path

import numpy as np
import pytest

from prosim.labels import LabelConfig, label_scene
from prosim.labels.thresholds import DEFAULT_THRESHOLDS as TH
from prosim.prompts import InteractionType

pytestmark = pytest.mark.data
# the 37th file of the archive (a short streamed read): vehicle "1" overtakes "9" and cuts in front of it
MEMBER = "womd_json_corpus/tfrecord-00080-of-01000_219.json"


@pytest.fixture(scope="module")
def labeled(womd_corpus_archive: Path, tmp_path_factory: pytest.TempPathFactory):
    import prosim.api as ps

    out = tmp_path_factory.mktemp("interaction_scene") / Path(MEMBER).name
    with lzma.open(womd_corpus_archive) as xz, tarfile.open(fileobj=xz, mode="r|") as tar:
        for member in tar:
            if member.name == MEMBER:
                out.write_bytes(tar.extractfile(member).read())
                break
    assert out.is_file(), f"{MEMBER} is not in {womd_corpus_archive}"
    scene = ps.load_scene(out)
    return scene, label_scene(scene, LabelConfig(seed=0))


def _frame(scene, a: str, b: str, t: float) -> tuple[float, float]:
    """``a``'s position in ``b``'s frame (ahead, left; metres) at ``t`` s after the current step."""
    k = scene.current_index + round(t / scene.dt)
    ia, ib = scene.agents.index_of(a), scene.agents.index_of(b)
    d = scene.agents.position[ia, k, :2] - scene.agents.position[ib, k, :2]
    h = scene.agents.heading[ib, k]
    return float(d[0] * np.cos(h) + d[1] * np.sin(h)), float(-d[0] * np.sin(h) + d[1] * np.cos(h))


def test_an_overtake_and_a_cut_in_are_found_with_their_geometry(labeled) -> None:
    scene, prompts = labeled
    tags = {(it.tag, it.agents): it for it in prompts.interactions}
    ovt = tags.get((InteractionType.OVERTAKES, ("1", "9")))
    assert ovt is not None, sorted((t.value, a) for t, a in tags)
    # before: "1" behind "9" in its lane; after: ahead of it in its lane (thresholds in metres)
    lon0, lat0 = _frame(scene, "1", "9", ovt.t_start)
    lon1, lat1 = _frame(scene, "1", "9", ovt.t_end)
    assert -TH.follow_max_gap_m <= lon0 < 0 and abs(lat0) <= TH.follow_max_lat_m + 0.5
    assert 0 < lon1 <= TH.merge_max_gap_m and abs(lat1) <= TH.follow_max_lat_m + 0.5
    # the pass itself is a ByPassing of the same pair inside the interval
    byp = tags.get((InteractionType.BYPASSING, ("1", "9")))
    assert byp is not None and ovt.t_start <= byp.t_start and byp.t_end <= ovt.t_end
    # "1" pulls in in front of "9" at a short time headway: CutsIn, itself a Merging
    cut = tags.get((InteractionType.CUTS_IN, ("1", "9")))
    mrg = tags.get((InteractionType.MERGING, ("1", "9")))
    assert cut is not None and mrg is not None and (cut.t_start, cut.t_end) == (mrg.t_start, mrg.t_end)
    lon, _ = _frame(scene, "1", "9", cut.t_end)
    k = scene.current_index + round(cut.t_end / scene.dt)
    speed_9 = float(np.hypot(*scene.agents.velocity[scene.agents.index_of("9"), k]))
    assert 0 < lon <= TH.cut_in_max_headway_s * speed_9 + 2.0


def test_every_overtake_has_a_pass_and_every_cut_in_is_a_merge(labeled) -> None:
    _, prompts = labeled
    by = {}
    for it in prompts.interactions:
        by.setdefault(it.tag, []).append(it)
    for o in by.get(InteractionType.OVERTAKES, []):
        assert any(b.agents == o.agents for b in by.get(InteractionType.BYPASSING, []))
    for c in by.get(InteractionType.CUTS_IN, []):
        assert any(m.agents == c.agents for m in by.get(InteractionType.MERGING, []))
    # cut-ins are a strict subset here: not every merge is at a short headway
    assert len(by.get(InteractionType.CUTS_IN, [])) <= len(by.get(InteractionType.MERGING, []))
