"""Model tests run single-threaded (see ``single_torch_thread`` in tests/conftest.py)."""

import pytest


@pytest.fixture(autouse=True)
def _single_thread(single_torch_thread):
    yield


@pytest.fixture
def text_model_config():
    """``fusion -> ModelConfig``: a tiny model (D = 32, one layer each) with the tiny test Llama as its text
    module, in that text fusion."""
    from prosim.model import ModelConfig

    def make(fusion: str) -> ModelConfig:
        return ModelConfig(
            hidden_dim=32,
            heads=4,
            encoder_layers=1,
            generator_layers=1,
            policy_layers=1,
            knn=8,
            text={"lm_path": "builtin:tiny", "fusion": fusion},
        )

    return make
