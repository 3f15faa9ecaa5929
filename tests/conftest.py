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


# Hypothesis profiles for tests/test_properties.py (issue 16): "tb-fast" runs
# in the default test command, "tb-long" in the tests marked slow. Each test
# there names its profile, so the global default (loaded below) only sets the
# rest: no deadline (a loaded 2-core machine makes example times meaningless)
# and no too_slow health check.
from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile("tb-fast", max_examples=25, deadline=None, derandomize=False,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("tb-long", max_examples=500, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "tb-fast"))
