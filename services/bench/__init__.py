"""``pcsa-link bench …``: one module per benchmark, one page writer.

command.py     the ``bench`` command: pf, slam, scale, nees, and the others registered
page.py        the one tail: JSON, figures and the Markdown page of every benchmark
link.py  live.py  record.py  chaos.py  view.py  fleet.py   the service benchmarks
stack.py       a whole stack started with ``pcsa-link up`` for a benchmark
transport.py   what the hub's security costs a command
chaos_cases.py the fuzz cases of ``bench chaos``
"""
