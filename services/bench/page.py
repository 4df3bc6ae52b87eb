"""The one tail of every benchmark command: the results as JSON (``--json``), the figures
(``--plot``) and the Markdown page (``--report``) that names the command line which made it.

A benchmark computes its result, prints it, then calls ``write_outputs`` once; the renderer
and the plotter are given by name (``"pcsa_link.present.pf_page:pf_results_markdown"``) so
that a command's ``--help`` never imports the presentation code or matplotlib.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import shlex
import sys
from pathlib import Path
from typing import Any

from pcsa_link.io import write_json
from pcsa_link.present.pages import write_report

__all__ = ["write_outputs"]

log = logging.getLogger("pcsa_link.bench")


def _function(reference: str) -> Any:
    """``"package.module:function"`` imported and looked up."""
    module, _, name = reference.partition(":")
    return getattr(importlib.import_module(module), name)


def write_outputs(
    args: argparse.Namespace,
    result: Any,
    *,
    render: str | None = None,
    plot: str | None = None,
    json_data: Any = None,
    page_data: Any = None,
) -> dict[str, Path]:
    """Write what ``args`` asks for of ``result`` and return the figures written.

    ``--json FILE``: ``json_data`` (default ``result``) as JSON. ``--plot DIR`` (or FILE, as
    the plotter takes it): ``plot(result, where)``, which returns its figures by name.
    ``--report FILE``: ``render(page_data or result, figures, command, machine)``. An
    option the command does not have counts as not given."""
    json_path = getattr(args, "json", None)
    if json_path is not None:
        write_json(json_path, result if json_data is None else json_data)
        log.info("wrote %s", json_path)
    figures: dict[str, Path] = {}
    where = getattr(args, "plot", None)
    if plot is not None and where is not None:
        figures = dict(_function(plot)(result, where))
        log.info("wrote %d figure(s) into %s", len(figures), where)
    report = getattr(args, "report", None)
    if render is not None and report is not None:
        command = "pcsa-link " + shlex.join(sys.argv[1:])
        write_report(
            report, _function(render), result if page_data is None else page_data, command, figures
        )
        log.info("wrote %s", report)
    return figures
