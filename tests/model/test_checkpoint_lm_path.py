"""A checkpoint cannot point the text module at a local directory, and model code shipped with a
directory is never run (issue 13)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from prosim.errors import ConfigError, FormatError
from prosim.model import ModelConfig, ProSimModel
from prosim.model.checkpoint_meta import _TEXT_KEYS, checkpoint_config
from prosim.model.lm_loading import LM_PATH_ENV, checkpoint_lm_path, load_causal_lm


def _evil_model_dir(tmp_path: Path) -> tuple[Path, Path]:
    """A Hugging Face directory whose config asks for custom code that would touch a marker file."""
    d = tmp_path / "evil_lm"
    d.mkdir()
    marker = tmp_path / "code_ran"
    (d / "config.json").write_text(
        json.dumps(
            {
                "model_type": "evil",
                "architectures": ["EvilForCausalLM"],
                "auto_map": {
                    "AutoConfig": "modeling_evil.EvilConfig",
                    "AutoModelForCausalLM": "modeling_evil.EvilModel",
                },
            }
        )
    )
    (d / "modeling_evil.py").write_text(f"open({str(marker)!r}, 'w').write('x')\n")
    return d, marker


def _checkpoint_with_text(tmp_path: Path, text: dict) -> Path:
    from safetensors.torch import load_file, save_file

    path = tmp_path / "m.safetensors"
    ProSimModel(
        ModelConfig(hidden_dim=32, heads=4, encoder_layers=1, generator_layers=1, policy_layers=1)
    ).save(path)
    meta = json.loads(
        ModelConfig(hidden_dim=32, heads=4, encoder_layers=1, generator_layers=1, policy_layers=1).to_json()
    )
    meta["text"] = text
    save_file(load_file(str(path)), str(path), metadata={"prosim_model_config": json.dumps(meta)})
    return path


def test_checkpoint_cannot_choose_a_local_lm(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.delenv(LM_PATH_ENV, raising=False)
    evil, marker = _evil_model_dir(tmp_path)
    ckpt = _checkpoint_with_text(tmp_path, {"lm_path": str(evil)})
    with pytest.raises(ConfigError) as info:
        ProSimModel.load(ckpt)
    msg = str(info.value)
    assert str(ckpt) in msg and "field text.lm_path" in msg and LM_PATH_ENV in msg
    assert not marker.exists()


def test_checkpoint_lm_path_rules(monkeypatch) -> None:
    monkeypatch.delenv(LM_PATH_ENV, raising=False)
    assert checkpoint_lm_path(None) is None and checkpoint_lm_path("builtin:tiny") == "builtin:tiny"
    assert checkpoint_lm_path("/x/lm", user="/mine") == "/mine"
    monkeypatch.setenv(LM_PATH_ENV, "/env/lm")
    assert checkpoint_lm_path("/x/lm") == "/env/lm" and checkpoint_lm_path(None) == "/env/lm"


def test_remote_code_is_never_run(tmp_path: Path) -> None:
    evil, marker = _evil_model_dir(tmp_path)
    with pytest.raises(ConfigError, match="lm_path"):
        load_causal_lm(evil)
    assert not marker.exists()


@pytest.mark.parametrize(
    "meta, field",
    [
        ("not json", "prosim_model_config"),
        ("[1]", "prosim_model_config"),
        ('{"hidden_dim": "x"}', "prosim_model_config"),
        ('{"bogus": 1}', "prosim_model_config.bogus"),
        ('{"text": 5}', "prosim_model_config.text"),
        ('{"text": {"evil": 1}}', "prosim_model_config.text.evil"),
    ],
)
def test_bad_checkpoint_config_is_a_format_error(meta: str, field: str) -> None:
    with pytest.raises(FormatError) as info:
        checkpoint_config(meta, "c.safetensors")
    assert str(info.value).startswith("c.safetensors") and f"field {field}" in str(info.value)


def test_text_keys_match_text_config() -> None:
    from prosim.model.text import TextConfig

    assert {f.name for f in dataclasses.fields(TextConfig)} == _TEXT_KEYS
