"""Model tests run single-threaded (see ``single_torch_thread`` in tests/conftest.py)."""

import pytest


@pytest.fixture(autouse=True)
def _single_thread(single_torch_thread):
    yield


@pytest.fixture
def text_model_config():
    """``fusion -> ModelConfig``: :func:`prosim.model.synthetic.tiny_model_config` with the tiny test Llama as
    its text module, in that text fusion."""
    from prosim.model import ModelConfig
    from prosim.model.synthetic import tiny_model_config

    def make(fusion: str) -> ModelConfig:
        return tiny_model_config(text={"lm_path": "builtin:tiny", "fusion": fusion})

    return make
