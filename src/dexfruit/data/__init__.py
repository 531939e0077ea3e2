"""Episode data: the crash-safe zarr episode store, its training sampler, HDF5 import.

Every name loads on first use: the store needs zarr, the sampler and the HDF5 importer
torch, the LeRobot exchange pyarrow and PyAV, and `dexfruit.data.config` none of them (the
command line builds its options from it).
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    **dict.fromkeys(
        (
            "FORMAT",
            "FORMAT_VERSION",
            "EpisodeStore",
            "KeySpec",
            "StoreConfig",
            "StoreError",
            "merge_stores",
            "store_info",
            "validate_store",
        ),
        "dexfruit.data.store",
    ),
    "EpisodeDataset": "dexfruit.data.sampler",
    "SequenceSampler": "dexfruit.data.sampler",
    "train_val_split": "dexfruit.data.sampler",
    "HDF5ImportConfig": "dexfruit.data.config",
    "HDF5ImportError": "dexfruit.data.hdf5_import",
    "import_hdf5": "dexfruit.data.hdf5_import",
    "LeRobotExportConfig": "dexfruit.data.config",
    "export_lerobot": "dexfruit.data.lerobot",
    "import_lerobot": "dexfruit.data.lerobot",
}

__all__ = [*_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
