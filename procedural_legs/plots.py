"""Pictures of a walk: the gait diagram (footfall chart), a time plot, a contact sheet of rendered frames.

matplotlib belongs to the development environment (requirements/dev.txt), not to the add-on's run
time: it is imported inside each function, never when the add-on loads, and the figures are drawn with
the Agg canvas (no display, no pyplot global state).

Inputs are plain numpy arrays, so the plots work from any walk: ``procedural_legs.core.metrics`` output
or states from the live preview.
"""

from __future__ import annotations

import numpy as np

STANCE_COLOR = "#1f3b5a"
SWING_COLOR = "#f2f2f2"


def _figure(width, height, dpi=120):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height), dpi=dpi, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _runs(values):
    """(start, length) of each run of True in the 1-D bool array ``values``."""
    v = np.concatenate([[False], np.asarray(values, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(v.astype(np.int8)))
    starts, ends = edges[::2], edges[1::2]
    return list(zip(starts.tolist(), (ends - starts).tolist(), strict=True))


def _gait_bars(axes, contacts, frames, names):
    """One gait diagram on ``axes``: a row per leg (first on top), a dark bar for every frame on the ground."""
    count, legs = contacts.shape
    width = float(np.median(np.diff(frames))) if count > 1 else 1.0
    for row in range(legs):
        y = legs - 1 - row  # first leg on top
        axes.broken_barh([(frames[0] - width / 2, count * width)], (y - 0.4, 0.8), facecolors=SWING_COLOR,
                         edgecolors="#bbbbbb", linewidth=0.5)
        bars = [(frames[start] - width / 2, length * width) for start, length in _runs(contacts[:, row])]
        axes.broken_barh(bars, (y - 0.4, 0.8), facecolors=STANCE_COLOR)
    axes.set_yticks(range(legs))
    axes.set_yticklabels(list(reversed(names)), fontsize=8 if legs <= 16 else 5)
    axes.set_ylim(-0.6, legs - 0.4)
    axes.set_xlim(frames[0] - width / 2, frames[-1] + width / 2)


def _stance_legend(figure):
    from matplotlib.patches import Patch

    figure.legend(handles=[Patch(facecolor=STANCE_COLOR, label="foot on the ground (stance)"),
                           Patch(facecolor=SWING_COLOR, edgecolor="#bbbbbb", label="foot in the air (swing)")],
                  loc="outside lower center", ncol=2, frameon=False, fontsize=9)


def gait_diagram(contacts, path, *, leg_names=None, frames=None, fps=None, title="Gait diagram"):
    """The standard footfall chart: one row per leg, a dark bar for every frame its foot is on the ground.

    ``contacts``: (F, L) bool, True = foot planted. ``frames``: (F,) frame numbers (default 0..F-1);
    ``fps`` adds a seconds axis on top. Writes a PNG to ``path`` and returns the path."""
    contacts = np.asarray(contacts, dtype=bool)
    count, legs = contacts.shape
    frames = np.arange(count) if frames is None else np.asarray(frames, dtype=np.float64)
    names = list(leg_names) if leg_names is not None else [f"leg {k + 1}" for k in range(legs)]
    height = min(12.0, 1.6 + 0.28 * legs)
    figure = _figure(9.0, height)
    axes = figure.add_subplot()
    _gait_bars(axes, contacts, frames, names)
    axes.set_xlabel("frame")
    axes.set_ylabel("leg")
    stance = contacts.mean() * 100 if contacts.size else 0.0
    axes.set_title(f"{title}  ({legs} legs, {count} frames, feet on the ground {stance:.0f}% of the time)")
    _stance_legend(figure)
    if fps:
        top = axes.secondary_xaxis("top", functions=(lambda f: f / fps, lambda s: s * fps))
        top.set_xlabel("time (s)")
    figure.savefig(path)
    return path


def footfall_patterns(patterns, path, *, title="Footfall patterns"):
    """Several gait diagrams over one gait cycle axis, stacked: ``patterns`` is a list of (name, leg names,
    contacts (S, L) bool over the cycle's S samples), e.g. a textbook gait's feet on the ground at each phase.
    Writes a PNG to ``path`` and returns the path."""
    figure = _figure(8.0, 0.9 + sum(0.35 + 0.25 * len(names) for _name, names, _c in patterns))
    grid = figure.subplots(len(patterns), 1, squeeze=False,
                           gridspec_kw={"height_ratios": [max(2, len(names)) for _n, names, _c in patterns]})
    for axes, (name, names, contacts) in zip(grid[:, 0], patterns, strict=True):
        contacts = np.asarray(contacts, dtype=bool)
        samples = len(contacts)
        _gait_bars(axes, contacts, np.arange(samples) / samples, list(names))
        axes.set_title(name, fontsize=9, loc="left")
        axes.tick_params(axis="x", labelsize=7)
    grid[-1, 0].set_xlabel("share of the gait cycle")
    figure.suptitle(title)
    _stance_legend(figure)
    figure.savefig(path)
    return path


def time_plot(airborne, stability, body_height, path, *, frames=None, legs=None, fps=None, ground_height=None,
              title="Walk over time"):
    """Three stacked plots over time: legs in the air, static stability margin, body height.

    ``airborne`` (F,) int, ``stability`` (F,) metres (negative: the body's centre is outside the support
    polygon; -inf with no foot down), ``body_height`` (F,) metres (world z). ``ground_height`` (F,), when
    given, is drawn under it (the ground right below the body). ``legs`` draws the all-legs line."""
    airborne = np.asarray(airborne, dtype=np.float64)
    stability = np.asarray(stability, dtype=np.float64)
    body_height = np.asarray(body_height, dtype=np.float64)
    count = len(airborne)
    frames = np.arange(count) if frames is None else np.asarray(frames, dtype=np.float64)
    x = frames / fps if fps else frames
    xlabel = "time (s)" if fps else "frame"
    figure = _figure(9.0, 6.5)
    top, middle, bottom = figure.subplots(3, 1, sharex=True)

    top.step(x, airborne, where="mid", color="#c0392b", label="legs in the air")
    if legs:
        top.axhline(legs, color="#555555", linestyle="--", linewidth=1, label=f"all {legs} legs")
    top.set_ylabel("legs in the air")
    top.set_ylim(-0.3, (legs or max(1.0, airborne.max(initial=1.0))) + 0.6)
    top.legend(loc="upper left", fontsize=8, ncol=2)

    shown = np.where(np.isfinite(stability), stability, np.nan) * 1000.0
    middle.plot(x, shown, color="#2471a3", label="stability margin")
    middle.axhline(0.0, color="#555555", linestyle="--", linewidth=1, label="edge of support polygon")
    middle.fill_between(x, shown, 0.0, where=np.nan_to_num(shown, nan=0.0) < 0, color="#c0392b", alpha=0.3,
                        label="unstable")
    middle.set_ylabel("margin (mm)")
    middle.legend(loc="upper left", fontsize=8, ncol=3)
    finite = shown[np.isfinite(shown)]
    if finite.size:
        middle.set_ylim(min(0.0, finite.min()) - 10.0, finite.max() * 1.25 + 10.0)

    bottom.plot(x, body_height, color="#1e8449", label="body (centre of the hips)")
    if ground_height is not None:
        ground = np.asarray(ground_height, dtype=np.float64)
        ground = np.where(np.isfinite(ground), ground, np.nan)
        bottom.plot(x, ground, color="#8e6e4e", linestyle="--", label="ground under the body")
        bottom.fill_between(x, ground, np.nanmin(ground) - 0.02 if np.isfinite(ground).any() else 0.0,
                            color="#8e6e4e", alpha=0.15)
    bottom.set_ylabel("height (m)")
    bottom.set_xlabel(xlabel)
    bottom.legend(loc="center right", fontsize=8, ncol=2)
    for axes in (top, middle, bottom):
        axes.grid(True, alpha=0.3)
    figure.suptitle(title)
    figure.savefig(path)
    return path


def contact_sheet(images, path, *, labels=None, columns=2, title=None):
    """Lay out PNG files ``images`` in a grid (with ``labels`` under each) and write it to ``path``."""
    import matplotlib.image as mpimg

    pictures = [mpimg.imread(str(image)) for image in images]
    if not pictures:
        raise ValueError("no images for the contact sheet")
    columns = max(1, min(columns, len(pictures)))
    rows = -(-len(pictures) // columns)
    h, w = pictures[0].shape[:2]
    figure = _figure(columns * w / 100.0, rows * (h / 100.0 + 0.3) + (0.4 if title else 0.0), dpi=100)
    grid = figure.subplots(rows, columns, squeeze=False)
    for index, axes in enumerate(grid.ravel()):
        axes.set_axis_off()
        if index < len(pictures):
            axes.imshow(pictures[index])
            if labels is not None:
                axes.set_title(labels[index], fontsize=9)
    if title:
        figure.suptitle(title)
    figure.savefig(path)
    return path


def png_size(path):
    """(width, height) of a PNG file from its header; raises ValueError when it is not a PNG."""
    with open(path, "rb") as handle:
        head = handle.read(24)
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ValueError(f"{path} is not a PNG file")
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
