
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
