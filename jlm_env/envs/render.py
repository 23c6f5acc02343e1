"""Rendering of SparseBodyTrack-v0: the predicted body coloured by per-joint error, the ground truth as a
translucent ghost, and a camera that follows.

One MuJoCo humanoid model (the physics replayer's, with the clip's offsets) and two ``MjData``: the
prediction is drawn with ``geom_rgba`` set per step to the paper's error colour
``(1 - e) (204, 204, 204) + e (255, 0, 0)`` (e = joint error in metres clipped to [0, 1]); the ghost's
geoms are then added to the same scene (``mjv_addGeoms``, dynamic geoms only) with a translucent colour.
Offscreen rendering needs an OpenGL backend; MuJoCo picks it from ``MUJOCO_GL`` when it is first imported.
Without a display (no ``$DISPLAY``) the package's ``__init__`` defaults ``MUJOCO_GL`` to ``egl`` before this
module imports MuJoCo; if MuJoCo was already imported with the GLFW default, :class:`BodyRenderer` says so
instead of failing inside GLFW.

:meth:`BodyRenderer.draw` draws the prediction over the ghost (or the ghost alone);
:meth:`BodyRenderer.draw_ground_truth` draws the ground truth alone as an opaque body in the ghost's colour
(the left panel of the evaluation videos). Both take an optional camera target (``lookat``).
"""

from __future__ import annotations

import os
import sys
from typing import Any

import mujoco
import numpy as np

from jlm_env.skeleton import JOINT_NAMES

GREY = np.array([204, 204, 204]) / 255.0
RED = np.array([255, 0, 0]) / 255.0
GHOST_RGBA = np.array([0.35, 0.75, 0.45, 0.35])
#: The ground truth drawn alone: the ghost's colour, opaque.
GT_RGBA = np.array([0.35, 0.75, 0.45, 1.0])
_GLFW_BACKENDS = ("", "glfw", "enable", "enabled", "on", "true", "1")


def _check_gl_backend() -> None:
    """Fail clearly when MuJoCo chose GLFW (it reads ``MUJOCO_GL`` once, at its first import) but there is
    no display for it."""
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or sys.platform != "linux":
        return
    modules = sys.modules
    gl_context = modules.get("mujoco.rendering.classic.gl_context") or modules.get("mujoco.gl_context")
    chosen = getattr(gl_context, "_MUJOCO_GL", None)
    if chosen is None or chosen not in _GLFW_BACKENDS:
        return
    now = os.environ.get("MUJOCO_GL")
    raise RuntimeError(
        f"offscreen rendering needs MUJOCO_GL=egl (or osmesa) on a machine without a display, but mujoco was "
        f"imported with MUJOCO_GL={chosen!r} (GLFW){f' before MUJOCO_GL={now!r} was set' if now else ''}. "
        "Set MUJOCO_GL=egl in the environment, or before anything imports mujoco."
    )


def error_colors(errors: np.ndarray) -> np.ndarray:
    """(J,) errors in metres -> (J, 4) RGBA in [0, 1]: (1 - e) grey + e red, e clipped to [0, 1]."""
    e = np.clip(np.asarray(errors, dtype=np.float64), 0.0, 1.0)[:, None]
    rgb = (1.0 - e) * GREY + e * RED
    return np.concatenate([rgb, np.ones_like(e)], axis=1)


