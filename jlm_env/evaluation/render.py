"""Offscreen stick-figure rendering with MuJoCo (EGL, no display): capsules between the 22 joints on a
checkered floor, the prediction coloured by per-joint error beside the ground truth.

It draws decor geoms straight into an ``MjvScene``, so it needs no body model and works for any
skeleton. The OpenGL context is an EGL one made here (OSMesa as a fallback), whatever ``MUJOCO_GL`` says.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from jlm_env.skeleton import PARENTS

_SCENE_XML = """
<mujoco>
  <visual><global offwidth="{w}" offheight="{h}"/>
    <headlight ambient=".35 .35 .35" diffuse=".5 .5 .5"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".82 .82 .8" rgb2=".68 .68 .66" width="512"
             height="512"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true"/>
  </asset>
  <worldbody>
    <light pos="0 0 6" dir="0 0 -1" directional="true" castshadow="false"/>
    <geom type="plane" size="40 40 .1" material="grid"/>
  </worldbody>
</mujoco>
"""
GT_COLOR = np.array([0.25, 0.45, 0.85, 1.0], dtype=np.float32)
GHOST_COLOR = np.array([0.6, 0.6, 0.6, 0.35], dtype=np.float32)
#: Errors at or above this (cm) are drawn fully red.
ERROR_SCALE_CM = 15.0


def error_colors(errors_cm: np.ndarray, scale_cm: float = ERROR_SCALE_CM) -> np.ndarray:
    """(J,) errors in cm -> (J, 4) RGBA from green (0) through yellow to red (>= ``scale_cm``)."""
    x = np.clip(np.asarray(errors_cm, dtype=np.float64) / scale_cm, 0.0, 1.0)
    r = np.clip(2 * x, 0, 1)
    g = np.clip(2 * (1 - x), 0, 1)
    return np.stack([r, g, np.full_like(x, 0.15), np.ones_like(x)], axis=-1).astype(np.float32)


def _gl_context(width: int, height: int) -> Any:
    try:
        from mujoco.egl import GLContext
    except Exception:  # noqa: BLE001 - no EGL library: try OSMesa
        from mujoco.osmesa import GLContext
    ctx = GLContext(width, height)
    ctx.make_current()
    return ctx


@dataclass
class SkeletonRenderer:
    """Renders skeleton panels of ``width`` x ``height`` pixels. Use as a context manager (it owns a GL
    context)."""

    width: int = 400
    height: int = 400
    distance: float = 3.2
    azimuth: float = 120.0
    elevation: float = -12.0
    _state: dict[str, Any] = field(default_factory=dict, init=False, repr=False)

    def __enter__(self) -> "SkeletonRenderer":
        model = mujoco.MjModel.from_xml_string(_SCENE_XML.format(w=self.width, h=self.height))
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        ctx = _gl_context(self.width, self.height)
        con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
        self._state = {"model": model, "data": data, "ctx": ctx, "con": con,
                       "scene": mujoco.MjvScene(model, maxgeom=400), "opt": mujoco.MjvOption(),
                       "pert": mujoco.MjvPerturb()}  # fmt: skip
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._state:
            self._state["con"].free()
            self._state["ctx"].free()
            self._state = {}

    def _add_skeleton(self, scene: mujoco.MjvScene, pos: np.ndarray, colors: np.ndarray, radius: float) -> None:
        for j in range(len(pos)):
            if scene.ngeom + 2 > scene.maxgeom:
                return
            g = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([radius * 1.3, 0, 0]), pos[j],
                                np.eye(3).ravel(), colors[j])  # fmt: skip
            scene.ngeom += 1
            if PARENTS[j] >= 0:
                g = scene.geoms[scene.ngeom]
                mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3),
                                    np.eye(3).ravel(), colors[j])  # fmt: skip
                mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, radius, pos[PARENTS[j]], pos[j])
                scene.ngeom += 1

    def panel(self, skeletons: list[tuple[np.ndarray, np.ndarray]], lookat: np.ndarray, label: str = "",
              radius: float = 0.03) -> np.ndarray:  # fmt: skip
        """(H, W, 3) uint8 image of ``skeletons``: (positions (22, 3) with the floor at z = 0, colours
        (22, 4) or (4,)) seen from a camera aimed at ``lookat``."""
        if not self._state:
            raise RuntimeError("use SkeletonRenderer as a context manager: with SkeletonRenderer() as r: ...")
        s = self._state
        cam = mujoco.MjvCamera()
        cam.lookat[:] = lookat
        cam.distance, cam.azimuth, cam.elevation = self.distance, self.azimuth, self.elevation
        scene = s["scene"]
        mujoco.mjv_updateScene(s["model"], s["data"], s["opt"], s["pert"], cam, mujoco.mjtCatBit.mjCAT_ALL, scene)
        for pos, colors in skeletons:
            colors = np.broadcast_to(np.asarray(colors, dtype=np.float32), (len(pos), 4))
            self._add_skeleton(scene, np.asarray(pos, dtype=np.float64), colors, radius)
        viewport = mujoco.MjrRect(0, 0, self.width, self.height)
        mujoco.mjr_render(viewport, scene, s["con"])
        if label:
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_TOPLEFT, viewport, label, "",
                               s["con"])  # fmt: skip
        rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(rgb, None, viewport, s["con"])
        return np.ascontiguousarray(rgb[::-1])
