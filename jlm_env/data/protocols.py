"""Train/test protocols (which clips of which data source each split holds) and the data sources, each
registered once: ``@register_protocol(name)`` on a builder, :func:`register_source` for a source.

* ``cmu-sample``: the 98 CMU BVH trials beside the project; test = trial number a multiple of 5, plus 03_04.
* ``cmu-sample-xsub``: same trials; train subjects 01 02 03 05 06 07, test subjects 08 09.
* ``amass-p1``: AMASS CMU + BMLrub + HDM05 with the published split files (docs/conventions.md section 7).
* ``amass-p2-cmu|bml|hdm05``: train on the two other Protocol 1 subsets, test on the named one (all files).
* ``amass-p3``: the FLAG split (whole subsets). Subset-level protocols list subset names; the ``amass``
  source expands them to the files found under the data folder.
Lists are computed from these rules or read from split files; none is stored in the repository.

Sources: ``cmu-bvh`` (trial ids ``"01_05"`` -> ``01_05.bvh``) and ``amass`` (ids are paths under the AMASS
root, or whole subsets). A source says where its folder is, how a split's ids become files, and which
import options apply to it (:class:`DataSource`); :mod:`jlm_env.data.dataset` only follows it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path

from jlm_env.data.importers import DATA_HELP, ImportOptions, find_motion_files
from jlm_env.paths import shared_reference_dir

#: The 98 CMU trials of shared/data/cmu-bvh (subject -> trial numbers).
CMU_SAMPLE_TRIALS: dict[str, int] = {
    "01": 14,
    "02": 10,
    "03": 4,
    "05": 20,
    "06": 15,
    "07": 12,
    "08": 11,
    "09": 12,
}
P1_SUBSETS: tuple[str, ...] = ("CMU", "BioMotionLab_NTroje", "MPI_HDM05")
P2_TEST: dict[str, str] = {"cmu": "CMU", "bml": "BioMotionLab_NTroje", "hdm05": "MPI_HDM05"}
P3_TRAIN: tuple[str, ...] = (
    "ACCAD",
    "BMLmovi",
    "BioMotionLab_NTroje",
    "CMU",
    "EKUT",
    "Eyes_Japan_Dataset",
    "KIT",
    "MPI_HDM05",
    "MPI_Limits",
    "MPI_mosh",
    "SFU",
    "TotalCapture",
)
P3_TEST: tuple[str, ...] = ("HumanEva", "Transitions_mocap")


@dataclass(frozen=True)
class Protocol:
    """A protocol.

    Attributes:
        name: protocol name.
        source: the name of its registered :class:`DataSource`: ``"cmu-bvh"`` (ids are trial names
            ``"01_05"``) or ``"amass"`` (ids are file paths relative to the AMASS root,
            ``"CMU/142/142_19_poses.npz"``).
        train, test: clip ids, or whole subset names when ``by_subset`` is set.
        by_subset: ids are AMASS subset folders (every file under them belongs to the split).
        paper: a protocol of the published tables: it runs the released recipe by default
            (:data:`jlm_env.recipe.RELEASED`), so that its numbers compare with theirs.
    """

    name: str
    source: str
    train: tuple[str, ...]
    test: tuple[str, ...]
    by_subset: bool = False
    paper: bool = False

    def ids(self, split: str) -> tuple[str, ...]:
        if split not in ("train", "test"):
            raise ValueError(f"protocol {self.name}: split must be 'train' or 'test', got {split!r}")
        return self.train if split == "train" else self.test


# ------------------------------------------------------------------------------------------ sources


def _no_tag(options: ImportOptions) -> str:
    """The cache tag of a source with no import options of its own: none."""
    return ""


@dataclass(frozen=True)
class DataSource:
    """A kind of motion data that protocols draw clips from, and how it lies in the data folder.

    Attributes:
        name: the folder holding it under the data dir (else the data dir itself holds it), and the name
            of its cache folder.
        description: one line for listings.
        files: ``files(protocol, split, folder)``: the split's files, relative to the source ``folder``.
        marker: a glob that a folder must match (at its top) to hold this source; None: any folder does.
        options: the :func:`~jlm_env.data.dataset.load_split` import options that apply to it (AMASS:
            ``body_model``, ``paper_mode``); others keep their :class:`ImportOptions` defaults.
        cache_tag: ``cache_tag(options)``: what its cache folder name adds for those options.
    """

    name: str
    description: str
    files: Callable[[Protocol, str, Path], list[Path]]
    marker: str | None = None
    options: tuple[str, ...] = ()
    cache_tag: Callable[[ImportOptions], str] = _no_tag

    def holds(self, folder: Path) -> bool:
        """Whether ``folder`` holds this source's data."""
        return folder.is_dir() and (self.marker is None or any(folder.glob(self.marker)))

    def import_options(self, options: ImportOptions) -> ImportOptions:
        """``options`` less what does not apply to this source: fields other than the recipe's (``fps``,
        ``resample``, ``contacts``, ``min_frames``) and :attr:`options` go back to their defaults."""
        keep = {"fps", "resample", "contacts", "min_frames", *self.options}
        return ImportOptions(**{f.name: getattr(options, f.name) for f in fields(options) if f.name in keep})

    def cache_name(self, options: ImportOptions) -> str:
        """The cache folder of its clips imported with ``options``: the name, ``-<fps>fps-<method>`` off
        the default 60 fps slerp, ``-contacts-<recipe>`` and ``-min<N>`` off our contacts and 2 frames, then
        :attr:`cache_tag`."""
        default_rate = (options.fps, options.resample) == (60.0, "slerp")
        rate = "" if default_rate else f"-{options.fps:g}fps-{options.resample}"
        contacts = "" if options.contacts == "ours" else f"-contacts-{options.contacts}"
        short = "" if options.min_frames == 2 else f"-min{options.min_frames}"
        return f"{self.name}{rate}{contacts}{short}{self.cache_tag(options)}"


