"""Figures (valid PNGs of the requested content) and markdown/CSV reports."""
import csv

import numpy as np
import pytest

from sasse import plots
from sasse.report import Report, markdown_table, write_csv

PNG = b"\x89PNG\r\n\x1a\n"


def _is_png(p):
    return p.is_file() and p.read_bytes()[:8] == PNG and p.stat().st_size > 2000


def test_every_figure_is_written(tmp_path):
    rng = np.random.default_rng(0)
    e = {"a": rng.random(50), "b": rng.random(50) * 2}
    T = np.c_[np.zeros((60, 4)), np.cumsum(rng.standard_normal((60, 3)), 0)]
    assert _is_png(plots.error_cdf(e, tmp_path / "cdf.png"))
    assert _is_png(plots.trajectory_topdown(T, {"m": T + 0.1}, tmp_path / "traj.png",
                                            sequences=np.repeat([0, 1], 30)))
    assert _is_png(plots.errors_along_sequence(e, e, tmp_path / "seq.png", boundaries=[25]))
    assert _is_png(plots.lines([1, 2, 3], {"t": [3, 2, 1]}, tmp_path / "l.png", "r", "m",
                               y2={"r": [1, 2, 3]}, top_axis=([1, 3], ["1 kB", "3 kB"], "bytes")))
    assert _is_png(plots.frontier({"x": ([1e3, 1e4], [0.5, 0.2]), "y": ([5e4], [0.1])}, tmp_path / "f.png"))
    assert _is_png(plots.boxes({"q": rng.random(30) + 1, "r": rng.random(30) + 2}, tmp_path / "b.png",
                               "µs"))


def test_topdown_axes_drop_the_axis_of_least_spread():
    rng = np.random.default_rng(0)
    c = np.c_[rng.normal(0, 2, 100), rng.normal(0, 0.1, 100), rng.normal(0, 3, 100)]
    assert plots.topdown_axes(c) == (0, 2)


def test_plot_errors_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match="nothing to plot"):
        plots.error_cdf({}, tmp_path / "x.png")
    with pytest.raises(ValueError, match="series 'a' is empty"):
        plots.boxes({"a": []}, tmp_path / "x.png", "s")
    with pytest.raises(ValueError, match="has 2 points but x has 3"):
        plots.lines([1, 2, 3], {"t": [1, 2]}, tmp_path / "x.png", "r", "m")
    with pytest.raises(ValueError, match=r"predictions 'm' have shape \(5, 7\); expected \(6, 7\)"):
        plots.trajectory_topdown(np.zeros((6, 7)), {"m": np.zeros((5, 7))}, tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_markdown_table_and_csv(tmp_path):
    rows = [{"method": "a", "median_t_m": 0.12345, "storage_bytes": 123456},
            {"method": "b", "median_t_m": float("nan"), "storage_bytes": 1}]
    md = markdown_table(rows)
    assert md.splitlines() == ["| method | median t (m) | storage (B) |", "|---|---:|---:|",
                               "| a | 0.123 | 123,456 |", "| b | – | 1 |"]
    p = write_csv(rows, tmp_path / "t.csv")
    with open(p) as f:
        back = list(csv.DictReader(f))
    assert back[0] == {"method": "a", "median_t_m": "0.12345", "storage_bytes": "123456"}


def test_report_links_images_relative(tmp_path):
    r = Report("demo")
    r.heading("results")
    r.table([{"method": "a", "median_t_m": 1.0}])
    r.image(tmp_path / "fig" / "cdf.png", "cdf", tmp_path)
    p = r.write(tmp_path / "report.md")
    text = p.read_text()
    assert text.startswith("# demo\n") and "![cdf](fig/cdf.png)" in text and "| a | 1.000 |" in text
    assert not (tmp_path / "report.md.tmp").exists()
