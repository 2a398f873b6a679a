"""trace stats/check on logs written by python-can's own writers, every format, classical and FD."""
from __future__ import annotations

import gzip
import shutil
from collections import Counter

import pytest

from bus.frame_timing import frame_time_s
from tests.test_trace_helpers import VEHICLE_DBC, by_name, run, stats_json, vehicle_frames
from tools.trace_synth import write_frames

FORMATS = ["blf", "asc", "log", "trc", "csv", "asc.gz", "log.gz", "trc.gz", "csv.gz"]


def _writable(fmt, frames):
    """python-can's TRCWriter cannot write CAN FD (it logs a warning and drops the frame): classical
    only for TRC here; tests/data/vehicle.trc is a hand-written FD sample."""
    return [f for f in frames if not f.is_fd] if fmt.startswith("trc") else frames


def _write(tmp_path, fmt, frames):
    if fmt == "blf.gz":
        plain = write_frames(tmp_path / "t.blf", frames)
        gz = tmp_path / "t.blf.gz"
        with open(plain, "rb") as src, gzip.open(gz, "wb") as dst:
            shutil.copyfileobj(src, dst)
        return gz
    return write_frames(tmp_path / f"t.{fmt}", frames)


def _expected_load(frames, bitrate=500_000, data_bitrate=2_000_000):
    """Worst-case busy time per 1 s window, straight from bus.frame_timing (vehicle.dbc: 500k/2M)."""
    busy = Counter()
    for f in frames:
        busy[int(f.timestamp // 1.0)] += frame_time_s(len(f.data), fd=f.is_fd, brs=f.bitrate_switch,
                                                      extended=f.is_extended_id, bitrate=bitrate,
                                                      data_bitrate=data_bitrate)
    return busy


@pytest.mark.parametrize("fmt", FORMATS + ["blf.gz"])
def test_stats_every_format(tmp_path, capsys, fmt):
    frames = _writable(fmt, vehicle_frames(1.2))
    path = _write(tmp_path, fmt, frames)
    res = stats_json(path, capsys, "--dbc", str(VEHICLE_DBC))
    assert res["stopped"] is None
    want = Counter(f.arbitration_id for f in frames)
    rows = by_name(res)
    assert {m["id"]: m["count"] for m in res["messages"]} == dict(want)
    assert res["unknown_ids"] == []
    assert all(v == 0 for v in res["decode_errors"].values())
    for name, row in rows.items():
        assert row["mean_period_s"] == pytest.approx(row["cycle_time_s"], abs=2e-6), name
        assert (row["late"], row["lost"], row["repeated"], row["early"]) == (0, 0, 0, 0), name
        if row["counter"]:
            assert row["counter"]["lost"] == row["counter"]["jumps"] == row["counter"]["repeated"] == 0, name
    assert rows["EngineData"]["counter"]["signal"] == "AliveCounter"
    if not fmt.startswith("trc"):
        assert rows["RadarTrack"]["dlc"] == {"12": want[0x200]}
    # Load per window: FD frames (RadarTrack, 12 bytes with BRS) cost less than they would classical;
    # CSV drops the FD flag but keeps 12 bytes, so the DBC's FD/BRS is used and the load is the same.
    load = _expected_load(frames)
    windows = res["bus_load"]["channels"][0]["windows"]
    assert [w["load"] for w in windows] == pytest.approx([load[k] / 1.0 for k in range(len(windows))], rel=1e-9)


@pytest.mark.parametrize("fmt", FORMATS)
def test_check_names_the_removed_frame_in_every_format(tmp_path, capsys, fmt):
    frames = _writable(fmt, vehicle_frames(0.6, drop=[("EngineData", 20)]))  # 10 ms cycle: 0.200 s is gone
    path = _write(tmp_path, fmt, frames)
    rc, out, err = run(["trace", "check", str(path), "--dbc", str(VEHICLE_DBC)], capsys)
    lines = out.splitlines()
    assert rc == 1, out + err
    assert len(lines) == 1, out
    assert lines[0].startswith("EngineData t=0.210000 s:")
    assert "1 frame missing" in lines[0] and "AliveCounter 3 -> 5" in lines[0]


@pytest.mark.parametrize("fmt", ["blf", "asc", "log.gz"])
def test_check_passes_on_a_clean_log(tmp_path, capsys, fmt):
    path = _write(tmp_path, fmt, vehicle_frames(0.6))
    rc, out, err = run(["trace", "check", str(path), "--dbc", str(VEHICLE_DBC)], capsys)
    assert (rc, out) == (0, ""), err
    assert "ok" in err


def test_classical_only_log_without_dbc(tmp_path, capsys):
    """No DBC: timing and load only, no names, no decode errors, no unknown-ID list."""
    frames = [f for f in vehicle_frames(1.0) if not f.is_fd]
    path = _write(tmp_path, "asc", frames)
    res = stats_json(path, capsys, "-b", "250000")
    assert res["decode_errors"] is None and res["unknown_ids"] == []
    assert all(m["name"] is None and m["cycle_time_s"] is None for m in res["messages"])
    load = _expected_load(frames, bitrate=250_000)
    assert res["bus_load"]["channels"][0]["windows"][0]["load"] == pytest.approx(load[0], rel=1e-9)
    assert res["bus_load"]["bitrate"] == 250_000


def test_mf4_without_asammdf_is_one_clear_line(tmp_path, capsys):
    pytest.importorskip("numpy")
    try:
        import asammdf  # noqa: F401
        pytest.skip("asammdf is installed here")
    except ImportError:
        pass
    p = tmp_path / "x.mf4"
    p.write_bytes(b"MDF     4.10")
    rc, out, err = run(["trace", "stats", str(p)], capsys)
    assert rc == 2 and "asammdf" in err and len(err.strip().splitlines()) == 1


def test_two_channels_are_kept_apart(tmp_path, capsys):
    """The same IDs on two channels of one log are two streams, each with its own bus load."""
    frames = vehicle_frames(1.0, channel=0) + vehicle_frames(1.0, drop=[("EngineData", 30)], channel=1)
    frames.sort(key=lambda f: f.timestamp)
    path = write_frames(tmp_path / "two.blf", frames)
    res = stats_json(path, capsys, "--dbc", str(VEHICLE_DBC))
    eng = [m for m in res["messages"] if m["name"] == "EngineData"]
    assert sorted((m["channel"], m["count"], m["lost"]) for m in eng) == [(0, 100, 0), (1, 99, 1)]
    chans = res["bus_load"]["channels"]
    assert [c["channel"] for c in chans] == [0, 1] and chans[0]["peak"] > chans[1]["peak"]
    rc, out, _ = run(["trace", "stats", str(path), "--dbc", str(VEHICLE_DBC)], capsys)
    assert rc == 0 and "Ch" in out and "channel 1" in out


def test_a_long_read_shows_progress_and_reads_the_same_frames(tmp_path, monkeypatch):
    import tools.trace_io as tio
    from tools.trace_synth import write_lockstep_trace
    path = write_lockstep_trace(tmp_path / "t.blf", 1.0)
    plain = [(f.arbitration_id, bytes(f.data), f.timestamp) for f in tio.TraceSource(path, progress=False)]
    monkeypatch.setattr(tio, "PROGRESS_AFTER_S", 0.0)
    monkeypatch.setattr(tio, "PROGRESS_EVERY", 1000)
    seen: list[tuple[int, int]] = []
    real_update = tio.ReadProgress.update

    def update(self, reader, frames):
        real_update(self, reader, frames)
        seen.append((frames, self._bar.tasks[0].completed))
    monkeypatch.setattr(tio.ReadProgress, "update", update)
    shown = [(f.arbitration_id, bytes(f.data), f.timestamp) for f in tio.TraceSource(path, progress=True)]
    assert shown == plain and len(plain) > 5000
    assert [n for n, _ in seen] == list(range(1000, len(plain) + 1, 1000))
    pos = [p for _, p in seen]
    assert pos == sorted(pos) and 0 < pos[-1] <= path.stat().st_size     # bytes behind the reader
