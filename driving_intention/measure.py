"""Small measurements shared by the benchmarks (bench.py) and the soak run (soak.py)."""
from __future__ import annotations

import numpy as np


def percentile(a, q: float) -> float:
    """The q-th percentile of the values in ``a``; NaN when there are none."""
    return float(np.percentile(np.asarray(a, dtype=float), q)) if len(a) else float("nan")


def rss_mb(pid: int) -> float:
    """Resident memory of process ``pid`` in MiB (/proc/<pid>/status VmRSS); NaN when unreadable."""
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")
