"""The PyBullet world: floor, the HSR-V multibody, torque-controlled joints, FSR pad sensors.

Choices (DESIGN section 5; each with its reasons and measurements in plant/PHYSICS.md):
- DIRECT by default (GUI when asked), fixed 1 ms step, deterministic overlapping pairs, one
  physics client per World; URDF_USE_INERTIA_FROM_FILE; torque control (default motors off).
- Reflected rotor inertia added to the links about each joint axis (PyBullet has no armature),
  with the fictitious momentum it brings removed by a rotor correction (plant/rotor.py).
- Fixed links merged before loading, with exact lumping of masses, COMs and inertias (PyBullet's
  URDF_MERGE_FIXED_LINKS ignores inertial origins); the FSR pads are spheres of the foot's
  compound shape, their normal forces read from the contact points of each pad's quadrant.
- Robot links never collide with each other (one collision group); wrists and grippers are
  kinematic (their RC servo model gives their angles); arm links have no collision shapes.
- What a tick costs and what was measured and not used: plant/PHYSICS.md.
"""
from __future__ import annotations

import math
import os
import sys
import tempfile
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as pb

import hsrv_description
from plant.rotor import compile_update

GRAVITY = 9.81
PARENT_SHARE_JOINTS = ("HipRoll", "HipPitch")  # also give their armature to the parent link
DEFAULT_FRICTION = 0.8   # rubber pads on a board
ROBOT_GROUP = 4                       # collision filter group of every robot link
ROBOT_MASK = 0xFFFF & ~ROBOT_GROUP    # ... which pairs with everything but the robot itself
# servos whose joints PyBullet does not simulate (fixed at the standing pose, lumped into the
# forearm); their angle comes from the RC servo model alone: see plant/PHYSICS.md
KINEMATIC_SERVOS = ("LWristRoll", "LGripper", "RWristRoll", "RGripper")
ARM_ROOTS = ("LShoulderPitch", "RShoulderPitch")   # the links below these: no collision shapes
ARM_COLLISION = False
ROTOR_CORRECTION = True               # remove the armature's fictitious momentum (plant/PHYSICS.md)
ROTOR_FILTER_S = 0.005                # time constant of the correction's low-pass (plant/PHYSICS.md)


# ---- URDF: freeze kinematic joints, strip arm collisions ------------------------------------
def _axis_rotation(axis, angle: float) -> np.ndarray:
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def freeze_joints(urdf_text: str, angles: dict[str, float]) -> str:
    """Turn each named revolute joint into a fixed joint at the given angle (rad): the joint
    origin's rotation becomes R_origin Rot(axis, angle), so the child sits where it would."""
    root = ET.fromstring(urdf_text)
    found = set()
    for j in root.findall("joint"):
        name = j.get("name")
        if name not in angles:
            continue
        ax = j.find("axis")
        axis = [float(v) for v in (ax.get("xyz", "1 0 0") if ax is not None else "1 0 0").split()]
        xyz, rot = _origin(j)
        _set_origin(j, xyz, rot @ _axis_rotation(axis, float(angles[name])))
        j.set("type", "fixed")
        for tag in ("axis", "limit", "dynamics"):
            for el in j.findall(tag):
                j.remove(el)
        found.add(name)
    if found != set(angles):
        raise RuntimeError(f"the URDF has no joint(s) {sorted(set(angles) - found)} to freeze")
    return ET.tostring(root, encoding="unicode")


def strip_collisions_below(urdf_text: str, root_joints) -> tuple[str, list[str]]:
    """Remove every <collision> of the links at and below the child links of root_joints
    (visuals stay). Returns (URDF text, names of the links stripped)."""
    root = ET.fromstring(urdf_text)
    links = {el.get("name"): el for el in root.findall("link")}
    children: dict[str, list[str]] = {}
    start = []
    for j in root.findall("joint"):
        children.setdefault(j.find("parent").get("link"), []).append(j.find("child").get("link"))
        if j.get("name") in root_joints:
            start.append(j.find("child").get("link"))
    if len(start) != len(tuple(root_joints)):
        raise RuntimeError(f"the URDF lacks some of the joints {list(root_joints)}")
    stripped = []
    while start:
        name = start.pop()
        stripped.append(name)
        for el in links[name].findall("collision"):
            links[name].remove(el)
        start.extend(children.get(name, []))
    return ET.tostring(root, encoding="unicode"), stripped


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _matrix_rpy(m: np.ndarray) -> tuple[float, float, float]:
    return (math.atan2(m[2, 1], m[2, 2]), math.atan2(-m[2, 0], math.hypot(m[2, 1], m[2, 2])),
            math.atan2(m[1, 0], m[0, 0]))


