import gymnasium
import numpy as np

import envs
from envs import ControllerPolicy
from robot import FamilyConfig, procedural_track

FIGURE_EIGHT = FamilyConfig(crossing_probability=1.0, forks=(0, 0), wiggle_probability=0.0, dash_probability=0.0,
                            loop_radius_m=(1.0, 1.0), width_m=(0.025, 0.025), crossing_angle_deg=(50.0, 50.0))


def test_figure_eight_laps_count_through_the_crossing(tmp_path):
    import json

    path = tmp_path / "eight.json"
    track = procedural_track(0, FIGURE_EIGHT)
    path.write_text(json.dumps(track.to_dict()))
    length = track.line("main").length_m
    for seed in range(3):
        env = gymnasium.make(envs.ENV_ID, track=str(path))
        policy = ControllerPolicy(env, seed=seed)
        obs, info = env.reset(seed=seed)
        start = info["pose"][:2].copy()
        driven, last = 0.0, 0.0
        for _ in range(3000):
            obs, _, terminated, truncated, info = env.step(policy(obs))
            assert not terminated
            # Never a jump to the other strand at the crossing, not even for a step.
            assert abs(info["lap_progress_m"] - last) < 0.02
            last = info["lap_progress_m"]
            driven += float(np.hypot(*(info["pose"][:2] - start)))
            start = info["pose"][:2].copy()
            if truncated:
                break
        env.close()
        # Progress along the line equals the distance driven (no jump to the other strand), and laps
        # count whole laps of it.
        assert driven > length
        assert info["lap_progress_m"] > 0
        assert abs(info["lap_progress_m"] - driven) < 0.05 * driven
        assert info["laps"] == int(driven // length)
