"""LineTracer-v0: Gymnasium's checker, determinism, vector envs, a controller lap, episode ends, errors."""

import json
import math
import os
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.utils.passive_env_checker import env_render_passive_checker

import envs
from envs import ENV_ID, INFO_KEYS, MAX_EPISODE_STEPS, OBS_KEYS, ControllerPolicy, LineTracerEnv
from envs.line_tracer import RENDER_HEIGHT, RENDER_WIDTH, START_LATERAL_NOISE_M
from robot import TRACK_NAMES, ControllerConfig, make_track

FORWARD = np.array([0.5, 0.5], dtype=np.float32)  # 7.5 rad/s on both wheels, 0.225 m/s straight ahead


def _rollout(env: gym.Env, seed: int, steps: int) -> list:
    obs, info = env.reset(seed=seed)
    policy = ControllerPolicy(env, seed=seed)
    out = [(obs, info)]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        out.append((obs, reward, terminated, truncated, info))
    return out


def test_registered_with_string_entry_point_and_time_limit() -> None:
    spec = gym.spec(ENV_ID)
    assert spec.entry_point == "envs.line_tracer:LineTracerEnv"
    assert spec.max_episode_steps == MAX_EPISODE_STEPS == 3000
    env = gym.make(ENV_ID, track="base")
    assert isinstance(env.unwrapped, LineTracerEnv)
    assert envs.ENV_ID == "LineTracer-v0"
    env.close()


@pytest.mark.parametrize("track", TRACK_NAMES)
def test_check_env_passes_without_warnings(track: str) -> None:
    env = gym.make(ENV_ID, track=track)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # The render check would open the "human" GUI, which needs a display; rgb_array is checked below.
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_same_seed_gives_identical_rollouts() -> None:
    first = _rollout(gym.make(ENV_ID, track="junction", start="random"), seed=7, steps=150)
    again = _rollout(gym.make(ENV_ID, track="junction", start="random"), seed=7, steps=150)
    assert data_equivalence(first, again, exact=True)


def test_different_seeds_start_at_different_points_on_the_line() -> None:
    env = gym.make(ENV_ID, track="base", start="random")
    poses = []
    for seed in (1, 2, 3):
        _, info = env.reset(seed=seed)
        poses.append(info["pose"])
        assert info["line"] == "main"
        assert abs(info["cross_track_m"]) <= START_LATERAL_NOISE_M + 0.002  # drawn on the line, then settled
    assert min(np.linalg.norm(a[:2] - b[:2]) for a, b in [(poses[0], poses[1]), (poses[1], poses[2])]) > 0.05
    env.close()


def test_random_track_seed_comes_from_the_reset_seed() -> None:
    env = gym.make(ENV_ID, track="random")
    seeds = [env.reset(seed=s)[1]["track_seed"] for s in (5, 5, 6)]
    assert seeds[0] == seeds[1] != seeds[2]
    env.close()


def test_info_and_spaces() -> None:
    env = gym.make(ENV_ID, track="junction")
    obs, info = env.reset(seed=0)
    assert tuple(obs) == OBS_KEYS and set(info) == set(INFO_KEYS)
    assert obs["image"].shape == (8, 12) and obs["image"].dtype == np.uint8
    assert env.action_space == gym.spaces.Box(-1, 1, (2,), np.float32)
    # A clipped action: +2 becomes the 15 rad/s limit, the half command 7.5 rad/s.
    obs, reward, terminated, truncated, info = env.step(np.array([2.0, 0.5], dtype=np.float32))
    assert set(info) == set(INFO_KEYS)
    np.testing.assert_allclose(info["command"], [15.0, 7.5])
    assert info["command"].dtype == np.float32 and info["pose"].shape == (3,)
    assert reward == pytest.approx(info["reward_progress"] + info["reward_cross_track"])
    assert info["track"] == "junction" and info["track_seed"] == -1 and info["sim_time_s"] == pytest.approx(0.02)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0], dtype=np.float32))
    env.close()


