"""A compact checkpoint of a DDPG-MP run, small enough to commit: everything to resume (networks,
optimisers, counters, RNG states, config) without the replay buffer, or with a uniform share of
it (``--keep-replay``).

    python -m training.compact RUN_DIR [--out FILE] [--keep-replay 50000] [--seed 0]
    python -m training.compact --fork CHECKPOINT --view box-local --out RUN_DIR/compact.pt

Reads ``RUN_DIR/checkpoint.pt`` and writes ``--out`` (default ``RUN_DIR/compact.pt``; written to a
temporary file, then renamed). ``python -m training.ddpgmp ... --run-dir DIR --resume`` resumes
from a ``compact.pt`` in ``DIR`` when there is no ``checkpoint.pt``: it first loads the kept rows,
then collects ``--refill`` transitions before the updates start again. Keeping some rows matters
because a buffer refilled by a late policy alone holds few failures: simple, resumed from a
compact checkpoint without rows and refilled with 1,000,000 transitions of its 0.995-test
policy, had 0.02 % collisions in its buffer and fell to 0.96-0.97 test success within 1,000
episodes. (Whether the kept share prevents that is not measured yet.) A row takes 65 bytes: the
default 50,000 add ~3 MB.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
import torch

from hybridmp._cli import HelpFormatter
from hybridmp.networks import save_atomically

from .replay import sample_state

log = logging.getLogger("training.compact")


def _load(checkpoint: Path, out: Path) -> dict:
    """A trainer checkpoint's contents, refusing a missing file, another kind of file and an
    ``out`` that would overwrite it."""
    if not checkpoint.is_file():
        raise FileNotFoundError(f"no checkpoint at {checkpoint}")
    if checkpoint.resolve() == out.resolve():
        raise ValueError(f"--out {out} would overwrite the checkpoint it is made from")
    blob = torch.load(checkpoint, map_location="cpu", weights_only=False)
    if not isinstance(blob, dict) or not {"config", "agent", "counters", "rng"} <= set(blob):
        raise ValueError(f"{checkpoint} is not a DDPG-MP trainer checkpoint")
    return blob


def _save(blob: dict, out: Path) -> None:
    """Write ``blob`` to ``out`` atomically (a temporary file, then renamed)."""
    save_atomically(blob, out)


def compact(checkpoint: str | Path, out: str | Path, *, keep_replay: int = 50_000, seed: int = 0) -> Path:
    """Write the compact form of ``checkpoint`` (a trainer's ``checkpoint.pt``) to ``out``, keeping
    ``keep_replay`` replay rows drawn uniformly with ``seed`` (0: none). Returns ``out``."""
    checkpoint, out = Path(checkpoint), Path(out)
    if keep_replay < 0:
        raise ValueError(f"keep_replay must be >= 0, got {keep_replay}")
    blob = _load(checkpoint, out)
    replay = blob.get("replay")
    if replay is None:
        raise ValueError(f"{checkpoint} has no replay buffer (already compact?)")
    sample = sample_state(replay, keep_replay, np.random.default_rng(seed)) if keep_replay else None
    _save({**blob, "replay": None, "replay_sample": sample}, out)
    log.info("%s -> %s (%.1f MB, %d of %d replay rows kept)", checkpoint, out, out.stat().st_size / 1e6,
             0 if sample is None else len(sample["rewards"]), len(replay["rewards"]))
    return out


FORKABLE_VIEWS = ("sdf-local", "box-local")
"""Views whose networks have the same shapes (grid view plus one minimum per moving link):
a checkpoint of one can be forked into the other (:func:`fork_view`)."""


def fork_view(checkpoint: str | Path, out: str | Path, view: str) -> Path:
    """Write a copy of ``checkpoint`` (full or compact) whose run reads ``view`` instead of its
    own local view: the same networks, optimisers, counters, RNG and replay rows, the config's
    ``view`` changed and the best test success forgotten (the fork keeps its own best). Resume
    it with ``--view VIEW --resume`` in the directory of ``out``. Returns ``out``."""
    checkpoint, out = Path(checkpoint), Path(out)
    if view not in FORKABLE_VIEWS:
        raise ValueError(f"--view must be one of {', '.join(FORKABLE_VIEWS)}, got {view!r}")
    blob = _load(checkpoint, out)
    before = blob["config"].get("view")
    if before not in FORKABLE_VIEWS:
        raise ValueError(f"{checkpoint} reads view {before!r}; only {', '.join(FORKABLE_VIEWS)} can be forked")
    counters = {**blob["counters"], "best_test": -1.0, "best_episode": 0}
    blob = {**blob, "config": {**blob["config"], "view": view}, "counters": counters,
            "forked": {"from": str(checkpoint), "view": before, "episodes": int(counters.get("episodes", 0))}}
    _save(blob, out)
    log.info("%s (view %s, %d episodes) -> %s (view %s)", checkpoint, before, counters.get("episodes", 0), out, view)
    return out


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=HelpFormatter)
    ap.add_argument("run_dir", type=Path, nargs="?", help="run directory holding checkpoint.pt")
    ap.add_argument("--fork", type=Path, default=None, metavar="CHECKPOINT",
                    help="instead: copy this checkpoint (full or compact) to --out with its local view changed "
                         "to --view (see fork_view)")
    ap.add_argument("--view", default="box-local", choices=FORKABLE_VIEWS, help="--fork: the view of the copy")
    ap.add_argument("--out", type=Path, default=None, help="output file (default RUN_DIR/compact.pt)")
    ap.add_argument("--keep-replay", type=int, default=50_000, help="replay rows kept, drawn uniformly (0: none)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the rows' draw")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", datefmt="%H:%M:%S")
    if args.fork is not None:
        if args.out is None:
            ap.error("--fork needs --out (e.g. RUN_DIR/compact.pt)")
        return fork_view(args.fork, args.out, args.view)
    if args.run_dir is None:
        ap.error("give a run directory (or --fork CHECKPOINT --out FILE)")
    return compact(args.run_dir / "checkpoint.pt", args.out or args.run_dir / "compact.pt",
                   keep_replay=args.keep_replay, seed=args.seed)


if __name__ == "__main__":
    main()
