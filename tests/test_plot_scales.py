"""``of2 plot`` of several recordings: one y-scale per row, plain tick labels, legends off the data.

Two real in-process trials (OF² and the factory PID, 0.5 s each) are recorded to MCAP, read
back, and drawn with the figure code ``of2 plot`` uses; the Figure is inspected after a draw.
"""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from of2 import recording
from of2tools.cli import app
from of2tools.report.build import draw_joint_figure
from of2tools.run.inprocess import run_inprocess
from of2tools.run.trial import TrialSpec

runner = CliRunner()
E0, E1, W1 = 2, 3, 5


@pytest.fixture(scope="module")
def recs(tmp_path_factory):
    d = tmp_path_factory.mktemp("plotscale")
    paths = {}
    for c in ("of2", "pid"):
        paths[c] = d / f"{c}.mcap"
        run_inprocess(TrialSpec(controller=c, duration=0.5), record=paths[c])
    return paths


def _figure(recs, **kw):
    import matplotlib

    matplotlib.use("Agg")
    trials = {c: recording.read_trial(p) for c, p in recs.items()}
    fig = draw_joint_figure(trials, "t", joints=[E0, E1, W1], **kw)
    fig.canvas.draw()
    return fig


def test_rows_share_their_y_scale_and_ticks_carry_no_offset(recs):
    import matplotlib.pyplot as plt

    fig = _figure(recs)
    try:
        axes = np.array(fig.axes).reshape(6, 2)
        # OF²'s wrist swings ~100× the PID's: on their own scales they would look alike
        own = _figure(recs, share_y=False)
        assert own.axes[8].get_ylim() != own.axes[9].get_ylim()
        for row in axes:
            assert row[0].get_ylim() == row[1].get_ylim()
        for ax in [*axes.flat, *own.axes]:  # e0 sits at 3.05 rad: an offset would print "+3.05" above it
            assert ax.yaxis.get_offset_text().get_text() == "", (ax.get_ylabel(), ax.yaxis.get_offset_text())
        renderer = fig.canvas.get_renderer()
        legends = [ax.get_legend() for ax in axes.flat if ax.get_legend() is not None]
        assert legends, "no legend drawn"
        for leg in legends:
            box = leg.get_window_extent(renderer)
            for ax in axes.flat:
                assert not box.overlaps(ax.get_window_extent(renderer)), "a legend covers a plot's data"
    finally:
        plt.close("all")


def test_plot_command_draws_shared_or_own_scales(recs, tmp_path):
    for scale in ("shared", "own"):
        out = tmp_path / f"{scale}.png"
        res = runner.invoke(app, ["plot", str(recs["of2"]), str(recs["pid"]), "--joints", "e0,e1,w1",
                                  "--y-scale", scale, "--out", str(out)])
        assert res.exit_code == 0, res.output
        assert out.stat().st_size > 20_000
    assert (tmp_path / "shared.png").read_bytes() != (tmp_path / "own.png").read_bytes()
