"""Scenarios, chosen by name with parameters: what the world does to the robot besides gravity.

  flat        the floor, nothing else.
  tilt-board  the robot stands on a 1 m x 1 m board (it replaces the floor) hinged about a line
              parallel to the world y axis through (pivot_x_m, 0, 0) on its top face. From
              start_s the board pitches at rate_deg_s until it reaches angle_deg, then holds.
              angle_deg > 0 raises the board's front (+x) edge: toes up, the ZMP runs to the heels
              as in the paper's section 4.3 (a rotation of -angle_deg about +y, right-hand rule).
              Parameters: angle_deg=5.0, rate_deg_s=5.0, start_s=2.0, pivot_x_m=0.0.
              The board is a position-controlled hinge, so its contacts see its real velocity.
  push        a force on the torso's centre of mass, in world axes: force_n=[x, y, z] N for
              duration_s from time_s (defaults [8, 0, 0] N, 0.1 s, 2.0 s); or impulse_ns=[x, y, z]
              N s, spread over duration_s.
Perturbations of the plant against the nominal model (link mass scale, friction, FSR gain) are
PlantConfig fields; scenario_params may also carry link_mass_scale={link: factor} and
nominal=True (no part-to-part spread).
"""
from __future__ import annotations

import math

import numpy as np
import pybullet as pb

COMMON_KEYS = {"link_mass_scale", "nominal"}


class Scenario:
    """Base: a flat floor. Subclasses override setup() and before_step()."""
    name = "flat"
    floor = True
    defaults: dict = {}

    def __init__(self, params: dict) -> None:
        unknown = set(params) - set(self.defaults) - COMMON_KEYS
        if unknown:
            raise ValueError(f"scenario {self.name!r} has no parameter(s) {sorted(unknown)}; "
                             f"it takes {sorted(self.defaults) or 'none'}")
        self.p = {**self.defaults, **{k: v for k, v in params.items() if k not in COMMON_KEYS}}
        for k, d in self.defaults.items():
            if isinstance(d, float):
                try:
                    self.p[k] = float(self.p[k])
                except (TypeError, ValueError):
                    raise ValueError(f"scenario {self.name!r}: {k} must be a number, got {self.p[k]!r}") from None
                if not np.isfinite(self.p[k]):
                    raise ValueError(f"scenario {self.name!r}: {k} must be finite, got {self.p[k]!r}")

    def setup(self, world) -> None:
        """Called once after the robot is loaded."""

    def before_step(self, world, t: float) -> None:
        """Called every tick before physics steps from t to t + dt (s)."""

    def board_angle(self, world) -> float:
        """Board rotation about world +y (rad); 0 without a board."""
        return 0.0


class TiltBoard(Scenario):
    name = "tilt-board"
    floor = False
    defaults = {"angle_deg": 5.0, "rate_deg_s": 5.0, "start_s": 2.0, "pivot_x_m": 0.0}
    SIZE = (1.0, 1.0, 0.02)
    MASS = 5.0

    def __init__(self, params: dict) -> None:
        super().__init__(params)
        if float(self.p["rate_deg_s"]) <= 0:
            raise ValueError("tilt-board rate_deg_s must be > 0")

    def setup(self, world) -> None:
        c = world.cid
        hx, hy, hz = (s / 2 for s in self.SIZE)
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[hx, hy, hz], collisionFramePosition=[0, 0, -hz],
                                      physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[hx, hy, hz], visualFramePosition=[0, 0, -hz],
                                   rgbaColor=[0.6, 0.45, 0.3, 1], physicsClientId=c)
        self.board = pb.createMultiBody(
            baseMass=0, basePosition=[float(self.p["pivot_x_m"]), 0, 0],
            linkMasses=[self.MASS], linkCollisionShapeIndices=[col], linkVisualShapeIndices=[vis],
            linkPositions=[[0, 0, 0]], linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, -hz]], linkInertialFrameOrientations=[[0, 0, 0, 1]],
            linkParentIndices=[0], linkJointTypes=[pb.JOINT_REVOLUTE], linkJointAxis=[[0, 1, 0]],
            physicsClientId=c)
        pb.changeDynamics(self.board, 0, lateralFriction=world.friction, physicsClientId=c)
        world.add_ground(self.board)

    def target(self, t: float) -> tuple[float, float]:
        """(angle about +y rad, rate rad/s) the hinge follows at time t."""
        p = self.p
        full = math.radians(float(p["angle_deg"]))
        rate = math.radians(float(p["rate_deg_s"]))
        dt = t - float(p["start_s"])
        if dt <= 0:
            return 0.0, 0.0
        if rate * dt >= abs(full):
            return -full, 0.0
        s = math.copysign(1.0, full)
        return -s * rate * dt, -s * rate

    def before_step(self, world, t: float) -> None:
        ang, vel = self.target(t + world.dt)
        pb.setJointMotorControl2(self.board, 0, pb.POSITION_CONTROL, targetPosition=ang, targetVelocity=vel,
                                 force=5000.0, positionGain=0.5, velocityGain=1.0, physicsClientId=world.cid)

    def board_angle(self, world) -> float:
        return float(pb.getJointState(self.board, 0, physicsClientId=world.cid)[0])


class Push(Scenario):
    name = "push"
    defaults = {"time_s": 2.0, "force_n": [8.0, 0.0, 0.0], "duration_s": 0.1, "impulse_ns": None}

    def __init__(self, params: dict) -> None:
        super().__init__(params)
        dur = float(self.p["duration_s"])
        if dur <= 0:
            raise ValueError("push duration_s must be > 0")
        vec = self.p["impulse_ns"] if self.p["impulse_ns"] is not None else self.p["force_n"]
        try:
            v = np.asarray(vec, dtype=float).reshape(3)
        except (TypeError, ValueError):
            raise ValueError(f"push force_n / impulse_ns must be 3 numbers, got {vec!r}") from None
        self.force = v / dur if self.p["impulse_ns"] is not None else v

    def before_step(self, world, t: float) -> None:
        t0 = float(self.p["time_s"])
        if t0 <= t < t0 + float(self.p["duration_s"]) - 1e-9:
            pos = world.link_state(world.torso)[0]
            pb.applyExternalForce(world.robot, world.torso, self.force.tolist(), pos.tolist(), pb.WORLD_FRAME,
                                  physicsClientId=world.cid)


SCENARIOS: dict[str, type[Scenario]] = {"flat": Scenario, "tilt-board": TiltBoard, "push": Push}


def make_scenario(name: str, params: dict | None = None) -> Scenario:
    """The scenario called `name` with its parameters; ValueError (one line) if unknown."""
    try:
        cls = SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; choose one of {sorted(SCENARIOS)}") from None
    return cls(dict(params or {}))
