import os

pytest_plugins = ["pytester"]  # tests/integration/test_pytest_fixture.py runs a user's suite


def pytest_report_header(config):
    """Which floating-point environment this run is in (``make unit-fp-generic`` sets it)."""
    numba_cpu = os.environ.get("NUMBA_CPU_NAME", "host")
    numpy_off = os.environ.get("NPY_DISABLE_CPU_FEATURES", "") or "none"
    return f"floating point: numba CPU {numba_cpu}; numpy SIMD dispatch disabled: {numpy_off}"
