"""ProSim-Instruct labeling from ground truth, the official release format, and prompt-following scores.

* :func:`label_scene` — goal points, route sketches, action tags, interactions and text for a
  :class:`~prosim.scene.Scene` (:class:`LabelConfig`, thresholds in :class:`TagThresholds`).
* :func:`label_tracks` — the tag masks of any tracks (ground truth or a rollout).
* :mod:`prosim.labels.text` — template text generator and the sentence grammar (:func:`parse_sentence`).
* :mod:`prosim.labels.llm` — optional OpenAI-compatible LLM text backend.
* :mod:`prosim.labels.official` — read/write the ProSim-Instruct-520k layout.
* :func:`label_dataset` / :class:`LabelStore` — parallel, resumable dataset labeling (``prosim label``).
* :func:`score_rollout` — pass/fail and a score per prompt (:mod:`prosim.labels.scoring`).
"""

from prosim.labels.dataset import LabelStore, bench_labeling, label_dataset
from prosim.labels.labeler import (
    LabelConfig,
    TextMode,
    TrackLabels,
    label_scene,
    label_scene_tracks,
    label_tracks,
)
from prosim.labels.official import read_official, write_official
from prosim.labels.scoring import (
    PromptKind,
    PromptScore,
    ScoreConfig,
    ScoreReport,
    score_rollout,
    score_rollouts,
)
from prosim.labels.text import generate_text, parse_sentence, parse_text
from prosim.labels.thresholds import TagThresholds

__all__ = [
    "LabelConfig",
    "LabelStore",
    "PromptKind",
    "PromptScore",
    "ScoreConfig",
    "ScoreReport",
    "TagThresholds",
    "TextMode",
    "TrackLabels",
    "bench_labeling",
    "generate_text",
    "label_dataset",
    "label_scene",
    "label_scene_tracks",
    "label_tracks",
    "parse_sentence",
    "parse_text",
    "read_official",
    "score_rollout",
    "score_rollouts",
    "write_official",
]
