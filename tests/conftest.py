import os

import pytest
import torch
from hypothesis import settings

# The service's default (runtime and precision auto) measures every candidate at start (model/measured_choice.py),
# ONNX Runtime's nine exported graphs included. The suite's many servers on fresh checkpoints run torch;
# tests/test_onnx_runtime.py serves ONNX Runtime and the export cache, tests/test_measured_choice.py the default.
os.environ.setdefault("ADEN_RUNTIME", "torch")

# Property tests run a fixed number of examples with no deadline: this machine is shared and noisy.
settings.register_profile("default", max_examples=60, deadline=None, derandomize=True)
settings.load_profile("default")


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


# One intra-op thread: the tests' tensors are small, and a second thread only spins when the
# machine's other core is busy (measured 2x slower per training step then).
torch.set_num_threads(1)
