"""Regenerate docs/tracks.png: the built-in tracks, a driven path with the camera footprint, and
camera frames along it. Run: python docs/make_picture.py"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from robot import LineFollower, Simulator, make_track  # noqa: E402
from robot.tracks import VARIANT_REGION  # noqa: E402


def main() -> None:
    fig = plt.figure(figsize=(12, 6.5))
    ax = fig.add_axes([0.04, 0.38, 0.6, 0.58])
    for name, colour in [("base", "k"), ("variant1", "tab:blue"), ("variant2", "tab:orange"), ("variant3", "tab:green")]:
        pts = make_track(name).lines[0].vertices_m
        ax.plot(pts[:, 0], pts[:, 1], colour, lw=2 if name == "base" else 1.2, label=name)
    (x0, x1), (y0, y1) = VARIANT_REGION.x_range_m, VARIANT_REGION.y_range_m
    ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="--", color="gray"))
    ax.plot([0], [0.5], "r*", ms=12, label="(0, 0.5)")
    ax.set_aspect("equal")
    ax.set_title("base track and its three variants (they differ only in the dashed region)")
    ax.legend(loc="lower left", fontsize=8, ncol=3)
    ax2 = fig.add_axes([0.68, 0.55, 0.3, 0.4])
    junction = make_track("junction")
    for line in junction.lines:
        pts = line.vertices_m
        ax2.plot(pts[:, 0], pts[:, 1], lw=1.5, label=line.name)
    ax2.set_aspect("equal")
    ax2.set_title("junction: two passing loops")
    ax2.legend(fontsize=7)
    ax3 = fig.add_axes([0.68, 0.08, 0.3, 0.4])
    rand = make_track("random", seed=4)
    pts = rand.lines[0].vertices_m
    ax3.plot(pts[:, 0], pts[:, 1], "k:" if rand.lines[0].dash_m else "k")
    ax3.set_aspect("equal")
    ax3.set_title("random (seed 4)")

    sim = Simulator(make_track("base"))
    ctl = LineFollower(seed=0)
    frames = []
    for k in range(700):
        obs = sim.observe()
        if k >= 460 and k % 20 == 0 and len(frames) < 8:
            frames.append((k, obs.image))
        sim.step(ctl.act(obs.image, obs.line_sensors))
    sim.close()
    for i, (k, image) in enumerate(frames):
        axf = fig.add_axes([0.04 + i * 0.078, 0.06, 0.07, 0.2])
        axf.imshow(image, cmap="gray_r", vmin=0, vmax=1, interpolation="nearest")
        axf.set_xticks([])
        axf.set_yticks([])
        axf.set_title(f"t={k * 0.02:.1f}s", fontsize=8)
    fig.text(0.04, 0.29, "8x12 camera frames entering the right-hand curve (row 0 = far edge)", fontsize=9)
    out = Path(__file__).with_name("tracks.png")
    fig.savefig(out, dpi=90)
    print(out)


if __name__ == "__main__":
    main()
