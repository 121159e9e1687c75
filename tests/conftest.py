import os

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
os.environ.setdefault("NUMBA_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".numba_cache"))


@pytest.fixture(scope="session")
def tissue200():
    import vertexflow as vf

    return vf.sphere_tissue(200, seed=1)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
