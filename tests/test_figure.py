"""The encounter figure (issue 30): each aircraft named on both maps, one unit of distance (km), and
the delay between a command issued and in effect shown."""
from __future__ import annotations

import matplotlib.pyplot as plt

from daa.plots import run_figure_axes
from daa.runner import run_inprocess
from world.grid import paper_encounter


def test_the_figure_names_each_aircraft_uses_km_and_shows_the_delay():
    res = run_inprocess(paper_encounter(90, 120, "partial", delay="slow", duration=200.0, t_cpa=150.0))
    fig = run_figure_axes(res)
    try:
        maps, commands, separation = fig.axes[:2], fig.axes[2], fig.axes[3]
        for ax in maps:
            assert [t.get_text() for t in ax.get_legend().get_texts()] == ["AC1 (unequipped)", "AC2 (mpc)"]
            assert "km" in ax.get_xlabel() and "km" in ax.get_ylabel()
        assert "km" in separation.get_ylabel() and "NM" not in separation.get_ylabel()
        labels = [t.get_text() for t in commands.get_legend().get_texts()]
        d = res.delays_s[2]
        assert f"AC2 in effect (delay {d:g} s)" in labels and "AC2 issued" in labels
        assert "closest approach" in maps[1].get_title() and "km" in maps[1].get_title()
    finally:
        plt.close(fig)
