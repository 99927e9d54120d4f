"""One figure from an `aden evaluate` result: a metric averaged over N = 2..8, each N pooled over the sets of a
symmetry class in one or more category groups (seen, unseen). Issue 29's goals are stated this way."""

from __future__ import annotations

METRIC = "rot_acc@15"


def class_table(results: dict, group: str, symmetry_class: str) -> dict:
    """N -> row (with "sets") of one symmetry class ("well-posed", "symmetric") in one group; {} where absent."""
    return results["symmetry"].get(group, {}).get(symmetry_class, {})


def pooled_over_n(tables: list[dict], metric: str = METRIC) -> float | None:
    """The mean over N of the metric pooled over the sets of every table (N -> row with "sets")."""
    tables = [t for t in tables if t]
    if not tables:
        return None
    means = []
    for n in tables[0]:
        rows = [t[n] for t in tables if n in t and t[n]["sets"] > 0]
        sets = sum(r["sets"] for r in rows)
        if sets:
            means.append(sum(r[metric] * r["sets"] for r in rows) / sets)
    return sum(means) / len(means) if means else None


def class_figure(results: dict, symmetry_class: str, metric: str = METRIC) -> float | None:
    """The metric for one symmetry class, the seen and unseen categories' sets pooled."""
    return pooled_over_n([class_table(results, g, symmetry_class) for g in ("seen", "unseen")], metric)
