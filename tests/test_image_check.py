"""tests/test_image.py checks something after `make image`: asked for by ADEN_IMAGE, a missing tool or image fails it
instead of skipping it (issue 46)."""

from __future__ import annotations

import pytest

from tests import test_image


def test_an_image_asked_for_and_missing_fails_and_one_not_asked_for_skips(monkeypatch):
    monkeypatch.setattr(test_image, "ASKED_FOR", True)
    with pytest.raises(pytest.fail.Exception, match="was asked for"):
        test_image.missing("buildah is not installed")
    monkeypatch.setattr(test_image, "ASKED_FOR", False)
    with pytest.raises(pytest.skip.Exception, match="buildah"):
        test_image.missing("buildah is not installed")
