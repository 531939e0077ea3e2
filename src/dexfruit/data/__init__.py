"""Episode data: the crash-safe zarr episode store, its training sampler, HDF5 import.

`dexfruit.data.store` needs only numpy and zarr, so a recorder importing this package
does not pay for torch (about 3 s to import); the sampler and the HDF5 importer, which
need torch, load on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

from dexfruit.data.store import (
    FORMAT,
    FORMAT_VERSION,
    EpisodeStore,
    KeySpec,
    StoreConfig,
    StoreError,
    merge_stores,
    store_info,
    validate_store,
)

_LAZY = {
    "EpisodeDataset": "dexfruit.data.sampler",
    "SequenceSampler": "dexfruit.data.sampler",
    "train_val_split": "dexfruit.data.sampler",
    "HDF5ImportConfig": "dexfruit.data.hdf5_import",
    "HDF5ImportError": "dexfruit.data.hdf5_import",
    "import_hdf5": "dexfruit.data.hdf5_import",
}

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "EpisodeStore",
    "KeySpec",
    "StoreConfig",
    "StoreError",
    "merge_stores",
    "store_info",
    "validate_store",
    *_LAZY,
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
