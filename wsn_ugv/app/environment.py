"""What a virtual-time result depends on besides the code: the numerical environment.

The runs are deterministic for one environment, and the last bits of a sum depend on more
than the package versions: OpenBLAS picks its kernels for the CPU at run time (a SkylakeX
and a Haswell dgemm round differently), and numpy dispatches its SIMD loops the same way.
``wsn-ugv table1 --json`` records this beside the table, so that a reader on another
machine knows whether to expect the same digits (same environment) or agreement to about
1e-11 relative (tests/locked.py compares them that way).
"""

from __future__ import annotations

import platform
from importlib import metadata
from typing import Any

__all__ = ["NUMERIC_PACKAGES", "environment"]

# The packages whose arithmetic reaches the indexes.
NUMERIC_PACKAGES = ("numpy", "scipy", "control")


def environment() -> dict[str, Any]:
    """Python, the numeric packages' versions, the BLAS kernels and numpy's SIMD targets."""
    import scipy.linalg  # noqa: F401  (loads scipy's own OpenBLAS, so that it is listed)
    from threadpoolctl import threadpool_info

    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    blas = sorted(
        {(i.get("internal_api", ""), i.get("version") or "", i.get("architecture") or "")
         for i in threadpool_info() if i.get("user_api") == "blas"}
    )
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "packages": {p: metadata.version(p) for p in NUMERIC_PACKAGES},
        "blas": [{"api": a, "version": v, "architecture": k} for a, v, k in blas],
        "numpy_simd": [f for f in __cpu_dispatch__ if __cpu_features__.get(f)],
    }

