"""`linetracer-train --data PATH --out RUN_DIR --steps N --seed S [...]`: train a predictor."""

from __future__ import annotations

import logging

from commandline import run_command
from train.config import TrainConfig
from train.trainer import run

PROG = "linetracer-train"


def main(argv: list[str] | None = None) -> int:
    # TrainingError (a diverged loss) is a RuntimeError: exit 1.
    return run_command(PROG, TrainConfig, argv, _train)


def _train(cfg: TrainConfig) -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    result = run(cfg)
    print(f"{cfg.model}: step {result.step}, train loss {result.train_loss:.5f}, val loss {result.val_loss:.5f}, "
          f"val next-frame MSE {result.val_frame_mse:.5f}, {result.sequences_per_s:.0f} sequences/s")
    print(f"checkpoint: {result.checkpoint}")


if __name__ == "__main__":
    raise SystemExit(main())
