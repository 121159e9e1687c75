"""The collapse-tension figure quotes its slope rounded to its error and counts what it shows."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from vertexflow.drivers.collapse import Survey  # noqa: E402


def _survey():
    rng = np.random.default_rng(0)
    rows = []
    for run in ("a", "b"):
        for snap in (3, 7):
            for k in range(10):
                l = float(np.exp(rng.uniform(-3, 0)))
                rows.append({"bond": k, "length": l, "df": 0.2 * l**1.5, "run": run, "snapshot": snap,
                             "status": "collapsed" if k < 8 else "pre-empted"})
    return Survey(pd.DataFrame(rows), slope=1.486712, slope_err=0.143219)


def test_the_legend_rounds_the_slope_to_its_error_and_the_title_counts():
    ax = _survey().plot(n_cells=200, v=1e-3)
    (text,) = [t.get_text() for t in ax.get_legend().get_texts()]
    assert text.endswith("s = 1.49 ± 0.14") and "1.4867" not in text
    assert ax.get_title() == "N = 200, v = 0.001: 4 snapshots of 2 runs, 32 of 40 bonds collapsed"
    assert r"\sqrt{A_0}" in ax.get_xlabel() and r"K A_0^{3/2}" in ax.get_ylabel()
    plt.close(ax.figure)
    ax = _survey().plot()
    assert ax.get_title() == "4 snapshots of 2 runs, 32 of 40 bonds collapsed"
    plt.close(ax.figure)


def test_the_collapse_tension_of_one_network_rounds_its_slope_to_its_error():
    from vertexflow.drivers.collapse import CollapseResults, CollapseTension

    l = np.geomspace(0.05, 0.5, 8)
    table = pd.DataFrame({"bond": range(8), "length": l, "df": 0.2 * l**1.5, "status": "collapsed"})
    ct = object.__new__(CollapseTension)  # the figure needs only the results
    ct.results = CollapseResults(table, slope=1.486712, slope_err=0.0143219)
    ax = ct.plot()
    (text,) = [t.get_text() for t in ax.get_legend().get_texts()]
    assert text == "slope 1.487 ± 0.014"  # not two decimals whatever the error
    plt.close(ax.figure)
    ct.results = CollapseResults(table, slope=1.486712, slope_err=0.34)
    ax = ct.plot()
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["slope 1.5 ± 0.3"]
    assert r"\sqrt{A_0}" in ax.get_xlabel() and r"K A_0^{3/2}" in ax.get_ylabel()
    plt.close(ax.figure)
