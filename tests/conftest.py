import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    # the CI machines have 2 shared cores: oversubscription makes tiny ops slow
    torch.set_num_threads(1)
    yield
