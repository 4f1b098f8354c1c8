"""Gymnasium environments over the simulator; importing `envs` registers `LineTracer-v0`. `run_episode` is the
one episode loop that every command drives it with (envs/episode.py); `linetracer-sim` is envs/drive.py.

    import gymnasium, envs
    env = gymnasium.make(envs.ENV_ID, track="junction", start="random")
"""

from gymnasium.envs.registration import register

from envs.episode import Episode, run_episode
from envs.line_tracer import INFO_KEYS, OBS_KEYS, RESET_OPTION_KEYS, ControllerPolicy, LineTracerEnv

ENV_ID = "LineTracer-v0"
MAX_EPISODE_STEPS = 3000  # 60 s of simulated time at 0.02 s a step: a lap of `base` takes ~35 s

register(id=ENV_ID, entry_point="envs.line_tracer:LineTracerEnv", max_episode_steps=MAX_EPISODE_STEPS)

__all__ = ["ENV_ID", "INFO_KEYS", "MAX_EPISODE_STEPS", "OBS_KEYS", "RESET_OPTION_KEYS", "ControllerPolicy", "Episode",
           "LineTracerEnv", "run_episode"]
