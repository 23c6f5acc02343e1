"""AMASS ``.npz`` motions (SMPL+H G and SMPL-X G variants) -> :class:`MotionClip`.

AMASS is already in our frame: Z-up world, SMPL joints, axis-angle local rotations whose root part holds the
Y-up -> Z-up turn. Only the skeleton needs choosing: with a body-model file (``v_template``, ``shapedirs``,
``J_regressor``, ``kintree_table``), rest joints are ``J_regressor @ (v_template + shapedirs @ betas)``;
"paper" mode uses the male model with zero betas, as the reference pipelines do. Without model files the
mean-shape table skeleton of the gender is used (with a warning). The pelvis world position is
``trans + J0`` (SMPL rotates the body about the rest pelvis joint J0, then translates by ``trans``).
"""

from __future__ import annotations

import math
import warnings
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from jlm_env.data.importers import ImportOptions, register_importer
from jlm_env.data.retarget import MAX_FRAMES, SOURCE_FPS_RANGE, MotionImportError, check_frame_count
from jlm_env.motion import MotionClip
from jlm_env.rotations import axis_angle_to_matrix
from jlm_env.skeleton import GENDERS, NUM_JOINTS, PARENTS, Skeleton

BODY_MODEL_KEYS = ("v_template", "shapedirs", "J_regressor", "kintree_table")
#: Most shape coefficients read from a motion file (AMASS: 16; SMPL-X models: up to 400).
MAX_BETAS = 10_000


#: Largest member read from an .npz (declared size, checked before anything is decompressed).
MAX_MEMBER_BYTES = 2 * 2**30


class NpzMembers:
    """The members of an .npz, read one at a time and only on request (``np.load`` is lazy per key): an
    unused member, however large, is never decompressed. Each read checks the member's declared shape
    (its .npy header) against a bound before allocating, and every error names the file and the key."""

    def __init__(self, path: Path, what: str) -> None:
        self.path, self.what = path, what
        try:
            z = np.load(path, allow_pickle=False)
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
            raise MotionImportError(f"{path}: cannot read the {what} .npz ({err})") from None
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise MotionImportError(f"{path}: not an .npz archive (a single .npy array?); expected a {what}")
        self._z = z
        self.keys: tuple[str, ...] = tuple(z.files)

    def __enter__(self) -> NpzMembers:
        return self

    def __exit__(self, *exc: object) -> None:
        self._z.close()

    def __contains__(self, key: str) -> bool:
        return key in self.keys

    def header(self, key: str) -> tuple[tuple[int, ...], np.dtype] | None:
        """(shape, dtype) from the member's .npy header, without reading its data (None: unknown version)."""
        names = self._z.zip.namelist()
        name = key + ".npy" if key + ".npy" in names else key
        try:
            with self._z.zip.open(name) as f:
                version = np.lib.format.read_magic(f)
                read = {
                    (1, 0): np.lib.format.read_array_header_1_0,
                    (2, 0): np.lib.format.read_array_header_2_0,
                }
                if version not in read:
                    return None
                shape, _, dtype = read[version](f)
        except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error) as err:
            raise MotionImportError(f"{self.path}: key {key!r}: cannot read its header ({err})") from None
        return tuple(int(n) for n in shape), dtype

    def read(self, key: str, max_items: int | None = None) -> np.ndarray:
        """Member ``key``, refused (a :class:`MotionImportError`) when it declares more than ``max_items``
        elements or :data:`MAX_MEMBER_BYTES` bytes, or when its data are damaged."""
        head = self.header(key)
        if head is not None:
            shape, dtype = head
            items = math.prod(shape)
            size = items * dtype.itemsize
            if (max_items is not None and items > max_items) or size > MAX_MEMBER_BYTES:
                raise MotionImportError(
                    f"{self.path}: key {key!r} declares shape {shape} ({size / 2**20:.0f} MiB), over the "
                    f"bound for {self.what} files; refused before reading it"
                )
        try:
            return self._z[key]
        except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error) as err:
            raise MotionImportError(f"{self.path}: key {key!r}: cannot read it ({err})") from None


def _text(value: np.ndarray) -> str:
    v = value.item() if value.shape == () else value
    return v.decode("utf-8", "replace") if isinstance(v, bytes) else str(v)


