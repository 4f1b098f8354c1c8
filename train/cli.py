"""`linetracer-train --data PATH --out RUN_DIR --steps N --seed S [...]`: train a predictor."""

from __future__ import annotations

import logging
import sys

import tyro

from train.config import TrainConfig
from train.trainer import TrainingError, run


def main(argv: list[str] | None = None) -> int:
    cfg = tyro.cli(TrainConfig, args=argv, description=TrainConfig.__doc__)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        result = run(cfg)
    except (ValueError, TrainingError, FileNotFoundError) as err:
        print(f"linetracer-train: {err}", file=sys.stderr)
        return 2
    print(f"{cfg.model}: step {result.step}, train loss {result.train_loss:.5f}, val loss {result.val_loss:.5f}, "
          f"val next-frame MSE {result.val_frame_mse:.5f}, {result.sequences_per_s:.0f} sequences/s")
    print(f"checkpoint: {result.checkpoint}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
