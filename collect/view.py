"""`linetracer-viz PATH [--episode I] [--rerun SINK]`: one dataset episode in Rerun.

Frames, line sensors, measured and commanded wheel velocities, labels, the track and the driven path
in 2D, laid out by `viz.dataset_view.dataset_blueprint`. The default sink writes
`PATH.episode<I>.rrd` next to the dataset (for a URL, in the current directory; open it with
`rerun FILE`); `--rerun spawn` opens a viewer.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from collect import keys
from collect.dataset import open_dataset
from collect.store import is_url
from commandline import run_command
from collect.config import cue_config, family_config
from robot import CameraSpec, CarSpec, LineSensorSpec, make_track
from viz.dataset_view import dataset_blueprint, log_episode
from commandline import RerunFlag
from viz.sink import open_recording

PROG = "linetracer-viz"
LABEL_KEYS = (keys.LABEL_LINE, keys.LABEL_JUNCTION, keys.LABEL_AT_FORK, keys.LABEL_BRANCH_CHOICE,
              keys.LABEL_CROSS_TRACK, keys.LABEL_LINE_LOST)


@dataclass(frozen=True)
class ViewConfig:
    """Show one episode of a linetracer dataset in Rerun."""

    path: tyro.conf.Positional[str]
    """Dataset (zarr store) written by linetracer-collect."""
    episode: int = 0
    """Episode index (see linetracer-inspect for what each one is)."""
    rerun: RerunFlag = "file"
    """Rerun sink: file [PATH] (default PATH.episode<I>.rrd next to the dataset, or in the current directory
    for a URL), spawn, connect [ADDR]."""


def run(cfg: ViewConfig) -> Path | None:
    dataset = open_dataset(cfg.path)
    if not 0 <= cfg.episode < dataset.num_episodes:
        raise ValueError(f"--episode must be in 0..{dataset.num_episodes - 1}, got {cfg.episode}")
    info = dataset.episode_info(cfg.episode)
    ep = dataset.episode(cfg.episode)
    run_config = dataset.runs[info["run"]]["config"]
    # The track as it was recorded: a procedural family or cue layout of its run, the defaults otherwise.
    track = make_track(info["track"], seed=max(info["track_seed"], 0),
                       family=family_config(run_config["family"]) if "family" in run_config else None,
                       cue=cue_config(run_config["cue"]) if "cue" in run_config else None)
    camera, car = CameraSpec(), CarSpec()
    stem = str(cfg.path).rstrip("/")
    stem = stem.rsplit("/", 1)[-1] if is_url(stem) else stem  # a URL is no local directory to write beside
    default_path = Path(f"{stem}.episode{cfg.episode}.rrd")
    sink = open_recording(f"{PROG}", cfg.rerun, default_path if cfg.rerun.split()[0] == "file" else None,
                          dataset_blueprint(with_labels=True))
    try:
        log_episode(
            sink.stream,
            frames=ep[keys.IMAGE], line_sensors=ep[keys.LINE_SENSORS], wheel_velocity=ep[keys.WHEEL_VELOCITY],
            actions=ep[keys.ACTION], pose=ep[keys.POSE], timestamps=ep[keys.TIMESTAMP],
            track_lines=[line.vertices_m for line in track.lines],
            footprint_car=camera.footprint_car(camera.mount_m[2] + car.wheel_radius_m),
            labels={k.removeprefix("label."): np.asarray(ep[k]) for k in LABEL_KEYS if k in ep},
            sensors_car=LineSensorSpec().points_car(), steps=np.asarray(ep[keys.FRAME_INDEX]),
            line_width_m=track.width_m,
        )
    finally:
        sink.close()
    return sink.path


def main(argv: list[str] | None = None) -> int:
    return run_command(PROG, ViewConfig, argv, _view)


def _view(cfg: ViewConfig) -> None:
    written = run(cfg)
    if written is not None:
        print(f"wrote {written}; open it with: rerun {written}")


if __name__ == "__main__":
    raise SystemExit(main())
