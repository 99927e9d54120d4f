import pytest
import torch
from hypothesis import settings

# Property tests run a fixed number of examples with no deadline: this machine is shared and noisy.
settings.register_profile("default", max_examples=60, deadline=None, derandomize=True)
settings.load_profile("default")


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


# One intra-op thread: the tests' tensors are small, and a second thread only spins when the
# machine's other core is busy (measured 2x slower per training step then).
torch.set_num_threads(1)
