import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


# ---------------------------------------------------------------------------------------
# Fake runs: an elastic rise to F_top(N, v) = F_c(N) + (v/A)^(1/beta), then a sawtooth of
# drops of sizes S (power law, cutoff 2 N^(d_f/2)) lasting 2 S^0.6, each reloaded at kappa v.
# ---------------------------------------------------------------------------------------
import numpy as np  # noqa: E402

FAKE = dict(tau=1.5, d_f=1.2, beta=1.6, A=1.0, theta=0.5, kappa=0.01, l_T1=0.002)


def make_fake_run(n_cells, v, seed, n_events=800, dt_rec=0.5, n_bond_samples=60):
    from vertexflow.analysis.synthetic import sample_power_law

    rng = np.random.default_rng(seed)
    kappa = FAKE["kappa"]
    F_c = 0.1 + 0.05 * n_cells ** (-0.4)
    top = F_c + (v / FAKE["A"]) ** (1 / FAKE["beta"])
    r = kappa * v
    S = sample_power_law(FAKE["tau"], n_events, 1.0, cutoff=2.0 * n_cells ** (FAKE["d_f"] / 2), rng=rng)
    dF = S * kappa / n_cells
    D = 2.0 * S**0.6
    tb, fb = [0.0, top / r], [0.0, top]
    ends = []
    for df, d in zip(dF, D):
        tb += [tb[-1] + d, tb[-1] + d + df / r]
        fb += [top - df, top]
        ends.append(tb[-2])
    t = np.arange(0.0, tb[-1], dt_rec)
    F = np.interp(t, tb, fb)
    ends = np.asarray(ends)
    pick = np.sort(rng.choice(len(ends), n_bond_samples, replace=False))
    n_bonds = 3 * (n_cells - 2)
    small = rng.random((n_bond_samples, n_bonds)) < 0.2
    gap = 0.1 * rng.random((n_bond_samples, n_bonds)) ** (1 / (1 + FAKE["theta"]))
    bl = np.where(small, gap, rng.uniform(0.1, 1.5, (n_bond_samples, n_bonds))).astype(np.float32)
    # two samples during the elastic rise, which the steady-state cut must drop
    bl = np.concatenate([np.full((2, n_bonds), 0.5, np.float32), bl])
    bt = np.concatenate([[1.0, 2.0], ends[pick]])
    return dict(n_cells=n_cells, v=v, kappa=kappa, time=t, F=F, vt=v * t, bond_lengths=bl,
                bond_time=bt, l_T1=FAKE["l_T1"], F_c=F_c)


@pytest.fixture(scope="session")
def fake_run_arrays():
    runs = []
    for i, n in enumerate((100, 200, 400)):
        for j, v in enumerate((0.001, 0.004, 0.016)):
            runs.append(make_fake_run(n, v, seed=10 * i + j))
    return runs