_SOURCES: dict[str, DataSource] = {}


def register_source(source: DataSource) -> DataSource:
    """Register ``source`` under its name (once: a name registered twice is an error)."""
    if source.name in _SOURCES:
        raise ValueError(f"data source {source.name!r} is already registered")
    _SOURCES[source.name] = source
    return source


def available_sources() -> tuple[str, ...]:
    """The registered data sources, in registration order."""
    return tuple(_SOURCES)


def get_source(name: str) -> DataSource:
    """The data source ``name``, or a ValueError naming the known ones."""
    if name not in _SOURCES:
        raise ValueError(f"unknown data source {name!r}; expected one of {', '.join(_SOURCES)}")
    return _SOURCES[name]


def _trial_files(protocol: Protocol, split: str, folder: Path) -> list[Path]:
    """cmu-bvh: trial ``01_05`` is the file ``01_05.bvh``."""
    return [Path(f"{i}.bvh") for i in protocol.ids(split)]


def _amass_files(protocol: Protocol, split: str, folder: Path) -> list[Path]:
    """amass: ids are the files' paths, or (``by_subset``) subset folders standing for all their motions."""
    ids = protocol.ids(split)
    if not protocol.by_subset:
        return [Path(i) for i in ids]
    missing = [s for s in ids if not (folder / s).is_dir()]
    if missing:
        raise FileNotFoundError(f"{folder}: AMASS subset folder(s) {missing} not found. {DATA_HELP}")
    return [Path(s) / p for s in ids for p in find_motion_files(folder / s)]


def _amass_cache_tag(options: ImportOptions) -> str:
    """amass: the cache of true-shape clips (not paper mode) or body-model skeletons is another folder."""
    return ("" if options.paper_mode else "-true-shape") + ("-bodymodel" if options.body_model else "")


register_source(DataSource("cmu-bvh", "the CMU trials as cgspeed BVH files", _trial_files, marker="*.bvh"))
register_source(
    DataSource(
        "amass",
        "AMASS .npz files under their subset folders (CMU/, BioMotionLab_NTroje/, ...)",
        _amass_files,
        options=("body_model", "paper_mode"),
        cache_tag=_amass_cache_tag,
    )
)


# ---------------------------------------------------------------------------------------- protocols

#: ``builder(name, splits_dir)`` -> the protocol ``name`` (one builder may serve several names).
ProtocolBuilder = Callable[[str, str | Path | None], Protocol]
_PROTOCOLS: dict[str, ProtocolBuilder] = {}


