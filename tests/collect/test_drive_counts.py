"""One definition of laps and line losses (robot.laps, counted in the env's info): `linetracer-sim`'s drive
(envs.drive) and a recorded episode (collect.record, as a dataset stores it) run the one episode loop and count
the same drive alike; a dataset's line losses are the runs of its per-frame label."""

import dataclasses
import json

import numpy as np
import pytest

from collect import keys
from collect.config import NO_TRACK_SEED, EpisodeTask
from collect.record import record_episode
from robot import FamilyConfig, Track, make_track, procedural_track
from envs.drive import drive

STEPS = 3000


def _gappy_base() -> Track:
    """The base stadium dashed with 13 cm gaps, longer than the camera's 8 cm footprint: the camera goes
    blank at every gap (the sensors still see the line at most) and, at some, the line is lost."""
    base = make_track("base")
    lines = tuple(dataclasses.replace(line, dash_m=(0.3, 0.13)) for line in base.lines)
    return Track("gappy", lines, base.start_pose, main_line=base.main_line)


def _small_figure_eight() -> Track:
    """About 12 m: a lap crosses the line's other strand twice."""
    cfg = FamilyConfig(crossing_probability=1.0, forks=(0, 0), wiggle_probability=0.0, dash_probability=0.0,
                       loop_radius_m=(1.0, 1.0), width_m=(0.025, 0.025))
    return procedural_track(2, cfg)


def _junction() -> Track:
    """Passing loops: lap progress keeps counting on a branch beside the main line."""
    return make_track("junction")


@pytest.mark.parametrize("make", [_gappy_base, _small_figure_eight, _junction])
def test_sim_and_dataset_count_the_same_laps_and_losses(make, tmp_path):
    track, seed = make(), 3
    path = tmp_path / f"{track.name}.json"
    path.write_text(json.dumps(track.to_dict()))
    report = drive(str(path), STEPS, seed)
    task = EpisodeTask(episode_index=0, run=0, variant="drive", variant_episode=0, seed=seed, controller_seed=seed,
                       track_seed=NO_TRACK_SEED, steps=STEPS, start="default", explore=True,
                       lost_line_timeout_s=float("inf"), track_file=json.dumps(track.to_dict(), sort_keys=True))
    episode = record_episode(task)
    assert len(episode.data[keys.ACTION]) == STEPS  # not ended early: the same drive
    assert report.laps == episode.laps >= 1
    assert report.line_losses == episode.line_losses
    lost = episode.data[keys.LABEL_LINE_LOST]
    assert report.line_lost_steps == int(lost.sum())
    assert episode.line_losses == int(np.count_nonzero(np.diff(lost.astype(np.int8), prepend=0) == 1))
    if track.name == "gappy":
        assert report.line_losses > 0  # the line is lost at some gaps, not at every one the camera misses
        assert report.line_losses < track.line("main").length_m / 0.43
