
import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")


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
