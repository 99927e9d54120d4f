import pytest
import torch
from hypothesis import settings

# Property tests run a fixed number of examples with no deadline: this machine is shared and noisy.
settings.register_profile("default", max_examples=60, deadline=None, derandomize=True)
settings.load_profile("default")


@pytest.fixture(autouse=True)
def _seed_and_threads():
    torch.manual_seed(0)
    yield
