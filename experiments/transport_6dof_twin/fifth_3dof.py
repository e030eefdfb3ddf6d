"""Fifth pass: ``fbtrack compare EXP --model 3dof`` (the path, stride 3) on the rendered seeds of
``run.py --third``, its verdict line and wall time per seed (JSON lines).

    nice python experiments/transport_6dof_twin/fifth_3dof.py --seeds 2 1 3 > fifth_3dof.jsonl
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from fbtrack.compare import compare_transport_model

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[2, 1, 3])
    p.add_argument("--stride", type=int, default=3)
    p.add_argument("--work", type=Path, default=Path("/tmp/transport_6dof_twin3"))
    a = p.parse_args(argv)
    warnings.filterwarnings("ignore")
    for seed in a.seeds:
        folder = a.work / f"s{seed}"
        t = time.perf_counter()
        out = compare_transport_model(folder / "experiment.toml", "3dof",
                                      out_dir=folder / "compare_3dof_fifth", stride=a.stride)
        print(json.dumps({"seed": seed, "fit_s": time.perf_counter() - t,
                          "verdict_line": out.verdict}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
