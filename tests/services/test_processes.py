"""services.common.processes: the API port block up's shards need, clear of the ports the
kernel hands to outgoing connections; and up's check that no other program holds one."""

import socket

from services.common.processes import free_api_port


def test_the_api_port_block_is_below_the_ephemeral_range_and_free():
    port = free_api_port()
    assert port >= 20000 and port + 25 < 32768
    for offset in (0, *range(10, 26)):
        with socket.socket() as s:
            s.bind(("127.0.0.1", port + offset))  # raises if taken


def test_a_block_with_one_port_taken_is_passed_over():
    first = free_api_port()
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", first + 11))
        holder.listen()
        second = free_api_port()
    assert second != first
    assert not (
        second <= first + 11 <= second + 25 and (first + 11 - second) in (0, *range(10, 26))
    )


def test_up_finds_each_of_its_ports_another_program_holds_the_shards_too(caplog):
    from services.bringup.settings import UpSettings
    from services.bringup.up import busy_ports, main

    api = free_api_port()  # api, api + 10 … api + 25 free: every port below is one of them
    settings = UpSettings(
        api_port=api, shards=2, link_port=api + 12, foxglove_port=api + 13,
        hub_port=api + 14, robot_hub_port=api + 15,
    )  # fmt: skip
    assert busy_ports(settings) == []
    with socket.socket() as shard, socket.socket() as link:
        shard.bind(("127.0.0.1", api + 11))
        link.bind(("127.0.0.1", api + 12))
        shard.listen()
        link.listen()
        busy = busy_ports(settings)
        assert [(port, option) for port, _, _, option in busy] == [
            (api + 12, "--link-port"),
            (api + 11, "--api-port"),
        ]
        assert busy[1][2] == "estimator-2's API (api_port + 11)"
        assert main(settings) == 2  # before anything starts
    assert f"port {api + 11} on 127.0.0.1 (estimator-2's API (api_port + 11)) is in use" in (
        caplog.text
    )
