"""Floor height and foot-contact labels, by our rule or the released AvatarJLM one (docs/protocol.md, step 2;
docs/conventions.md section 5).

Both: toe (10, 11) heights in frames where the toe moves < 5 mm/frame are clustered by a 1-D DBSCAN
(eps 5 mm, min 3 samples); the stored floor is the chosen median minus 1 cm. A joint is in contact when it
moves < 5 mm/frame and is < 8 cm (ankles 7, 8) or < 4 cm (toes 10, 11) above the reference height.
Thresholds are per frame at 60 fps; at other rates they are scaled to the same speed (0.3 m/s).

======================  ======================================  =========================================
step                    ``"ours"``                              ``"released"``
======================  ======================================  =========================================
displacement at t       backward, |p(t) - p(t-1)|; frame 0      forward, |p(t+1) - p(t)|; the last frame
                        copies frame 1                          copies the one before
median                  of the lowest cluster (noise ignored)   the lowest median over all labels, noise
                                                                (-1) included
no cluster / no still   lowest toe height                       0.0 (no still toe frame)
contact heights above   the stored floor (median - 1 cm)        the median itself
======================  ======================================  =========================================
"""

from __future__ import annotations

import numpy as np

from jlm_env.motion import CONTACT_JOINTS, MotionClip
from jlm_env.recipe import CONTACT_RECIPES
from jlm_env.skeleton import TOES

STILL_PER_FRAME = 0.005  # m per frame at 60 fps
REFERENCE_FPS = 60.0
FLOOR_OFFSET = 0.01
HEIGHT_LIMITS: tuple[float, ...] = (0.08, 0.08, 0.04, 0.04)  # ankles 7, 8, toes 10, 11


def dbscan_1d(values: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """Labels (-1 = noise, else 0, 1, ... in increasing value order) of DBSCAN on 1-D data.

    A point is core when at least ``min_samples`` points (itself included) lie within ``eps``; core points
    closer than ``eps`` chain into one cluster; other points within ``eps`` of a core join its cluster."""
    x = np.asarray(values, dtype=np.float64).ravel()
    order = np.argsort(x, kind="stable")
    s = x[order]
    counts = np.searchsorted(s, s + eps, side="right") - np.searchsorted(s, s - eps, side="left")
    core = counts >= min_samples
    labels_sorted = np.full(s.size, -1)
    core_idx = np.flatnonzero(core)
    if core_idx.size:
        breaks = np.diff(s[core_idx]) > eps
        labels_sorted[core_idx] = np.concatenate([[0], np.cumsum(breaks)])
        # Border points: the nearest core point within eps.
        border = np.flatnonzero(~core)
        pos = np.searchsorted(s[core_idx], s[border])
        left = core_idx[np.clip(pos - 1, 0, core_idx.size - 1)]
        right = core_idx[np.clip(pos, 0, core_idx.size - 1)]
        dl, dr = np.abs(s[border] - s[left]), np.abs(s[right] - s[border])
        nearest = np.where(dl <= dr, left, right)
        ok = np.minimum(dl, dr) <= eps
        labels_sorted[border[ok]] = labels_sorted[nearest[ok]]
    labels = np.empty_like(labels_sorted)
    labels[order] = labels_sorted
    return labels


def still_threshold(fps: float) -> float:
    """Displacement per frame (m) below which a joint counts as still at ``fps``: the 60 fps threshold
    scaled to the same speed (0.3 m/s)."""
    return STILL_PER_FRAME * REFERENCE_FPS / float(fps)


def _speed_per_frame(pos: np.ndarray, fps: float, recipe: str = "ours") -> np.ndarray:
    """(T, ...) displacement norm per frame, rescaled to 60 fps frames: backward differences (frame 0
    copies frame 1) for ``"ours"``, forward ones (the last frame copies the one before) for ``"released"``."""
    _check_recipe(recipe)
    d = np.linalg.norm(np.diff(pos, axis=0), axis=-1) * (fps / REFERENCE_FPS)
    if not d.shape[0]:
        return np.zeros(pos.shape[:1] + pos.shape[2:-1])
    return np.concatenate([d[:1], d], axis=0) if recipe == "ours" else np.concatenate([d, d[-1:]], axis=0)


def _check_recipe(recipe: str) -> None:
    if recipe not in CONTACT_RECIPES:
        raise ValueError(f"contact recipe must be one of {', '.join(CONTACT_RECIPES)}, got {recipe!r}")


def floor_median(positions: np.ndarray, fps: float = 60.0, up: int = 2, recipe: str = "ours") -> float:
    """The median toe height that the floor and the contacts are measured from (m), before the 1 cm
    offset of the stored floor; see the module docstring for the two recipes."""
    toes = positions[:, list(TOES)]
    if toes.shape[0] == 0:
        raise ValueError("cannot estimate the floor of an empty clip")
    still = _speed_per_frame(toes, fps, recipe) < STILL_PER_FRAME
    heights = toes[..., up][still]
    if recipe == "released":
        if not heights.size:
            return 0.0
        labels = dbscan_1d(heights, eps=0.005, min_samples=3)
        return float(min(np.median(heights[labels == k]) for k in np.unique(labels)))
    if heights.size:
        labels = dbscan_1d(heights, eps=0.005, min_samples=3)
        if (labels >= 0).any():
            return float(np.median(heights[labels == 0]))
    return float(toes[..., up].min())


def estimate_floor(positions: np.ndarray, fps: float = 60.0, up: int = 2, recipe: str = "ours") -> float:
    """The stored floor height (m) of (T, 22, 3) joint positions: :func:`floor_median` minus 1 cm."""
    return floor_median(positions, fps, up, recipe) - FLOOR_OFFSET


def contact_labels(
    positions: np.ndarray, floor: float, fps: float = 60.0, up: int = 2, recipe: str = "ours"
) -> np.ndarray:
    """(T, 4) bool contacts of joints (7, 8, 10, 11) from (T, 22, 3) positions and the stored floor height
    (``"released"`` measures heights above the median, i.e. the stored floor + 1 cm)."""
    feet = positions[:, list(CONTACT_JOINTS)]
    still = _speed_per_frame(feet, fps, recipe) < STILL_PER_FRAME
    reference = floor + (FLOOR_OFFSET if recipe == "released" else 0.0)
    low = (feet[..., up] - reference) < np.array(HEIGHT_LIMITS)
    return still & low


def with_floor_and_contacts(clip: MotionClip, recipe: str = "ours", floor: float | None = None) -> MotionClip:
    """``clip`` with ``floor_height`` (``floor``, else estimated by ``recipe``) and ``contacts`` set by
    ``recipe`` (recorded in its metadata). :func:`jlm_env.data.floor.put_on_floor` passes the floor under
    the soles."""
    pos = clip.joint_positions
    floor = estimate_floor(pos, clip.fps, recipe=recipe) if floor is None else float(floor)
    return clip.with_(
        floor_height=floor,
        contacts=contact_labels(pos, floor, clip.fps, recipe=recipe),
        metadata={**clip.metadata, "contact_recipe": recipe},
    )
