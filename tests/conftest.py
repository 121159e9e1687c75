
import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

#: The slow tests' longest files (minutes each on two cores), first. pytest-xdist hands files to
#: its workers in collection order, so these start at once and the short ones fill in after
#: them; in the order of the paths they came last and the slow step waited for them.
LONGEST_FIRST = ("tests/study/test_convergence.py", "tests/engine/test_jit.py", "tests/runs/test_conventions.py",
                 "tests/study/test_study.py", "tests/drivers/test_quasistatic.py", "tests/study/test_docs_tables.py")


def pytest_collection_modifyitems(config, items):
    expr = config.getoption("markexpr") or ""
    if "slow" not in expr or "not slow" in expr:
        return
    rank = {path: k for k, path in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::")[0], len(rank)))


@pytest.fixture(scope="session")
def tissue200():
    import vertexflow as vf

    return vf.sphere_tissue(200, seed=1)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def client():
    """A Dask LocalCluster of two single-threaded worker processes, shared by the sweep tests."""
    distributed = pytest.importorskip("distributed")
    from vertexflow.study.sweep import local_cluster

    cluster = local_cluster(2, dashboard=False, silence_logs=50)
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()
