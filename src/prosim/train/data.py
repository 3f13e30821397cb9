"""Training data: scenes from a native cache (or any prosim source) plus prompts, batched for the model.

Prompts come from the files written by ``prosim label`` (:class:`prosim.labels.LabelStore`, looked up by
scenario id; ``data.prompts: labels``) or are labelled from the ground truth when a scene is loaded
(``data.prompts: on_the_fly``, :func:`prosim.labels.labeler.label_scene` with ``data.label_seed``).

Agent selection: the batch keeps the ``data.batch.max_agents`` agents that
:func:`prosim.batch.build.select_agents` picks *without* prompts (SDC, tracks_to_predict, nearest), and
the prompts are restricted to those agents (prompts of dropped agents, interactions with a dropped
agent and text sentences naming a dropped agent are removed), so prompting never changes which agents a
scene contributes. Training subsamples: the cap applies to every slot (``BatchConfig.agent_cap`` is forced
to ``AgentCap.ALL``), unlike simulation, which keeps every agent valid at the current step. A scene that
marks more agents for prediction than the cap holds (GPUDrive files without metadata mark every valid
vehicle) keeps the SDC and the ``tracks_to_predict`` nearest to it (logged once per scene and process).

The split: the last ``data.holdout`` scenes of the source are held out; training uses the others
(at most ``data.limit`` of them).
"""

from __future__ import annotations

import dataclasses
import logging
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from prosim.batch import collate
from prosim.batch.batch import SceneBatch
from prosim.batch.build import select_agents
from prosim.batch.config import AgentCap, BatchConfig
from prosim.errors import ConfigError
from prosim.geometry import RoadEdgeSegments
from prosim.prompts import ScenePrompts
from prosim.scene.scene import Scene
from prosim.train.config import DataConfig, PromptSource, Stage
from prosim.train.losses import road_edges_of_scene

log = logging.getLogger(__name__)

_REF = re.compile(r"<A_?(\d+)>")


def split_indices(num_scenes: int, holdout: int, limit: int = 0) -> tuple[list[int], list[int]]:
    """``(train, held_out)`` scene indices: the last ``holdout`` scenes are held out."""
    if holdout >= num_scenes:
        raise ConfigError(
            f"data.holdout={holdout} leaves no training scene out of {num_scenes}", field="data.holdout"
        )
    train = list(range(num_scenes - holdout))
    if limit:
        train = train[:limit]
    return train, list(range(num_scenes - holdout, num_scenes))


def restrict_prompts(scene: Scene, prompts: ScenePrompts | None, keep: np.ndarray) -> ScenePrompts | None:
    """``prompts`` limited to the scene agent indices ``keep`` (see the module docstring)."""
    if prompts is None:
        return None
    kept = set(int(i) for i in keep)
    ids = scene.agents.ids
    kept_ids = {str(ids[i]) for i in kept}
    agents = tuple(ap for ap in prompts.agents if str(ap.agent) in kept_ids)
    inter = tuple(it for it in prompts.interactions if all(str(a) in kept_ids for a in it.agents))
    text = prompts.text
    if text:
        lines = [
            s
            for s in text.split("\n")
            if s.strip() and all(int(m.group(1)) in kept for m in _REF.finditer(s))
        ]
        text = "\n".join(lines) or None
    return prompts.model_copy(update={"agents": agents, "interactions": inter, "text": text})


class SceneDataset(Dataset):
    """``(scene, prompts | None)`` for positions ``indices`` of a scene source.

    The source and label store are opened lazily in each process (DataLoader workers, DDP ranks).

    Args:
        source: native cache directory or any source :func:`prosim.io.registry.open_source` reads.
        indices: scene positions in the source.
        prompts: None (no prompts: stage 1), or a :class:`PromptSource`.
        labels: ``prosim label`` output directory (for ``PromptSource.LABELS``).
        label_seed: seed of on-the-fly labelling.
    """

    def __init__(
        self,
        source: str,
        indices: Sequence[int],
        prompts: PromptSource | None = None,
        labels: str | None = None,
        label_seed: int = 0,
    ) -> None:
        self.source = str(source)
        self.indices = list(indices)
        self.prompts = prompts
        self.labels = labels
        self.label_seed = int(label_seed)
        if prompts is PromptSource.LABELS and not labels:
            raise ConfigError(
                "prompted training with data.prompts=labels needs data.labels (a `prosim label` "
                "output directory), or set data.prompts=on_the_fly",
                field="data.labels",
            )
        self._reader: Any = None
        self._store: Any = None

    def __len__(self) -> int:
        return len(self.indices)

    def reader(self) -> Any:
        if self._reader is None:
            from prosim.io.registry import open_source

            self._reader = open_source(self.source)
        return self._reader

    def _prompts_for(self, scene: Scene) -> ScenePrompts | None:
        if self.prompts is None:
            return None
        if self.prompts is PromptSource.ON_THE_FLY:
            from prosim.labels.labeler import LabelConfig, label_scene

            return label_scene(scene, LabelConfig(seed=self.label_seed))
        if self._store is None:
            from prosim.labels.dataset import LabelStore

            self._store = LabelStore(self.labels)  # type: ignore[arg-type]
        return self._store.find(scene.scenario_id)

    def __getitem__(self, i: int) -> tuple[Scene, ScenePrompts | None]:
        scene = self.reader().load(self.indices[i])
        return scene, self._prompts_for(scene)


