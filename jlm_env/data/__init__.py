"""Motion data: importers (BVH, ASF/AMC, AMASS), retargeting onto SMPL-22, resampling, floor and
contacts, converted datasets and the train/test protocols."""

from jlm_env.data.amass import import_amass
from jlm_env.data.asf_amc import import_amc
from jlm_env.data.bvh import import_bvh
from jlm_env.data.dataset import DatasetIndex, ImportOptions, ImportReport, import_folder, load_split
from jlm_env.data.protocols import Protocol, get_protocol
from jlm_env.data.retarget import JointMap, MotionImportError

__all__ = [
    "DatasetIndex",
    "ImportOptions",
    "ImportReport",
    "JointMap",
    "MotionImportError",
    "Protocol",
    "get_protocol",
    "import_amass",
    "import_amc",
    "import_bvh",
    "import_folder",
    "load_split",
]