@dataclass
class BodyModel:
    """The parts of an SMPL-family model file needed for the rest skeleton."""

    path: Path
    v_template: np.ndarray  # (V, 3)
    shapedirs: np.ndarray  # (V, 3, B)
    J_regressor: np.ndarray  # (J, V)
    parents: np.ndarray  # (J,)

    @classmethod
    def load(cls, path: str | Path) -> BodyModel:
        path = Path(path)
        with NpzMembers(path, "body model") as members:  # only the four keys needed (no posedirs, ...)
            missing = [k for k in BODY_MODEL_KEYS if k not in members]
            if missing:
                raise MotionImportError(
                    f"{path}: body model lacks key(s) {missing} (needs {', '.join(BODY_MODEL_KEYS)})"
                )
            z = {k: np.asarray(members.read(k)) for k in BODY_MODEL_KEYS}
        v, sd, jr, kt = (z[k] for k in BODY_MODEL_KEYS)
        V = v.shape[0] if v.ndim == 2 else -1
        checks = [
            ("v_template", v.ndim == 2 and v.shape[1] == 3, "(V, 3)"),
            ("shapedirs", sd.ndim == 3 and sd.shape[:2] == (V, 3), f"({V}, 3, B)"),
            ("J_regressor", jr.ndim == 2 and jr.shape[1] == V and jr.shape[0] >= NUM_JOINTS, f"(J>=22, {V})"),
            ("kintree_table", kt.ndim == 2 and kt.shape[0] == 2 and kt.shape[1] == jr.shape[0], "(2, J)"),
        ]
        for key, ok, want in checks:
            if not ok:
                raise MotionImportError(
                    f"{path}: body model key {key!r} has shape {z[key].shape}, expected {want}"
                )
        parents = kt[0].astype(np.int64)
        parents[0] = -1
        if tuple(int(p) for p in parents[:NUM_JOINTS]) != PARENTS:
            raise MotionImportError(
                f"{path}: kintree_table parents {parents[:NUM_JOINTS].tolist()} are not SMPL's"
            )
        return cls(path, v.astype(np.float64), sd.astype(np.float64), jr.astype(np.float64), parents)

    def rest_joints(self, betas: np.ndarray | None = None) -> np.ndarray:
        """(J, 3) rest joint positions for shape ``betas`` (extra betas beyond the model's are ignored)."""
        verts = self.v_template
        if betas is not None and betas.size:
            n = min(betas.size, self.shapedirs.shape[2])
            verts = verts + self.shapedirs[:, :, :n] @ betas[:n]
        return self.J_regressor @ verts

    def skeleton(self, betas: np.ndarray | None = None, name: str = "body-model") -> Skeleton:
        J = self.rest_joints(betas)[:NUM_JOINTS]
        offsets = J.copy()
        offsets[1:] = J[1:] - J[list(PARENTS[1:])]
        return Skeleton(offsets, name=name)


def find_body_model(folder: str | Path, gender: str) -> Path:
    """The model file of ``gender`` in ``folder`` (or ``folder`` itself if it is a file). Layouts tried:
    ``<gender>/model.npz`` (AMASS smplh), ``SMPLH_<GENDER>.npz``, ``SMPLX_<GENDER>.npz``,
    ``SMPL_<GENDER>.npz``."""
    folder = Path(folder)
    if folder.is_file():
        return folder
    cands = [folder / gender / "model.npz"] + [
        folder / f"{p}_{g}.npz"
        for p in ("SMPLH", "SMPLX", "SMPL", "smplh", "smplx", "smpl")
        for g in (gender.upper(), gender)
    ]
    for c in cands:
        if c.is_file():
            return c
    raise FileNotFoundError(
        f"{folder}: no {gender} body model (looked for "
        f"{', '.join(str(c.relative_to(folder)) for c in cands[:4])}, ...)"
    )


#: Columns of an AMASS ``poses`` array: SMPL (66/72), SMPL+H (156), SMPL-X (159/165).
POSE_WIDTHS = (66, 72, 156, 159, 165)


