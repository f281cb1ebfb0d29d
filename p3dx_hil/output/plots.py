"""The figure of a recorded run, in the manner of the paper's Fig. 3, drawn from its ticks.csv; and the
figure of a training, in the manner of its Fig. 2.

Run panels: trajectories of every robot with the reference, minimum separation, separation error,
x and y velocities, headings; time panels mark where the reference changes phase (straight -> circle).
Drawn with matplotlib's Agg canvas (no display, no pyplot state).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import LogFormatter, MaxNLocator, NullLocator

from drivers.errors import InputError
from p3dx_hil.record import FIGURE_PNG, TICKS_CSV, cause
from p3dx_hil.record.ticks import RunTrace, read_ticks, robot_column

if TYPE_CHECKING:  # the run figure must not import the training (and scipy with it)
    from controllers.training import TrainingResult

FIGSIZE_IN, DPI = (15.0, 8.4), 100  # 1500 x 840 px
def plot_run(run_dir: str | Path, out_png: str | Path | None = None,
             warn: Callable[[str], None] | None = None) -> Path:
    """Draw RUN_DIR/ticks.csv to a PNG (default RUN_DIR/formation.png) and return its path."""
    run_dir = Path(run_dir)
    trace = read_ticks(run_dir / TICKS_CSV, warn)
    out = Path(out_png) if out_png is not None else run_dir / FIGURE_PNG
    figure = draw(trace, title=f"{run_dir.name}" + (f": {trace.stop_reason}" if trace.stop_reason else ""))
    try:
        figure.savefig(out, dpi=DPI)
    except OSError as exc:  # a full disk, a read-only folder: one line
        raise InputError(f"{out}: figure not written: {cause(exc, out)}") from None
    return out


def draw(trace: RunTrace, title: str = "") -> Figure:
    figure = Figure(figsize=FIGSIZE_IN, dpi=DPI, layout="constrained")
    axes = figure.subplots(2, 3)
    t = trace["t"]
    paths = axes[0, 0]
    paths.plot(trace["ref_x"], trace["ref_y"], "k--", linewidth=1, label="reference")
    for name in trace.robots:
        x, y = trace.robot(name, "x"), trace.robot(name, "y")
        (line,) = paths.plot(x, y, label=name)
        paths.plot(x[:1], y[:1], "o", color=line.get_color())
        paths.plot(x[-1:], y[-1:], "s", color=line.get_color())
        true_x, true_y = trace.known(robot_column(name, "true_x")), trace.known(robot_column(name, "true_y"))
        if true_x is not None and true_y is not None:
            paths.plot(true_x, true_y, ":", color=line.get_color(), label=f"{name} true")
    paths.set(title="(a) trajectories (o start, \u25a1 end)", xlabel="x [m]", ylabel="y [m]")
    paths.set_aspect("equal", adjustable="datalim")
    paths.legend(fontsize="small")
    _time_panel(axes[0, 1], t, {"min separation": trace["min_separation"]}, "(b) minimum separation", "[m]")
    errors = {"separation error": trace["separation_error"] * 100}
    true_error = trace.known("true_separation_error")
    if true_error is not None:  # a simulated run: what the formation really did, and each odometry's drift
        errors["true separation error"] = true_error * 100
        errors.update({f"{n} odometry drift": d * 100 for n in trace.robots
                       if (d := trace.known(robot_column(n, "drift"))) is not None})
    _time_panel(axes[0, 2], t, errors, "(c) separation error" + (", true and drift" if true_error is not None else ""),
                "[cm]")
    heading = {n: trace.robot(n, "theta") for n in trace.robots}
    speed = {n: trace.robot(n, "v") for n in trace.robots}
    _time_panel(axes[1, 0], t, {n: speed[n] * np.cos(heading[n]) for n in trace.robots},
                "(d) x velocity", "[m/s]")
    _time_panel(axes[1, 1], t, {n: speed[n] * np.sin(heading[n]) for n in trace.robots},
                "(e) y velocity", "[m/s]")
    _time_panel(axes[1, 2], t, {n: np.degrees(np.unwrap(heading[n])) for n in trace.robots},
                "(f) heading", "[deg]")
    for ax in axes[0, 1:].tolist() + axes[1].tolist():
        _mark_phases(ax, t, trace.phases)
    if title:
        figure.suptitle(title)
    return figure


def _time_panel(ax, t: np.ndarray, series: dict[str, np.ndarray], title: str, unit: str) -> None:
    for label, values in series.items():
        ax.plot(t, np.where(np.isfinite(values), values, np.nan), label=label)
    ax.set(title=title, xlabel="t [s]", ylabel=unit)
    ax.grid(True, alpha=0.3)
    if len(series) > 1:
        ax.legend(fontsize="small")


def _mark_phases(ax, t: np.ndarray, phases: tuple[str, ...]) -> None:
    """A dotted line and the new phase's name wherever the reference changes phase."""
    for i in range(1, len(phases)):
        if phases[i] != phases[i - 1] and math.isfinite(t[i]):
            ax.axvline(t[i], color="grey", linestyle=":", linewidth=1)
            ax.text(t[i], 1.0, f" {phases[i]}", transform=ax.get_xaxis_transform(), va="top", fontsize="small",
                    color="grey")


