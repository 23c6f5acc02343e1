"""Motion-file formats, one registration each: which files under a folder are motions, and how one is read.

Each format module registers its reader once, beside it, with :func:`register_importer` (as dm_control's
suite collects task modules that register themselves); :data:`BUILTIN_FORMATS` lists the modules of the
formats shipped here, imported on the first look-up so that they have registered. A new format is one
module with one registration: no table or if-chain elsewhere names it.
"""

from __future__ import annotations

import importlib
import math
import numbers
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from jlm_env.data.floor import FLOOR_MODES
from jlm_env.data.resample import MODES
from jlm_env.data.retarget import FOOT_MODES, SOURCE_FPS_RANGE, JointMap, MotionImportError
from jlm_env.motion import MotionClip
from jlm_env.recipe import Recipe
from jlm_env.skeleton import GENDERS

#: The modules whose import registers the built-in formats.
BUILTIN_FORMATS: tuple[str, ...] = ("jlm_env.data.bvh", "jlm_env.data.asf_amc", "jlm_env.data.amass")
DATA_HELP = (
    "Get the CMU trials (BVH: the cgspeed conversion; or ASF/AMC from mocap.cs.cmu.edu) or AMASS, and "
    "pass the folder as data_dir= (CLI: --data-dir) or set $JLM_ENV_DATA (a folder holding cmu-bvh/ "
    "and/or the AMASS subsets, e.g. CMU/, BioMotionLab_NTroje/, MPI_HDM05/)."
)


@dataclass(frozen=True)
class ImportOptions:
    """How files become clips (recorded in the index: a change re-imports).

    Attributes:
        fps: target frame rate; resample: 'slerp' or 'stride'.
        gender: target skeleton for BVH/ASF input ('neutral', 'male', 'female').
        joint_map: a joint-map JSON file for non-CMU BVH/ASF skeletons (None: the CMU maps).
        scale: metres per BVH/ASF unit (None: the format default).
        asf_spine3: ASF bone driving SMPL Spine3 ('lowerneck' as for the BVH, or 'thorax').
        amc_fps: AMC frame rate (AMC files do not store one).
        body_model: AMASS body-model folder or .npz (None: the mean-shape table skeleton, with a warning).
        paper_mode: AMASS on the male model with zero betas, as the reference pipelines do.
        contacts: the floor and contact-label recipe, ``"ours"`` or ``"released"`` (:mod:`jlm_env.recipe`).
        min_frames: files with fewer frames after resampling are skipped, not imported (released: 11).
        credit: the acknowledgement or licence line the data needs (recorded in each clip, shown in reports;
            None: by rule, :func:`jlm_env.provenance.credit_of`).
        feet: BVH/ASF ankles and toes: 'sole' (the SMPL soles lie as the source soles do), 'shin' or
            'bone' (the earlier ankle -> toe bone rule, for comparison); see :mod:`jlm_env.data.retarget`.
        floor: how a clip is put on its floor under our contact recipe: 'plane' (a tilted floor levelled,
            the floor height under the planted SMPL soles, toes that would go through it turned onto it)
            or 'height' (one floor height 1 cm below the planted toe joints, the rule before cache v3);
            see :mod:`jlm_env.data.floor`. The released recipe always keeps AvatarJLM's floor.
    """

    fps: float = 60.0
    resample: str = "slerp"
    gender: str = "neutral"
    joint_map: str | None = None
    scale: float | None = None
    asf_spine3: str = "lowerneck"
    amc_fps: float = 120.0
    body_model: str | None = None
    paper_mode: bool = False
    contacts: str = "ours"
    min_frames: int = 2
    credit: str | None = None
    feet: str = "sole"
    floor: str = "plane"

    def __post_init__(self) -> None:
        if self.resample not in MODES:
            raise ValueError(f"resample must be one of {MODES}, got {self.resample!r}")
        lo, hi = SOURCE_FPS_RANGE
        for name in ("fps", "amc_fps"):
            value = getattr(self, name)
            if not (_is_number(value) and lo <= value <= hi):
                raise ValueError(
                    f"{name} must be a number of frames per second in {lo:g}..{hi:g}, got {value!r}"
                )
        if self.scale is not None and not (_is_number(self.scale) and self.scale > 0):
            raise ValueError(
                f"scale must be a positive number of metres per unit (or None), got {self.scale!r}"
            )
        if self.feet not in FOOT_MODES:
            raise ValueError(f"feet must be one of {FOOT_MODES}, got {self.feet!r}")
        if self.floor not in FLOOR_MODES:
            raise ValueError(f"floor must be one of {FLOOR_MODES}, got {self.floor!r}")
        if self.gender not in GENDERS:
            raise ValueError(f"gender must be one of {GENDERS}, got {self.gender!r}")
        if self.asf_spine3 not in ("lowerneck", "thorax"):
            raise ValueError(f"asf_spine3 must be 'lowerneck' or 'thorax', got {self.asf_spine3!r}")
        if not isinstance(self.paper_mode, bool):
            raise ValueError(f"paper_mode must be True or False, got {self.paper_mode!r}")
        Recipe(resample=self.resample, contacts=self.contacts, min_frames=self.min_frames)  # checks them

    @classmethod
    def from_recipe(cls, recipe: Recipe, **fields: Any) -> ImportOptions:
        """The import options that carry out ``recipe``'s data steps (resampling, skipping short clips,
        contacts, AMASS body), plus ``fields``."""
        return cls(
            resample=recipe.resample,
            min_frames=recipe.min_frames,
            contacts=recipe.contacts,
            paper_mode=recipe.body == "paper",
            **fields,
        )

    def load_joint_map(self) -> JointMap | None:
        """The map of the ``joint_map`` file (None when unset: the format's own CMU map)."""
        return JointMap.from_json(self.joint_map) if self.joint_map else None


