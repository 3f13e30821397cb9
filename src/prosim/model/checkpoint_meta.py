"""The model config stored in a checkpoint's metadata, read as untrusted input.

A checkpoint file is data: its config is checked key by key (unknown keys and wrong types are a
:class:`~prosim.errors.FormatError` naming the file and field), and its text module may not choose
the language model (see :func:`prosim.model.lm_loading.checkpoint_lm_path`).
"""

from __future__ import annotations

import json
import os
from typing import Any

from prosim.errors import ConfigError, FormatError, ProsimError
from prosim.model.config import ModelConfig
from prosim.model.lm_loading import checkpoint_lm_path

#: Keys the text module's options may hold (``prosim.model.text.TextConfig`` fields, kept here so
#: checking a checkpoint does not import transformers).
_TEXT_KEYS = frozenset(
    {
        "lm_path",
        "policy_dim",
        "max_agents",
        "lora_r",
        "lora_alpha",
        "lora_dropout",
        "lora_targets",
        "adaptor_hidden",
        "padding_side",
        "lm_dtype",
        "max_text_tokens",
        "gradient_checkpointing",
        "save_frozen_lm",
        "lm_layers",
        "fusion",
        "max_sentence_tokens",
        "max_prefix_tokens",
        "prefix_cache_mb",
        "agent_tokens",
        "interpret",
    }
)


def checkpoint_config(
    text: Any, path: str | os.PathLike[str], lm_path: str | os.PathLike[str] | None = None
) -> ModelConfig:
    """The :class:`ModelConfig` of the ``prosim_model_config`` metadata ``text`` of checkpoint ``path``.

    Args:
        text: the metadata value (JSON text).
        path: the checkpoint, for error messages.
        lm_path: the user's LM for the text module (overrides the checkpoint's; see
            :func:`~prosim.model.lm_loading.checkpoint_lm_path`).

    Raises:
        FormatError: the metadata is not a valid config.
        ConfigError: the checkpoint names a local LM the user did not pass.
    """
    try:
        data = json.loads(text) if isinstance(text, str) else None
    except (ValueError, RecursionError):
        data = None
    if not isinstance(data, dict):
        raise FormatError(
            "checkpoint metadata prosim_model_config is not a JSON object",
            path=path,
            field="prosim_model_config",
        )
    opts = data.get("text")
    if opts is not None:
        if not isinstance(opts, dict):
            raise FormatError("text options are not an object", path=path, field="prosim_model_config.text")
        unknown = sorted(set(opts) - _TEXT_KEYS)
        if unknown:
            raise FormatError(
                f"unknown text option {unknown[0][:40]!r}",
                path=path,
                field=f"prosim_model_config.text.{unknown[0][:40]}",
            )
        data = {**data, "text": {**opts, "lm_path": checkpoint_lm_path(opts.get("lm_path"), lm_path, path)}}
    try:
        return ModelConfig.from_dict(data)
    except ConfigError as err:
        raise FormatError(
            err.message, path=path, field=f"prosim_model_config.{err.field}" if err.field else None
        ) from None
    except ProsimError:
        raise
    except (TypeError, ValueError, KeyError, AttributeError) as err:
        raise FormatError(
            f"checkpoint config does not fit ModelConfig ({type(err).__name__}: {str(err)[:120]})",
            path=path,
            field="prosim_model_config",
        ) from None


__all__ = ["checkpoint_config"]
