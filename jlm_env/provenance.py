"""Where a run's data came from, and whom it must credit: recorded in metrics.json and shown in reports.

A result is only as honest as its label: a run titled "protocol amass-p2-hdm05" must be made of HDM05,
and a report must credit the data actually used (the CMU acknowledgement for CMU clips only; a source
under an attribution licence needs its own line; an unknown source says so). Credits come from the clips
themselves: ``metadata["credit"]`` (``jlm-env data import --credit TEXT`` writes it), else a rule on the
file's format and folder (:func:`credit_of`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import PurePath
from typing import Any

from jlm_env.motion import MotionClip

CMU_ACKNOWLEDGEMENT = (
    "The data used in this project was obtained from mocap.cs.cmu.edu. "
    "The database was created with funding from NSF EIA-0196217."
)
AMASS_CREDIT = (
    "AMASS (amass.is.tue.mpg.de) data, used under its licence: cite AMASS and the original capture "
    "subsets it contains."
)


def credit_of(clip: MotionClip) -> str | None:
    """The credit line a clip needs: its recorded ``credit``; the CMU acknowledgement for a BVH or ASF/AMC
    file under a folder named for CMU (``cmu-bvh``, ``CMU``, ...); AMASS's for an AMASS file; else None
    (unknown: :func:`credits_for` says so)."""
    if clip.metadata.get("credit"):
        return str(clip.metadata["credit"])
    fmt = str(clip.metadata.get("format", ""))
    if fmt == "amass":
        return AMASS_CREDIT
    folders = [p.lower() for p in PurePath(clip.source).parts[:-1]]
    if fmt in ("bvh", "asf-amc") and any(
        p == "cmu" or p.startswith("cmu-") or p.startswith("cmu_") for p in folders
    ):
        return CMU_ACKNOWLEDGEMENT
    return None


def credits_for(clips: Sequence[MotionClip]) -> list[str]:
    """The distinct credit lines of ``clips``, and one line naming the clips whose source is unknown."""
    lines: list[str] = []
    unknown = []
    for clip in clips:
        credit = credit_of(clip)
        if credit is None:
            unknown.append(clip.clip_id)
        elif credit not in lines:
            lines.append(credit)
    if unknown:
        lines.append(
            f"The source of {len(unknown)} clip(s) (e.g. {', '.join(unknown[:3])}) is not recorded: check "
            "and credit its licence yourself (jlm-env data import --credit TEXT records it)."
        )
    return lines


def content_digest(clips: Sequence[MotionClip]) -> str:
    """SHA-256 (first 16 hex digits) of the clips' ids, rates, skeletons and motions: two runs with the same
    digest scored the same data."""
    h = hashlib.sha256()
    for clip in sorted(clips, key=lambda c: c.clip_id):
        h.update(clip.clip_id.encode())
        h.update(repr(float(clip.fps)).encode())
        for array in (clip.offsets, clip.root_translation, clip.local_rotations):
            h.update(array.astype("<f8").tobytes())
    return h.hexdigest()[:16]


@dataclass
class DataProvenance:
    """What a run was made of (metrics.json ``data``)."""

    source: str  # the protocol, or "folder:DIR"
    clips: int
    frames: int
    content_sha256: str
    import_options: dict[str, Any] = field(default_factory=dict)
    credits: list[str] = field(default_factory=list)

    @classmethod
    def of(cls, source: str, clips: Sequence[MotionClip], import_options: Mapping[str, Any] | None = None):
        return cls(
            source=source,
            clips=len(clips),
            frames=sum(c.num_frames for c in clips),
            content_sha256=content_digest(clips),
            import_options=dict(import_options or {}),
            credits=credits_for(clips),
        )
