import pytest
import torch

torch.set_num_threads(1)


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
