"""bus/spec.py: flags, python-can's env/config sources, the embedded default, clear errors."""
from __future__ import annotations

import argparse
from pathlib import Path

import can
import pytest

from bus.spec import (DEFAULT_CHANNEL, EMBEDDED_INTERFACE, BusSpec, BusSpecError,
                      add_bus_arguments, open_bus, spec_from_args)


@pytest.fixture(autouse=True)
def clean_config(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """No CAN_* variables and a home/cwd without python-can config files, per test."""
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(can, "rc", {})
    return tmp_path


def parse(argv: list[str]) -> BusSpec:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    return spec_from_args(parser.parse_args(argv))


def test_default_is_embedded_fd_bus():
    cfg = parse([]).resolved()
    assert cfg["interface"] == EMBEDDED_INTERFACE == "hurohil"
    assert cfg["channel"] == DEFAULT_CHANNEL and cfg["fd"] is True


def test_flags_map_to_python_can_config():
    cfg = parse(["-i", "virtual", "-c", "chan1", "-b", "500000", "--data-bitrate", "2000000",
                 "--fd", "--bus-arg", "receive_own_messages=1"]).resolved()
    assert cfg["interface"] == "virtual" and cfg["channel"] == "chan1"
    assert cfg["bitrate"] == 500_000 and cfg["data_bitrate"] == 2_000_000 and cfg["fd"] is True
    assert cfg["receive_own_messages"] == 1
    assert parse(["--no-fd"]).resolved()["fd"] is False


def test_environment_variables_honoured(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    cfg = parse([]).resolved()
    assert (cfg["interface"], cfg["channel"], cfg["bitrate"]) == ("virtual", "from-env", 250_000)
    # flags win over the environment
    assert parse(["-c", "from-flag"]).resolved()["channel"] == "from-flag"


def test_channel_from_env_with_default_interface(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("CAN_CHANNEL", "envchan")
    cfg = parse([]).resolved()
    assert (cfg["interface"], cfg["channel"]) == (EMBEDDED_INTERFACE, "envchan")


def test_python_can_config_file_honoured(clean_config: Path):
    (clean_config / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from-file\n")
    cfg = parse([]).resolved()
    assert (cfg["interface"], cfg["channel"]) == ("virtual", "from-file")


def test_unknown_interface_flag_is_one_clear_error():
    with pytest.raises(BusSpecError) as info:
        parse(["-i", "nosuchbus"]).resolved()
    msg = str(info.value)
    assert "nosuchbus" in msg and "socketcan" in msg and "\n" not in msg


def test_unknown_interface_from_env_is_an_error_not_a_silent_fallback(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("CAN_INTERFACE", "nosuchbus")
    with pytest.raises(BusSpecError, match="CAN_INTERFACE"):
        parse([]).resolved()


def test_bad_bus_arg():
    with pytest.raises(BusSpecError, match="KEY=VALUE"):
        parse(["--bus-arg", "novalue"])


def test_open_bus_virtual_round_trip(channel: str):
    spec = parse(["-i", "virtual", "-c", channel])
    a, b = open_bus(spec), open_bus(spec)
    try:
        a.send(can.Message(arbitration_id=0x42, data=b"\x01\x02", is_extended_id=False))
        got = b.recv(timeout=1.0)
        assert got is not None and got.arbitration_id == 0x42 and bytes(got.data) == b"\x01\x02"
    finally:
        a.shutdown()
        b.shutdown()


def test_open_bus_default_embedded(channel: str):
    pytest.importorskip("bus.embedded")
    spec = parse(["-c", channel])
    a, b = open_bus(spec), open_bus(spec)
    try:
        a.send(can.Message(arbitration_id=0x10, data=bytes(range(64)), is_fd=True,
                           bitrate_switch=True, is_extended_id=False))
        got = b.recv(timeout=1.0)
        assert got is not None and got.is_fd and bytes(got.data) == bytes(range(64))
    finally:
        a.shutdown()
        b.shutdown()


def test_open_bus_failure_is_bus_spec_error():
    from bus.transports import socketcan_status

    ok, why = socketcan_status("hurohil-none0")
    if ok:
        pytest.skip("SocketCAN works here; cannot provoke an open failure this way")
    with pytest.raises(BusSpecError, match="hurohil doctor"):
        open_bus(BusSpec(interface="socketcan", channel="hurohil-none0"))


def test_describe():
    assert parse(["-i", "virtual", "-c", "x", "-b", "1000000", "--data-bitrate", "5000000", "--fd"]
                 ).describe() == "virtual:x 1M/5M FD"


@pytest.mark.parametrize("how", ["flag", "env"])
def test_run_refuses_the_process_local_virtual_interface_at_once(how, monkeypatch, capsys, clean_config):
    """`hurohil run -i virtual` used to wait 60 s for nodes it could never hear: now one line, no run folder."""
    from tools.cli import main
    argv = ["run", "stand", "--out", str(clean_config / "out")]
    if how == "flag":
        argv += ["-i", "virtual"]
    else:
        monkeypatch.setenv("CAN_INTERFACE", "virtual")
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'virtual' interface" in err[0] and "one process only" in err[0]
    assert not (clean_config / "out").exists()
