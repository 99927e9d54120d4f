"""The report writers: each turns measured runs (JSON from `aden evaluate`, the benchmarks, the tests, the studies
of experiments/) into a page or a section of docs/, never by hand. Run one as `python -m model.reports.NAME`; the
Makefile target that measures the runs calls it (its comment names the page).
"""
