"""The PC104 node's command frames: the generated packers give the bytes np.clip + encode gave."""
from __future__ import annotations

import numpy as np

from bus.codec import Codec
from firmware_py.controller import Command
from firmware_py.pc104 import MODE_RUN, Pc104Node


class _Bus:
    def __init__(self) -> None:
        self.sent = []

    def send(self, msg, timeout=None) -> None:
        self.sent.append(msg)

    def recv(self, timeout=None):
        return None


class _Controller:
    name = "hurosot"


def _node() -> tuple[Pc104Node, _Bus]:
    bus = _Bus()
    node = Pc104Node(bus, _Controller(), lockstep_priority=0)
    node.node_mode = MODE_RUN
    return node, bus


def test_command_frames_match_clip_and_encode() -> None:
    node, bus = _node()
    slow = Codec(fast=False)          # cantools' own encoder as the reference
    rng = np.random.default_rng(7)
    for k in range(200):
        duty = rng.normal(0.0, 0.8, 12)                 # some beyond +-1: saturated
        upper = rng.normal(0.0, 2.5, 16)                # some beyond +-3.2767 rad
        as_list = k % 2 == 1
        cmd = Command(duty=duty.tolist() if as_list else duty, upper_targets=upper,
                      telemetry={"ZmpDesX": float(rng.normal(0, 0.01)), "FsrForceSum": float(rng.uniform(-5, 700)),
                                 "GaitPhase": int(rng.integers(0, 3))})
        bus.sent.clear()
        tick = 20 * k + (5 if k % 3 == 0 else 0)       # with telemetry every third, targets otherwise
        node._write(tick, tick, cmd)
        want = {"DcMotorCmd": slow.encode("DcMotorCmd", {
            "Tick": tick, "Enable": 1, **dict(zip(node._duty, np.clip(duty, -1, 1).tolist()))})}
        if tick % 20 == 0:
            want["UpperBodyTarget"] = slow.encode("UpperBodyTarget", {
                "Tick": tick, **dict(zip(node._target, np.clip(upper, -3.2767, 3.2767).tolist()))})
        if tick % 10 == 5:
            tel = {s.name: 0.0 for s in slow.message("Pc104Telemetry").signals}
            tel.update(Tick=tick, ZmpDesX=cmd.telemetry["ZmpDesX"], GaitPhase=cmd.telemetry["GaitPhase"],
                       FsrForceSum=min(max(cmd.telemetry["FsrForceSum"], 0.0), 655.35))
            want["Pc104Telemetry"] = slow.encode("Pc104Telemetry", tel)
        got = {slow.lookup(m).name: m for m in bus.sent if slow.lookup(m).name != "Pc104Status"}
        assert sorted(got) == sorted(want)
        for name, m in want.items():
            g = got[name]
            assert bytes(g.data) == bytes(m.data), name
            assert (g.arbitration_id, g.is_fd, g.bitrate_switch, g.dlc) == (m.arbitration_id, m.is_fd,
                                                                            m.bitrate_switch, m.dlc)


def test_a_nan_duty_disables_the_motors_and_a_nan_target_is_not_sent() -> None:
    node, bus = _node()
    codec = Codec()
    duty = np.full(12, 0.3)
    duty[4] = np.nan
    upper = np.zeros(16)
    upper[2] = np.nan
    node._write(0, 0, Command(duty=duty, upper_targets=upper))
    names = [codec.decode(m)[0] for m in bus.sent]
    assert names == ["DcMotorCmd"]
    values = codec.decode(bus.sent[0])[1]
    assert values["Enable"] == 0 and all(values[n] == 0.0 for n in node._duty)
