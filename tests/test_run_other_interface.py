"""The same tilt-board run over another python-can interface, by flags alone: python-can-remote's
websocket server (bound to 127.0.0.1) in front of python-can's virtual bus. In lockstep the
interface must not change what crosses the bus: the trace equals the embedded bus's frame for frame,
signal for signal, time stamps included (`hurohil trace diff --stamps`)."""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def remote_server():
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", f"hil{port}",
                             "-H", "127.0.0.1", "-p", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                break
        time.sleep(0.1)
    else:
        proc.kill()
        pytest.fail("python-can-remote server did not start")
    yield f"ws://127.0.0.1:{port}/"
    proc.terminate()
    proc.wait(timeout=10)


def test_tilt_board_passes_over_python_can_remote_with_the_embedded_buss_trace(remote_server, tilt_board_run,
                                                                                 hurohil_run, tmp_path):
    out = tmp_path / "run"
    m = hurohil_run(out, "tilt-board", "--no-plots", "-i", "remote", "-c", remote_server)
    assert "remote" in json.loads((out / "command.json").read_text())["bus"]
    assert m["fell"] is False and m["zmp_x_err_rms_mm"] <= 2.0
    assert m["frames"]["malformed"] == 0
    embedded, _ = tilt_board_run
    diff = subprocess.run([sys.executable, "-m", "tools.cli", "trace", "diff", str(embedded), str(out), "--stamps",
                           "--json"], capture_output=True, text=True, timeout=300)
    assert diff.returncode == 0, diff.stdout[-3000:] + diff.stderr[-3000:]
    same = json.loads(diff.stdout)
    assert same["same"] and same["compared"] == same["frames_a"] == same["frames_b"] > 40_000