def _origin(el) -> tuple[np.ndarray, np.ndarray]:
    o = el.find("origin")
    if o is None:
        return np.zeros(3), np.eye(3)
    xyz = np.array([float(v) for v in o.get("xyz", "0 0 0").split()])
    return xyz, _rpy_matrix([float(v) for v in o.get("rpy", "0 0 0").split()])


def _set_origin(el, xyz: np.ndarray, rot: np.ndarray) -> None:
    o = el.find("origin")
    if o is None:
        o = ET.Element("origin")
        el.insert(0, o)
    o.set("xyz", " ".join(repr(float(v)) for v in xyz))
    o.set("rpy", " ".join(repr(float(v)) for v in _matrix_rpy(rot)))


def merge_fixed_links(urdf_text: str, mass_scale: float = 1.0,
                      link_scale: dict[str, float] | None = None) -> tuple[str, dict, dict[str, float]]:
    """Lump every link on a fixed joint into its nearest moving ancestor (the "host").

    Masses (times mass_scale and link_scale[name]) add, centres of mass combine, inertia tensors
    combine about the common centre by the parallel-axis theorem; collision and visual shapes
    and joints hanging below move over with composed origins. Returns (URDF text,
    frames {merged link: (host link, xyz (3,), rotation (3,3)) of its frame in the host frame},
    masses {every original link: its scaled mass, kg}).
    """
    root = ET.fromstring(urdf_text)
    links = {el.get("name"): el for el in root.findall("link")}
    joints = root.findall("joint")
    into = {j.find("child").get("link"): j for j in joints}
    place: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}

    def host_of(name: str) -> tuple[str, np.ndarray, np.ndarray]:
        if name not in place:
            j = into.get(name)
            if j is None or j.get("type") != "fixed":
                place[name] = (name, np.zeros(3), np.eye(3))
            else:
                h, p, r = host_of(j.find("parent").get("link"))
                xyz, rj = _origin(j)
                place[name] = (h, p + r @ xyz, r @ rj)
        return place[name]

    scale = link_scale or {}
    parts: dict[str, list[tuple[float, np.ndarray, np.ndarray]]] = {}
    masses: dict[str, float] = {}
    for name, el in links.items():
        h, p, r = host_of(name)
        inertial = el.find("inertial")
        if inertial is not None:
            s = float(mass_scale) * float(scale.get(name, 1.0))
            m = float(inertial.find("mass").get("value")) * s
            i = inertial.find("inertia")
            g = {k: float(i.get(k, 0.0)) * s for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
            tensor = np.array([[g["ixx"], g["ixy"], g["ixz"]], [g["ixy"], g["iyy"], g["iyz"]],
                               [g["ixz"], g["iyz"], g["izz"]]])
            c, rc = _origin(inertial)
            rot = r @ rc
            parts.setdefault(h, []).append((m, p + r @ c, rot @ tensor @ rot.T))
            masses[name] = m
        if h != name:
            for shape in el.findall("visual") + el.findall("collision"):
                xyz, rs = _origin(shape)
                _set_origin(shape, p + r @ xyz, r @ rs)
                links[h].append(shape)
    for j in joints:
        parent = j.find("parent").get("link")
        h, p, r = host_of(parent)
        if j.get("type") == "fixed":
            root.remove(j)
        elif h != parent:
            xyz, rj = _origin(j)
            _set_origin(j, p + r @ xyz, r @ rj)
            j.find("parent").set("link", h)
    for name, el in links.items():
        if host_of(name)[0] != name:
            root.remove(el)
            continue
        group = parts.get(name)
        if not group:
            continue
        if len(group) == 1:                        # nothing merged in: the URDF's numbers as they are
            m, com, tensor = group[0]
        else:
            m = sum(g[0] for g in group)
            com = sum(g[0] * g[1] for g in group) / m
            tensor = np.zeros((3, 3))
            for mi, ci, ii in group:
                d = ci - com
                tensor += ii + mi * (d @ d * np.eye(3) - np.outer(d, d))
        tensor[np.abs(tensor) < 1e-12 * np.trace(tensor)] = 0.0
        old = el.find("inertial")
        idx = list(el).index(old)
        el.remove(old)
        new = ET.Element("inertial")
        ET.SubElement(new, "origin", xyz=" ".join(repr(float(v)) for v in com), rpy="0 0 0")
        ET.SubElement(new, "mass", value=repr(float(m)))
        ET.SubElement(new, "inertia", **{k: repr(float(tensor[a, b])) for k, a, b in (
            ("ixx", 0, 0), ("ixy", 0, 1), ("ixz", 0, 2), ("iyy", 1, 1), ("iyz", 1, 2), ("izz", 2, 2))})
        el.insert(idx, new)
    frames = {n: v for n, v in place.items() if v[0] != n}
    return ET.tostring(root, encoding="unicode"), frames, masses



def gui_unavailable() -> str | None:
    """Why PyBullet's window cannot open here (None: it may): checked before anything starts."""
    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        return "the PyBullet GUI needs a display (DISPLAY is not set); run without --gui"
    return None

class World:
    """One PyBullet client holding the floor and one HSR-V."""

    def __init__(self, hw: dict, *, dt: float = 0.001, gui: bool = False,
                 armature: dict[str, float] | None = None, mass_scale: float = 1.0,
                 link_mass_scale: dict[str, float] | None = None, friction: float | None = None,
                 floor: bool = True, kinematic: tuple[str, ...] | None = None,
                 arm_collision: bool | None = None, rotor_gear: dict[str, float] | None = None,
                 rotor_correction: bool | None = None) -> None:
        """kinematic: joints frozen at their standing-pose angle, their angle supplied from
        outside (kinematic_q; default KINEMATIC_SERVOS); arm_collision: keep the arm links'
        collision shapes (default ARM_COLLISION); rotor_gear: gear ratio of the joints whose
        armature is a geared rotor (their real rotor momentum J_r N qd is kept); rotor_correction:
        remove the armature's fictitious momentum (default ROTOR_CORRECTION, see the module
        docstring)."""
        self.hw = hw
        self.dt = dt
        if gui and (why := gui_unavailable()):
            raise ValueError(why)
        self.cid = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self.cid < 0:
            raise ValueError("PyBullet could not connect (the GUI needs a display; try without --gui)")
        c = self.cid
        pb.setTimeStep(dt, physicsClientId=c)
        pb.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        pb.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=c)
        if gui:
            pb.configureDebugVisualizer(pb.COV_ENABLE_GUI, 0, physicsClientId=c)
            pb.resetDebugVisualizerCamera(0.8, 45, -20, [0, 0, 0.2], physicsClientId=c)
        self.friction = DEFAULT_FRICTION if friction is None else float(friction)
        self.ground_ids: list[int] = []
        if floor:
            shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
            self.floor = pb.createMultiBody(0, shape, physicsClientId=c)
            pb.changeDynamics(self.floor, -1, lateralFriction=self.friction, physicsClientId=c)
            self.add_ground(self.floor)
        else:
            self.floor = -1
        pose = hw["standing_pose"]
        base = list(pose["base_xyz_m"])
        self.kinematic = tuple(KINEMATIC_SERVOS if kinematic is None else kinematic)
        text = hsrv_description.urdf_path().read_text()
        if self.kinematic:
            text = freeze_joints(text, {n: pose["joints"][n] for n in self.kinematic})
        self.no_collision_links: list[str] = []
        if not (ARM_COLLISION if arm_collision is None else arm_collision):
            text, self.no_collision_links = strip_collisions_below(text, ARM_ROOTS)
        text, self.frames, self.masses = merge_fixed_links(text, mass_scale, link_mass_scale)
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="hsrv_merged_")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
            self.robot = pb.loadURDF(path, base, [0, 0, 0, 1], flags=pb.URDF_USE_INERTIA_FROM_FILE,
                                     physicsClientId=c)
        finally:
            os.unlink(path)
        self._index_joints()
        self.base_com_local = np.array(pb.getDynamicsInfo(self.robot, -1, physicsClientId=c)[3])
        self._set_inertia(armature or {})
        self._rotor_setup(armature or {}, rotor_gear or {},
                          ROTOR_CORRECTION if rotor_correction is None else rotor_correction)
        for li in range(-1, pb.getNumJoints(self.robot, physicsClientId=c)):
            pb.changeDynamics(self.robot, li, lateralFriction=self.friction, physicsClientId=c)
            pb.setCollisionFilterGroupMask(self.robot, li, ROBOT_GROUP, ROBOT_MASK, physicsClientId=c)
        self.reset_pose(pose["joints"], base)
        # disable the default velocity motors once; torques from now on
        pb.setJointMotorControlArray(self.robot, self.act_idx, pb.VELOCITY_CONTROL,
                                     forces=[0.0] * len(self.act_idx), physicsClientId=c)
        self.read()

    # ---- setup ------------------------------------------------------------------------------
    def _index_joints(self) -> None:
        c = self.cid
        by_name, link_by_name, axis, parent = {}, {}, {}, {}
        for j in range(pb.getNumJoints(self.robot, physicsClientId=c)):
            info = pb.getJointInfo(self.robot, j, physicsClientId=c)
            by_name[info[1].decode()] = j
            link_by_name[info[12].decode()] = j
            axis[j] = info[13]
            parent[j] = info[16]
        self.joint_index = by_name
        self.parent_link = parent
        self.link_index = link_by_name
        self.link_index[pb.getBodyInfo(self.robot, physicsClientId=c)[0].decode()] = -1
        for name, (host, _, _) in self.frames.items():     # merged links answer for their host
            self.link_index[name] = self.link_index[host]
        self.leg_names = list(self.hw["leg_joints"])
        self.upper_names = list(self.hw["upper_joints"])
        self.pad_names = list(self.hw["fsr_pads"])
        kin = set(self.kinematic)
        if not kin <= set(self.upper_names):
            raise RuntimeError(f"kinematic joints must be upper-body servos, got {sorted(kin - set(self.upper_names))}")
        self.sim_upper_names = [n for n in self.upper_names if n not in kin]
        # where the kinematic joints' angles go in the 28-joint lists (ascending: insert in order)
        self._kin_pos = [12 + self.upper_names.index(n) for n in self.kinematic]
        order = sorted(range(len(self.kinematic)), key=lambda i: self._kin_pos[i])
        self.kinematic = tuple(self.kinematic[i] for i in order)
        self._kin_pos = [self._kin_pos[i] for i in order]
        self.kinematic_q = [float(self.hw["standing_pose"]["joints"][n]) for n in self.kinematic]
        self.kinematic_qd = [0.0] * len(self.kinematic)
        try:
            self.leg_idx = [by_name[n] for n in self.leg_names]
            self.upper_idx = [by_name[n] for n in self.sim_upper_names]
            pad_frames = [self.frames[f"fsr_{n}_pad"] for n in self.pad_names]
            soles = (self.frames["l_foot"], self.frames["r_foot"])
        except KeyError as e:
            raise RuntimeError(f"URDF and hsrv_hardware.json disagree: no joint or fixed link {e}") from None
        self.act_idx = self.leg_idx + self.upper_idx
        self.n_act = len(self.act_idx)
        self.axis = {j: axis[j] for j in self.act_idx}
        self.torso = self.link_index["torso"]
        self.feet = (self.link_index["l_foot"], self.link_index["r_foot"])   # links carrying the soles
        self.foot_links = set(self.feet)
        for host, xyz, rot in soles:
            if not np.allclose(rot, np.eye(3)):
                raise RuntimeError(f"the sole frame is rotated against {host}; World assumes it is not")
        self.sole_offset = [tuple(float(v) for v in s[1]) for s in soles]   # m, in the foot link frame
        # pads per foot: quadrant (x < mid, y < mid) of the foot link frame -> (pad index, centre)
        radius = {n: float(self.hw["fsr"]["pads"][n].get("radius_m", 0.004)) for n in self.pad_names}
        self._pads = []
        for k, foot in enumerate(self.feet):
            mine = [(i, f[1]) for i, f in enumerate(pad_frames) if self.link_index[f[0]] == foot]
            if len(mine) != 4:
                raise RuntimeError(f"foot link {foot} carries {len(mine)} FSR pads, World expects 4")
            mx = sum(c[0] for _, c in mine) / 4
            my = sum(c[1] for _, c in mine) / 4
            table: list = [None] * 4
            for i, c in mine:
                q = 2 * (c[0] < mx) + (c[1] < my)
                if table[q] is not None:
                    raise RuntimeError("the 4 FSR pads of a foot must sit in the 4 corners of the sole")
                table[q] = i
            cz = max(c[2] for _, c in mine)
            zcap = cz - 0.5 * min(radius[self.pad_names[i]] for i, _ in mine)   # lower caps end here
            plate = self._lowest_other_shape(foot, [c for _, c in mine])
            if plate is not None and plate <= zcap:
                raise RuntimeError(f"foot link {foot}: a non-pad shape reaches below the pads' lower caps")
            self._pads.append((float(mx), float(my), tuple(table), float(zcap)))
        self._read_links = [self.torso, *self.feet]      # + the armature links (_rotor_setup)

    def _lowest_other_shape(self, foot: int, pad_centres: list) -> float | None:
        """z (foot link frame) of the lowest point of the foot's shapes that are not pad spheres."""
        lowest = None
        com = pb.getDynamicsInfo(self.robot, foot, physicsClientId=self.cid)[3]
        for s in pb.getCollisionShapeData(self.robot, foot, physicsClientId=self.cid):
            pos = [s[5][i] + com[i] for i in range(3)]          # shape data is relative to the COM frame
            if s[2] == pb.GEOM_SPHERE and any(np.allclose(pos, c, atol=1e-9) for c in pad_centres):
                continue
            if s[2] != pb.GEOM_BOX or not np.allclose(s[6], (0, 0, 0, 1)):
                continue                       # only axis-aligned boxes are checked (the sole plate)
            z = pos[2] - s[3][2] / 2
            lowest = z if lowest is None else min(lowest, z)
        return lowest

    def _foot_frame(self, k: int, state) -> tuple:
        """Flat tuple for read(): foot link origin, x/y/z axes (world), lower-cap plane, pad table."""
        o = state[4]
        m = pb.getMatrixFromQuaternion(state[5], physicsClientId=self.cid)
        mx, my, pad, zcap = self._pads[k]
        return (o[0], o[1], o[2], m[0], m[3], m[6], m[1], m[4], m[7], m[2], m[5], m[8], zcap, mx, my, pad)

    def _armature_links(self, armature: dict[str, float]):
        """Where the reflected rotor inertia of each simulated joint sits: (link, joint name, joint
        index, armature kg m^2, own) for the child link (own) and, for PARENT_SHARE_JOINTS, the
        parent link too (the pelvis side's share: see plant/PHYSICS.md)."""
        for jname, j_arm in armature.items():
            if jname in self.kinematic:
                continue                       # frozen: no joint, no rotor moving against it
            j = self.joint_index[jname]
            yield j, jname, j, float(j_arm), True
            if jname.endswith(PARENT_SHARE_JOINTS):
                yield self.parent_link[j], jname, j, float(j_arm), False

    def _set_inertia(self, armature: dict[str, float]) -> None:
        """Add the reflected rotor inertia (see plant/PHYSICS.md); masses are in the URDF."""
        c = self.cid
        arm_by_link: dict[int, np.ndarray] = {}
        for li, _name, j, j_arm, _own in self._armature_links(armature):
            arm_by_link[li] = arm_by_link.get(li, 0.0) + np.abs(np.array(self.axis[j])) * j_arm
        for li, a in arm_by_link.items():
            info = pb.getDynamicsInfo(self.robot, li, physicsClientId=c)
            if not np.allclose(info[4], (0, 0, 0, 1)):
                raise RuntimeError(f"link {li}: principal inertia axes rotated; the armature needs them aligned")
            pb.changeDynamics(self.robot, li, localInertiaDiagonal=(np.array(info[2]) + a).tolist(),
                              physicsClientId=c)

    def _rotor_setup(self, armature: dict[str, float], gear: dict[str, float], on: bool) -> None:
        """The terms of the armature's fictitious momentum, for the geared joints (those in
        `gear`), wherever _armature_links put their inertia, the parent links they react on, and
        the joints that carry those reactions (plant/rotor.py: one base torque plus joint torques
        instead of one external torque per parent); compiles the per-read update."""
        terms: dict[int, list] = {}
        act_pos = {j: i for i, j in enumerate(self.act_idx)}
        geared = {n: g for n, g in gear.items() if g > 0} if on else {}

        def column(j: int, what: str) -> tuple[int, float]:
            ax = self.axis[j]
            if sorted(abs(v) for v in ax) != [0.0, 0.0, 1.0]:
                raise RuntimeError(f"joint {what}: the rotor correction needs an axis along x, y or z")
            col = max(range(3), key=lambda i: abs(ax[i]))
            return col, 1.0 if ax[col] > 0 else -1.0

        for li, jname, j, j_arm, own in self._armature_links({n: armature.get(n, 0.0) for n in geared}):
            if j_arm <= 0:
                continue
            col, sign = column(j, jname)
            # (axis column, axis sign, armature, act_idx position or -1, J_r N for the real rotor)
            terms.setdefault(li, []).append((col, sign, j_arm, act_pos[j], j_arm / float(geared[jname]))
                                            if own else (col, sign, j_arm, -1, 0.0))
        links = sorted(terms)
        if any(li < 0 for li in links):
            raise RuntimeError("armature on the base link: it has no parent to react on")
        parents = sorted({self.parent_link[li] for li in links})
        # the joints from the base to each parent link (a link's index is that of its joint)
        path: set[int] = set()
        for p in parents:
            while p >= 0:
                path.add(p)
                p = self.parent_link[p]
        if not path <= set(act_pos):
            raise RuntimeError("the rotor correction's reaction path crosses a joint that is not simulated")
        base = [self.torso, *self.feet]
        extra = [li for li in links if li not in base]
        extra += [j for j in sorted(path) if j not in base and j not in extra]
        self._read_links = base + extra
        slot = {li: k for k, li in enumerate(self._read_links)}
        pidx = {p: i for i, p in enumerate(parents)}
        self._rotor_parents = parents

        def frame_of(li: int, col: int) -> int:
            # column col of link li's frame is its parent's where the joint turns about that
            # column with an unrotated joint frame (the legs' parallel pitch axes; the hip roll
            # axis in the hip yaw link): one column computed for several terms
            while True:
                p = self.parent_link[li]
                if p < 0 or p not in slot or self._axis_col(li) != col or not self._unrotated(li):
                    return slot[li]
                li = p

        # per term: (slot of its link's state in read()'s getLinkStates answer, slot of the frame
        # giving its axis, axis column, armature, act_idx position or -1, signed J_r N, parent index)
        self._rotor_terms = [(slot[li], frame_of(li, col), col, arm, pos, sign * real, pidx[self.parent_link[li]])
                             for li in links for col, sign, arm, pos, real in terms[li]]

        def depth(j: int) -> int:
            return 0 if j < 0 else 1 + depth(self.parent_link[j])

        order = sorted(path, key=lambda j: (-depth(j), j))          # deepest first
        at = {j: n for n, j in enumerate(order)}
        proj = []
        for j in order:
            col, sign = column(j, str(j))
            proj.append((act_pos[j], frame_of(j, col), col, sign, pidx.get(j, -1),
                         tuple(at[c] for c in order if self.parent_link[c] == j)))
        self._rotor_proj = (self._rotor_terms, len(parents), proj, pidx.get(-1, -1),
                            tuple(at[c] for c in order if self.parent_link[c] == -1), self.dt,
                            min(1.0, self.dt / ROTOR_FILTER_S))
        self._rotor_fn = compile_update(*self._rotor_proj) if self._rotor_terms else None
        self._rotor_k = [0.0] * len(self._rotor_terms)               # k of each term at the last read
        self._rotor_f = [0.0] * (3 * len(parents))                   # filtered torque per parent
        self._rotor_q = [0.0] * self.n_act                           # their joint-torque part
        self._rotor_b = [0.0, 0.0, 0.0]                              # ... and the base torque
        self._rotor_primed = False                 # False until a read has set _rotor_k (no rate yet)
        self._rotor_on = False                     # torques to apply at the next step
        self._tau: list | None = None              # apply_torques' joint torques for the next step

    def _axis_col(self, j: int) -> int:
        """Which column (0, 1, 2) of its child link's frame joint j turns about (-1: none)."""
        ax = self.axis.get(j)
        if ax is None or sorted(abs(v) for v in ax) != [0.0, 0.0, 1.0]:
            return -1
        return max(range(3), key=lambda i: abs(ax[i]))

    def _unrotated(self, j: int) -> bool:
        """Joint j's frame is its parent's COM frame turned about the axis only (no fixed rotation)."""
        c = self.cid
        return (tuple(pb.getJointInfo(self.robot, j, physicsClientId=c)[15]) == (0.0, 0.0, 0.0, 1.0)
                and tuple(pb.getDynamicsInfo(self.robot, j, physicsClientId=c)[4]) == (0.0, 0.0, 0.0, 1.0))

    @property
    def rotor_torques(self) -> list[tuple[int, list[float]]]:
        """(parent link, filtered reaction torque N m, world) the next step applies (as one base
        torque and joint torques, plant/rotor.py); [] before the correction has a rate."""
        if not self._rotor_on:
            return []
        f = self._rotor_f
        return [(p, f[3 * i:3 * i + 3]) for i, p in enumerate(self._rotor_parents)]

    def _rotor_update(self, states) -> None:
        """Fictitious rotor momentum at this read and the torques that remove its rate."""
        self._rotor_on = self._rotor_fn(states, self.qd_sim, self._rotor_k, self._rotor_f,
                                        self._rotor_q, self._rotor_b, not self._rotor_primed)
        self._rotor_primed = True

    def add_ground(self, body: int) -> None:
        """Register a body the robot stands on (contacts with it are the ground reaction)."""
        self.ground_ids.append(body)

    def reset_pose(self, joints: dict[str, float], base_xyz) -> None:
        """Teleport the robot to a joint configuration and base position, at rest. Kinematic
        joints keep their frozen geometry (their reported angle is kinematic_q's)."""
        c = self.cid
        # PyBullet places the base by its inertial (COM) frame, not the URDF link frame
        com = np.asarray(base_xyz, dtype=float) + self.base_com_local
        pb.resetBasePositionAndOrientation(self.robot, com.tolist(), [0, 0, 0, 1], physicsClientId=c)
        pb.resetBaseVelocity(self.robot, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        for n, q in joints.items():
            if n in self.kinematic:
                continue
            pb.resetJointState(self.robot, self.joint_index[n], q, 0.0, physicsClientId=c)
        self._rotor_primed = False             # a teleport is not a momentum change
        self.read()                            # the sampled state follows the teleport

    @property
    def total_mass(self) -> float:
        return float(sum(self.masses.values()))

    # ---- per tick ---------------------------------------------------------------------------
    def read(self) -> None:
        """Sample the state after the last step, with as few PyBullet calls as it takes: joint
        angles/rates (28), torso and foot link states, the robot's contact points, pad forces.

        Plain floats: at these sizes numpy's per-call overhead was most of the cost.
        """
        c, robot = self.cid, self.robot
        st = pb.getJointStates(robot, self.act_idx, physicsClientId=c)
        self.q_sim = q = [s[0] for s in st]          # the simulated joints (act_idx order)
        self.qd_sim = qd = [s[1] for s in st]
        if self._kin_pos:                             # all 28 (DBC order), kinematic ones spliced in
            q, qd = q[:], qd[:]
            for i, v, w in zip(self._kin_pos, self.kinematic_q, self.kinematic_qd):
                q.insert(i, v)
                qd.insert(i, w)
        self.q_list, self.qd_list = q, qd
        self._q = self._qd = self._pad_f = None
        # computeForwardKinematics: PyBullet's cached link frames are those before the step's
        # position update (one tick old, ~1e-3 rad at the gait's rates); the rotor correction's
        # joint torques need the frames the next step applies them in (plant/rotor.py)
        ls = pb.getLinkStates(robot, self._read_links, computeLinkVelocity=1, computeForwardKinematics=1,
                              physicsClientId=c)
        self.torso_state = ls[0]
        self.foot_states = ls[1:3]
        if self._rotor_terms:
            self._rotor_update(ls)
        if len(self.ground_ids) == 1:
            cps = pb.getContactPoints(robot, self.ground_ids[0], physicsClientId=c)
        else:
            cps = [cp for g in self.ground_ids for cp in pb.getContactPoints(robot, g, physicsClientId=c)]
        self.contacts = cps
        self.pad_force_list = self.pad_forces(cps, self.foot_states)

    def pad_forces(self, contacts, foot_states) -> list[float]:
        """Normal force (N) on each FSR pad (DBC order) from robot contact points (pb.getContactPoints
        tuples) and the two foot link states (pb.getLinkState tuples): see plant/PHYSICS.md."""
        forces = [0.0] * len(self.pad_names)
        if not contacts:
            return forces
        frames = {self.feet[0]: self._foot_frame(0, foot_states[0]), self.feet[1]: self._foot_frame(1, foot_states[1])}
        link = None
        for cp in contacts:                        # PyBullet lists them link by link: unpack per link
            if cp[3] != link:
                link = cp[3]
                fr = frames.get(link)
                if fr is not None:
                    ox, oy, oz, xx, xy, xz, yx, yy, yz, zx, zy, zz, zcap, mx, my, pad = fr
            if fr is None:
                continue
            p = cp[5]                              # the point on the robot's shape, world
            dx, dy, dz = p[0] - ox, p[1] - oy, p[2] - oz
            if dx * zx + dy * zy + dz * zz > zcap:
                continue                           # above the pads' lower caps: the sole plate
            n, a, b = cp[7], cp[11], cp[13]        # normal and friction force, along the sole normal
            forces[pad[2 * (dx * xx + dy * xy + dz * xz < mx) + (dx * yx + dy * yy + dz * yz < my)]] += (
                cp[9] * (n[0] * zx + n[1] * zy + n[2] * zz) + cp[10] * (a[0] * zx + a[1] * zy + a[2] * zz)
                + cp[12] * (b[0] * zx + b[1] * zy + b[2] * zz))
        return forces

    @property
    def q(self) -> np.ndarray:
        if self._q is None:
            self._q = np.array(self.q_list)
        return self._q

    @property
    def qd(self) -> np.ndarray:
        if self._qd is None:
            self._qd = np.array(self.qd_list)
        return self._qd

    @property
    def pad_force(self) -> np.ndarray:
        """(8,) N, normal force on each pad (DBC order), from the last read()."""
        if self._pad_f is None:
            self._pad_f = np.array(self.pad_force_list)
        return self._pad_f

    def sole_frames(self) -> list[tuple[tuple, tuple]]:
        """[(origin xyz, rotation world<-sole as 9 floats row-major)] of the left and right soles,
        from the last read(). The sole frame is the foot link frame moved by the fixed offset."""
        out = []
        for s, (ox, oy, oz) in zip(self.foot_states, self.sole_offset):
            p = s[4]
            m = pb.getMatrixFromQuaternion(s[5], physicsClientId=self.cid)
            out.append(((p[0] + m[0] * ox + m[1] * oy + m[2] * oz, p[1] + m[3] * ox + m[4] * oy + m[5] * oz,
                         p[2] + m[6] * ox + m[7] * oy + m[8] * oz), m))
        return out

    def apply_torques(self, tau) -> None:
        """Joint torques (N m, array or list) for the simulated joints (act_idx: 12 legs, then the
        upper-body servos that are not kinematic), for the next step only (sent by step())."""
        self._tau = tau.tolist() if isinstance(tau, np.ndarray) else tau

    def step(self) -> None:
        """Send the joint torques (plus the rotor correction's) and step 1 dt."""
        c, robot = self.cid, self.robot
        tau, self._tau = self._tau, None
        if self._rotor_on:
            q = self._rotor_q
            pb.setJointMotorControlArray(robot, self.act_idx, pb.TORQUE_CONTROL, physicsClientId=c,
                                         forces=q if tau is None else [a + b for a, b in zip(tau, q)])
            pb.applyExternalTorque(robot, -1, self._rotor_b, pb.WORLD_FRAME, physicsClientId=c)
        elif tau is not None:
            pb.setJointMotorControlArray(robot, self.act_idx, pb.TORQUE_CONTROL, forces=tau, physicsClientId=c)
        pb.stepSimulation(physicsClientId=c)

    def link_state(self, link: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(COM position, rotation matrix world<-link, linear velocity of COM, angular velocity)."""
        c = self.cid
        if link == -1:  # PyBullet reports the base COM frame
            pos, orn = pb.getBasePositionAndOrientation(self.robot, physicsClientId=c)
            v, w = pb.getBaseVelocity(self.robot, physicsClientId=c)
        else:
            s = pb.getLinkState(self.robot, link, computeLinkVelocity=1, physicsClientId=c)
            pos, orn, v, w = s[0], s[1], s[6], s[7]
        rot = np.array(pb.getMatrixFromQuaternion(orn, physicsClientId=c)).reshape(3, 3)
        return np.array(pos), rot, np.array(v), np.array(w)

    def link_state_raw(self, link: int) -> tuple:
        """(COM position, rotation world<-link as 9 floats row-major, COM velocity, angular velocity),
        plain tuples."""
        s = pb.getLinkState(self.robot, link, computeLinkVelocity=1, physicsClientId=self.cid)
        return s[0], pb.getMatrixFromQuaternion(s[1], physicsClientId=self.cid), s[6], s[7]

    def link_frame(self, link: int) -> tuple[np.ndarray, np.ndarray]:
        """(URDF link frame origin, rotation world<-link), queried now."""
        if link == -1:
            pos, orn = pb.getBasePositionAndOrientation(self.robot, physicsClientId=self.cid)
            rot = np.array(pb.getMatrixFromQuaternion(orn, physicsClientId=self.cid)).reshape(3, 3)
            return np.array(pos) - rot @ self.base_com_local, rot
        s = pb.getLinkState(self.robot, link, physicsClientId=self.cid)
        rot = np.array(pb.getMatrixFromQuaternion(s[5], physicsClientId=self.cid)).reshape(3, 3)
        return np.array(s[4]), rot

    def sole_frame(self, side: int) -> tuple[np.ndarray, np.ndarray]:
        """(origin, rotation world<-sole) of the left (0) or right (1) sole frame, queried now."""
        o, rot = self.link_frame(self.feet[side])
        return o + rot @ np.array(self.sole_offset[side]), rot

    def close(self) -> None:
        if self.cid >= 0:
            try:
                pb.disconnect(physicsClientId=self.cid)
            except pb.error:
                pass
            self.cid = -1
