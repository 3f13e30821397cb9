"""Controllability evaluation of a trained model: the paper's Table 1 (ADE and % Gain per prompt type).

``python -m prosim.train.evaluate --model MODEL --data SOURCE [--labels LABELS] [--holdout N]`` (the
companion of ``prosim train``; ``prosim eval`` drives :mod:`prosim.eval.controllability` the same way).

Protocol (paper Section 5.2 / Appendix B.4, with 50 % of prompts):

* Scenes: the held-out scenes of a cache (the last ``--holdout`` scenes, the same split as training), or
  every scene of each ``SOURCE`` (``--holdout 0``), e.g. the real WOMD files (zero-shot).
* Batching: at most 16 agents per scene (SDC, tracks_to_predict, then nearest; as the default model was
  trained) and the 256 nearest map segments.
* Prompts: the ``prosim label`` files (``--labels``) or labelled from the ground truth with ``--seed``.
  Agents and prompts are restricted exactly as in training (:class:`prosim.train.data.Collator`).
* Per scene a random ``--ratio`` (0.5) of its prompted agents is drawn (seeded by ``--seed`` and the
  scenario id) and used for every condition: goal points, route sketches and action tags of those agents;
  text = the sentences of the scene text whose agent references all lie in that subset (at most
  ``--text-sentences`` of them, as in training).
* Rollouts are deterministic (temperature 0): unconditional, each prompt type alone, all without text, all
  types. ADE (metres) is pooled over the drawn agents (``--score prompted``, the default: the agents that
  receive prompts, the same agents in every condition including the unconditional one) or every driven
  agent (``--score all``), at each of the 80 future steps where the log has them;
  % Gain = (ADE_uncond - ADE_prompted) / ADE_uncond x 100.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import re
import sys
import time
import zlib
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from prosim.batch.config import BatchConfig
from prosim.eval.controllability import (
    TABLE1,
    ADEAccumulator,
    controllability_report,
    parse_condition,
    PromptType,
    report_markdown,
    write_json,
    write_markdown,
)
from prosim.model import ProSimModel
from prosim.train.data import Collator, SceneDataset, split_indices
from prosim.train.config import PromptSource

log = logging.getLogger(__name__)

_REF = re.compile(r"<A_?(\d+)>")
CONDITIONS: tuple[str, ...] = ("none",) + tuple(c.condition for c in TABLE1)


def load_trained_model(path: str | Path) -> ProSimModel:
    """An exported model (``model.safetensors``) in eval mode; frozen LM weights come from the LM package."""
    from safetensors import safe_open

    import json

    from prosim.model.config import ModelConfig
    from prosim.train.module import load_model_weights

    with safe_open(str(path), framework="pt", device="cpu") as f:
        meta = f.metadata() or {}
    model = ProSimModel(ModelConfig.from_dict(json.loads(meta["prosim_model_config"])))
    load_model_weights(model, str(path))
    return model.eval()


def agent_subset(batch: Any, ratio: float, seed: int) -> torch.Tensor:
    """``[B, A]`` bool: a ``ratio`` share of each scene's prompted agents (any goal / sketch / action),
    drawn with ``default_rng([seed, crc32(scenario_id)])``."""
    prompted = (batch.goal_mask | batch.sketch_mask.any(-1) | batch.action_mask.any(-1)).cpu().numpy()
    out = np.zeros_like(prompted)
    for i, sid in enumerate(batch.scenario_ids):
        rng = np.random.default_rng([int(seed), zlib.crc32(str(sid).encode())])
        idx = np.flatnonzero(prompted[i])
        k = int(round(ratio * len(idx)))
        if k:
            out[i, rng.choice(idx, size=k, replace=False)] = True
    return torch.from_numpy(out)


def condition_batch(batch: Any, condition: str, subset: torch.Tensor, text_sentences: int) -> Any:
    """``batch`` with only the prompts of ``condition`` on the agents of ``subset``."""
    c = parse_condition(condition)
    s = subset.to(batch.goal_mask.device)
    upd: dict[str, Any] = {
        "goal_mask": batch.goal_mask & s if PromptType.GOAL in c else torch.zeros_like(batch.goal_mask),
        "sketch_mask": batch.sketch_mask & s[..., None] if PromptType.SKETCH in c else torch.zeros_like(batch.sketch_mask),
        "action_mask": batch.action_mask & s[..., None] if PromptType.ACTION in c else torch.zeros_like(batch.action_mask),
    }
    texts: list[str | None] = []
    for i, t in enumerate(batch.text):
        if PromptType.TEXT not in c or not t:
            texts.append(None)
            continue
        keep = set(s[i].nonzero().squeeze(-1).tolist())
        lines = [ln for ln in t.split("\n") if ln.strip() and (refs := [int(m.group(1)) for m in _REF.finditer(ln)])
                 and all(r in keep for r in refs)]
        if text_sentences:
            lines = lines[:text_sentences]
        texts.append("\n".join(lines) or None)
    upd["text"] = texts
    return dataclasses.replace(batch, **upd)


@torch.no_grad()
def evaluate(model: ProSimModel, source: str | Sequence[str], labels: str | None = None, holdout: int = 0,
             ratio: float = 0.5, seed: int = 0, batch_size: int = 4, text_sentences: int = 2,
             batch_config: BatchConfig | None = None, limit: int = 0,
             conditions: Sequence[str] = CONDITIONS, score: str = "prompted") -> dict[str, Any]:
    """ADE per condition over the evaluation scenes of one or more sources (pooled), plus the report of
    :func:`prosim.eval.controllability.controllability_report` (``report["table1"]`` etc.).

    ``holdout`` applies per source (its last ``holdout`` scenes; 0 = all); ``limit`` caps the scenes per
    source. ``labels`` (one ``prosim label`` directory) only with a single source. ``score``:
    ``"prompted"`` scores the drawn agents (those that receive prompts; the same agents for every
    condition, the unconditional rollout included), ``"all"`` every driven agent.
    """
    if score not in ("prompted", "all"):
        from prosim.errors import ConfigError

        raise ConfigError(f"score must be 'prompted' or 'all', got {score!r}", field="score")
    from prosim.io.registry import open_source

    sources = [source] if isinstance(source, (str, Path)) else list(source)
    if labels and len(sources) != 1:
        from prosim.errors import ConfigError

        raise ConfigError("--labels goes with exactly one --data source", field="labels")
    text_ok = model.generator.text is not None
    bc = batch_config or BatchConfig(max_agents=16, max_segments=256, max_actions=16)
    collate = Collator(bc)
    acc = ADEAccumulator()
    t_f = model.config.future_steps
    t0 = time.time()
    total = 0
    for src in sources:
        n = len(open_source(str(src)))
        indices = split_indices(n, holdout)[1] if holdout else list(range(n))
        if limit:
            indices = indices[:limit]
        ds = SceneDataset(str(src), indices, PromptSource.LABELS if labels else PromptSource.ON_THE_FLY, labels,
                          seed)
        for lo in range(0, len(ds), batch_size):
            tb = collate([ds[i] for i in range(lo, min(len(ds), lo + batch_size))])
            batch = tb.batch
            hist = batch.agent_pos.shape[2] - t_f
            gt = batch.agent_pos[:, :, hist:hist + t_f].numpy()
            gt_valid = batch.agent_valid[:, :, hist:hist + t_f].numpy()
            subset = agent_subset(batch, ratio, seed)
            scored = subset.numpy()[:, :, None] if score == "prompted" else True
            for cond in conditions:
                if "text" in cond and not text_ok:
                    continue
                ro = model.rollout(condition_batch(batch, cond, subset, text_sentences), 1, temperature=0.0)
                acc.add(cond, ro.position[:, 0].numpy(), gt, gt_valid & scored, ro.valid[:, 0].numpy())
            log.info("%s: evaluated %d/%d scenes (%.0f s)", src, min(len(ds), lo + batch_size), len(ds),
                     time.time() - t0)
        total += len(ds)
    ades = acc.result()
    label = ", ".join(str(s) for s in sources)
    return {"num_scenes": total, "ratio": ratio, "seed": seed, "score": score, "wall_s": time.time() - t0,
            **controllability_report(ades, data_label=label)}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m prosim.train.evaluate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", required=True, help="exported model.safetensors")
    p.add_argument("--data", required=True, nargs="+",
                   help="scene source(s) (native cache or any format prosim reads); scenes are pooled")
    p.add_argument("--labels", default=None, help="prosim label output (default: label on the fly)")
    p.add_argument("--holdout", type=int, default=0, help="evaluate the last N scenes (0 = all scenes)")
    p.add_argument("--ratio", type=float, default=0.5, help="share of prompted agents (paper: 0.5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--text-sentences", type=int, default=2)
    p.add_argument("--limit", type=int, default=0, help="at most N scenes per source (0 = all)")
    p.add_argument("--score", choices=["prompted", "all"], default="prompted",
                   help="agents scored: the prompted subset (default) or every driven agent")
    p.add_argument("--label", default=None, help="name of the data in the report")
    p.add_argument("--out", default=None, help="write OUT.json and OUT.md")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from prosim.errors import ProsimError

    try:
        model = load_trained_model(args.model)
        rep = evaluate(model, args.data, args.labels, args.holdout, args.ratio, args.seed, args.batch_size,
                       args.text_sentences, limit=args.limit, score=args.score)
    except ProsimError as err:
        print(f"prosim.train.evaluate: error: {err}", file=sys.stderr)
        return 2
    if args.label:
        rep["data"] = args.label
    md = report_markdown(rep).split("\n\n**Table A1")[0]
    print(md)
    if args.out:
        write_json(f"{args.out}.json", rep)
        write_markdown(f"{args.out}.md", md + f"\n\n{rep['num_scenes']} scenes, ratio {rep['ratio']}, seed {rep['seed']}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