def plot_training(result: TrainingResult, path: str | Path) -> None:
    """A training's figure (the paper's Fig. 2): last episode's paths, weight sums, weight disagreement, cost."""
    # Drawn once per `train`, so what matplotlib does the first time counts: fixed margins, not a layout engine
    # (measuring the text to place the panels doubles the drawing time), titles at a fixed height (not placed
    # clear of the tick labels, which measures them all), and the log axis labelled in plain text (its default
    # labels are mathtext, whose parser takes a tenth of a second to build); five ticks an axis and no minor ones
    # (each tick is a few artists to make and draw), legends where they go (`best` tries every place against
    # every point), and the PNG written with fast compression.
    figure = Figure(figsize=(11, 8), dpi=DPI)
    figure.subplots_adjust(left=0.06, right=0.98, bottom=0.07, top=0.92, wspace=0.18, hspace=0.3)
    axes = figure.subplots(2, 2)
    history = result.history
    ax = axes[0, 0]
    for i in range(result.positions.shape[1]):
        ax.plot(result.positions[:, i, 0], result.positions[:, i, 1], label=f"robot {i + 1}")
    ax.plot(result.reference[:, 0], result.reference[:, 1], "k--", label="reference")
    ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal")
    ax.legend(fontsize=8, loc="lower right")
    axes[0, 1].plot(history.actor_sum)
    ax = axes[1, 0]
    ax.semilogy(np.maximum(history.actor_disagreement, 1e-17), label="actor")
    ax.semilogy(np.maximum(history.critic_disagreement, 1e-17), label="critic")
    ax.yaxis.set_major_formatter(LogFormatter())
    ax.yaxis.set_minor_locator(NullLocator())
    ax.legend(fontsize=8, loc="upper right")
    axes[1, 1].plot(history.cost_ratio)
    titles = ("last episode", "sum of actor weights per agent", "inter-agent weight difference max |W_i - W_j|",
              "cost ratio to centralised LQR")
    for ax, title in zip(axes.flat, titles, strict=True):
        ax.set_title(title, y=1.0, pad=6)
        ax.xaxis.set_major_locator(MaxNLocator(5))
        if ax is not axes[1, 0]:
            ax.yaxis.set_major_locator(MaxNLocator(5))
    for ax in axes.flat[1:]:
        ax.set_xlabel("episode")
    figure.suptitle(f"{result.config.scenario}: k_q={result.gains[0]:.3f}, k_p={result.gains[1]:.3f}")
    figure.savefig(path, pil_kwargs={"compress_level": 1})
