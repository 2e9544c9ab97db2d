"""results.png: one panel per loss and metric, missing values drawn as gaps."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.axes

from yolopc.viz.plots import panel_title, plot_results

CSV = """epoch,train/box,train/loss,box_AP50,APK,NME,grad/total
0,0.10,1.50,0.0,-1,-1,4000
1,0.08,1.20,0.2,35.0,0.31,900
2,0.07,1.00,,40.0,0.28,300
"""


def test_panel_titles_name_losses_once():
    assert panel_title("train/loss") == "loss"
    assert panel_title("train/box") == "box loss"
    assert panel_title("APK") == "APK"
    assert panel_title("grad/total").startswith("gradient norm")


def test_missing_values_and_minus_one_are_gaps_not_points(tmp_path: Path, monkeypatch):
    drawn: dict[str, list[float]] = {}
    original_plot = matplotlib.axes.Axes.plot
    original_title = matplotlib.axes.Axes.set_title

    def plot(self, x, y, *args, **kwargs):
        self._values = list(y)
        return original_plot(self, x, y, *args, **kwargs)

    def set_title(self, title, *args, **kwargs):
        drawn[title] = self._values
        return original_title(self, title, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", plot)
    monkeypatch.setattr(matplotlib.axes.Axes, "set_title", set_title)
    (tmp_path / "results.csv").write_text(CSV)
    out = plot_results(tmp_path / "results.csv", tmp_path / "results.png")
    assert out is not None and out.stat().st_size > 0
    assert set(drawn) == {"box loss", "loss", "box_AP50", "APK", "NME",
                          "gradient norm (before clipping)"}
    assert math.isnan(drawn["APK"][0]) and drawn["APK"][1:] == [35.0, 40.0]
    assert math.isnan(drawn["NME"][0]) and drawn["NME"][1] == 0.31
    assert drawn["box_AP50"][:2] == [0.0, 0.2] and math.isnan(drawn["box_AP50"][2])
    assert drawn["loss"] == [1.5, 1.2, 1.0]
