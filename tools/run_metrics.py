"""metrics.json of a run, from the logs the plant and firmware processes wrote and the recorder's counts.

Sources: plant.npz (ground truth per tick, plant/node.py), pc104.npz (the controller's per-tick
log, firmware_py/pc104.py), the nodes' *_summary.json. Nothing here talks to a bus or simulator.
Units: SI inside; the paper's units only in the names that say so (mm, kg cm^2/s^2, deg).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from firmware_py.pc104 import MODE_SAFE as PC104_MODE_SAFE

NM_TO_KGCM2S2 = 1e4          # 1 N m = 1 kg m^2/s^2 = 1e4 kg cm^2/s^2
YAW_MA_S = 0.02              # window of the force-plate-like yaw figure, yaw_moment_peak_ma20ms_kgcm2s2


def _load(path: Path) -> dict[str, np.ndarray] | None:
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _rms(x: np.ndarray) -> float | None:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x ** 2))) if len(x) else None


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1 or len(x) < n:
        return x
    return np.convolve(x, np.ones(n) / n, mode="same")


def zmp_errors(fw: dict[str, np.ndarray], plant: dict[str, np.ndarray] | None, from_s: float,
               dt: float = 1e-3) -> dict[str, float | None]:
    """ZMP error (desired - FSR-measured) RMS after `from_s`, and FSR vs ground truth."""
    out: dict[str, float | None] = {"zmp_x_err_rms_mm": None, "zmp_y_err_rms_mm": None,
                                    "zmp_fsr_vs_truth_rms_mm": None}
    if "zmp_meas" not in fw or "zmp_des" not in fw:
        return out
    t = fw["fb_tick"] * dt
    sel = t >= from_s
    if sel.any():
        err = fw["zmp_des"][sel] - fw["zmp_meas"][sel]
        out["zmp_x_err_rms_mm"] = _rms(err[:, 0] * 1e3)
        out["zmp_y_err_rms_mm"] = _rms(err[:, 1] * 1e3)
    if plant is not None and "zmp_xy" in plant:
        idx = {int(k): i for i, k in enumerate(plant["tick"])}
        rows = [(i, idx[int(k)]) for i, k in enumerate(fw["fb_tick"]) if int(k) in idx and k * dt >= 0.5]
        if rows:
            a = np.array([r[0] for r in rows])
            b = np.array([r[1] for r in rows])
            d = fw["zmp_meas"][a] - plant["zmp_xy"][b]
            ok = np.all(np.isfinite(d), axis=1)
            if ok.any():
                out["zmp_fsr_vs_truth_rms_mm"] = _rms(np.linalg.norm(d[ok], axis=1) * 1e3)
    return out


def yaw_metrics(fw: dict[str, np.ndarray] | None, plant: dict[str, np.ndarray] | None,
                from_s: float = 0.0) -> dict[str, float | None]:
    """Ground yaw moment figures (kg cm^2/s^2, the paper's unit), plant-measured and planned.

    yaw_moment_peak_kgcm2s2: max |T_z| of the plant's ground truth (plant/ground_truth.py: the
    contact forces' moment about the feet-frame z axis through the ZMP), unfiltered, every 1 ms
    sample from `from_s` on. It is dominated by single-sample contact-solver impulses (standing
    still, no motion at all: ~940 peak, ~260 RMS; at a touch-down up to ~18000 for 1-2 ms).
    yaw_moment_peak_ma20ms_kgcm2s2: the same after a centred 20 ms moving average, the figure
    the yaw scenario is judged by. Why 20 ms: it is the arms' control period (the RC servos take
    one pulse per 20 ms, so nothing the arm swing does or could do is finer), the average's first
    zero is at 50 Hz, far above the gait's content (the Table 1 cycle is 1.6 s, rise and landing
    0.15 s: a few Hz), and a force plate under a walking robot is read the same way (finite
    bandwidth, low-passed at tens of Hz). The paper's Figs. 4-5 are the planner's eq. 3, not a
    measurement; those are the *_planned figures (the firmware's log, no filter).
    yaw_moment_rms_kgcm2s2: unfiltered RMS over the same window.
    """
    out: dict[str, float | None] = {"yaw_moment_peak_kgcm2s2": None, "yaw_moment_peak_ma20ms_kgcm2s2": None,
                                    "yaw_moment_rms_kgcm2s2": None, "yaw_moment_peak_planned_kgcm2s2": None,
                                    "yaw_moment_peak_planned_noswing_kgcm2s2": None}
    if plant is not None and "yaw_moment" in plant:
        t = plant["t"]
        raw = np.asarray(plant["yaw_moment"], dtype=float).ravel()
        ma = _smooth(raw, int(round(YAW_MA_S / 1e-3)))
        sel = t >= from_s
        if sel.any():
            out["yaw_moment_peak_kgcm2s2"] = float(np.max(np.abs(raw[sel])) * NM_TO_KGCM2S2)
            out["yaw_moment_peak_ma20ms_kgcm2s2"] = float(np.max(np.abs(ma[sel])) * NM_TO_KGCM2S2)
            out["yaw_moment_rms_kgcm2s2"] = float(np.sqrt(np.mean(raw[sel] ** 2)) * NM_TO_KGCM2S2)
    if fw is not None and "yaw_planned" in fw:
        out["yaw_moment_peak_planned_kgcm2s2"] = float(np.nanmax(np.abs(fw["yaw_planned"])) * NM_TO_KGCM2S2)
    if fw is not None and "yaw_planned_noswing" in fw:
        out["yaw_moment_peak_planned_noswing_kgcm2s2"] = float(np.nanmax(np.abs(fw["yaw_planned_noswing"])) * NM_TO_KGCM2S2)
    return out


IFPC_GRF_SMOOTH_S = 0.0     # moving average of the plant's ground force before the GRF error (0: raw)


def _aligned(fw: dict[str, np.ndarray], plant: dict[str, np.ndarray], sel: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """(firmware rows, plant rows) of the same feedback ticks, firmware rows restricted to sel."""
    idx = {int(k): i for i, k in enumerate(plant["tick"])}
    pairs = [(i, idx[int(k)]) for i, k in zip(np.flatnonzero(sel), fw["fb_tick"][sel]) if int(k) in idx]
    if not pairs:
        return np.zeros(0, int), np.zeros(0, int)
    a = np.array(pairs)
    return a[:, 0], a[:, 1]


def support_margin_m(zmp_xy: np.ndarray, pads_xy: np.ndarray) -> np.ndarray:
    """Signed distance (m, > 0 inside) of points (N, 2) to the convex hull of the pads (K, 2)."""
    from scipy.spatial import ConvexHull
    eq = ConvexHull(pads_xy).equations           # n . x + b <= 0 inside, |n| = 1
    return -(zmp_xy @ eq[:, :2].T + eq[:, 2]).max(axis=1)


def ifpc_metrics(fw: dict[str, np.ndarray] | None, plant: dict[str, np.ndarray] | None,
                 dt: float = 1e-3) -> dict[str, Any]:
    """Issue 6's targets for the ifpc-ellipse run, judged on the plant's truth.

    Window: the IFPC's run phase (the firmware log's run_t >= 0) to the end. GRF: the motion
    generator's desired ground force (firmware log grf_des) against the plant's true total
    ground reaction of the same tick (the FSRs measure normal force only, so F_x can only come
    from the plant); F_z from the FSR sum is reported too. ZMP margin: the plant's true ZMP
    against the convex hull of the 8 FSR pads in the feet frame of the start pose. Hands: the
    true joint angles through the firmware's kinematic model (IfpcController.hands_for, support
    foot where the IFPC's reset put it) against the logged desired hand points, worst over
    both hands from 1 s after the hands start. Checked against the plant's world truth (true
    pelvis pose and joints, in the feet frame of the run's start): within 0.1 mm of it on the
    18 s run, the support foot moving < 0.3 mm; it sees every joint's true angle, so servo trims,
    deadbands, lags and the legs' tracking error all count.
    """
    keys = ("grf_x_rms_err_N", "grf_z_rms_err_N", "grf_z_fsr_rms_err_N", "grf_rms_err_limit_N",
            "zmp_margin_min_mm", "hand_err_after_1s_mm", "hand_err_after_1s_rms_mm", "ifpc_fault",
            "ifpc_run_s")
    out: dict[str, Any] = {k: None for k in keys}
    if fw is None or plant is None or "run_t" not in fw:
        return out
    run_t = np.asarray(fw["run_t"], float)
    sel = np.isfinite(run_t) & (run_t >= 0)
    out["ifpc_fault"] = bool(np.nanmax(fw["fault"]) > 0) if "fault" in fw else None
    if not sel.any():
        return out
    out["ifpc_run_s"] = float(np.nanmax(run_t[sel]))
    a, b = _aligned(fw, plant, sel)
    if not len(a):
        return out
    from firmware_py.ifpc import IfpcController, ifpc_start_pose
    from firmware_py.ifpc_model import IfpcModel
    import hsrv_description
    model = IfpcModel.from_urdf(hsrv_description.urdf_path())
    leg0, up0 = ifpc_start_pose()
    ref = IfpcController(model)
    ref.reset(leg0, up0)
    mass_g = model.mass * 9.81
    out["grf_rms_err_limit_N"] = 0.1 * mass_g
    grf = np.asarray(plant["grf"], float)
    if IFPC_GRF_SMOOTH_S > 0:
        grf = np.column_stack([_smooth(grf[:, i], int(IFPC_GRF_SMOOTH_S / dt)) for i in range(3)])
    des = np.asarray(fw["grf_des"], float)[a]
    err = des - grf[b]
    out["grf_x_rms_err_N"] = _rms(err[:, 0])
    out["grf_z_rms_err_N"] = _rms(err[:, 2])
    if "grf_z_fsr" in fw:
        out["grf_z_fsr_rms_err_N"] = _rms(des[:, 2] - np.asarray(fw["grf_z_fsr"], float)[a])
    zmp = np.asarray(plant["zmp_xy"], float)[b]
    ok = np.all(np.isfinite(zmp), axis=1)
    if ok.any() and ref.pads_xy is not None:
        out["zmp_margin_min_mm"] = float(support_margin_m(zmp[ok], ref.pads_xy).min() * 1e3)
    if "hand_des" in fw and "hands_active" in fw:
        active = np.nan_to_num(np.asarray(fw["hands_active"], float)[a]) > 0
        if active.any():
            t_on = run_t[a][active].min()
            late = active & (run_t[a] >= t_on + 1.0)
            errs = []
            for i, j in zip(a[late], b[late]):
                h = ref.hands_for(plant["leg_q"][j], plant["upper_q"][j])
                true = np.concatenate([h["left"], h["right"]])
                d = (true - fw["hand_des"][i]).reshape(2, 3)
                errs.append(np.linalg.norm(d, axis=1).max())
            if errs:
                out["hand_err_after_1s_mm"] = float(np.max(errs) * 1e3)
                out["hand_err_after_1s_rms_mm"] = _rms(np.array(errs) * 1e3)
    return out


def steps_taken(fw: dict[str, np.ndarray], fell_at_s: float | None) -> int:
    """Steps the robot finished: the plan's step number (step_index, 0-based, -1 before the first)
    is the count of steps begun; after a fall the step in progress then does not count (it was
    the number of steps played, so a robot that fell in step 2 of 4 reported 4), unless the plan
    had already played to its end."""
    step = np.asarray(fw["step_index"], dtype=float)
    if fell_at_s is None:
        return int(np.nanmax(step)) + 1
    before = np.asarray(fw["fb_tick"], dtype=float) * 1e-3 < fell_at_s
    if not before.any():
        return 0
    plan = np.asarray(fw["plan_index"], dtype=float)
    finished = np.nanmax(plan[before]) >= np.nanmax(plan)
    return max(int(np.nanmax(step[before])) + int(finished), 0)


def compute_metrics(out: Path, *, scenario: str, controller: str, mode: str, compensation: bool,
                    arm_swing: bool, wall_s: float, frames_total: int, judged_from_s: float,
                    walking: bool) -> dict[str, Any]:
    plant = _load(out / "plant.npz")
    fw = _load(out / "pc104.npz")
    ps = _json(out / "plant_summary.json")
    s104 = _json(out / "pc104_summary.json")
    satm = _json(out / "atmega_summary.json")
    sim_s = float(ps.get("sim_time_s", 0.0))
    m: dict[str, Any] = {
        "scenario": scenario, "controller": controller, "mode": mode, "compensation": compensation,
        "arm_swing": arm_swing, "sim_s": sim_s, "wall_s": wall_s,
        "realtime_factor": (sim_s / float(ps["wall_time_s"])) if ps.get("wall_time_s") else None,
        "fell": bool(ps.get("fell", plant is not None and bool(np.any(plant.get("fell", False))))),
        "fell_at_s": ps.get("fell_at_s"),
    }
    m.update(zmp_errors(fw or {}, plant, judged_from_s))
    m.update(yaw_metrics(fw, plant, from_s=0.5 if walking else 0.0))
    if controller == "ifpc":
        m.update(ifpc_metrics(fw, plant))
    if walking and plant is not None:
        # heading and distance up to a fall: a fallen robot's base spins and slides (+-100 deg)
        n = len(plant["t"]) if m["fell_at_s"] is None else max(int(np.searchsorted(plant["t"], m["fell_at_s"])), 1)
        yaw = np.unwrap(np.asarray(plant["base_rpy"], dtype=float)[:n, 2])
        m["heading_drift_deg"] = float(np.degrees(yaw[-1] - yaw[0]))
        m["steps"] = steps_taken(fw, m["fell_at_s"]) if fw is not None and "step_index" in fw else None
        pos = np.asarray(plant["base_pos"], dtype=float)[:n]
        m["distance_m"] = float(pos[-1, 0] - pos[0, 0])
    dc, sv = ps.get("dc", {}), ps.get("servo", {})
    m["deadline_misses"] = {
        "DcMotorCmd": int(dc.get("missing", 0)) + int(dc.get("late", 0)),
        "ServoPulse": int(sv.get("missing", 0)) + int(sv.get("late", 0)),
        "pc104_task": int(s104.get("deadline_misses", 0)),
        "atmega_task": int(satm.get("deadline_misses", 0)),
    }
    # real time: how many of the DcMotorCmd misses came right after the plant itself overran a
    # period (plant/rate_monitor.py: the PC104 had less than a period), i.e. the emulator's lateness
    m["deadline_misses_after_plant_overrun"] = {"DcMotorCmd": int(dc.get("after_plant_overrun", 0))}
    ticks = int(ps.get("ticks", 0) or 0)       # periods each message was due: 1 ms and 20 ms
    m["deadline_periods"] = {"DcMotorCmd": ticks, "ServoPulse": ticks // 20}
    errs = [ps.get("codec_errors", {}), s104.get("frames", {}), satm.get("frames", {})]
    m["frames"] = {
        "total": frames_total,
        "malformed": sum(int(e.get("wrong_length", 0)) + int(e.get("out_of_range", 0)) + int(e.get("undecodable", 0))
                         for e in errs),
        "unknown": sum(int(e.get("unknown_id", 0)) for e in errs),
    }
    m["compute_us"] = {"pc104_p50": s104.get("compute_p50_us"), "pc104_p99": s104.get("compute_p99_us"),
                       "plant_step_p50": ps.get("step_p50_us")}
    if fw is not None and "push_hold" in fw:   # ticks HuroSot held its compensation through a push
        m["push_hold_ms"] = int(np.count_nonzero(np.asarray(fw["push_hold"]) > 0))
    if ps.get("faults"):   # what was injected (plant/faults.py) and what the firmware and the plant did
        m["faults"] = {f["fault"]: int(f["frames"]) for f in ps["faults"]}
        safe = int(np.count_nonzero(np.asarray(fw["mode"]) == PC104_MODE_SAFE)) if fw is not None and "mode" in fw else None
        m["fault_response"] = {
            "pc104_safe_ms": safe, "pc104_feedback_timeouts": int(s104.get("feedback_timeouts", 0)),
            # ticks computed with each feedback kind stale (missing, or a board stuck on one reading)
            "pc104_stale_ms": s104.get("stale_ticks"),
            "dc_watchdog_trips": int(dc.get("trips", 0)), "dc_watchdog_recoveries": int(dc.get("recoveries", 0)),
            "servo_watchdog_trips": int(sv.get("trips", 0)), "servo_watchdog_recoveries": int(sv.get("recoveries", 0))}
    # where a run's CPU goes, per 1 ms tick and process (loops only, start-up excluded)
    m["cpu_per_tick_us"] = {"plant": ps.get("cpu_per_tick_us")}
    for node, s in (("pc104", s104), ("atmega", satm)):
        if ticks and s.get("loop_cpu_s") is not None:
            m["cpu_per_tick_us"][node] = float(s["loop_cpu_s"]) / ticks * 1e6
    return m