def _is_number(value: Any) -> bool:
    """A finite real number (not a bool)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


#: ``read(path, options, clip_id)``: one file -> a clip at the file's own frame rate.
Reader = Callable[[Path, ImportOptions, str], MotionClip]


@dataclass(frozen=True)
class Importer:
    """One registered format.

    Attributes:
        name: the format's name (also what its clips record as ``metadata["format"]``).
        suffixes: lower-case file suffixes it reads (``".bvh"``); each belongs to one importer.
        read: the :data:`Reader`.
        description: one line for listings.
        skip: file names with one of those suffixes that are not motions (AMASS's ``shape.npz``).
    """

    name: str
    suffixes: tuple[str, ...]
    read: Reader
    description: str
    skip: tuple[str, ...] = ()


_IMPORTERS: dict[str, Importer] = {}


def register_importer(
    name: str, suffixes: Iterable[str], description: str, *, skip: Iterable[str] = ()
) -> Callable[[Reader], Reader]:
    """Decorator registering ``read`` as the importer ``name`` of files ending in ``suffixes``.

    Register at a module's import time: :func:`import_folder`'s worker processes are forked and inherit
    what is registered. A name or suffix registered twice is an error (one registration per format).
    """
    importer_suffixes = tuple(s.lower() for s in suffixes)

    def add(read: Reader) -> Reader:
        if name in _IMPORTERS:
            raise ValueError(f"importer {name!r} is already registered")
        claimed = {s: i.name for i in _IMPORTERS.values() for s in i.suffixes}
        taken = {s: claimed[s] for s in importer_suffixes if s in claimed}
        if taken:
            raise ValueError(f"importer {name!r}: suffix(es) already registered: {taken}")
        _IMPORTERS[name] = Importer(name, importer_suffixes, read, description, tuple(skip))
        return read

    return add


def available_importers() -> tuple[Importer, ...]:
    """Every registered importer by name (the built-in format modules imported first, so that they have
    registered whatever was imported before)."""
    for module in BUILTIN_FORMATS:
        importlib.import_module(module)
    return tuple(_IMPORTERS[n] for n in sorted(_IMPORTERS))


def motion_suffixes() -> tuple[str, ...]:
    """The suffixes of every registered importer, sorted."""
    return tuple(sorted(s for i in available_importers() for s in i.suffixes))


def importer_for(path: str | Path) -> Importer:
    """The importer of ``path``'s suffix, or a :class:`MotionImportError` naming the known suffixes."""
    path = Path(path)
    suffix = path.suffix.lower()
    importer = next((i for i in available_importers() if suffix in i.suffixes), None)
    if importer is None:
        raise MotionImportError(
            f"{path}: unknown motion file type {path.suffix!r} (expected {', '.join(motion_suffixes())})"
        )
    return importer


def find_motion_files(src: str | Path) -> list[Path]:
    """Every file under ``src`` that a registered importer reads (sorted, relative to ``src``), less the
    names importers skip (AMASS ``shape.npz``)."""
    src = Path(src)
    if not src.is_dir():
        raise FileNotFoundError(f"{src}: no such folder. {DATA_HELP}")
    importers = available_importers()
    suffixes = {s for i in importers for s in i.suffixes}
    skip = {n for i in importers for n in i.skip}
    return sorted(
        p.relative_to(src)
        for p in src.rglob("*")
        if p.suffix.lower() in suffixes and p.name not in skip and p.is_file()
    )


def read_motion_file(
    path: str | Path, options: ImportOptions = ImportOptions(), clip_id: str | None = None
) -> MotionClip:
    """Import one file at its own frame rate (no resampling, no contacts), by its suffix's importer."""
    path = Path(path)
    return importer_for(path).read(path, options, clip_id or path.stem)
