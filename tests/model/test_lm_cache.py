"""The cache of de-quantized GGUF language models (prosim.model.lm_loading): keys, corrupt copies rebuilt."""

from __future__ import annotations

import json
import logging

import pytest
import torch

from prosim.model import lm_loading
from prosim.model.lm_loading import _read_cache, cache_root, gguf_cache_dir, load_causal_lm, make_tiny_lm


def _write_cache(target) -> None:
    model, tok = make_tiny_lm()
    target.mkdir(parents=True)
    model.save_pretrained(target, safe_serialization=True)
    tok.save_pretrained(target)
    files = {f.name: f.stat().st_size for f in target.iterdir() if f.is_file()}
    (target / "complete").write_text(json.dumps({"gguf": "x", "files": files}))


def test_cache_root_respects_prosim_cache_then_xdg(tmp_path, monkeypatch):
    monkeypatch.delenv("PROSIM_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_root() == tmp_path / "xdg" / "prosim"
    monkeypatch.setenv("PROSIM_CACHE", str(tmp_path / "mine"))
    assert cache_root() == tmp_path / "mine"


def test_cache_key_depends_on_layers_and_dtype(tmp_path):
    gguf = tmp_path / "m.gguf"
    gguf.write_bytes(b"GGUF")
    keys = {
        gguf_cache_dir(gguf, tmp_path, n, d).name
        for n in (None, 4, 8)
        for d in (torch.float32, torch.bfloat16)
    }
    assert len(keys) == 6 and gguf_cache_dir(gguf, tmp_path, 4).name.endswith("-L4-float32")


def test_cached_model_loads_and_a_corrupt_one_is_removed_with_a_warning(tmp_path, caplog):
    good = tmp_path / "good"
    _write_cache(good)
    got = _read_cache(good, torch.float32)
    assert got is not None and got[0].config.hidden_size == 32
    assert _read_cache(tmp_path / "absent", torch.float32) is None  # nothing cached: no warning
    for how in ("truncate", "garbage"):
        bad = tmp_path / how
        _write_cache(bad)
        weights = bad / "model.safetensors"
        data = weights.read_bytes()
        weights.write_bytes(data[: len(data) // 2] if how == "truncate" else b"x" * len(data))
        with caplog.at_level(logging.WARNING, logger="prosim"):
            assert _read_cache(bad, torch.float32) is None
        assert not bad.exists()
        assert any("corrupt" in r.getMessage() and str(bad) in r.getMessage() for r in caplog.records)
        caplog.clear()


def test_load_rebuilds_a_corrupt_gguf_cache(tmp_path, monkeypatch, caplog):
    """load_causal_lm on a GGUF whose cache is corrupt: a warning, then the de-quantization runs again (here a
    stand-in that returns the tiny model) and a good cache is written atomically."""
    gguf = tmp_path / "m.gguf"
    gguf.write_bytes(b"GGUF")
    calls = []

    def fake(path, num_layers):
        calls.append(num_layers)
        return lm_loading._truncate(make_tiny_lm()[0], num_layers)

    monkeypatch.setattr(lm_loading, "_dequantize_gguf_layers", fake)
    monkeypatch.setattr(
        "transformers.AutoTokenizer.from_pretrained", lambda *a, **k: make_tiny_lm()[1], raising=True
    )
    root = tmp_path / "cache"
    target = gguf_cache_dir(gguf, root, 1, torch.float32)
    with caplog.at_level(logging.WARNING, logger="prosim"):
        model, _ = load_causal_lm(gguf, cache=root, num_layers=1)
    assert calls == [1] and len(model.model.layers) == 1 and (target / "complete").is_file()
    assert any(
        "de-quantizing its first 1 layers" in r.getMessage() and "once" in r.getMessage()
        for r in caplog.records
    )
    load_causal_lm(gguf, cache=root, num_layers=1)
    assert calls == [1]  # cached
    (target / "model.safetensors").write_bytes(b"broken")
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="prosim"):
        load_causal_lm(gguf, cache=root, num_layers=1)
    assert calls == [1, 1] and any("corrupt" in r.getMessage() for r in caplog.records)
    assert _read_cache(target, torch.float32) is not None
    assert not [p for p in target.parent.iterdir() if p.name.startswith(".")]  # no temporary left


@pytest.mark.slow
def test_partial_dequantization_equals_the_full_load(tmp_path):
    """SmolLM2's first 2 layers de-quantized alone give the same logits as transformers' full load cut to 2."""
    from transformers import AutoModelForCausalLM

    gguf = lm_loading.find_smollm2_gguf()
    part = lm_loading._dequantize_gguf_layers(gguf, 2)
    full = AutoModelForCausalLM.from_pretrained(gguf.parent, gguf_file=gguf.name, local_files_only=True)
    full = lm_loading._truncate(full, 2).eval()
    ids = torch.tensor([[1, 450, 1000, 20, 7]])
    with torch.no_grad():
        torch.testing.assert_close(part(ids).logits, full(ids).logits, rtol=0, atol=0)
