"""TrainConfig: packaged configs load, overrides apply, unknown keys are errors."""

from __future__ import annotations

import pytest

from prosim.errors import ConfigError
from prosim.train.config import Precision, Stage, TrainConfig, load_train_config

PACKAGED = [
    "base",
    "stage1",
    "lm_pretrain",
    "stage2",
    "smoke",
    "default_model",
    "default_model_self_forced",
    "default_model_signals",
    "default_model_text",
    "default_model_unprompted",
    "default_model_final_round",
    "default_model_single_types",
    "default_model_replan_interactions",
    "default_model_sketch_encoders",
    "official_capacity",
    "paper_gpu",
    "womd_multigpu",
]


@pytest.mark.parametrize("name", PACKAGED)
def test_packaged_configs_load(name: str) -> None:
    cfg = load_train_config(name)
    assert isinstance(cfg, TrainConfig)
    cfg.model_config()


def test_the_replan_interaction_stage_trains_only_the_interaction_modules() -> None:
    """The shipped recipe's last stage leaves every rollout without interaction prompts as it was."""
    from prosim.model import ProSimModel

    cfg = load_train_config("default_model_replan_interactions")
    mc = cfg.model_config()
    assert mc.interaction_prompts and mc.replan_interactions
    assert cfg.data.prompt_types == ("interaction",)
    names = [n for n, _ in ProSimModel(mc).named_parameters() if not n.startswith("generator.text.lm.")]
    trained = [n for n in names if n.startswith(tuple(cfg.optim.train_only))]
    assert trained and all(".interactions." in n or ".replan_interactions." in n for n in trained)
    assert any(n.startswith("policy.replan_interactions.") for n in trained)


def test_the_sketch_stage_trains_only_the_two_sketch_encoders() -> None:
    """The recipe's sketch stage leaves every rollout without a route sketch as it was."""
    from prosim.model import ProSimModel

    cfg = load_train_config("default_model_sketch_encoders")
    mc = cfg.model_config()
    assert mc.replan_interactions and mc.replan_prompts and mc.forward_only
    assert cfg.data.prompt_types == ("sketch",)
    names = [n for n, _ in ProSimModel(mc).named_parameters() if not n.startswith("generator.text.lm.")]
    trained = [n for n in names if n.startswith(tuple(cfg.optim.train_only))]
    assert {n.split(".sketch.")[0] for n in trained} == {"generator.prompts", "policy.replan_prompts"}
    assert all(".sketch." in n for n in trained)


def test_the_policy_round_trains_the_policy_and_action_encoders_on_every_type_but_text() -> None:
    """The Policy round (tried, docs/MODEL_CARD.md) keeps goals, sketches and unprompted scenes in its batches (on
    action-only scenes the same round forgot goals and sketches) and leaves the Encoder, the goal / sketch /
    interaction encoders, the stop gate and the text module as they were."""
    from prosim.model import ProSimModel

    cfg = load_train_config("default_model_policy_round")
    assert set(cfg.data.prompt_types) == {"goal", "sketch", "action", "interaction"}
    assert cfg.data.single_type_prob > 0 and cfg.data.unprompted_prob > 0
    names = [n for n, _ in ProSimModel(cfg.model_config()).named_parameters()]
    trained = {n for n in names if n.startswith(tuple(cfg.optim.train_only))}
    assert any(n.startswith("policy.layers.") for n in trained) and any(
        n.startswith("policy.head.") for n in trained
    )
    frozen = (
        "encoder.",
        "generator.prompts.goal",
        "generator.prompts.sketch",
        "generator.interactions",
        "generator.text",
        "policy.replan_prompts.goal",
        "policy.replan_prompts.sketch",
        "policy.stop_head",
        "policy.replan_interactions",
    )
    assert not [n for n in trained if n.startswith(frozen)]
    assert {"LeftLaneChange", "RightLaneChange", "Stopping"} <= set(cfg.loss.action_tag_weights)