def register_protocol(name: str) -> Callable[[ProtocolBuilder], ProtocolBuilder]:
    """Decorator registering a builder as the protocol ``name`` (once: a name registered twice is an
    error). Its protocol's ``source`` must name a registered :class:`DataSource`."""

    def add(builder: ProtocolBuilder) -> ProtocolBuilder:
        if name in _PROTOCOLS:
            raise ValueError(f"protocol {name!r} is already registered")
        _PROTOCOLS[name] = builder
        return builder

    return add


def available_protocols() -> tuple[str, ...]:
    """The registered protocols, in registration order (the built-in ones first)."""
    return tuple(_PROTOCOLS)


def get_protocol(name: str, splits_dir: str | Path | None = None) -> Protocol:
    """The protocol ``name`` (one of :func:`available_protocols`); ``splits_dir`` holds the Protocol 1
    split files (default ``shared_reference_dir()/amass-splits/protocol1``)."""
    if name not in _PROTOCOLS:
        raise ValueError(f"unknown protocol {name!r}; expected one of {', '.join(_PROTOCOLS)}")
    return _PROTOCOLS[name](name, splits_dir)


def cmu_sample_ids() -> list[str]:
    """The 98 trial ids, sorted."""
    return [f"{s}_{t:02d}" for s, n in CMU_SAMPLE_TRIALS.items() for t in range(1, n + 1)]


def _read_split(path: Path) -> tuple[str, ...]:
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: split file not found (pass splits_dir= / --splits pointing at the "
            "folder holding <subset>/{train,test}_split.txt)"
        )
    return tuple(ln.strip() for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip())


def _trials_split(name: str, test_if: Callable[[str], bool]) -> Protocol:
    """The 98 CMU trials, the ones ``test_if`` picks in test and the others in train."""
    ids = cmu_sample_ids()
    test = tuple(i for i in ids if test_if(i))
    return Protocol(name, "cmu-bvh", tuple(i for i in ids if i not in test), test)


@register_protocol("cmu-sample")
def _cmu_sample(name: str, splits_dir: str | Path | None) -> Protocol:
    return _trials_split(name, lambda i: int(i[3:]) % 5 == 0 or i == "03_04")


@register_protocol("cmu-sample-xsub")
def _cmu_sample_xsub(name: str, splits_dir: str | Path | None) -> Protocol:
    return _trials_split(name, lambda i: i[:2] in ("08", "09"))


@register_protocol("amass-p1")
def _amass_p1(name: str, splits_dir: str | Path | None) -> Protocol:
    if splits_dir is None:
        ref = shared_reference_dir()
        if ref is None:
            raise FileNotFoundError(
                "amass-p1 needs the Protocol 1 split files: pass splits_dir (a folder with "
                "<subset>/{train,test}_split.txt) or set $JLM_ENV_DATA so that "
                "../reference/amass-splits/protocol1 is found"
            )
        splits_dir = ref / "amass-splits" / "protocol1"
    d = Path(splits_dir)
    train = sum((_read_split(d / s / "train_split.txt") for s in P1_SUBSETS), ())
    test = sum((_read_split(d / s / "test_split.txt") for s in P1_SUBSETS), ())
    return Protocol(name, "amass", train, test, paper=True)


def _amass_p2(name: str, splits_dir: str | Path | None) -> Protocol:
    """``amass-p2-<key>``: the Protocol 1 subset of :data:`P2_TEST` ``key`` held out for test."""
    held = P2_TEST[name.removeprefix("amass-p2-")]
    train = tuple(s for s in P1_SUBSETS if s != held)
    return Protocol(name, "amass", train, (held,), by_subset=True, paper=True)


for _key in P2_TEST:
    register_protocol(f"amass-p2-{_key}")(_amass_p2)


@register_protocol("amass-p3")
def _amass_p3(name: str, splits_dir: str | Path | None) -> Protocol:
    return Protocol(name, "amass", P3_TRAIN, P3_TEST, by_subset=True, paper=True)


#: The built-in protocols (:func:`available_protocols` also lists those registered later).
NAMES: tuple[str, ...] = available_protocols()
