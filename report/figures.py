"""The report's matplotlib figures: each function draws one PNG and returns its file name."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on CI or a headless machine
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from robot import make_track  # noqa: E402

DPI = 110


def _save(fig, out_dir: Path, name: str) -> str:
    out_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_dir / name, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return name


def image_strip(out_dir: Path, name: str, rows: list[tuple[str, np.ndarray]], times_s: list[float],
                title: str, vmax: float | None = 1.0) -> str:
    """rows: (label, (K, h, w) images) drawn as a grid, one column per time."""
    k = len(times_s)
    fig, axes = plt.subplots(len(rows), k, figsize=(1.1 * k, 0.95 * len(rows) + 0.4), squeeze=False)
    for r, (label, images) in enumerate(rows):
        top = vmax if vmax is not None else max(float(np.abs(images).max()), 1e-9)
        for c in range(k):
            ax = axes[r, c]
            ax.imshow(images[c], cmap="gray", vmin=0.0, vmax=top, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if c == 0:
                ax.set_ylabel(label, rotation=0, ha="right", va="center", fontsize=8)
            if r == 0:
                ax.set_title(f"{times_s[c]:.1f} s", fontsize=7)
    fig.suptitle(title, fontsize=9)
    return _save(fig, out_dir, name)


def trajectories(out_dir: Path, name: str, paths: dict[str, list[np.ndarray]], region: tuple[float, ...],
                 mark: tuple[float, float]) -> str:
    """The driven (x, y) paths per variant over its track's lines, whole and zoomed on `region`."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, zoom in zip(axes, (False, True)):
        for i, (variant, runs) in enumerate(paths.items()):
            color = colors[i % len(colors)]
            for line in make_track(variant).lines:
                v = line.vertices_m
                ax.plot(v[:, 0], v[:, 1], color=color, lw=6, alpha=0.15, solid_capstyle="round")
            for j, xy in enumerate(runs):
                ax.plot(xy[:, 0], xy[:, 1], color=color, lw=1, label=variant if j == 0 else None)
        x0, x1, y0, y1 = region
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="--", color="k", lw=0.8))
        ax.plot(*mark, "k*", ms=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        if zoom:
            ax.set_xlim(x0 - 0.15, x1 + 0.15)
            ax.set_ylim(y0 - 0.15, y1 + 0.15)
            ax.set_title("the variant region x in [-2, -0.5], y in [1, 1.5]", fontsize=9)
        else:
            ax.set_title("driven paths (wide line: the track)", fontsize=9)
            ax.legend(fontsize=8, loc="lower right")
    return _save(fig, out_dir, name)


def bars(out_dir: Path, name: str, groups: dict[str, list[float]], errors: dict[str, list[float]] | None,
         labels: list[str], ylabel: str, title: str) -> str:
    """Grouped bars: one group per label, one bar per series in `groups`."""
    fig, ax = plt.subplots(figsize=(6.5, 3.2))
    width = 0.8 / max(len(groups), 1)
    x = np.arange(len(labels))
    for i, (series, values) in enumerate(groups.items()):
        err = None if errors is None else errors.get(series)
        ax.bar(x + (i - (len(groups) - 1) / 2) * width, values, width, yerr=err, capsize=3, label=series)
    ax.set_xticks(x, labels)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    return _save(fig, out_dir, name)


def attention_timeline(out_dir: Path, name: str, time_s: np.ndarray, attention: np.ndarray, actions: np.ndarray,
                       title: str) -> str:
    """(T, L, N) attention weights stacked per layer, above the (T, 2) wheel commands."""
    layers, units = attention.shape[1:]
    fig, axes = plt.subplots(layers + 1, 1, figsize=(9, 1.3 * (layers + 1) + 0.5), sharex=True)
    for l in range(layers):
        axes[l].stackplot(time_s, attention[:, l].T, labels=[f"unit {d + 1}" for d in range(units)], alpha=0.85)
        axes[l].set_ylim(0, 1)
        axes[l].set_ylabel(f"layer {l + 1}", fontsize=8)
    axes[0].legend(fontsize=7, loc="upper right", ncol=units)
    axes[-1].plot(time_s, actions[:, 0], label="left wheel")
    axes[-1].plot(time_s, actions[:, 1], label="right wheel")
    axes[-1].set_ylabel("rad/s", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    axes[-1].legend(fontsize=7, loc="upper right")
    fig.suptitle(title, fontsize=9)
    return _save(fig, out_dir, name)


def retention_curves(out_dir: Path, name: str, results: dict[str, dict], delays_s: list[float],
                     dotted: tuple[str, ...] = ("frame",)) -> str:
    """Probe accuracy against time since the context ended, one panel per "preset/kind" of `results`
    (report/retention.py): the mean over seeds per source (thin lines: each seed; dotted: the `dotted` sources,
    the inputs) and chance (dashed)."""
    panels = [k for k, r in results.items() if r["per_seed"]] or list(results)[:1]
    cols = 2
    rows = max((len(panels) + cols - 1) // cols, 1)
    fig, axes = plt.subplots(rows, cols, figsize=(11, 3.4 * rows), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, key in zip(axes.flat, panels):
        per_seed = results[key]["per_seed"]
        if not per_seed:
            ax.set_title(f"{key}: no drive long enough", fontsize=9)
            continue
        for i, source in enumerate(per_seed[0]["curves"]):
            curves = np.asarray([x["curves"][source] for x in per_seed])  # (seeds, delays)
            color = colors[i % len(colors)]
            style = ":" if source in dotted else "-." if source.startswith("LSTM") else "-"
            for c in curves:
                ax.plot(delays_s, c, color=color, lw=0.6, alpha=0.35, ls=style)
            ax.plot(delays_s, curves.mean(0), color=color, lw=1.8, ls=style, marker="o", ms=3, label=source)
        ax.axhline(float(np.mean([x["chance"] for x in per_seed])), color="k", ls="--", lw=0.8, label="chance")
        ax.axvline(0.0, color="0.5", lw=0.8)  # left of it the context is still in view (the positive control)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("time since leaving the variant region (s)")
        ax.set_ylabel("held-out probe accuracy")
        ax.set_title(key.replace("/", ": ") + " probe", fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.tight_layout()
    return _save(fig, out_dir, name)
