"""A port already in use: the servers take the next free one and say which; binding is local."""

import socket

import pytest

from mscv_viz.errors import MscvError
from mscv_viz.sinks.rerun_sink import pick_port, port_is_free


@pytest.fixture
def busy_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    yield s.getsockname()[1]
    s.close()


def test_busy_port_moves_to_the_next_and_says_so(busy_port, capsys):
    assert not port_is_free("127.0.0.1", busy_port)
    chosen = pick_port("127.0.0.1", busy_port, "Rerun gRPC")
    assert chosen != busy_port and port_is_free("127.0.0.1", chosen)
    assert f"port {busy_port} is in use: Rerun gRPC uses port {chosen}" in capsys.readouterr().out


def test_no_free_port_is_a_one_line_error(busy_port):
    with pytest.raises(MscvError, match="all in use"):
        pick_port("127.0.0.1", busy_port, "Rerun gRPC", tries=1)


def test_viser_on_a_busy_port_reports_the_real_one(busy_port):
    from mscv_viz.sinks.viser_sink import ViserSink

    sink = ViserSink(port=busy_port)
    try:
        assert sink.port != busy_port and sink.host == "127.0.0.1"
    finally:
        sink.server.stop()
