import dataclasses
import json

import pytest

from model import PRESETS, ModelConfig


def test_defaults_follow_table1():
    config = ModelConfig()
    assert config.image_shape == (8, 12)
    assert config.num_layers == 3
    assert config.taus == (1.0, 1.1, 1.3)
    assert (config.kernel_size, config.padding, config.pool_size) == (3, 1, 2)
    assert config.num_units == 3
    assert config.layer_loss_weights == (1.0, 0.1, 0.1)
    assert [config.layer_shape(l) for l in range(3)] == [(8, 12), (4, 6), (2, 3)]


def test_presets():
    assert PRESETS["table1"] == ModelConfig()
    assert PRESETS["figures"].taus == (1.0, 1.3, 2.0)
    assert PRESETS["tau1"].taus == (1.0, 1.0, 1.0)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_json_round_trip(name):
    config = dataclasses.replace(PRESETS[name], head="direct", action_scale=0.25)
    restored = ModelConfig.from_dict(json.loads(json.dumps(config.to_dict())))
    assert restored == config
    assert isinstance(restored.taus, tuple) and isinstance(restored.image_shape, tuple)


def test_from_dict_rejects_unknown_fields():
    with pytest.raises(ValueError, match="colour"):
        ModelConfig.from_dict({**ModelConfig().to_dict(), "colour": 3})


@pytest.mark.parametrize("changes, field", [
    ({"image_shape": (6, 12)}, "image_shape"),  # 6 is not divisible by 2 ** (3 - 1)
    ({"image_shape": (8, 10)}, "image_shape"),
    ({"taus": (1.0, 0.9, 1.3)}, "taus[1]"),  # the message names the element: 0.9
    ({"num_units": 0}, "num_units"),
    ({"taus": (1.0, 1.1)}, "taus"),
    ({"target_channels": (1, 4)}, "target_channels"),
    ({"unit_channels": (4, 0, 8)}, "unit_channels"),
    ({"padding": 0}, "padding"),
    ({"kernel_size": 4, "padding": 2}, "kernel_size"),
    ({"head": "sigmoid"}, "head"),
    ({"pixel_loss": "cross_entropy"}, "pixel_loss"),  # with the direct head
    ({"action_scale": 0.0}, "action_scale"),
    ({"layer_loss_weights": (1.0, -0.1, 0.1)}, "layer_loss_weights"),
    ({"action_dim": 0}, "action_dim"),
])
def test_validation_names_field_and_value(changes, field):
    with pytest.raises(ValueError) as error:
        ModelConfig(**changes)
    message = str(error.value)
    value = changes["taus"][1] if field == "taus[1]" else changes[field]
    assert f"ModelConfig.{field}={value!r}" in message


def test_divisibility_depends_on_depth():
    # 6 x 12 is fine for two layers (one pooling) but not three.
    ModelConfig(image_shape=(6, 12), target_channels=(1, 4), unit_channels=(4, 8), taus=(1.0, 1.1),
                layer_loss_weights=(1.0, 0.1))
    with pytest.raises(ValueError, match="image_shape"):
        ModelConfig(image_shape=(6, 12))
