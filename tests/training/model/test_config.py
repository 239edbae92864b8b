import json

import pytest
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.model.config import ModelConfig, TrainConfig, from_dict, to_dict


def test_defaults_are_the_references():
    c = TrainConfig()
    assert (c.learning_rate, c.batch_size, c.noise_std, c.patience, c.moved_threshold) == (1e-4, 32, 0.002, 10, 0.001)
    m = ModelConfig()
    assert (m.encoder_node, m.core_edge, m.core_global, m.processing_steps) == ((64, 64), (128, 64), (128,), 5)


def test_json_round_trip():
    config = TrainConfig(module="apm", horizon=5, model=ModelConfig(processing_steps=3))
    back = from_dict(TrainConfig, json.loads(json.dumps(to_dict(config))))
    assert back == config and isinstance(back.model, ModelConfig)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"module": "gnn"}, "module must be one of"),
        ({"device": "tpu"}, "device must be one of"),
        ({"horizon": 0}, "horizon is out of range"),
        ({"learning_rate": -1.0}, "learning_rate is out of range"),
        ({"batch_size": 0}, "batch_size is out of range"),
        ({"lr_schedule": "step"}, "lr_schedule must be one of"),
        ({"final_lr_factor": 0.0}, "final_lr_factor is out of range"),
        ({"final_lr_factor": 1.5}, "final_lr_factor is out of range"),
    ],
)
def test_bad_train_configs(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        TrainConfig(**kwargs)


def test_bad_model_configs_and_unknown_keys():
    with pytest.raises(ConfigError, match="core_node must be a non-empty list"):
        ModelConfig(core_node=())
    with pytest.raises(ConfigError, match="processing_steps must be >= 1"):
        ModelConfig(processing_steps=0)
    with pytest.raises(ConfigError, match=r"unknown TrainConfig keys: \['lr'\]"):
        from_dict(TrainConfig, {"lr": 0.1})


def test_the_first_step_recipe_is_the_default_with_the_first_step_weighing_32():
    """training/configs/first_step_32.json (the stiff circle tasks' PPMs) must not drift from default.json."""
    import dataclasses

    from bag_dynamics_training.model.config import load_train_config
    from support import ROOT

    configs = ROOT / "training" / "configs"
    default, weighed = (load_train_config(configs / name) for name in ("default.json", "first_step_32.json"))
    assert weighed == dataclasses.replace(default, first_step_weight=32.0)