def _pose_arrays(path: Path, z: NpzMembers) -> tuple[np.ndarray, np.ndarray, float]:
    """(T, 22, 3) axis-angle, (T, 3) trans and the frame rate, from either AMASS variant (reading only
    those keys, each bounded: at most ``MAX_FRAMES`` frames)."""
    fps_key = next((k for k in ("mocap_framerate", "mocap_frame_rate") if k in z), None)
    if fps_key is None:
        raise MotionImportError(
            f"{path}: no frame rate (key 'mocap_framerate' or 'mocap_frame_rate'); keys: {sorted(z.keys)}"
        )
    raw_fps = z.read(fps_key, max_items=1)
    try:
        fps = float(raw_fps.reshape(-1)[0])
    except (TypeError, ValueError, IndexError):
        raise MotionImportError(f"{path}: key {fps_key!r} is not a number ({raw_fps!r})") from None
    lo, hi = SOURCE_FPS_RANGE
    if not (np.isfinite(fps) and lo <= fps <= hi):
        raise MotionImportError(
            f"{path}: key {fps_key!r} must be a positive frame rate of {lo:g} to {hi:g} fps, got {fps:g}"
        )
    if "trans" not in z:
        raise MotionImportError(f"{path}: no key 'trans' (keys: {sorted(z.keys)})")
    trans = np.asarray(z.read("trans", max_items=3 * MAX_FRAMES), dtype=np.float64)
    if "poses" in z:
        poses = np.asarray(z.read("poses", max_items=max(POSE_WIDTHS) * MAX_FRAMES), dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] not in POSE_WIDTHS:
            raise MotionImportError(
                f"{path}: key 'poses' has shape {poses.shape}, expected (T, 156) SMPL+H or (T, 165) SMPL-X"
            )
        body = poses[:, : 3 * NUM_JOINTS]
    elif "root_orient" in z and "pose_body" in z:
        ro = np.asarray(z.read("root_orient", max_items=3 * MAX_FRAMES), np.float64)
        pb = np.asarray(z.read("pose_body", max_items=69 * MAX_FRAMES), np.float64)
        if ro.ndim != 2 or ro.shape[1] != 3:
            raise MotionImportError(f"{path}: key 'root_orient' has shape {ro.shape}, expected (T, 3)")
        if pb.ndim != 2 or pb.shape[1] not in (63, 69) or pb.shape[0] != ro.shape[0]:
            raise MotionImportError(
                f"{path}: key 'pose_body' has shape {pb.shape}, expected ({ro.shape[0]}, 63)"
            )
        body = np.concatenate([ro, pb[:, :63]], axis=1)
    else:
        raise MotionImportError(
            f"{path}: no pose: needs key 'poses' or keys 'root_orient' + 'pose_body' (keys: {sorted(z.keys)})"
        )
    T = body.shape[0]
    if T == 0:
        raise MotionImportError(f"{path}: key 'poses' has zero frames")
    check_frame_count(str(path), T, "key 'poses': frame count")
    if trans.shape != (T, 3):
        raise MotionImportError(
            f"{path}: key 'trans' has shape {trans.shape}, expected ({T}, 3) to match the poses"
        )
    for key, arr in (("poses", body), ("trans", trans)):
        bad = ~np.isfinite(arr).all(axis=1)
        if bad.any():
            raise MotionImportError(f"{path}: key {key!r} has NaN/inf at frame {int(np.argmax(bad))}")
    return body.reshape(T, NUM_JOINTS, 3), trans, fps


def import_amass(
    path: str | Path,
    body_model: str | Path | None = None,
    paper_mode: bool = False,
    clip_id: str | None = None,
) -> MotionClip:
    """Read an AMASS motion file.

    Args:
        body_model: a model folder (see :func:`find_body_model`) or file; None -> the table skeleton.
        paper_mode: male model, zero betas (the reference pipelines' choice), whatever the file says.
    """
    path = Path(path)
    with NpzMembers(path, "AMASS motion") as z:  # only the keys used are read (dmpls, marker data: never)
        aa, trans, fps = _pose_arrays(path, z)
        gender = _text(z.read("gender", max_items=1)).lower() if "gender" in z else "neutral"
        if gender not in GENDERS:
            raise MotionImportError(f"{path}: key 'gender' is {gender[:40]!r}, expected one of {GENDERS}")
        raw_betas = z.read("betas", max_items=MAX_BETAS) if "betas" in z else np.zeros(0)
        try:
            betas = np.asarray(raw_betas, dtype=np.float64).ravel()
        except (TypeError, ValueError) as err:
            raise MotionImportError(f"{path}: key 'betas' is not numeric ({err})") from None
    if not np.isfinite(betas).all():
        raise MotionImportError(f"{path}: key 'betas' has NaN/inf")
    model_gender, model_betas = ("male", None) if paper_mode else (gender, betas)
    meta: dict[str, Any] = {"format": "amass", "gender": gender, "paper_mode": paper_mode, "source_fps": fps}
    if body_model is not None:
        model_path = find_body_model(body_model, model_gender)
        skel = BodyModel.load(model_path).skeleton(
            model_betas, name=f"{model_gender}{'' if paper_mode else '+betas'}"
        )
        meta.update(skeleton=skel.name, body_model=str(model_path))
    else:
        warnings.warn(
            f"{path}: no body model given: using the mean-shape {model_gender} SMPL table skeleton "
            "(betas ignored); pass body_model= / --body-model for the true shape",
            stacklevel=2,
        )
        skel = Skeleton.smpl(model_gender)
        meta.update(skeleton=skel.name, body_model=None)
    local = axis_angle_to_matrix(aa)
    pelvis = trans + skel.offsets[0]
    return MotionClip(
        fps, pelvis, local, skel.offsets, clip_id=clip_id or path.stem, source=str(path), metadata=meta
    )


@register_importer(
    "amass", (".npz",), "AMASS SMPL+H / SMPL-X motions (per-subject shape.npz skipped)", skip=("shape.npz",)
)
def _read_with_options(path: Path, options: ImportOptions, clip_id: str) -> MotionClip:
    """:func:`import_amass` with the options' body model and paper mode."""
    return import_amass(path, body_model=options.body_model, paper_mode=options.paper_mode, clip_id=clip_id)
