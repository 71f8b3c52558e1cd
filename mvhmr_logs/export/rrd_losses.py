"""The TTA loss rows of run.rrd: per-step curves on the ``tta_step`` timeline, final values on
``frame``, and the per-step curves again as a 2D plot on ``frame`` (``CURVE_ROOT``), so the curves of
the frame set under the cursor show in the default blueprint without switching timelines."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr

from mvhmr_logs.export.rrd_style import term_color

# The per-frame loss plot: entity root, the log10 range shown, plot units per decade and of the x axis
# (any number of steps), the gap between people's plots.
CURVE_ROOT = "tta/loss_curve"
CURVE_DECADES = (-4, 2)
CURVE_DECADE_UNITS = 25.0
CURVE_WIDTH = 400.0
CURVE_GAP = 50.0
CURVE_LEGEND_X = 70.0  # the legend's distance right of the plot
CURVE_TICK_X = 16.0  # the decades' labels, inside the plot (the view's bounds do not count text)
CURVE_LEGEND_COLUMNS, CURVE_LEGEND_COLUMN = 2, 170.0  # its columns, and their spacing


def log_step_series(
    rec: rr.RecordingStream, frame_index: int, person_id: int, terms: Sequence[str], values: np.ndarray
) -> None:
    """One frame set's per-step losses on ``tta_step``: one entity per frame set, so that each frame's
    curve stays its own line."""
    entity = f"tta/loss/person_{person_id}/frame_{frame_index:06d}"
    rec.log(entity, rr.SeriesLines(names=terms), static=True)
    steps = np.arange(values.shape[0])
    rec.send_columns(
        entity,
        indexes=[rr.TimeColumn("tta_step", sequence=steps)],
        columns=rr.Scalars.columns(scalars=values),
    )


def log_frame_losses(
    rec: rr.RecordingStream,
    frame_index: int,
    person_id: int,
    terms: Sequence[str],
    values: np.ndarray,
    axes_logged: set[int],
) -> None:
    """At the current ``frame``: the final losses and the per-step plot; the plot's axes once per
    person in the part (``axes_logged``, updated)."""
    for t, v in zip(terms, values[-1], strict=True):
        rec.log(f"tta/loss_final/person_{person_id}/{t}", rr.Scalars(float(v)))
    _log_curves(rec, frame_index, person_id, terms, values)
    if person_id not in axes_logged:  # the axes once per part, static
        _log_axes(rec, person_id)
        axes_logged.add(person_id)


def _plot_top(person_id: int) -> float:
    """The plot's top edge: each person's plot sits below the previous person's."""
    lo, hi = CURVE_DECADES
    return person_id * (CURVE_DECADE_UNITS * (hi - lo) + CURVE_GAP)


def _plot_y(v: np.ndarray, top: float) -> np.ndarray:
    """Plot y of loss values ``v``: log10, up is larger, clamped to ``CURVE_DECADES``."""
    lo, hi = CURVE_DECADES
    return top + CURVE_DECADE_UNITS * (hi - np.log10(np.clip(v, 10.0**lo, 10.0**hi)))


def _log_curves(
    rec: rr.RecordingStream, frame_index: int, person_id: int, terms: Sequence[str], values: np.ndarray
) -> None:
    """This frame set's per-step curves as a 2D plot (``CURVE_ROOT``): x the step, y ``_plot_y``; a term
    that is 0 at every step is left out; a legend (term, final value) beside it ordered as the curves
    end, and a title."""
    base = f"{CURVE_ROOT}/person_{person_id}"
    lo, hi = CURVE_DECADES
    height = CURVE_DECADE_UNITS * (hi - lo)
    top = _plot_top(person_id)
    steps = values.shape[0]
    x = CURVE_WIDTH * np.arange(steps) / max(steps - 1, 1)
    shown = [k for k in range(len(terms)) if np.any(values[:, k] > 0)]
    shown.sort(key=lambda k: -values[-1, k])  # the legend from the top, as the curves end
    colors = [term_color(terms[k]) for k in shown]
    rec.log(
        f"{base}/curves",
        rr.LineStrips2D(
            [np.c_[x, _plot_y(values[:, k], top)] for k in shown],
            labels=[terms[k] for k in shown],
            colors=colors,
            radii=rr.Radius.ui_points(1.5),
            show_labels=False,
        ),
    )
    per_column = max(1, -(-len(shown) // CURVE_LEGEND_COLUMNS))
    rec.log(
        f"{base}/legend",
        rr.Points2D(
            [
                [
                    CURVE_WIDTH + CURVE_LEGEND_X + CURVE_LEGEND_COLUMN * (i // per_column),
                    top + height * (i % per_column + 0.5) / per_column,
                ]
                for i in range(len(shown))
            ],
            labels=[f"{terms[k]} {values[-1, k]:.2g}" for k in shown],
            colors=colors,
            radii=rr.Radius.ui_points(4.0),
            show_labels=True,
        ),
    )
    rec.log(
        f"{base}/title",
        rr.Points2D(
            [[CURVE_WIDTH / 2, top - 0.9 * CURVE_DECADE_UNITS]],
            labels=[f"person {person_id}, frame set {frame_index}"],
            radii=0.0,
            show_labels=True,
        ),
    )


def _log_axes(rec: rr.RecordingStream, person_id: int) -> None:
    """The static rows of ``person_id``'s plot: its axes, the decades' grid lines and labels, and its
    bounds."""
    base = f"{CURVE_ROOT}/person_{person_id}"
    lo, hi = CURVE_DECADES
    top = _plot_top(person_id)
    decades = np.arange(lo, hi + 1)
    ticks = _plot_y(10.0 ** decades.astype(np.float64), top)
    y_hi, y_lo = _plot_y(10.0**hi, top), _plot_y(10.0**lo, top)
    rec.log(
        f"{base}/axes",
        rr.LineStrips2D(
            [[[0.0, y_hi], [0.0, y_lo], [CURVE_WIDTH, y_lo]]]
            + [[[-4.0, t], [CURVE_WIDTH, t]] for t in ticks],
            colors=[(200, 200, 200)] + [(90, 90, 90)] * len(ticks),
            radii=rr.Radius.ui_points(0.5),
        ),
        static=True,
    )
    # an invisible line over the plot to the legend's far side: the view fits its bounds to the
    # geometry, not to the labels' text
    right = CURVE_WIDTH + CURVE_LEGEND_X + CURVE_LEGEND_COLUMN * CURVE_LEGEND_COLUMNS
    edge = top - CURVE_GAP / 2
    rec.log(
        f"{base}/bounds",
        rr.LineStrips2D([[[0.0, edge], [right, edge]]], colors=[(0, 0, 0, 0)]),
        static=True,
    )
    labelled = decades % 2 == hi % 2  # every other decade: the labels keep apart
    rec.log(
        f"{base}/ticks",
        rr.Points2D(
            np.c_[np.full(int(labelled.sum()), CURVE_TICK_X), ticks[labelled]],
            labels=[f"1e{d}" for d in decades[labelled]],
            radii=0.0,
            show_labels=True,
        ),
        static=True,
    )