@pytest.mark.parametrize("vector_env", [gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv])
def test_vector_envs_run_separate_simulations(vector_env) -> None:
    def make():
        return gym.make(ENV_ID, track="base", start="random")

    actions = np.random.default_rng(0).uniform(-0.2, 0.8, (20, 2, 2)).astype(np.float32)
    vec = vector_env([make, make])
    single = make()
    try:
        obs, _ = vec.reset(seed=[10, 11])
        single_obs, _ = single.reset(seed=10)
        assert obs["image"].shape == (2, 8, 12)
        for a in actions:
            obs, rewards, terminated, truncated, info = vec.step(a)
            single_obs, *_ = single.step(a[0])
            # Env 0 evolves exactly as a lone env with its seed and actions: no shared physics client.
            assert data_equivalence({k: v[0] for k, v in obs.items()}, single_obs, exact=True)
        assert not np.allclose(info["pose"][0], info["pose"][1])
        assert rewards.shape == (2,) and not terminated.any()
    finally:
        vec.close()
        single.close()


@pytest.mark.parametrize(
    ("track", "kwargs", "branch"),
    [("base", {}, None), ("random", {"track_seed": 1}, None),
     ("junction", {"config": ControllerConfig(branch_probs=(0.0, 1.0, 0.0))}, "loop_right")],
)
def test_controller_drives_a_lap_without_termination(track: str, kwargs: dict, branch: str | None) -> None:
    env = gym.make(ENV_ID, track=track, **{k: v for k, v in kwargs.items() if k != "config"})
    obs, info = env.reset(seed=0)
    lap_m = env.unwrapped.track.line("main").length_m
    policy = ControllerPolicy(env, seed=0, config=kwargs.get("config"))
    lines, steps, worst_progress_m, worst_cross_m = set(), 0, 0.0, 0.0
    while info["laps"] < 1:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        steps += 1
        assert not (terminated or truncated), (steps, info)
        lines.add(info["line"])
        worst_progress_m = max(worst_progress_m, abs(info["progress_m"]))
        worst_cross_m = max(worst_cross_m, abs(info["cross_track_m"]))
    # ~0.25 m/s (+-15% per episode) around the lap; a step never jumps, across the seam included.
    assert lap_m / 0.35 < steps * 0.02 < lap_m / 0.18
    assert lap_m <= info["lap_progress_m"] < lap_m + 0.01
    assert worst_progress_m < 0.012 and worst_cross_m < 0.05
    if branch is not None:
        assert branch in lines  # lap progress kept counting while the car drove the branch
    env.close()


def test_losing_the_line_terminates_after_the_timeout() -> None:
    def run(timeout_s: float) -> tuple[int, int, dict, dict]:
        env = gym.make(ENV_ID, track="base", start=(0.5, 0.5, 0.0), lost_line_timeout_s=timeout_s)
        env.reset(seed=0)
        first_lost = None
        for step in range(1, 400):  # straight on where the line curves left at x = 0.7
            obs, _, terminated, truncated, info = env.step(FORWARD)
            if first_lost is None and info["line_lost_s"] > 0:
                first_lost = step
            if terminated or truncated:
                break
        env.close()
        assert terminated and not truncated
        return step, first_lost, obs, info

    end, first_lost, obs, info = run(1.0)
    assert not obs["image"].any() and not obs["line_sensors"].any()
    assert (end - first_lost + 1) * 0.02 == pytest.approx(info["line_lost_s"])
    assert 1.0 < info["line_lost_s"] <= 1.0 + 0.02 + 1e-9
    end_half, first_lost_half, _, _ = run(0.5)
    assert first_lost_half == first_lost and end - end_half == 25


def test_leaving_the_arena_terminates() -> None:
    env = gym.make(ENV_ID, track="base", start=(1.5, 0.9, 0.0), lost_line_timeout_s=math.inf)
    env.reset(seed=0)
    x_max = env.unwrapped.track.bounds_m()[2]
    for step in range(1, 200):
        _, _, terminated, truncated, info = env.step(np.ones(2, dtype=np.float32))
        if terminated:
            break
    assert terminated and not truncated and step < 60
    assert info["pose"][0] > x_max
    env.close()


