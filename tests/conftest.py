import os

import pytest

pytest_plugins = ["pytester"]  # tests/integration/test_pytest_fixture.py runs a user's suite


def pytest_report_header(config):
    """Which floating-point environment this run is in (``make unit-fp-generic`` sets it)."""
    numba_cpu = os.environ.get("NUMBA_CPU_NAME", "host")
    numpy_off = os.environ.get("NPY_DISABLE_CPU_FEATURES", "") or "none"
    return f"floating point: numba CPU {numba_cpu}; numpy SIMD dispatch disabled: {numpy_off}"


@pytest.fixture(scope="session")
def theirs():
    """A type store of ``rosbags``' own (ROS 2 Jazzy), with our ``pcsa_link_msgs`` parsed from
    their ``.msg`` files by ``rosbags``' parser: the peer our ROS 2 bytes are checked against."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from protocols.ros2 import MSG_DIR

    store = get_typestore(Stores.ROS2_JAZZY)
    ours = {}
    for path in sorted((MSG_DIR / "pcsa_link_msgs" / "msg").glob("*.msg")):
        ours.update(get_types_from_msg(path.read_text(), f"pcsa_link_msgs/msg/{path.stem}"))
    store.register(ours)
    return store
