"""PNG plots of a run: ZMP (measured, desired, ground truth), yaw moment, joint tracking."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tools.run_metrics import NM_TO_KGCM2S2, _load


def _plt():  # type: ignore[no-untyped-def]
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_run(out: Path) -> list[Path]:
    """Write the plots the logs allow; returns their paths."""
    plant = _load(out / "plant.npz")
    fw = _load(out / "pc104.npz")
    plt = _plt()
    written: list[Path] = []
    faults = [(f"fault {spec}", t0, t1) for spec, t0, t1 in _fault_windows(out)]
    if fw is not None and "zmp_meas" in fw:
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        t = fw["fb_tick"] * 1e-3
        for i, (ax, axis) in enumerate(zip(axes, "xy")):
            ax.plot(t, fw["zmp_meas"][:, i] * 1e3, label="measured (FSR)", lw=0.8)
            ax.plot(t, fw["zmp_des"][:, i] * 1e3, label="desired", lw=1.2)
            if plant is not None:
                ax.plot(plant["t"], plant["zmp_xy"][:, i] * 1e3, label="ground truth", lw=0.8, alpha=0.7)
            ax.set_ylabel(f"ZMP {axis} [mm]")
            ax.grid(True, alpha=0.3)
        _shade(axes, faults)
        _shade(axes, hold_windows(fw), color="0.6")
        axes[0].legend(loc="best", fontsize=8)
        axes[-1].set_xlabel("time [s]")
        fig.suptitle("ZMP in the feet frame")
        written.append(_save(fig, out / "zmp.png", plt))
    if plant is not None and "yaw_moment" in plant:
        fig, ax = plt.subplots(figsize=(9, 3.5))
        ax.plot(plant["t"], np.ravel(plant["yaw_moment"]) * NM_TO_KGCM2S2, lw=0.6, label="ground (plant)")
        if fw is not None and "yaw_planned" in fw:
            ax.plot(fw["fb_tick"] * 1e-3, fw["yaw_planned"] * NM_TO_KGCM2S2, lw=1.2, label="planned (eq. 3)")
        if fw is not None and "yaw_planned_noswing" in fw:
            ax.plot(fw["fb_tick"] * 1e-3, fw["yaw_planned_noswing"] * NM_TO_KGCM2S2, lw=1.0, ls="--",
                    label="planned, no arm swing")
        ax.set_ylabel("yaw moment [kg cm^2/s^2]")
        ax.set_xlabel("time [s]")
        ax.grid(True, alpha=0.3)
        _shade([ax], faults)
        ax.legend(fontsize=8)
        written.append(_save(fig, out / "yaw_moment.png", plt))
    if fw is not None and "q_des" in fw:
        fig, axes = plt.subplots(3, 4, figsize=(12, 7), sharex=True)
        t = fw["fb_tick"] * 1e-3
        names = [str(n) for n in plant["leg_joints"]] if plant is not None and "leg_joints" in plant else \
            [f"joint {i}" for i in range(12)]
        for i, ax in enumerate(axes.flat):
            ax.plot(t, np.degrees(fw["q_des"][:, i]), lw=1.0, label="desired")
            ax.plot(t, np.degrees(fw["leg_q"][:, i]), lw=0.7, label="encoder")
            ax.set_title(names[i], fontsize=8)
            ax.tick_params(labelsize=7)
        _shade(list(axes.flat), faults)
        axes[0, 0].legend(fontsize=7)
        fig.suptitle("leg joint tracking [deg]")
        written.append(_save(fig, out / "joints.png", plt))
    if fw is not None and "grf_des" in fw and "run_t" in fw:
        written += plot_ifpc(out, fw, plant, plt)
    return written


def plot_ifpc(out: Path, fw: dict[str, np.ndarray], plant: dict[str, np.ndarray] | None, plt) -> list[Path]:  # type: ignore[no-untyped-def]
    """The ifpc-ellipse run as the paper's figures, time = the IFPC's scenario time: hands
    (Fig. 5), ground force x and z (Figs. 7, 8), ground torque about y (Fig. 9), ZMP with the
    pads' support polygon (Fig. 10), and the CoM (desired and the model's at the references)."""
    from tools.run_metrics import _aligned          # the same tick alignment as the metrics
    run_t = np.asarray(fw["run_t"], float)
    sel = np.isfinite(run_t) & (run_t >= 0)
    if not sel.any():
        return []
    t = run_t[sel]
    written: list[Path] = []
    a = b = None
    if plant is not None:
        a, b = _aligned(fw, plant, sel)
    # Figs. 7-9: ground reaction force x, z and torque about y
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for ax, i, lab in ((axes[0], 0, "F_x [N]"), (axes[1], 2, "F_z [N]")):
        if a is not None and len(a):
            ax.plot(run_t[a], plant["grf"][b, i], lw=0.5, alpha=0.7, label="measured (plant truth)")
        if i == 2 and "grf_z_fsr" in fw:
            ax.plot(t, fw["grf_z_fsr"][sel], lw=0.5, alpha=0.7, label="FSR sum")
        ax.plot(t, fw["grf_des"][sel, i], lw=1.3, label="desired")
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    if a is not None and len(a) and "tau_y_des" in fw:
        zx = plant["zmp_xy"][b, 0]
        axes[2].plot(run_t[a], -zx * plant["grf"][b, 2], lw=0.5, alpha=0.7, label="measured (-x_zmp F_z)")
        axes[2].plot(t, fw["tau_y_des"][sel], lw=1.3, label="desired (L_G = 0)")
        axes[2].legend(fontsize=7)
    axes[2].set_ylabel("tau_y [N m]")
    axes[2].grid(True, alpha=0.3)
    axes[-1].set_xlabel("IFPC time [s]")
    fig.suptitle("ground reaction at the feet-frame origin (paper Figs. 7-9)")
    written.append(_save(fig, out / "ifpc_grf.png", plt))
    # Fig. 10: ZMP and the support polygon margin
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for i, axis in enumerate("xy"):
        if a is not None and len(a):
            axes[i].plot(run_t[a], plant["zmp_xy"][b, i] * 1e3, lw=0.6, label="true (plant)")
        axes[i].plot(t, fw["zmp_meas"][sel, i] * 1e3, lw=0.5, alpha=0.6, label="FSR")
        axes[i].plot(t, fw["zmp_des"][sel, i] * 1e3, lw=1.2, label="desired (model)")
        axes[i].set_ylabel(f"ZMP {axis} [mm]")
        axes[i].grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("IFPC time [s]")
    fig.suptitle("ZMP in the feet frame (paper Fig. 10)")
    written.append(_save(fig, out / "ifpc_zmp.png", plt))
    # Fig. 5: vertical (and fore-aft) hand positions, desired vs true
    if "hand_des" in fw and a is not None and len(a):
        from firmware_py.ifpc import IfpcController, ifpc_start_pose
        from firmware_py.ifpc_model import IfpcModel
        import hsrv_description
        ref = IfpcController(IfpcModel.from_urdf(hsrv_description.urdf_path()))
        ref.reset(*ifpc_start_pose())
        k = slice(None, None, 5)
        aa, bb = a[k], b[k]
        true = np.array([np.concatenate([h["left"], h["right"]]) for h in
                         (ref.hands_for(plant["leg_q"][j], plant["upper_q"][j]) for j in bb)])
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        for ax, c, lab in ((axes[0], 2, "z"), (axes[1], 0, "x")):
            for side, o in (("left", 0), ("right", 3)):
                ax.plot(run_t[aa], true[:, o + c] * 1e3, lw=0.8, label=f"{side} true")
                ax.plot(run_t[aa], fw["hand_des"][aa, o + c] * 1e3, lw=1.0, ls="--", label=f"{side} desired")
            ax.set_ylabel(f"hand {lab} [mm]")
            ax.grid(True, alpha=0.3)
        axes[0].legend(fontsize=7, ncol=2)
        axes[-1].set_xlabel("IFPC time [s]")
        fig.suptitle("hand positions, feet frame (paper Fig. 5)")
        written.append(_save(fig, out / "ifpc_hands.png", plt))
    # CoM: desired ellipse and the model's at the references
    if "com_des" in fw:
        fig, ax = plt.subplots(figsize=(6, 4.5))
        ax.plot(fw["com_des"][sel, 0] * 1e3, fw["com_des"][sel, 2] * 1e3, lw=1.2, label="desired")
        if "com_model" in fw:
            ax.plot(fw["com_model"][sel, 0] * 1e3, fw["com_model"][sel, 2] * 1e3, lw=0.7, label="model at the references")
        ax.set_xlabel("CoM x [mm]")
        ax.set_ylabel("CoM z [mm]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title("CoM ellipse (paper Fig. 4)")
        written.append(_save(fig, out / "ifpc_com.png", plt))
    return written


def _fault_windows(out: Path) -> list[tuple[str, float, float]]:
    """(spec, start s, end s) of the faults the plant injected (plant_summary.json), if any."""
    try:
        faults = json.loads((out / "plant_summary.json").read_text()).get("faults") or []
    except (OSError, ValueError):
        return []
    return [(str(f["fault"]), float(f["start_s"]), float(f["end_s"])) for f in faults if "start_s" in f]


def hold_windows(fw: dict[str, np.ndarray]) -> list[tuple[str, float, float]]:
    """(name, start s, end s) of the HuroSot push holds in a PC104 log (firmware_py/hurosot.py)."""
    if "push_hold" not in fw:
        return []
    held = np.r_[0, (np.asarray(fw["push_hold"]) > 0).astype(int), 0]
    edges = np.flatnonzero(np.diff(held))
    t = np.asarray(fw["fb_tick"]) * 1e-3
    return [("push hold", float(t[a]), float(t[b - 1]) + 1e-3) for a, b in zip(edges[::2], edges[1::2])]


def _shade(axes, windows: list[tuple[str, float, float]], color: str | None = None) -> None:  # type: ignore[no-untyped-def]
    """Mark each (name, start s, end s) window, each name labelled once on the first axis (for its
    legend)."""
    for i, ax in enumerate(axes):
        seen: set[str] = set()
        for j, (name, t0, t1) in enumerate(windows):
            label = name if i == 0 and name not in seen else None
            seen.add(name)
            ax.axvspan(t0, t1, color=color or f"C{3 + j % 6}", alpha=0.2, lw=0, label=label)


def _save(fig, path: Path, plt) -> Path:  # type: ignore[no-untyped-def]
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