@dataclass
class TrainBatch:
    """A model batch plus what the losses need.

    Attributes:
        batch: :class:`prosim.batch.SceneBatch` (scene frame; prompts restricted to its agents).
        edges: per scene the road edges (:class:`prosim.geometry.RoadEdgeSegments`, scene frame).
        source_formats: per scene its ``SceneSource.format`` (``sumo``, ``gpudrive``, ...); empty when
            unknown.
    """

    batch: SceneBatch
    edges: list[RoadEdgeSegments]
    source_formats: list[str] = dataclasses.field(default_factory=list)

    def to(self, device: torch.device | str) -> TrainBatch:
        return TrainBatch(self.batch.to(device), [e.to(device) for e in self.edges], self.source_formats)

    def __len__(self) -> int:
        return self.batch.batch_size


_TRIMMED: set[str | None] = set()


def fit_tracks_to_predict(scene: Scene, max_agents: int) -> Scene:
    """``scene`` with at most ``max_agents - 1`` ``tracks_to_predict`` besides the SDC: the ones nearest to
    the SDC at the current step (the training cap, ``AgentCap.ALL``, would otherwise reject the scene).
    The scene itself when they fit."""
    ttp = np.asarray(scene.tracks_to_predict, np.int64)
    others = ttp[ttp != scene.sdc_index]
    if len(others) < max_agents:
        return scene
    t, ag = scene.current_index, scene.agents
    dist = np.linalg.norm(ag.position[others, t, :2] - ag.position[scene.sdc_index, t, :2], axis=-1)
    dist = np.where(ag.valid[others, t], dist, np.inf)
    kept = np.sort(others[np.argsort(dist, kind="stable")[: max_agents - 1]])
    if scene.scenario_id not in _TRIMMED:
        # one INFO line per run (a Nocturne-layout corpus marks every vehicle of most scenes): the first
        # scene, then each further one at DEBUG
        level = logging.INFO if not _TRIMMED else logging.DEBUG
        _TRIMMED.add(scene.scenario_id)
        log.log(
            level,
            "scene %r marks %d agents for prediction; training keeps the SDC and the %d nearest of them "
            "(data.batch.max_agents = %d)%s",
            scene.scenario_id,
            len(others),
            len(kept),
            max_agents,
            "; further scenes trimmed like it are logged at DEBUG" if level == logging.INFO else "",
        )
    return dataclasses.replace(scene, tracks_to_predict=kept.astype(np.int32))


class Collator:
    """DataLoader ``collate_fn``: select agents, restrict prompts, :func:`prosim.batch.collate`."""

    def __init__(self, config: BatchConfig) -> None:
        self.config = dataclasses.replace(
            config, agent_cap=AgentCap.ALL
        )  # training subsamples (see the module doc)

    def __call__(self, items: Sequence[tuple[Scene, ScenePrompts | None]]) -> TrainBatch:
        items = [(fit_tracks_to_predict(s, self.config.max_agents), p) for s, p in items]
        scenes = [s for s, _ in items]
        prompts = [restrict_prompts(s, p, select_agents(s, self.config)) for s, p in items]
        has = any(p is not None for p in prompts)
        batch = collate(scenes, prompts if has else None, self.config)
        return TrainBatch(batch, [road_edges_of_scene(s) for s in scenes], [s.source.format for s in scenes])


def make_dataset(data: DataConfig, stage: Stage, held_out: bool = False) -> SceneDataset:
    """The training (or held-out) dataset of a config."""
    from prosim.io.registry import open_source

    if not data.cache:
        raise ConfigError(
            "no training data: set data.cache=DIR (a native cache from `prosim convert` or `prosim synth`)",
            field="data.cache",
        )
    n = len(open_source(data.cache))
    train, hold = split_indices(n, data.holdout, data.limit)
    prompts = None if stage is Stage.STAGE1 else data.prompts
    return SceneDataset(data.cache, hold if held_out else train, prompts, data.labels, data.label_seed)


def _lightning_datamodule() -> type:
    import lightning.pytorch as pl

    class ProSimDataModule(pl.LightningDataModule):
        """Lightning DataModule over a native cache plus label files (see the module docstring).

        Under DDP Lightning wraps the loader with a ``DistributedSampler`` (each rank its own shard of the
        scenes, reshuffled per epoch with ``trainer.seed``).
        """

        def __init__(self, data: DataConfig, stage: Stage, seed: int = 0) -> None:
            super().__init__()
            self.data = data
            self.stage = stage
            self.seed = seed
            self.train_set: SceneDataset | None = None

        def setup(self, stage: str | None = None) -> None:
            if self.train_set is None:
                self.train_set = make_dataset(self.data, self.stage)
                log.info("training on %d scenes of %s", len(self.train_set), self.data.cache)

        def train_dataloader(self) -> DataLoader:
            assert self.train_set is not None
            g = torch.Generator().manual_seed(self.seed)
            return DataLoader(
                self.train_set,
                batch_size=self.data.batch_size,
                shuffle=True,
                generator=g,
                num_workers=self.data.num_workers,
                collate_fn=Collator(self.data.batch),
                drop_last=len(self.train_set) > self.data.batch_size,
                persistent_workers=self.data.num_workers > 0,
            )

    return ProSimDataModule


def __getattr__(name: str) -> Any:  # lazy: importing lightning only when the DataModule is used
    if name == "ProSimDataModule":
        return _lightning_datamodule()
    raise AttributeError(name)
