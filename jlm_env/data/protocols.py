"""Train/test protocols: which clips of which data source each split holds.

* ``cmu-sample``: the 98 CMU BVH trials beside the project; test = trial number a multiple of 5, plus 03_04.
* ``cmu-sample-xsub``: same trials; train subjects 01 02 03 05 06 07, test subjects 08 09.
* ``amass-p1``: AMASS CMU + BMLrub + HDM05 with the published split files (conventions.md section 7).
* ``amass-p2-cmu|bml|hdm05``: train on the two other Protocol 1 subsets, test on the named one (all files).
* ``amass-p3``: the FLAG split (whole subsets). Subset-level protocols list subset names; the dataset code
  expands them to the files found under the data folder.
Lists are computed from these rules or read from split files; none is stored in the repository.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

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
NAMES: tuple[str, ...] = (
    "cmu-sample",
    "cmu-sample-xsub",
    "amass-p1",
    "amass-p2-cmu",
    "amass-p2-bml",
    "amass-p2-hdm05",
    "amass-p3",
)


@dataclass(frozen=True)
class Protocol:
    """A protocol.

    Attributes:
        name: protocol name.
        source: data kind and folder name: ``"cmu-bvh"`` (ids are trial names ``"01_05"``) or ``"amass"``
            (ids are file paths relative to the AMASS root, ``"CMU/142/142_19_poses.npz"``).
        train, test: clip ids, or whole subset names when ``by_subset`` is set.
        by_subset: ids are AMASS subset folders (every file under them belongs to the split).
    """

    name: str
    source: str
    train: tuple[str, ...]
    test: tuple[str, ...]
    by_subset: bool = False

    def ids(self, split: str) -> tuple[str, ...]:
        if split not in ("train", "test"):
            raise ValueError(f"protocol {self.name}: split must be 'train' or 'test', got {split!r}")
        return self.train if split == "train" else self.test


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


def get_protocol(name: str, splits_dir: str | Path | None = None) -> Protocol:
    """The protocol ``name`` (one of :data:`NAMES`); ``splits_dir`` holds the Protocol 1 split files
    (default ``shared_reference_dir()/amass-splits/protocol1``)."""
    if name == "cmu-sample":
        ids = cmu_sample_ids()
        test = tuple(i for i in ids if int(i[3:]) % 5 == 0 or i == "03_04")
        return Protocol(name, "cmu-bvh", tuple(i for i in ids if i not in test), test)
    if name == "cmu-sample-xsub":
        ids = cmu_sample_ids()
        test = tuple(i for i in ids if i[:2] in ("08", "09"))
        return Protocol(name, "cmu-bvh", tuple(i for i in ids if i not in test), test)
    if name == "amass-p1":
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
        return Protocol(name, "amass", train, test)
    if name.startswith("amass-p2-") and name[9:] in P2_TEST:
        held = P2_TEST[name[9:]]
        return Protocol(name, "amass", tuple(s for s in P1_SUBSETS if s != held), (held,), by_subset=True)
    if name == "amass-p3":
        return Protocol(name, "amass", P3_TRAIN, P3_TEST, by_subset=True)
    raise ValueError(f"unknown protocol {name!r}; expected one of {', '.join(NAMES)}")
