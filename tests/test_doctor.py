"""`hurohil doctor` and bus/transports.py: every probe answers with a reason, nothing raises."""
from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys

from bus import transports


def hurohil(*args: str) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("hurohil", path=os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""))
    cmd = [exe] if exe else [sys.executable, "-m", "tools.cli"]
    return subprocess.run(cmd + list(args), capture_output=True, text=True, timeout=60)


def test_socketcan_status_gives_kernel_reason():
    ok, why = transports.socketcan_status("vcan0")
    assert isinstance(ok, bool) and why
    if not hasattr(socket, "AF_CAN"):
        assert not ok
        return
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        assert not ok and exc.strerror in why  # the kernel's own words


def test_embedded_status_matches_module_presence():
    ok, why = transports.embedded_status()
    assert why
    try:
        import bus.embedded  # noqa: F401
    except ModuleNotFoundError:
        assert not ok and "missing" in why
    else:
        assert ok, why


def test_interface_statuses_cover_python_can_backends():
    import can

    statuses = transports.interface_statuses()
    names = {s.name for s in statuses}
    assert set(can.interfaces.BACKENDS) == names
    assert {"socketcan", "virtual"} <= names
    virtual = next(s for s in statuses if s.name == "virtual")
    assert virtual.importable
    assert all(s.reason for s in statuses)


def test_doctor_json():
    r = hurohil("doctor", "--json")
    assert r.returncode in (0, 1), r.stderr
    assert "Traceback" not in r.stderr
    d = json.loads(r.stdout)
    assert {"socketcan", "vcan", "embedded", "interfaces"} <= d.keys()
    for key in ("socketcan", "vcan", "embedded"):
        assert isinstance(d[key]["ok"], bool) and d[key]["reason"]
    assert r.returncode == (0 if d["embedded"]["ok"] or d["socketcan"]["ok"] else 1)
    assert any(i["name"] == "socketcan" for i in d["interfaces"])
    ok, why = transports.socketcan_status("vcan0")
    assert d["socketcan"]["ok"] == ok


def test_doctor_table():
    r = hurohil("doctor")
    assert "socketcan" in r.stdout and "embedded" in r.stdout and "usable here" in r.stdout
    assert "Traceback" not in r.stderr


def test_realtime_probe_runs_its_periods_and_restores_the_scheduler():
    from tools.rt_probe import probe
    r = probe(0.2)
    # every 1 ms period of 0.2 s is run or counted missed (a stall at the end may skip past it)
    assert 200 <= r["periods"] + r["missed"] <= 201 + r["lateness_max_us"] / 1000
    assert 0 <= r["lateness_p50_us"] <= r["lateness_p99_us"] <= r["lateness_max_us"]
    assert r["steal_pct"] is None or 0 <= r["steal_pct"] <= 100
    assert r["late_beyond_slack"] == (r["lateness_p99_us"] > r["plant_slack_us"])
    if hasattr(os, "sched_getscheduler"):
        assert os.sched_getscheduler(0) == os.SCHED_OTHER          # as it was before


def test_realtime_verdict_says_when_to_expect_misses():
    from tools.rt_probe import PLANT_SLACK_US, verdict
    calm = {"hypervisor": False, "lateness_p99_us": 80.0, "lateness_max_us": 150.0, "missed": 0,
            "late_beyond_slack": False}
    assert "within" in verdict(calm) and "virtual" not in verdict(calm)
    stalled = dict(calm, hypervisor=True, lateness_p99_us=PLANT_SLACK_US + 1, late_beyond_slack=True)
    assert "expect deadline misses" in verdict(stalled) and "virtual machine" in verdict(stalled)
    few = verdict(dict(calm, missed=3))                  # p99 within the slack, but whole periods lost
    assert "within" in few and "3 periods passed whole" in few and "expect a few deadline misses" in few


def test_doctor_realtime_flag():
    r = hurohil("doctor", "--realtime", "0.2", "--json")
    report = json.loads(r.stdout)
    assert report["realtime"]["periods"] + report["realtime"]["missed"] >= 200
    polled = report["realtime"]["idle_poll"]                 # the same loop with the CPUs polled
    assert polled["periods"] + polled["missed"] >= 200 and polled["lateness_p50_us"] >= 0
    bad = hurohil("doctor", "--realtime", "0")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "--realtime" in bad.stderr


def test_steal_share_from_two_proc_stat_samples():
    from tools.rt_probe import cpu_times, steal_pct
    before = [100, 0, 50, 800, 0, 0, 0, 50, 0, 0]        # user nice system idle iowait irq softirq steal
    after = [160, 0, 70, 900, 0, 0, 0, 70, 0, 0]
    assert steal_pct(before, after) == 100.0 * 20 / 200
    assert steal_pct(None, after) is None and steal_pct(before[:5], after) is None
    now = cpu_times()
    assert now is None or (len(now) >= 8 and steal_pct(now, now) == 0.0)