def test_truncation_comes_only_from_the_time_limit() -> None:
    env = gym.make(ENV_ID, track="base", max_episode_steps=5)
    env.reset(seed=0)
    ends = [env.step(FORWARD)[2:4] for _ in range(5)]
    assert ends == [(False, False)] * 4 + [(False, True)]
    env.close()


def test_reset_options_switch_track_and_cache_it() -> None:
    env = gym.make(ENV_ID, track="base")
    _, info = env.reset(seed=0)
    base = env.unwrapped.track
    _, info = env.reset(seed=0, options={"track": "variant1"})
    assert info["track"] == "variant1"
    assert env.reset()[1]["track"] == "variant1"  # options stay in force for later resets
    env.reset(options={"track": "base"})
    assert env.unwrapped.track is base
    _, info = env.reset(options={"track": "random", "track_seed": 4, "start": (0.0, 0.0, 0.0)})
    assert info["track"] == "random" and info["track_seed"] == 4
    np.testing.assert_array_equal(env.unwrapped.track.lines[0].points_m, make_track("random", 4).lines[0].points_m)
    np.testing.assert_allclose(info["pose"][:2], [0.0, 0.0], atol=0.01)
    env.close()


def test_json_track_file(tmp_path) -> None:
    data = make_track("variant2").to_dict() | {"name": "custom"}
    path = tmp_path / "custom.json"
    path.write_text(json.dumps(data))
    env = gym.make(ENV_ID, track=str(path))
    obs, info = env.reset(seed=0)
    assert info["track"] == "custom" and info["line"] == "main"
    env.close()


@pytest.mark.parametrize(
    ("make_kwargs", "options", "match"),
    [
        ({"track": "variant9"}, None, "valid tracks: base, variant1, variant2, variant3, junction, random"),
        ({"track": "missing.json"}, None, "not found"),
        ({"start": "sideways"}, None, "valid: default, random"),
        ({"start": (0.0, 0.0)}, None, "3 finite numbers"),
        ({"lost_line_timeout_s": 0.0}, None, "lost_line_timeout_s"),
        ({}, {"trak": "base"}, "valid keys: track, start, track_seed"),
        ({}, {"track": "nope"}, "valid tracks: base, variant1"),
        ({}, {"start": (50.0, 0.0, 0.0)}, "outside the arena"),
        ({}, {"track_seed": -1}, "track_seed"),
    ],
)
def test_bad_arguments_raise_value_error(make_kwargs: dict, options: dict | None, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        env = gym.make(ENV_ID, **make_kwargs)
        env.reset(seed=0, options=options)


def test_rgb_array_render_shows_the_line() -> None:
    env = gym.make(ENV_ID, track="base", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env_render_passive_checker(env.unwrapped)
    assert frame.shape == (RENDER_HEIGHT, RENDER_WIDTH, 3) and frame.dtype == np.uint8
    on_line = (frame.max(axis=2) < 80).mean()  # the painted line is near black, the floor near white
    env.reset(options={"start": (-0.8, 1.8, math.pi / 2)})  # 50 cm past the top straight, facing away
    off_line = (env.render().max(axis=2) < 80).mean()
    # A 2.5 cm line across the 1.2 m view covers ~2% of the frame; away from it only the tyres are dark.
    assert 0.005 < on_line < 0.1 and off_line < 0.3 * on_line
    env.close()


@pytest.mark.skipif(bool(os.environ.get("DISPLAY")), reason="with a display this would open the GUI")
def test_human_render_without_display_fails_cleanly() -> None:
    with pytest.raises(RuntimeError, match="needs a display"):
        LineTracerEnv(render_mode="human")


def test_close_releases_the_client_and_is_idempotent() -> None:
    env = gym.make(ENV_ID, track="base")
    env.reset(seed=0)
    sim = env.unwrapped.sim
    env.close()
    env.close()
    assert env.unwrapped.sim is None and sim.client is None
