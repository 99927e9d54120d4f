"""experiments/mm_weights_study.py: the served MM is the study's reference, and its knobs change what they say."""

from __future__ import annotations

import math

import torch

from model.postprocess import hypothesis_log_scores
from tests.script_module import load_experiment


def _outputs(seed: int = 0) -> dict:
    generator = torch.Generator().manual_seed(seed)
    quaternions = torch.nn.functional.normalize(torch.randn(2, 3, 40, 4, generator=generator), dim=-1)
    return {
        "pred_quaternions": quaternions,
        "pred_logits": 3 * torch.randn(2, 3, 40, generator=generator),
        "pred_log_scales": torch.full((2, 3, 40), math.log(0.2)),
    }


def test_tau_and_scale_one_is_the_served_ranking_and_a_large_tau_forgets_the_discriminator():
    study = load_experiment("mm_weights_study")
    outputs = _outputs()
    served = hypothesis_log_scores(outputs, "mm", candidates=10)
    assert torch.equal(study.reweighted_mm(outputs, 1.0, 1.0, 10), served)
    # With tau huge the weights are uniform: the same scores whatever the logits say, at the same candidates.
    shuffled = {**outputs, "pred_logits": outputs["pred_logits"] * 2.0}  # the same top 10, other weights
    flat = study.reweighted_mm(outputs, 1e9, 1.0, 10)
    assert torch.allclose(flat, study.reweighted_mm(shuffled, 1e9, 1.0, 10), atol=1e-4)
    assert not torch.allclose(served, hypothesis_log_scores(shuffled, "mm", candidates=10), atol=1e-4)
    wider = study.reweighted_mm(outputs, 1.0, 2.0, 10)
    assert torch.isinf(wider).sum() == torch.isinf(served).sum()  # the same candidates scored
    assert not torch.allclose(wider[torch.isfinite(wider)], served[torch.isfinite(served)])
    fixed = {k: v for k, v in outputs.items() if k != "pred_log_scales"}  # a model with one bandwidth for all
    narrow, plain = study.reweighted_mm(fixed, 1.0, 0.5, 10), hypothesis_log_scores(fixed, "mm", candidates=10)
    assert torch.equal(study.reweighted_mm(fixed, 1.0, 1.0, 10), plain)
    assert not torch.allclose(narrow[torch.isfinite(narrow)], plain[torch.isfinite(plain)])