def test_schedule_values_follow_the_paper() -> None:
    base = load_train_config("base")
    assert base.loss.collision == 50.0 and base.loss.offroad == 5.0
    assert base.optim.lr == pytest.approx(1e-3) and base.optim.warmup_steps == 2500
    assert base.model_config().replan_every == 10 and base.model_config().future_steps == 80
    s2 = load_train_config("stage2")
    assert s2.stage is Stage.STAGE2 and s2.optim.lr == pytest.approx(1e-4)
    assert s2.data.prompt_mask_ratio == 0.5 and s2.model.text is not None and s2.model.text.lora_r == 16
    assert load_train_config("lm_pretrain").stage is Stage.LM_PRETRAIN
    multi = load_train_config("womd_multigpu")
    assert multi.trainer.precision is Precision.BF16_MIXED and multi.trainer.strategy == "ddp"


def test_overrides_and_strict_keys(tmp_path) -> None:
    cfg = load_train_config("smoke", ["optim.lr=3e-4", "trainer.max_steps=7", "stage=stage2"])
    assert cfg.optim.lr == pytest.approx(3e-4) and cfg.trainer.max_steps == 7 and cfg.stage is Stage.STAGE2
    with pytest.raises(ConfigError, match="trainer.max_stepz"):
        load_train_config("smoke", ["trainer.max_stepz=3"])
    with pytest.raises(ConfigError, match="model.hiden_dim"):
        load_train_config("smoke", ["model.hiden_dim=3"])
    with pytest.raises(ConfigError, match="data.prompt_mask_ratio"):
        load_train_config("smoke", ["data.prompt_mask_ratio=1.5"])
    with pytest.raises(ConfigError, match="stage"):
        load_train_config("smoke", ["stage=stage3"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: smoke.yaml\noptim:\n  lrr: 0.1\n")
    with pytest.raises(ConfigError) as err:
        load_train_config(str(bad))
    assert "optim.lrr" in str(err.value) and "bad.yaml" in str(err.value)


def test_cli_rejects_unknown_key(capsys) -> None:
    from prosim.cli import main

    assert main(["train", "--config", "smoke", "loss.colision=3"]) == 2
    assert "loss.colision" in capsys.readouterr().err


def test_cli_train_without_data_is_a_one_line_error(capsys, tmp_path) -> None:
    from prosim.cli import main

    assert main(["train", "--config", "smoke", f"trainer.out_dir={tmp_path}"]) == 2
    err = capsys.readouterr().err
    assert "data.cache" in err and len(err.strip().splitlines()) == 1


def test_model_section_is_a_typed_model_config_with_a_nested_text_config(tmp_path) -> None:
    from prosim.model import ModelConfig
    from prosim.model.text_config import TextConfig

    cfg = load_train_config("stage2", ["model.hidden_dim=64", "model.heads=4"])
    assert isinstance(cfg.model, ModelConfig) and isinstance(cfg.model.text, TextConfig)
    assert cfg.model.text.policy_dim == 64  # filled in from hidden_dim
    assert hash(cfg.model) == hash(
        load_train_config("stage2", ["model.hidden_dim=64", "model.heads=4"]).model
    )
    # unknown keys and wrong types anywhere below model are errors naming the dotted key and the file
    cases = {
        "model.text.lora_rr=3": "model.text.lora_rr",
        "model.text.lora_r=abc": "model.text.lora_r",
        "model.text.lora_r=0": "model.text.lora_r",
        "model.hidden_dim=1.5": "model.hidden_dim",
        "model.heads=0": "model.heads",
        "model.text.padding_side=top": "model.text.padding_side",
        "model.text.policy_dim=32": "model.text.policy_dim",
        "model.aggregation=median": "model.aggregation",
    }
    for override, key in cases.items():
        with pytest.raises(ConfigError) as err:
            load_train_config("stage2", [override])
        assert f"field {key}" in str(err.value) and "stage2.yaml" in str(err.value), (
            override,
            str(err.value),
        )
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: smoke.yaml\nmodel:\n  text: {lora_r: 16, lm_layer: 2}\n")
    with pytest.raises(ConfigError, match="model.text.lm_layer") as err2:
        load_train_config(str(bad))
    assert "bad.yaml" in str(err2.value)


def test_the_batch_window_must_match_the_model_window() -> None:
    with pytest.raises(ConfigError) as err:
        load_train_config("smoke", ["model.history_steps=5"])
    msg = str(err.value)
    assert "data.batch.history_steps" in msg and "history_steps 11" in msg and "has 5" in msg
    cfg = load_train_config("smoke", ["model.history_steps=5", "data.batch.history_steps=5"])
    assert cfg.model.window.history_steps == cfg.data.batch.history_steps == 5


def test_the_stop_gate_needs_its_loss_and_a_window_rollout() -> None:
    with pytest.raises(ConfigError, match="needs model.stop_gate") as err:
        load_train_config("default_model", ["loss.stop_gate=1.0"])
    assert err.value.field == "loss.stop_gate"
    with pytest.raises(ConfigError, match="without being trained"):
        load_train_config("default_model", ["model.stop_gate=true"])
    with pytest.raises(ConfigError, match="needs model.stop_gate"):
        load_train_config("smoke", ["model.stop_gate=true", "loss.stop_gate=1.0"])  # closed-loop rollout
    with pytest.raises(ConfigError, match="stop_radius"):
        load_train_config(
            "default_model", ["model.stop_gate=true", "loss.stop_gate=1.0", "loss.stop_radius=0"]
        )
    cfg = load_train_config("default_model", ["model.stop_gate=true", "loss.stop_gate=1.0"])
    assert cfg.model.stop_gate and cfg.loss.stop_gate == 1.0
    with pytest.raises(ConfigError, match="single_type_prob"):
        load_train_config("default_model", ["data.single_type_prob=1.5"])
    with pytest.raises(ConfigError, match="unprompted_prob"):
        load_train_config("default_model", ["data.unprompted_prob=-0.1"])
    with pytest.raises(ConfigError, match="goal_retime_prob"):
        load_train_config("default_model", ["data.goal_retime_prob=2"])
    with pytest.raises(ConfigError) as err:
        load_train_config("default_model", ["data.goal_retime_min_s=-1"])
    assert err.value.field == "data.goal_retime_min_s"
    assert load_train_config("default_model", ["data.goal_retime_prob=0.3"]).data.goal_retime_prob == 0.3
    with pytest.raises(ConfigError, match="smuo") as err:
        load_train_config("default_model", ["data.unprompted_formats=[smuo]"])
    assert err.value.field == "data.unprompted_formats"
    cfg = load_train_config("default_model", ["data.unprompted_formats=[sumo, gpudrive]"])
    assert cfg.data.unprompted_formats == ("sumo", "gpudrive")


def test_window_fit_weights_must_be_positive() -> None:
    for name in ("lateral_weight", "executed_weight"):
        with pytest.raises(ConfigError) as err:
            load_train_config("default_model", [f"loss.{name}=0"])
        assert err.value.field == f"loss.{name}"
    cfg = load_train_config("default_model", ["loss.lateral_weight=4", "loss.executed_weight=20"])
    assert (cfg.loss.lateral_weight, cfg.loss.executed_weight) == (4.0, 20.0)


def test_unprompted_stage_is_the_self_forced_stage_plus_its_two_overrides() -> None:
    """The shipped third stage differs from the self-forced stage only in its unprompted scenes and steps."""
    up = load_train_config("default_model_unprompted")
    sf = load_train_config(
        "default_model_self_forced", ["data.unprompted_prob=0.15", "trainer.max_steps=1200"]
    )
    assert up == sf and load_train_config("default_model_self_forced").data.unprompted_prob == 0.0


def test_signal_stage_is_the_self_forced_stage_plus_its_four_overrides() -> None:
    """The experimental signal stage differs from the self-forced stage only where its file says."""
    sig = load_train_config("default_model_signals")
    sf = load_train_config(
        "default_model_self_forced",
        [
            "model.signal_input=true",
            "model.stop_threshold=-2.0",
            "data.single_type_prob=0.25",
            "trainer.max_steps=1200",
        ],
    )
    assert sig == sf
    assert (
        sig.model_config().signal_input
        and not load_train_config("default_model_self_forced").model.signal_input
    )


def test_action_tag_weights_name_a_bad_tag_or_weight() -> None:
    from prosim.train.config import LossConfig

    assert LossConfig(action_tag_weights={"Stopping": 4}).action_tag_weights == {"Stopping": 4.0}
    with pytest.raises(ConfigError) as err:
        LossConfig(action_tag_weights={"LaneChange": 2.0})
    assert err.value.field == "loss.action_tag_weights.LaneChange" and "LeftLaneChange" in str(err.value)
    for bad in (0.0, -1.0, float("inf"), "x", True):
        with pytest.raises(ConfigError) as err:
            LossConfig(action_tag_weights={"Stopping": bad})
        assert err.value.field == "loss.action_tag_weights.Stopping"
