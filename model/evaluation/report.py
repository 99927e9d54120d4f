"""Markdown tables shaped like the paper's, written from `aden evaluate` JSON (never by hand)."""

from __future__ import annotations


def _row(label: str, values: list[float]) -> str:
    return f"| {label} | " + " | ".join(f"{v:.1f}" for v in values) + " |"


def markdown_table(results: dict) -> str:
    lines = []
    for split in ("seen", "unseen"):
        if split not in results:
            continue
        table = results[split]
        ns = sorted(table, key=int)
        header = "| metric | " + " | ".join(f"N={n}" for n in ns) + " |"
        lines += [f"### {split} categories ({table[ns[0]]['categories']})", "", header, "|---" * (len(ns) + 1) + "|"]
        for metric in ("rot_acc@5", "rot_acc@10", "rot_acc@15", "rot_acc@30", "cc_acc@0.1", "cc_acc@0.2"):
            lines.append(_row(metric, [table[n][metric] for n in ns]))
        lines.append("")
    meta = results.get("meta")
    if meta:
        lines.append(f"Command: `{meta['command']}`; {meta['hardware']}; torch {meta['torch']}; {meta['date']}.")
    return "\n".join(lines) + "\n"
