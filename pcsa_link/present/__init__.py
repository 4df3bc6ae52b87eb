"""Presentation: results as text tables, Markdown pages and figures, in one place.

    tables.py   the text tables the benchmark commands print
    pages.py    the Markdown results pages (``write_report`` writes one) and shared helpers
    figures.py  the figures (matplotlib)

Only this package and ``pcsa_link.io`` (file formats) may import matplotlib or mcap; the
algorithms, models and the benchmark harness never import it (tests/test_layering.py).
"""
