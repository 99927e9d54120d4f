"""The supplement's kernel density (KDE) and mixture-model (MM) densities over generated rotations.

    p_KDE(R) = 1 / (M h^d) sum_m k(d(R, R_m) / h)
    p_MM(R)  = sum_m w_m / h_m^d  k(d(R, R_m) / h_m)

with the exponential kernel k(x) = exp(-x), d the geodesic distance and d = 3 (dimension of SO(3)),
normalised as the paper writes it. Everything here works in log space for stability.
"""

from __future__ import annotations

import math

import torch

SO3_DIM = 3


def mixture_log_density(
    distances: torch.Tensor, log_weights: torch.Tensor, log_scales: torch.Tensor | float
) -> torch.Tensor:
    """log p_MM at Q query rotations, from their geodesic distances (..., Q, M) to the M components.

    log_weights (..., M) are log w_m (summing to 1 in probability); log_scales (..., M) or a float
    are log h_m. Returns (..., Q).
    """
    if not torch.is_tensor(log_scales):
        log_scales = torch.full_like(log_weights, float(log_scales))
    log_scales = log_scales.unsqueeze(-2)  # broadcast over queries
    terms = log_weights.unsqueeze(-2) - SO3_DIM * log_scales - distances / log_scales.exp()
    return torch.logsumexp(terms, dim=-1)


def kde_log_density(distances: torch.Tensor, bandwidth: float) -> torch.Tensor:
    """log p_KDE at Q queries from distances (..., Q, M): a mixture with equal weights and one bandwidth."""
    num_samples = distances.shape[-1]
    log_weights = distances.new_full(distances.shape[:-2] + (num_samples,), -math.log(num_samples))
    return mixture_log_density(distances, log_weights, math.log(bandwidth))
