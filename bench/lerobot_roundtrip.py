"""LeRobot v3.0 exchange on real demonstrations: export and import time, dataset size, and
what the round trip store -> LeRobot -> store loses (per image key, mean |error| in grey
levels; contact decisions that flip; poses and actions must come back bit-exact).

Run from the repository root: ``PYTHONPATH=src python bench/lerobot_roundtrip.py STORE``
(e.g. a store from `dexfruit collect`); prints ``key=value`` lines.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from dexfruit.data import EpisodeStore, store_info
from dexfruit.data.config import LeRobotExportConfig
from dexfruit.data.lerobot import export_lerobot, import_lerobot
from dexfruit.machine import cpu_name
from dexfruit.tactile import TACTILE_KEYS, TAU


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("store")
    parser.add_argument("--crf", type=int, default=LeRobotExportConfig.crf)
    parser.add_argument("--pix-fmt", default=LeRobotExportConfig.pix_fmt)
    args = parser.parse_args()
    config = LeRobotExportConfig(crf=args.crf, pix_fmt=args.pix_fmt)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        summary = export_lerobot(args.store, Path(tmp) / "lerobot", config, progress=False)
        export_s = time.perf_counter() - start
        start = time.perf_counter()
        import_lerobot(Path(tmp) / "lerobot", Path(tmp) / "back.zarr", progress=False)
        import_s = time.perf_counter() - start
        errors: dict[str, list[float]] = {}
        flips, steps, exact = 0, 0, True
        with EpisodeStore.open(args.store) as a, EpisodeStore.open(Path(tmp) / "back.zarr") as b:
            for i in range(a.n_episodes):
                x, y = a.get_episode(i), b.get_episode(i)
                exact &= all(np.array_equal(x[k], y[k]) for k in ("pose", "action"))
                for key in ("wrist_rgb", *TACTILE_KEYS):
                    errors.setdefault(key, []).append(
                        float(np.abs(x[key].astype(int) - y[key].astype(int)).mean())
                    )
                flips += int(((x["contact_energy"] >= TAU) != (y["contact_energy"] >= TAU)).sum())
                steps += x["contact_energy"].size
        print(f"cpu={cpu_name()}")
        print(f"crf={config.crf} pix_fmt={config.pix_fmt}")
        print(f"episodes={summary['episodes']} frames={summary['frames']}")
        print(f"store_mb={store_info(args.store)['bytes_on_disk'] / 1e6:.1f}")
        print(f"lerobot_mb={summary['bytes'] / 1e6:.1f}")
        print(f"export_s={export_s:.1f} import_s={import_s:.1f}")
        print(f"pose_and_action_exact={exact}")
        for key, values in errors.items():
            print(f"{key}_mean_abs_error={np.mean(values):.2f}")
        print(f"contact_flips={flips}/{steps}")


if __name__ == "__main__":
    main()
