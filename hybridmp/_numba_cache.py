"""Keep numba's on-disk kernel cache in step with the sources it was compiled from.

numba (``@njit(cache=True)``) invalidates a cached function only when *its own* source file
changes: a kernel that calls a kernel of another module (the rollout loops call
:mod:`hybridmp.box_kernels` and :mod:`hybridmp.collision_kernels`) keeps running the old callee's
code after that module alone is edited or updated (a known numba limitation, "changes in
symbols defined in another file are not recognized"). :func:`refresh` stamps a package's cache
with a fingerprint of every source its kernels may depend on, and empties the cache when the
fingerprint changes, before any kernel loads. A fresh install has an empty cache anyway.
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Iterable
from pathlib import Path

log = logging.getLogger(__name__)

STAMP = "numba-sources.sha256"
"""The stamp file in each package's ``__pycache__``."""


def fingerprint(sources: Iterable[Path]) -> str:
    """SHA-256 over the names and contents of those ``sources`` (sorted) that define compiled
    kernels (their text mentions ``njit``): compiled code depends on nothing else (the globals
    it reads as constants live in those modules too)."""
    h = hashlib.sha256()
    for path in sorted(Path(p) for p in sources):
        text = path.read_bytes()
        if b"njit" in text:
            h.update(path.name.encode())
            h.update(text)
    return h.hexdigest()


def refresh(package_dir: Path, sources: Iterable[Path]) -> bool:
    """Empty ``package_dir/__pycache__`` of numba's files (``*.nbi``, ``*.nbc``) when the
    fingerprint of ``sources`` differs from the stamp there; returns whether it did. Never
    raises: where the package directory is read-only numba caches in a user-wide directory
    instead, and with ``NUMBA_CACHE_DIR`` set in that directory; neither is refreshed here (a
    warning says so when the kernels changed: delete that cache after editing them)."""
    cache = Path(package_dir) / "__pycache__"
    try:
        stamp = fingerprint(sources)
        old = (cache / STAMP).read_text() if (cache / STAMP).exists() else ""
        if old == stamp:
            return False
        removed = 0
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
            removed += 1
        cache.mkdir(exist_ok=True)
        tmp = cache / f"{STAMP}.{os.getpid()}.tmp"
        tmp.write_text(stamp)
        tmp.replace(cache / STAMP)
        if removed:
            log.info("numba cache of %s emptied (%d files): its kernel sources changed", package_dir.name, removed)
        if os.environ.get("NUMBA_CACHE_DIR") and old:
            log.warning("the kernel sources of %s changed and NUMBA_CACHE_DIR is set: delete %s so that no "
                        "stale kernel is loaded", package_dir.name, os.environ["NUMBA_CACHE_DIR"])
        return True
    except (OSError, ValueError) as exc:  # read-only install, concurrent cleanup, a corrupt stamp
        log.debug("numba cache of %s not refreshed: %s", package_dir, exc)
        return False


def refresh_hybridmp() -> bool:
    """:func:`refresh` for this package, over its kernel modules."""
    here = Path(__file__).resolve().parent
    return refresh(here, here.glob("*.py"))
