import pytest
import torch
from hypothesis import settings

from torchbr.extensions import has_compiler

#: The native SV-MPC kernel is built on first use with the local C++ compiler and ninja.
HAS_COMPILER = has_compiler()
needs_compiler = pytest.mark.skipif(not HAS_COMPILER, reason="the native kernels need a C++ compiler and ninja")

torch.set_num_threads(1)
# Property tests draw the same examples on every run (CI included): failures reproduce.
settings.register_profile("torchbr", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("torchbr")


@pytest.fixture(scope="session")
def paper():
    from torchbr.experiments.paper_setups import paper_linear

    return paper_linear()


def pytest_collection_modifyitems(config, items):
    if not torch.cuda.is_available():
        skip = pytest.mark.skip(reason="CUDA is not available on this machine")
        for item in items:
            if "cuda" in item.keywords:
                item.add_marker(skip)
