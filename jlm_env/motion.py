"""MotionClip: one motion in the canonical frame (Z-up world, metres, radians, SMPL-22 joints)."""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from jlm_env.io_utils import atomic_write
from jlm_env.skeleton import NUM_JOINTS, Skeleton, forward_kinematics

#: Joints whose floor contact is labelled, in this order (ankles then toes).
CONTACT_JOINTS: tuple[int, ...] = (7, 8, 10, 11)


@dataclass
class MotionClip:
    """A motion clip.

    Attributes:
        fps: frames per second.
        root_translation: (T, 3) world position of the pelvis joint (Z-up, metres).
        local_rotations: (T, 22, 3, 3) local joint rotations; joint 0 is the global root orientation
            (it contains the Y-up -> Z-up turn, as in AMASS).
        offsets: (22, 3) rest offsets of this clip's skeleton (see :class:`Skeleton`).
        floor_height: floor z (metres), or None if not estimated yet.
        contacts: (T, 4) bool floor-contact labels of ``CONTACT_JOINTS``, or None.
        clip_id: a short unique name (``"01_01"``).
        source: where it came from (file path or description).
        metadata: free-form JSON-serialisable facts (format, gender, retarget scale, ...).
    """

    fps: float
    root_translation: np.ndarray
    local_rotations: np.ndarray
    offsets: np.ndarray
    floor_height: float | None = None
    contacts: np.ndarray | None = None
    clip_id: str = ""
    source: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)
    _fk: tuple[np.ndarray, np.ndarray] | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.root_translation = np.asarray(self.root_translation, dtype=np.float64)
        self.local_rotations = np.asarray(self.local_rotations, dtype=np.float64)
        self.offsets = np.asarray(self.offsets, dtype=np.float64)
        where = f"clip {self.clip_id or self.source or '?'}"
        T = self.root_translation.shape[0] if self.root_translation.ndim else 0
        if self.root_translation.shape != (T, 3):
            raise ValueError(f"{where}: root_translation must be (T, 3), got {self.root_translation.shape}")
        if self.local_rotations.shape != (T, NUM_JOINTS, 3, 3):
            raise ValueError(
                f"{where}: local_rotations must be ({T}, 22, 3, 3), got {self.local_rotations.shape}"
            )
        if self.offsets.shape != (NUM_JOINTS, 3):
            raise ValueError(f"{where}: offsets must be (22, 3), got {self.offsets.shape}")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"{where}: fps must be a positive number, got {self.fps}")
        for name in ("root_translation", "local_rotations"):
            bad = ~np.isfinite(getattr(self, name)).reshape(T, -1).all(axis=1)
            if bad.any():
                raise ValueError(f"{where}: {name} has NaN/inf at frame {int(np.argmax(bad))}")
        if self.contacts is not None:
            self.contacts = np.asarray(self.contacts, dtype=bool)
            if self.contacts.shape != (T, len(CONTACT_JOINTS)):
                raise ValueError(f"{where}: contacts must be ({T}, 4), got {self.contacts.shape}")

    # ------------------------------------------------------------------------------------------ views
    @property
    def num_frames(self) -> int:
        return int(self.root_translation.shape[0])

    def __len__(self) -> int:
        return self.num_frames

    @property
    def duration(self) -> float:
        return self.num_frames / self.fps

    @property
    def skeleton(self) -> Skeleton:
        return Skeleton(self.offsets, name=str(self.metadata.get("skeleton", "clip")))

    def _forward(self) -> tuple[np.ndarray, np.ndarray]:
        if self._fk is None:
            self._fk = forward_kinematics(self.local_rotations, self.root_translation, self.offsets)
        return self._fk

    @property
    def joint_positions(self) -> np.ndarray:
        """(T, 22, 3) global joint positions (cached)."""
        return self._forward()[0]

    @property
    def global_rotations(self) -> np.ndarray:
        """(T, 22, 3, 3) global joint rotations (cached)."""
        return self._forward()[1]

    def __getitem__(self, index: slice) -> MotionClip:
        """Frames ``index`` (a slice) as a new clip."""
        if not isinstance(index, slice):
            raise TypeError("MotionClip supports slicing only, e.g. clip[10:100]")
        part = replace(
            self,
            root_translation=self.root_translation[index],
            local_rotations=self.local_rotations[index],
            contacts=None if self.contacts is None else self.contacts[index],
            metadata=dict(self.metadata),
        )
        if self._fk is not None:  # FK is per frame: the slice of the cache is the slice's FK
            part._fk = (self._fk[0][index], self._fk[1][index])
        return part

    def with_(self, **changes: Any) -> MotionClip:
        """A copy with some fields changed (cached FK dropped)."""
        return replace(self, **changes)

    # -------------------------------------------------------------------------------------------- I/O
    def save(self, path: str | os.PathLike) -> Path:
        """Write ``path`` (.npz) atomically: a crash leaves the old file or the new one, never half."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {
            "fps": np.array(self.fps),
            "root_translation": self.root_translation,
            "local_rotations": self.local_rotations,
            "offsets": self.offsets,
            "floor_height": np.array(np.nan if self.floor_height is None else self.floor_height),
            "clip_id": np.array(self.clip_id),
            "source": np.array(self.source),
            "metadata": np.array(json.dumps(self.metadata)),
        }
        if self.contacts is not None:
            arrays["contacts"] = self.contacts
        atomic_write(path, lambda f: np.savez_compressed(f, **arrays))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> MotionClip:
        """Read a file written by :meth:`save`. A missing file raises FileNotFoundError; a damaged one
        (truncated, not a zip, bad CRC, bad contents) raises :class:`DamagedClipError` naming it."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                floor = float(z["floor_height"])
                return cls(
                    fps=float(z["fps"]),
                    root_translation=z["root_translation"],
                    local_rotations=z["local_rotations"],
                    offsets=z["offsets"],
                    floor_height=None if np.isnan(floor) else floor,
                    contacts=z["contacts"] if "contacts" in z.files else None,
                    clip_id=str(z["clip_id"]),
                    source=str(z["source"]),
                    metadata=json.loads(str(z["metadata"])),
                )
        except FileNotFoundError:
            raise
        except KeyError as err:
            raise DamagedClipError(f"{path}: not a MotionClip file (missing key {err})") from None
        except (zipfile.BadZipFile, zlib.error, EOFError, ValueError, TypeError, AttributeError) as err:
            # AttributeError/TypeError: a plain .npy where an .npz belongs (no context manager, no keys).
            raise DamagedClipError(
                f"{path}: damaged clip file ({type(err).__name__}: {err}); delete it and import again"
            ) from None


class DamagedClipError(ValueError):
    """A clip file (:meth:`MotionClip.load`) that cannot be read: truncated, corrupted or not a clip."""
