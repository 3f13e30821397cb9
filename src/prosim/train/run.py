"""``prosim train`` driver: Lightning Trainer (DDP, precision, checkpoints, logs) + model export.

Run directory (``trainer.out_dir``)::

    config.json                 the resolved TrainConfig
    checkpoints/last.ckpt       latest checkpoint (also every ``checkpoint_every_n_steps``); resumed
    csv/version_N/metrics.csv   CSV log (one version per run or resumed part); tb/version_N: TensorBoard
    model.safetensors           exported weights (trainable + buffers, no frozen LM weights)
    model_config.json           the ModelConfig as JSON

Checkpoints are read back with ``torch.load(weights_only=True)`` (Lightning's loader with
``weights_only=True``); they hold only tensors and plain values.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from prosim.train.config import Precision, TrainConfig, config_dict
from prosim.utils.atomic import atomic_write_text

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainResult:
    """What a run produced: the run directory, exported model, final global step, wall time (s), the
    checkpoint it resumed from and the global step its first optimiser step had."""

    out_dir: Path
    model_path: Path
    global_step: int
    wall_s: float
    resumed_from: Path | None
    start_step: int = 0


def last_checkpoint(out_dir: str | Path) -> Path | None:
    """``out_dir/checkpoints/last.ckpt`` if it exists."""
    p = Path(out_dir) / "checkpoints" / "last.ckpt"
    return p if p.is_file() else None


def export_model(model: Any, out_dir: str | Path) -> Path:
    """Write ``model.safetensors`` (weights without the frozen LM, config in the metadata) and
    ``model_config.json``, atomically; returns the weights path. Read with
    :func:`prosim.model.ProSimModel.load`."""
    from safetensors.torch import save

    from prosim.train.module import frozen_lm_key
    from prosim.utils.atomic import atomic_write_bytes

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tensors = {
        k: v.detach().contiguous().cpu() for k, v in model.state_dict().items() if not frozen_lm_key(k)
    }
    path = out / "model.safetensors"
    atomic_write_bytes(path, save(tensors, metadata={"prosim_model_config": model.config.to_json()}))
    atomic_write_text(
        out / "model_config.json", json.dumps(model.config.to_dict(), indent=2, sort_keys=True) + "\n"
    )
    return path


def build_trainer(config: TrainConfig, max_steps: int | None = None) -> Any:
    """The Lightning ``Trainer`` of a config (callbacks, loggers, strategy, precision)."""
    import lightning.pytorch as pl
    from lightning.pytorch.callbacks import LearningRateMonitor, ModelCheckpoint
    from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

    t = config.trainer
    out = Path(t.out_dir)
    strategy: Any = t.strategy
    if t.strategy.startswith("ddp"):
        from lightning.pytorch.strategies import DDPStrategy

        # parts of the model run only for some batches (the re-plan prompt encoder without prompts, the
        # text module without text), so DDP must not expect a gradient for every parameter
        strategy = DDPStrategy(
            process_group_backend=t.process_group_backend,
            start_method="spawn" if t.strategy == "ddp_spawn" else "popen",
            find_unused_parameters=True,
        )
    ckpt = ModelCheckpoint(
        dirpath=out / "checkpoints",
        save_last=True,
        save_top_k=0,
        every_n_train_steps=max(1, t.checkpoint_every_n_steps),
    )
    # a new version_N per (resumed) run part, so earlier parts' logs are never overwritten
    loggers = [CSVLogger(out, name="csv")]
    try:
        loggers.append(TensorBoardLogger(out, name="tb", default_hp_metric=False))
    except ModuleNotFoundError:  # tensorboard missing: CSV only
        log.warning("tensorboard is not installed; logging to CSV only")
    return pl.Trainer(
        max_steps=t.max_steps if max_steps is None else max_steps,
        max_epochs=-1,
        max_time=t.max_time,
        accelerator=t.accelerator,
        devices=t.devices,
        num_nodes=t.num_nodes,
        strategy=strategy,
        precision=Precision(t.precision).value,
        gradient_clip_val=config.optim.grad_clip or None,
        log_every_n_steps=t.log_every_n_steps,
        callbacks=[ckpt, LearningRateMonitor("step")],
        logger=loggers,
        enable_progress_bar=t.progress_bar,
        enable_model_summary=False,
        default_root_dir=out,
        deterministic=t.deterministic,
        num_sanity_val_steps=0,
        use_distributed_sampler=True,
    )


def train(config: TrainConfig, max_steps: int | None = None) -> TrainResult:
    """Run (or resume) a training stage and export the model. ``max_steps`` overrides the trainer's
    stopping step (the schedule still spans ``trainer.max_steps``), e.g. to stop a run early."""
    import lightning.pytorch as pl

    from prosim.errors import ConfigError
    from prosim.train.data import ProSimDataModule
    from prosim.train.module import ProSimLightningModule

    t0 = time.time()
    t = config.trainer
    if not config.data.cache:
        raise ConfigError(
            "no training data: set data.cache=DIR (a native cache from `prosim convert` or `prosim synth`)",
            field="data.cache",
        )
    out = Path(t.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pl.seed_everything(t.seed, workers=True, verbose=False)
    if t.num_threads:
        torch.set_num_threads(int(t.num_threads))
    resume = last_checkpoint(out) if t.resume else None
    if resume is None or not (out / "config.json").exists():
        atomic_write_text(out / "config.json", json.dumps(config_dict(config), indent=2) + "\n")
    module = ProSimLightningModule(config)
    data = ProSimDataModule(config.data, config.stage, t.seed)
    trainer = build_trainer(config, max_steps)
    start = _StartStep()
    trainer.callbacks.append(start)
    if resume is not None:
        log.info("resuming from %s", resume)
    trainer.fit(module, datamodule=data, ckpt_path=str(resume) if resume else None, weights_only=True)
    path = out / "model.safetensors"
    if trainer.is_global_zero:
        path = export_model(module.model, out)
    wall = time.time() - t0
    log.info("stage %s: %d steps in %.1f s; model %s", config.stage.value, trainer.global_step, wall, path)
    return TrainResult(out, path, int(trainer.global_step), wall, resume, start.step)


def _start_step_callback() -> Any:
    import lightning.pytorch as pl

    class StartStep(pl.Callback):
        """Records the global step at the first training batch (after a resume: the restored step)."""

        def __init__(self) -> None:
            self.step = -1

        def on_train_batch_start(self, trainer: Any, *args: Any) -> None:
            if self.step < 0:
                self.step = int(trainer.global_step)

    return StartStep


def _StartStep() -> Any:  # noqa: N802 - a factory standing in for the lazily defined class
    return _start_step_callback()()


def load_checkpoint_state(path: str | Path) -> dict[str, Any]:
    """A Lightning checkpoint read safely (``torch.load(weights_only=True)``); an unreadable or
    unsafe file is a :class:`~prosim.errors.FormatError` naming it."""
    from prosim.errors import FormatError

    try:
        state = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - torch raises UnpicklingError, RuntimeError, OSError, EOFError, ...
        text = " ".join(str(err).split())[:200]
        raise FormatError(
            f"cannot read the checkpoint safely ({type(err).__name__}: {text})", path=path
        ) from None
    if not isinstance(state, dict):
        raise FormatError("not a Lightning checkpoint (expected a dict)", path=path)
    return state


def export_checkpoint(ckpt_path: str | Path, out_dir: str | Path) -> Path:
    """Export the model of a Lightning checkpoint (e.g. ``last.ckpt`` of a run still training) to
    ``out_dir/model.safetensors`` + ``model_config.json``. Read with ``torch.load(weights_only=True)``."""
    from prosim.config import from_dict
    from prosim.errors import FormatError
    from prosim.model import ProSimModel
    from prosim.train.config import TrainConfig
    from prosim.train.module import frozen_lm_key

    ck = load_checkpoint_state(ckpt_path)
    try:
        config = from_dict(TrainConfig, ck["hyper_parameters"]["config"], source=str(ckpt_path))
    except KeyError:
        raise FormatError(
            "not a prosim training checkpoint (no hyper_parameters.config)", path=ckpt_path
        ) from None
    model = ProSimModel(config.model_config())
    sd = {k[len("model.") :]: v for k, v in ck["state_dict"].items() if k.startswith("model.")}
    missing, unexpected = model.load_state_dict(sd, strict=False)
    missing = [k for k in missing if not frozen_lm_key(k)]
    if missing or unexpected:
        raise FormatError(
            f"checkpoint does not match its config: missing {missing[:3]}, unexpected {unexpected[:3]}",
            path=ckpt_path,
        )
    return export_model(model, out_dir)
