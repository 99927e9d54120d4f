"""The server-side split of a load level, read from the service's Prometheus `/metrics`.

Two scrapes, before and after a level; the difference of each histogram's `_sum`, `_count` and buckets
is what that level cost the server: mean queue wait, preprocessing and model time, batch sizes, and
quantiles from the bucket deltas (Prometheus' histogram_quantile, the same linear interpolation).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import httpx
from prometheus_client.parser import text_string_to_metric_families

Samples = dict[tuple[str, tuple[tuple[str, str], ...]], float]

# Histograms of service/metrics.py: per request (queue, preprocess, request duration) or per batch (inference).
STAGES = {
    "queue": "aden_queue_wait_seconds",
    "preprocess": "aden_preprocess_duration_seconds",
    "geometry": "aden_geometry_duration_seconds",  # geometry=on: features, every pair matched and fitted
    "inference_per_batch": "aden_inference_duration_seconds",
}


def parse(text: str) -> Samples:
    """Prometheus text exposition -> {(sample name, sorted labels): value}."""
    samples: Samples = {}
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            samples[(sample.name, tuple(sorted(sample.labels.items())))] = float(sample.value)
    return samples


async def scrape(client: httpx.AsyncClient, url: str, headers: Mapping[str, str] | None = None) -> Samples | None:
    """The samples of `url` (a /metrics address), or None when it cannot be read (the split is then left out)."""
    try:
        response = await client.get(url, headers=dict(headers or {}), timeout=10)
    except httpx.HTTPError:
        return None
    if response.status_code != 200:
        return None
    return parse(response.text)


def delta(before: Samples, after: Samples) -> Samples:
    """after - before, sample by sample (a sample absent before counts from 0)."""
    return {key: value - before.get(key, 0.0) for key, value in after.items()}


def _select(samples: Samples, name: str, **labels: str) -> float:
    want = tuple(sorted(labels.items()))
    return sum(v for (n, l), v in samples.items() if n == name and all(item in l for item in want))


def buckets(samples: Samples, histogram: str, **labels: str) -> list[tuple[float, float]]:
    """[(upper bound, cumulative count)] of a histogram, sorted, summed over any other labels."""
    merged: dict[float, float] = {}
    want = tuple(sorted(labels.items()))
    for (name, label_items), value in samples.items():
        if name != histogram + "_bucket" or not all(item in label_items for item in want):
            continue
        le = float(dict(label_items)["le"])
        merged[le] = merged.get(le, 0.0) + value
    return sorted(merged.items())


def histogram_quantile(q: float, cumulative: list[tuple[float, float]]) -> float:
    """Prometheus' histogram_quantile on [(le, cumulative count)]: linear within the bucket holding the rank;
    the highest finite bound when the rank falls in the +Inf bucket; NaN without observations."""
    if not cumulative or cumulative[-1][1] <= 0:
        return math.nan
    total = cumulative[-1][1]
    rank = q * total
    lower_bound, lower_count = 0.0, 0.0
    for upper, count in cumulative:
        if count >= rank:
            if math.isinf(upper):
                return lower_bound
            if count == lower_count:
                return upper
            return lower_bound + (upper - lower_bound) * (rank - lower_count) / (count - lower_count)
        lower_bound, lower_count = upper, count
    return lower_bound


def histogram_summary(samples: Samples, histogram: str, **labels: str) -> dict[str, float]:
    count = _select(samples, histogram + "_count", **labels)
    total = _select(samples, histogram + "_sum", **labels)
    cumulative = buckets(samples, histogram, **labels)
    return {
        "count": count,
        "mean_ms": 1000 * total / count if count else math.nan,
        "p50_ms": 1000 * histogram_quantile(0.50, cumulative),
        "p99_ms": 1000 * histogram_quantile(0.99, cumulative),
    }


def split(level_delta: Samples, transport: str | None = None) -> dict:
    """The server's view of one level: per-stage means and quantiles, batch sizes, answers by code."""
    out: dict = {name: histogram_summary(level_delta, metric) for name, metric in STAGES.items()}
    labels = {"transport": transport} if transport else {}
    out["request"] = histogram_summary(level_delta, "aden_request_duration_seconds", **labels)
    batches = _select(level_delta, "aden_batch_images_count")
    out["batches"] = batches
    out["mean_batch_images"] = _select(level_delta, "aden_batch_images_sum") / batches if batches else math.nan
    out["mean_batch_requests"] = _select(level_delta, "aden_batch_requests_sum") / batches if batches else math.nan
    codes: dict[str, float] = {}
    for (name, label_items), value in level_delta.items():
        if name == "aden_requests_total" and value:
            items = dict(label_items)
            if transport and items.get("transport") != transport:
                continue
            codes[items.get("code", "?")] = codes.get(items.get("code", "?"), 0.0) + value
    out["answers_by_code"] = codes
    return out
