"""`aden serve` whose every model call takes ADEN_TEST_MODEL_DELAY_S longer: a server of known capacity.

Run as `python -m tests.service.slow_serve serve --checkpoint ...` (the arguments of `aden`).
"""

from __future__ import annotations

import os
import sys
import time

from model.cli import main
from model.inference import PosePredictor


def _slowed(delay_s: float):
    real = PosePredictor.predict_prepared

    def predict_prepared(self, sets, top_k=5, geometry=None, photos_only=None):
        time.sleep(delay_s)
        return real(self, sets, top_k, geometry, photos_only)

    return predict_prepared


if __name__ == "__main__":
    PosePredictor.predict_prepared = _slowed(float(os.environ.get("ADEN_TEST_MODEL_DELAY_S", "0")))
    sys.exit(main(sys.argv[1:]))
