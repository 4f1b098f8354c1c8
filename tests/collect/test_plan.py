"""The collection plan: interleaved order, per-episode seeds, and reconciling a command with a store."""

import pytest

from collect import DatasetError
from collect.config import episode_seed, new_run, plan_episodes, reconcile
from tests.collect.conftest import fake_config


def _runs(tmp_path, **overrides):
    return [new_run(fake_config(tmp_path, **overrides))]


def test_order_is_interleaved_and_seeds_depend_only_on_seed_variant_and_index(tmp_path):
    tasks = plan_episodes(_runs(tmp_path, variants="base,junction,random", episodes=2))
    assert [t.variant for t in tasks] == ["base", "junction", "random"] * 2
    assert [t.episode_index for t in tasks] == list(range(6))
    assert [t.variant_episode for t in tasks] == [0, 0, 0, 1, 1, 1]
    # The same variant episode has the same seed whatever else is listed.
    alone = plan_episodes(_runs(tmp_path, variants="junction", episodes=2))
    assert [t.seed for t in alone] == [tasks[1].seed, tasks[4].seed]
    assert tasks[0].seed == episode_seed(5, "base", 0)
    assert len({t.seed for t in tasks}) == 6
    random_tasks = [t for t in tasks if t.variant == "random"]
    assert all(t.track_seed >= 0 for t in random_tasks) and random_tasks[0].track_seed != random_tasks[1].track_seed
    assert all(t.track_seed == -1 for t in tasks if t.variant != "random")
    fixed = plan_episodes(_runs(tmp_path, variants="random", episodes=2, track_seed=7))
    assert [t.track_seed for t in fixed] == [7, 7]


def test_growing_episodes_only_appends_to_the_plan(tmp_path):
    small = plan_episodes(_runs(tmp_path, episodes=2))
    large = plan_episodes(_runs(tmp_path, episodes=5))
    assert large[: len(small)] == small


def test_reconcile(tmp_path):
    runs = _runs(tmp_path)
    assert reconcile(tmp_path, runs, 9, fake_config(tmp_path, workers=3, progress=True)) is runs
    with pytest.raises(DatasetError, match=r"another config \(steps: 40 in the dataset, 50 requested\).*--append"):
        reconcile(tmp_path, runs, 9, fake_config(tmp_path, steps=50))
    with pytest.raises(DatasetError, match=r"config \(explore: True in the dataset, False requested; controller"):
        reconcile(tmp_path, runs, 9, fake_config(tmp_path, explore=False))
    with pytest.raises(DatasetError, match="holds 3 episodes per variant of this config, 4 requested"):
        reconcile(tmp_path, runs, 9, fake_config(tmp_path, episodes=4))
    grown = reconcile(tmp_path, runs, 9, fake_config(tmp_path, episodes=4, append=True))
    assert len(grown) == 1 and grown[0]["num_episodes"] == 12
    more = reconcile(tmp_path, runs, 9, fake_config(tmp_path, steps=50, append=True))
    assert len(more) == 2 and more[1]["config"]["steps"] == 50
    with pytest.raises(DatasetError, match="incomplete"):
        reconcile(tmp_path, runs, 5, fake_config(tmp_path, steps=50, append=True))
    # The appended run's episodes get fresh seeds: each variant's count goes on.
    tasks = plan_episodes(more)
    assert len({t.seed for t in tasks}) == len(tasks) == 18


def test_cue_delays_reach_the_cue_episodes_and_the_stored_config_and_need_a_cue_variant(tmp_path):
    from robot.cue import CueDelayConfig

    short = CueDelayConfig(delays_steps=(10, 25))
    runs = _runs(tmp_path, variants="base,cue_delay", episodes=1, cue=short)
    assert runs[0]["config"]["cue"]["delays_steps"] == [10, 25]
    tasks = plan_episodes(runs)
    assert [t.cue for t in tasks] == [None, short]
    default = plan_episodes(_runs(tmp_path, variants="cue_delay", episodes=1))
    assert default[0].cue == CueDelayConfig()
    assert "cue" not in new_run(fake_config(tmp_path, variants="base"))["config"]
    with pytest.raises(ValueError, match="no cue_delay variant"):
        fake_config(tmp_path, variants="base", cue=short)


def test_a_short_delay_cue_env_lays_only_those_delays():
    from envs.line_tracer import LineTracerEnv
    from robot.cue import CueDelayConfig

    env = LineTracerEnv(track="cue_delay", cue={"delays_steps": [10, 25]})
    try:
        env.reset(seed=0, options={"track_seed": 3})
        delays = {m.delay_steps for m in env.track.marks}
        assert delays == {10, 25}
    finally:
        env.close()
    with pytest.raises(ValueError, match="cue must be"):
        LineTracerEnv(track="cue_delay", cue=CueDelayConfig)
