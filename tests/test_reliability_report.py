"""model/reports/reliability.py renders recorded figures, old and new, without typing any number itself."""

from __future__ import annotations

import json
from pathlib import Path

from model.reports import reliability

ROOT = Path(__file__).resolve().parents[1]


def _report():
    return reliability


def test_the_committed_figures_render_the_committed_document():
    document = json.loads((ROOT / "docs" / "reliability.json").read_text())
    assert _report().render(document) == (ROOT / "docs" / "reliability.md").read_text()


def test_the_lingering_close_and_grpc_figures_and_each_runs_load():
    run = {"command": "pytest b", "load_average_at_start": [3.0, 2.0, 1.0], "load_average_at_end": [3.5, 2.0, 1.0]}
    document = {
        "hardware": {"load_average_at_start": [1.0, 1.0, 1.0], "load_average_at_end": [1.5, 1.0, 1.0]},
        "runs": {
            "overload_like": {"command": "pytest a"},  # measured before runs kept their own load
            "early_answer/https/urllib/no-key": {**run, "status": 401, "body_mb": 60.0, "seconds": 0.123},
            "early_answer_without_linger": {**run, "client": "urllib", "error": "ConnectionResetError"},
            "linger_byte_bound": {**run, "linger_bytes": 4, "declared_bytes": 500, "sent_before_cut": 7},
            "grpc_message_clock": {
                **run,
                "upload_timeout_s": 1.0,
                "bytes_declared": 10,
                "bytes_per_s": 2,
                "status": "DEADLINE_EXCEEDED",
                "answered_after_s": 1.01,
                "bytes_sent": 5,
            },
            "grpc_connection_cap": {
                **run,
                "cap": 3,
                "accepted": 3,
                "refused_code": "UNAVAILABLE",
                "refused_after_ms": 0.9,
                "slot_reused_after_ms": 12.0,
            },
        },
    }
    text = _report().render(document)
    assert "| https/urllib/no-key | 60 MB | 401 | 0.123 s |" in text
    assert "ended in ConnectionResetError" in text
    assert "cut when the client had sent 7 bytes" in text
    assert "answered DEADLINE_EXCEEDED after 1.01 s" in text
    assert "the next one refused (UNAVAILABLE after 0.9 ms" in text
    assert "Calls per connection" not in text  # not recorded: not reported
    assert "  - `pytest a`: [1.0, 1.0, 1.0] and [1.5, 1.0, 1.0]" in text
    assert "  - `pytest b`: [3.0, 2.0, 1.0] and [3.5, 2.0, 1.0]" in text
