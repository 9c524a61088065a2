"""The chapter-4 figures' curves (grainlab.plotting.oedometer): how a run's records are cut into
drawn pieces, checked against hand-made record sequences and the lines matplotlib was given."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402

from grainlab.plotting.oedometer import _pieces, plot_versus_stress  # noqa: E402


def _two_cycles():
    """initial, 2 loading stops, 2 unloading stops, then the same again (cycle 1)."""
    branch = ["initial", "loading", "loading", "unloading", "unloading"] + ["loading", "loading", "unloading", "unloading"]
    cycle = [0, 0, 0, 0, 0, 1, 1, 1, 1]
    sigma1 = [1e4, 3e4, 1e5, 3e4, 1e4, 3e4, 1e5, 3e4, 1e4]
    return {"branch": np.array(branch), "cycle": np.array(cycle, float), "sigma1": np.array(sigma1),
            "K0": np.arange(9, dtype=float)}


def test_a_repeated_cycle_is_cut_into_joined_pieces():
    pieces = _pieces(_two_cycles())
    assert [(list(i), d, c) for i, d, c in pieces] == [
        ([0, 1, 2], False, 0),       # first loading, from the initial state
        ([2, 3, 4], True, 0),        # unloading from the peak
        ([4, 5, 6], False, 1),       # reloading from where the unloading ended
        ([6, 7, 8], True, 1),
    ]


def test_a_loading_run_is_one_piece_and_older_summaries_without_cycles_still_draw():
    c = _two_cycles()
    loading = {k: v[:3] for k, v in c.items()}
    assert [(list(i), d) for i, d, _ in _pieces(loading)] == [([0, 1, 2], False)]
    del c["cycle"]
    assert [list(i) for i, _, _ in _pieces(c)] == [[0, 1, 2], [2, 3, 4], [4, 5, 6], [6, 7, 8]]


def test_the_drawn_lines_follow_the_pieces():
    import matplotlib.pyplot as plt

    def drawn(ax):   # the curves' lines, not the error bars' caps (markers only)
        return [line.get_ydata().tolist() for line in ax.get_lines() if line.get_linestyle() not in ("None", "")]

    fig, ax = plt.subplots()
    plot_versus_stress({"DHo": _two_cycles()}, "K0", "K0", ax)
    assert drawn(ax) == [[0, 1, 2], [2, 3, 4], [4, 5, 6], [6, 7, 8]]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["DHo"]   # one entry per state
    ax.clear()
    plot_versus_stress({"DHo": _two_cycles()}, "K0", "K0", ax, unloading=False)
    assert drawn(ax) == [[0, 1, 2], [4, 5, 6]]
    plt.close(fig)
