"""Who drives: the project's controller (`envs.ControllerPolicy`) or a Gymnasium policy named `module:callable`.

A policy is called with one env observation (`envs.OBS_KEYS`: image, line_sensors, wheel_velocity) and
returns the action, (2,) normalised wheel commands in [-1, 1]. `--policy module:callable` names a callable
that takes the env and returns such a policy, as `envs.line_tracer:ControllerPolicy` does; if the policy
has `reset(seed)`, it is called at the start of the run.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

import gymnasium as gym
import numpy as np

from envs import ControllerPolicy
from live.config import LiveError
from robot import ControllerConfig

Policy = Callable[[dict[str, np.ndarray]], np.ndarray]


def load_policy(spec: str, env: gym.Env, seed: int, controller: ControllerConfig | None = None) -> Policy:
    """The controller with `controller`'s settings (`spec` empty) or `module:callable`(env); a one-line
    `LiveError` if it cannot be loaded."""
    if not spec:
        return ControllerPolicy(env, seed=seed, config=controller)
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise LiveError(f"--policy must be module:callable, got {spec!r}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise LiveError(f"--policy {spec}: cannot import {module_name!r} ({err})") from None
    factory = module
    for part in attr.split("."):
        factory = getattr(factory, part, None)
        if factory is None:
            raise LiveError(f"--policy {spec}: {module_name} has no attribute {attr!r}")
    if not callable(factory):
        raise LiveError(f"--policy {spec}: {attr!r} is not callable")
    try:
        policy = factory(env)
    except Exception as err:
        raise LiveError(f"--policy {spec}: calling it with the env failed ({type(err).__name__}: {err})") from None
    if not callable(policy):
        raise LiveError(f"--policy {spec}: returned {type(policy).__name__}, not a callable policy(obs) -> action")
    return policy


