"""Generate the MuJoCo SMPL humanoid (``assets/smpl_humanoid.xml``) from the skeleton tables with PyMJCF.

Run ``python -m jlm_env.physics.mjcf`` to rewrite the committed file (``--check`` only compares).

Model conventions (what :mod:`jlm_env.physics.replay` relies on):
- One body per SMPL joint 0..21, named ``JOINT_NAMES``; the pelvis has a free joint ``root``, every other body
  a ball joint named like the body. Bodies have identity rest orientation and sit at their SMPL rest offsets
  (Y-up SMPL rest axes), so a clip's local rotations are the ball joints' quaternions (wxyz) directly and the
  root quaternion is the clip's joint-0 rotation (which holds the Y-up -> Z-up turn). The pelvis body's
  ``quat`` only sets the standing default ``qpos0``; a free joint ignores it at run time.
- World Z-up with the floor plane at z = 0: a clip's floor is handled by shifting the body by
  ``-floor_height`` (the floor never moves).
- Collision shapes are the neutral SMPL humanoid's (capsules, boxes), plus the hand boxes of SMPL joints
  22/23 attached to the wrist bodies at their offsets. Only humanoid-floor pairs collide (no self
  collision: ``contype=1, conaffinity=0`` on the body, the reverse on the floor).
- The floor has ``margin = 0, gap = FLOOR_GAP``: pairs closer than 5 cm are listed by ``mj_collision`` with
  their signed distance, but only penetrating ones (distance < margin = 0) produce force. (MuJoCo 4
  semantics: detection at ``margin + gap``, force below ``margin``; in MuJoCo 2/3 the gap was subtracted from
  the margin instead, so this model needs MuJoCo >= 4 for inactive near-contacts.)
- Densities are scaled so that the total mass is ``TOTAL_MASS``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import mujoco
import numpy as np
from dm_control import mjcf

from jlm_env.io_utils import atomic_write_text
from jlm_env.rotations import Y_UP_TO_Z_UP, matrix_to_quat
from jlm_env.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS
from jlm_env.skeleton_tables import NEUTRAL_GEOMS, NEUTRAL_OFFSETS

TOTAL_MASS = 72.0  # kg
FLOOR_GAP = 0.05  # m: contacts listed within this distance, force only on penetration
FLOOR_FRICTION = 1.0
OFFSCREEN = (1920, 1080)
#: Hand shapes (SMPL joints 22, 23) and the wrist bodies that carry them.
HAND_GEOMS: dict[int, tuple[str, int]] = {22: ("L_Hand", 20), 23: ("R_Hand", 21)}
#: Sites: name -> (body, which point: "origin", or heel/toe of the body's box).
SITES: dict[str, tuple[str, str]] = {
    "head": ("Head", "origin"),
    "left_wrist": ("L_Wrist", "origin"),
    "right_wrist": ("R_Wrist", "origin"),
    "left_heel": ("L_Ankle", "heel"),
    "right_heel": ("R_Ankle", "heel"),
    "left_toe": ("L_Foot", "toe"),
    "right_toe": ("R_Foot", "toe"),
}
DEFAULT_PATH = Path(__file__).resolve().parents[2] / "assets" / "smpl_humanoid.xml"
_PRECISION = 6


def _r(x, nd: int = 5) -> list[float]:
    """Rounded plain floats (stable, readable XML)."""
    return [round(float(v), nd) + 0.0 for v in np.atleast_1d(x)]


def _rest_positions(offsets: np.ndarray) -> np.ndarray:
    pos = np.zeros((NUM_JOINTS, 3))
    for j in range(1, NUM_JOINTS):
        pos[j] = pos[PARENTS[j]] + offsets[j]
    return pos


def _geom_bottom_y(shape: dict, origin: np.ndarray) -> float:
    """Lowest rest-frame y of one shape whose body origin is at ``origin``."""
    if shape["type"] == "capsule":
        ft = np.asarray(shape["fromto"], dtype=float)
        return float(origin[1] + min(ft[1], ft[4]) - shape["size"][0])
    pos = origin + np.asarray(shape.get("pos", (0, 0, 0)), dtype=float)
    return float(pos[1] - (shape["size"][1] if shape["type"] == "box" else shape["size"][0]))


def _body_shapes(offsets24: np.ndarray) -> list[list[dict]]:
    """Shapes per body 0..21, the hand boxes moved onto the wrists."""
    shapes = [[dict(s, name=JOINT_NAMES[j]) for s in NEUTRAL_GEOMS[j]] for j in range(NUM_JOINTS)]
    for hand, (name, wrist) in HAND_GEOMS.items():
        for s in NEUTRAL_GEOMS[hand]:
            shapes[wrist].append(dict(s, name=name, pos=list(np.asarray(s["pos"]) + offsets24[hand])))
    return shapes


def _look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> list[float]:
    """MuJoCo ``xyaxes`` of a camera at ``eye`` looking at ``target`` (camera looks along its -z)."""
    f = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(f, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    return _r(np.concatenate([x, y]), 4)


def build_model(total_mass: float = TOTAL_MASS, density_scale: float = 1.0) -> mjcf.RootElement:
    """The humanoid as a PyMJCF tree (densities of the tables times ``density_scale``)."""
    offsets24 = np.asarray(NEUTRAL_OFFSETS, dtype=float)
    offsets = offsets24[:NUM_JOINTS]
    shapes = _body_shapes(offsets24)
    rest = _rest_positions(offsets)
    stand_height = -min(_geom_bottom_y(s, rest[j]) for j in range(NUM_JOINTS) for s in shapes[j])

    root = mjcf.RootElement(model="smpl_humanoid")
    root.compiler.angle = "radian"
    root.compiler.autolimits = True
    root.option.timestep = 0.002
    root.option.integrator = "implicitfast"
    root.size.memory = "4M"
    vis = getattr(root.visual, "global")
    vis.offwidth, vis.offheight = OFFSCREEN
    root.visual.quality.shadowsize = 4096
    root.visual.headlight.ambient = [0.35, 0.35, 0.35]
    root.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    root.visual.headlight.specular = [0.1, 0.1, 0.1]
    root.visual.map.znear = 0.01

    root.asset.add(
        "texture",
        name="sky",
        type="skybox",
        builtin="gradient",
        rgb1=[0.62, 0.74, 0.86],
        rgb2=[0.12, 0.16, 0.22],
        width=512,
        height=3072,
    )
    root.asset.add(
        "texture",
        name="checker",
        type="2d",
        builtin="checker",
        rgb1=[0.28, 0.32, 0.36],
        rgb2=[0.18, 0.21, 0.24],
        mark="edge",
        markrgb=[0.5, 0.55, 0.6],
        width=512,
        height=512,
    )
    root.asset.add(
        "material", name="floor", texture="checker", texrepeat=[1, 1], texuniform=True, reflectance=0.15
    )
    root.asset.add("material", name="skin", rgba=[0.82, 0.62, 0.48, 1.0], specular=0.3, shininess=0.4)
    root.asset.add("material", name="limb", rgba=[0.36, 0.55, 0.78, 1.0], specular=0.3, shininess=0.4)
    root.asset.add("material", name="site", rgba=[0.95, 0.3, 0.2, 1.0])

    root.default.joint.armature = 0.01
    root.default.joint.damping = 0.0
    root.default.geom.contype = 1
    root.default.geom.conaffinity = 0
    root.default.geom.condim = 3
    root.default.geom.friction = [FLOOR_FRICTION, 0.005, 0.0001]
    root.default.site.size = [0.015]
    root.default.site.group = 3
    root.default.site.material = "site"

    wb = root.worldbody
    wb.add(
        "light",
        name="sun",
        directional=True,
        pos=[0, 0, 4],
        dir=[0.3, 0.4, -1],
        diffuse=[0.7, 0.7, 0.7],
        specular=[0.2, 0.2, 0.2],
        castshadow=True,
    )
    wb.add(
        "geom",
        name="floor",
        type="plane",
        size=[30, 30, 0.1],
        material="floor",
        contype=0,
        conaffinity=1,
        margin=0.0,
        gap=FLOOR_GAP,
    )

    bodies: list[mjcf.Element] = []
    for j in range(NUM_JOINTS):
        name = JOINT_NAMES[j]
        if j == 0:
            body = wb.add(
                "body", name=name, pos=_r([0, 0, stand_height], 4), quat=_r(matrix_to_quat(Y_UP_TO_Z_UP), 6)
            )
            body.add("freejoint", name="root")
        else:
            body = bodies[PARENTS[j]].add("body", name=name, pos=_r(offsets[j], 4))
            body.add("joint", name=name, type="ball")
        bodies.append(body)
        for s in shapes[j]:
            skin = j in (0, 15, 20, 21)  # pelvis, head and hands in skin colour, limbs and trunk in blue
            kw = {
                "name": s["name"],
                "type": s["type"],
                "size": _r(s["size"], 4),
                "density": round(s["density"] * density_scale, 3),
                "material": "skin" if skin else "limb",
            }
            if "fromto" in s:
                kw["fromto"] = _r(s["fromto"], 4)
            else:
                kw["pos"] = _r(s["pos"], 4)
            body.add("geom", **kw)
    for site, (body_name, where) in SITES.items():
        j = JOINT_NAMES.index(body_name)
        if where == "origin":
            pos = np.zeros(3)
        else:
            box = NEUTRAL_GEOMS[j][0]
            p, sz = np.asarray(box["pos"]), np.asarray(box["size"])
            pos = p + np.array([0.0, -sz[1], -sz[2] if where == "heel" else sz[2]])
        bodies[j].add("site", name=site, pos=_r(pos, 4))
    # Tracking camera: three-quarter front view in the pelvis rest frame (x left, y up, z forward); "trackcom"
    # keeps this offset from the body's centre of mass in world axes.
    eye, target = np.array([-1.6, 0.35, 2.8]), np.array([0.0, 0.0, 0.0])
    bodies[0].add(
        "camera",
        name="track",
        mode="trackcom",
        pos=_r(eye, 4),
        xyaxes=_look_at(eye, target, np.array([0.0, 1.0, 0.0])),
        fovy=45,
    )
    wb.add("camera", name="side", mode="targetbody", target="Pelvis", pos=[0, -4, 1.3])
    return root


def to_xml(model: mjcf.RootElement) -> str:
    """The XML text written to the asset file."""
    header = (
        "<!-- Generated by `python -m jlm_env.physics.mjcf` from jlm_env/skeleton_tables.py. "
        "Do not edit. -->\n"
    )
    return header + model.to_xml_string(precision=_PRECISION, zero_threshold=1e-9)


def generate(total_mass: float = TOTAL_MASS) -> str:
    """Build, measure the mass, rebuild with densities scaled to ``total_mass``; return the XML text."""
    first = mujoco.MjModel.from_xml_string(build_model().to_xml_string())
    scale = total_mass / float(first.body_mass.sum())
    return to_xml(build_model(total_mass, density_scale=scale))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_PATH, help="file to write (default: %(default)s)")
    parser.add_argument("--check", action="store_true", help="only report whether the file is up to date")
    args = parser.parse_args(argv)
    text = generate()
    if args.check:
        ok = args.out.exists() and args.out.read_text() == text
        print(f"{args.out}: {'up to date' if ok else 'OUT OF DATE: run python -m jlm_env.physics.mjcf'}")
        return 0 if ok else 1
    atomic_write_text(args.out, text)
    model = mujoco.MjModel.from_xml_path(os.fspath(args.out))
    print(
        f"wrote {args.out}: {model.nbody - 1} bodies, {model.ngeom} geoms, nq {model.nq}, "
        f"mass {model.body_mass.sum():.2f} kg"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
