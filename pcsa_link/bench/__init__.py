"""The benchmark harness: experiments run over many seeds, their results and statistics.

    pf.py           the paper's §5.1 on the univariate growth model (``bench pf``)
    slam.py         the paper's §5.2 SLAM comparison over seeds (``bench slam``)
    scale.py        the filters' speed and memory as N and M grow (``bench scale``)
    consistency.py  the pose ANEES over seeds against its chi-square interval (``bench nees``)

Each returns result objects (with ``to_dict`` for JSON); how they are shown, as text tables,
Markdown pages or figures, lives in ``pcsa_link.present``, which nothing here imports. Timing
comes in as an injected clock; the harness reads no clock of its own.
"""
