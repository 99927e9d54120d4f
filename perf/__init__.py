"""Performance tooling: `aden bench` (the model, in-process), `aden loadtest` (a running service, like Triton's
perf_analyzer) and `aden perf-report` (docs/performance.md from their JSON). Depends on model/ and service/;
neither depends on it."""
