"""The shipped checkpoint (assets/model/checkpoint.pt) loads and predicts online in the closed loop.

The file is retrained from time to time: the test holds what any usable model must do, none of its numbers.
"""

import numpy as np
import pytest
import torch

from collect.keys import IMAGE
from envs import ControllerPolicy, LineTracerEnv
from live import shipped_checkpoint
from live.loop import LoopConfig, drive
from live.predictors import resolve_model
from live.online import OnlineModel

STEPS = 48


def test_the_shipped_model_predicts_the_next_frame_online_better_than_trivial_guesses():
    torch.set_num_threads(1)
    env = LineTracerEnv(track="base", start="random")
    image_shape = env.observation_space["image"].shape
    model, facts = resolve_model(None, "", image_shape)  # what linetracer-run drives with by default
    assert facts["checkpoint"] == str(shipped_checkpoint())
    predictor = OnlineModel(model, facts["model"])
    predictions = []
    result = drive(env, ControllerPolicy(env), predictor, LoopConfig(steps=STEPS, seed=4, record=True),
                   on_step=lambda k: predictions.append(np.array(predictor.prediction)))
    env.close()
    assert result.steps == STEPS and not result.terminated
    predicted = np.stack(predictions)  # (STEPS, H, W): step k's prediction of frame k + 1
    assert predicted.shape == (STEPS, *image_shape)
    assert np.isfinite(predicted).all() and predicted.min() >= 0.0 and predicted.max() <= 1.0
    frames = result.trace[IMAGE].astype(np.float64)  # (STEPS, H, W)
    assert frames[1:].any(), "the camera saw no line: nothing to predict"
    mse = float(((predicted[:-1] - frames[1:]) ** 2).mean())
    assert predictor.score.metrics()["mse_soft"] == pytest.approx(mse, rel=1e-5, abs=1e-7)
    # Trivially wrong predictors: an empty floor, and "every pixel is a coin flip" (0.25 whatever the frame).
    assert mse < float((frames[1:] ** 2).mean())
    assert mse < 0.25
