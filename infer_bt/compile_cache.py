"""Where numba keeps the compiled kernels, so a deployment that cannot write the package folder still runs.

numba caches beside the module (``__pycache__``) when that folder is writable, else in the user's cache folder; when
neither is (a service user with no home), it would refuse to compile a ``cache=True`` function at all. `cache_for`
checks those two, falls back to a private folder under the system's temp folder, and only when no folder can be
written compiles without a cache (each process then compiles once at import).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numba
from numba.misc.appdirs import AppDirs


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder)
        os.close(fd)
        os.unlink(probe)
        return True
    except OSError:
        return False


def cache_for(module_file: str) -> bool:
    """Whether the kernels of ``module_file`` can be cached (the ``cache=`` argument of ``numba.njit``)."""
    if numba.config.CACHE_DIR:
        return _writable(Path(numba.config.CACHE_DIR))
    if _writable(Path(module_file).parent / "__pycache__"):
        return True
    if _writable(Path(AppDirs(appname="numba", appauthor=False).user_cache_dir)):
        return True
    fallback = Path(tempfile.gettempdir()) / f"infer-bt-numba-{os.getuid() if hasattr(os, 'getuid') else 'user'}"
    if _writable(fallback):
        numba.config.CACHE_DIR = str(fallback)
        return True
    return False
