"""DDPG-MP training for hybridmp (run from a checkout: ``python -m training.ddpgmp``).

Holds its own kinematic environment on hybridmp's collision world, the DDPG-MP trainer and the
reward-model pretraining. hybridmp never imports this package.
"""

from pathlib import Path as _Path

import hybridmp as _hybridmp  # noqa: F401  (refreshes hybridmp's kernel cache first)
from hybridmp._numba_cache import refresh as _refresh

# training's kernels call hybridmp's: its cache follows both packages' sources
_refresh(_Path(__file__).resolve().parent, [*_Path(__file__).resolve().parent.glob("*.py"),
                                            *_Path(_hybridmp.__file__).resolve().parent.glob("*.py")])
