"""A compact checkpoint of a DDPG-MP run, small enough to commit: everything to resume (networks,
optimisers, counters, RNG states, config) without the replay buffer, or with a uniform share of
it (``--keep-replay``).

    python -m training.compact RUN_DIR [--out FILE] [--keep-replay 50000] [--seed 0]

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
import os
from pathlib import Path

import numpy as np
import torch

from hybridmp._cli import HelpFormatter

from .replay import sample_state

log = logging.getLogger("training.compact")


def compact(checkpoint: str | Path, out: str | Path, *, keep_replay: int = 50_000, seed: int = 0) -> Path:
    """Write the compact form of ``checkpoint`` (a trainer's ``checkpoint.pt``) to ``out``, keeping
    ``keep_replay`` replay rows drawn uniformly with ``seed`` (0: none). Returns ``out``."""
    checkpoint, out = Path(checkpoint), Path(out)
    if keep_replay < 0:
        raise ValueError(f"keep_replay must be >= 0, got {keep_replay}")
    if not checkpoint.is_file():
        raise FileNotFoundError(f"no checkpoint at {checkpoint}")
    if checkpoint.resolve() == out.resolve():
        raise ValueError(f"--out {out} would overwrite the checkpoint it is made from")
    blob = torch.load(checkpoint, map_location="cpu", weights_only=False)
    if not isinstance(blob, dict) or not {"config", "agent", "counters", "rng"} <= set(blob):
        raise ValueError(f"{checkpoint} is not a DDPG-MP trainer checkpoint")
    replay = blob.get("replay")
    if replay is None:
        raise ValueError(f"{checkpoint} has no replay buffer (already compact?)")
    sample = sample_state(replay, keep_replay, np.random.default_rng(seed)) if keep_replay else None
    blob = {**blob, "replay": None, "replay_sample": sample}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, out)
    log.info("%s -> %s (%.1f MB, %d of %d replay rows kept)", checkpoint, out, out.stat().st_size / 1e6,
             0 if sample is None else len(sample["rewards"]), len(replay["rewards"]))
    return out


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=HelpFormatter)
    ap.add_argument("run_dir", type=Path, help="run directory holding checkpoint.pt")
    ap.add_argument("--out", type=Path, default=None, help="output file (default RUN_DIR/compact.pt)")
    ap.add_argument("--keep-replay", type=int, default=50_000, help="replay rows kept, drawn uniformly (0: none)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the rows' draw")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", datefmt="%H:%M:%S")
    return compact(args.run_dir / "checkpoint.pt", args.out or args.run_dir / "compact.pt",
                   keep_replay=args.keep_replay, seed=args.seed)


if __name__ == "__main__":
    main()
