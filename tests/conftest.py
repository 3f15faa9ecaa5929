import os

import pytest
import torch

# One torch thread: on these 2-core machines oversubscription is ruinous.
torch.set_num_threads(1)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


@pytest.fixture(params=["cartesian", "axisymmetric"])
def small_lattice(request):
    import torchbundle as tb

    if request.param == "cartesian":
        return tb.CartesianLattice(3, 3, 4, 2.0, width=1.0, height=0.8)
    return tb.AxisymmetricLattice(2, 4, 4, 2.0, radius=1.0)