class BodyRenderer:
    """Draws one frame: ground-truth ghost and (optionally) the coloured prediction. Owns its own
    replayer (model copy), so rendering never disturbs the env's physics checks."""

    def __init__(
        self,
        width: int,
        height: int,
        human: bool = False,
        quality: str = "fast",
        distance: float = 3.2,
        azimuth: float = 150.0,
        elevation: float = -15.0,
    ) -> None:
        """``quality="fast"`` turns off shadows, multisampling and floor reflections (software OpenGL draws
        about 10x faster: ~34 vs ~3 frames/s at 640x480 here); ``"full"`` keeps the model's settings."""
        from jlm_env.physics.replay import Replayer

        if quality not in ("fast", "full"):
            raise ValueError(f"render quality must be 'fast' or 'full', got {quality!r}")
        self._replayer = Replayer()
        self.model = self._replayer.model
        if quality == "fast":
            self.model.vis.quality.shadowsize = 0
            self.model.vis.quality.offsamples = 0
            self.model.mat_reflectance[:] = 0.0
        if self.model.vis.global_.offwidth < width or self.model.vis.global_.offheight < height:
            self.model.vis.global_.offwidth = max(width, self.model.vis.global_.offwidth)
            self.model.vis.global_.offheight = max(height, self.model.vis.global_.offheight)
        self.width, self.height = int(width), int(height)
        self._pred = mujoco.MjData(self.model)
        self._gt = mujoco.MjData(self.model)
        m = self.model
        body_joint = {
            int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)): j for j, n in enumerate(JOINT_NAMES)
        }
        self._geoms = np.array([g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in body_joint])
        self._geom_joint = np.array([body_joint[int(m.geom_bodyid[g])] for g in self._geoms])
        self._rest_rgba = m.geom_rgba.copy()
        self._opt = mujoco.MjvOption()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.distance, self.camera.azimuth, self.camera.elevation = distance, azimuth, elevation
        self._offsets: np.ndarray | None = None
        self._human = human
        self._renderer: Any = None
        self._viewer: Any = None
        if human:
            if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
                raise RuntimeError(
                    "render_mode='human' needs a display (none found: $DISPLAY is unset); "
                    "use render_mode='rgb_array' with MUJOCO_GL=egl or osmesa instead"
                )
            from mujoco import viewer as mj_viewer

            self._viewer = mj_viewer.launch_passive(m, self._pred)
        else:
            _check_gl_backend()
            try:
                self._renderer = mujoco.Renderer(m, self.height, self.width)
            except Exception as err:  # GL backends fail in many ways; say what to do
                raise RuntimeError(
                    f"offscreen rendering failed ({err}); on a machine without a display set "
                    "MUJOCO_GL=egl (or osmesa, after apt-get install libosmesa6)"
                ) from err

    def _pose(self, data: mujoco.MjData, trans: np.ndarray, local: np.ndarray, floor: float) -> None:
        data.qpos[:] = self._replayer.qpos_from_pose(np.asarray(trans)[None], np.asarray(local)[None], floor)[
            0
        ]
        mujoco.mj_kinematics(self.model, data)

    def _prepare(self, offsets: np.ndarray) -> None:
        if self._offsets is None or not np.array_equal(self._offsets, offsets):
            self._replayer.set_offsets(offsets)
            self._offsets = np.array(offsets)

    def _aim(self, follow: mujoco.MjData, lookat: np.ndarray | None) -> None:
        if lookat is None:
            lookat = follow.xpos[int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "Pelvis"))]
        self.camera.lookat[:] = lookat

    def draw(
        self,
        offsets: np.ndarray,
        floor: float,
        gt: tuple[np.ndarray, np.ndarray],
        pred: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
        lookat: np.ndarray | None = None,
    ) -> np.ndarray | None:
        """Render the ghost ``gt`` = (root translation, local rotations) and ``pred`` = (translation,
        rotations, per-joint errors (22,) m) or None; returns (H, W, 3) uint8 (None in human mode).
        The camera looks at ``lookat`` (model frame: the floor at z = 0), by default the drawn pelvis."""
        self._prepare(offsets)
        m = self.model
        self._pose(self._gt, gt[0], gt[1], floor)
        follow = self._gt
        if pred is not None:
            self._pose(self._pred, pred[0], pred[1], floor)
            m.geom_rgba[self._geoms] = error_colors(pred[2])[self._geom_joint]
            follow = self._pred
        self._aim(follow, lookat)
        if self._viewer is not None:
            return self._draw_human(pred is not None)
        r = self._renderer
        scene = r.scene
        r.update_scene(self._pred, self.camera, scene_option=self._opt)
        if pred is None:  # nothing predicted yet: keep only the floor, then add the ghost
            scene.ngeom = 0
            mujoco.mjv_addGeoms(
                m, self._gt, self._opt, mujoco.MjvPerturb(), mujoco.mjtCatBit.mjCAT_STATIC, scene
            )
        m.geom_rgba[self._geoms] = GHOST_RGBA
        mujoco.mjv_addGeoms(
            m, self._gt, self._opt, mujoco.MjvPerturb(), mujoco.mjtCatBit.mjCAT_DYNAMIC, scene
        )
        m.geom_rgba[:] = self._rest_rgba
        return r.render()

    def draw_ground_truth(
        self,
        offsets: np.ndarray,
        floor: float,
        gt: tuple[np.ndarray, np.ndarray],
        lookat: np.ndarray | None = None,
        rgba: np.ndarray = GT_RGBA,
    ) -> np.ndarray:
        """Render ``gt`` = (root translation, local rotations) alone as an opaque body coloured ``rgba``
        (offscreen only); returns (H, W, 3) uint8."""
        if self._renderer is None:
            raise RuntimeError("draw_ground_truth renders offscreen only (not in human mode)")
        self._prepare(offsets)
        m = self.model
        self._pose(self._gt, gt[0], gt[1], floor)
        self._aim(self._gt, lookat)
        m.geom_rgba[self._geoms] = rgba
        try:
            self._renderer.update_scene(self._gt, self.camera, scene_option=self._opt)
        finally:
            m.geom_rgba[:] = self._rest_rgba
        return self._renderer.render()

    def _draw_human(self, has_pred: bool) -> None:
        v = self._viewer
        with v.lock():
            v.user_scn.ngeom = 0
            m = self.model
            saved = m.geom_rgba.copy()
            m.geom_rgba[self._geoms] = GHOST_RGBA
            mujoco.mjv_addGeoms(
                m, self._gt, v.opt, mujoco.MjvPerturb(), mujoco.mjtCatBit.mjCAT_DYNAMIC, v.user_scn
            )
            m.geom_rgba[:] = saved if has_pred else self._rest_rgba
        v.cam.lookat[:] = self.camera.lookat
        v.sync()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
