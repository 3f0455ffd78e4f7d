"""Run directories and stopping a training run cleanly: the checks a run directory passes
before any preparation; SIGINT / SIGTERM caught as a request to stop at the next
safe point (then a checkpoint and a resume command), expert workers stopped at once, the
resume command of a run, and JSON that is real JSON (no NaN)."""

from __future__ import annotations

import dataclasses

import json
import logging
import math
import shlex
import signal
import sys
import threading
from pathlib import Path
from typing import Protocol

from .paths import PACKAGE_WEIGHTS, WEIGHTS_DIR

log = logging.getLogger("training.run_control")


class StopRequest:
    """While entered, SIGINT and SIGTERM ask the run to stop (:attr:`requested`) instead of
    raising inside whatever it is doing; a second signal of either kind stops at once
    (``KeyboardInterrupt``). Outside the main thread it installs nothing."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)
        self._previous.clear()

    def _handle(self, signum, _frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        log.warning("%s received: stopping at the next safe point to write a checkpoint (send it again to "
                    "stop at once, without one)", self.name)

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""

    @property
    def exit_code(self) -> int:
        """The shell's convention: 128 + the signal number (130 for SIGINT, 143 for SIGTERM)."""
        return 128 + self.signum if self.signum is not None else 0


def stop_pool(pool, *, now: bool) -> None:
    """Shut an expert :class:`~concurrent.futures.ProcessPoolExecutor` down; with ``now``, also
    end the workers' current searches (terminate them) instead of waiting for them."""
    if pool is None:
        return
    processes = list(getattr(pool, "_processes", {}).values()) if now else []
    pool.shutdown(wait=not now, cancel_futures=True)
    for p in processes:
        if p.is_alive():
            p.terminate()
    for p in processes:
        p.join(timeout=5)
    if now:
        pool.shutdown(wait=True)


def resume_command(argv: list[str] | None = None, *, module: str = "training.ddpgmp") -> str:
    """The command that continues this run (of ``python -m module``): its own arguments plus ``--resume``."""
    args = list(sys.argv[1:] if argv is None else argv)
    args = [a for a in args if a not in ("--resume", "--resume=True")]
    return shlex.join(["python", "-m", module, *args, "--resume"])


_NOT_IN_COMMAND = frozenset({"run_dir", "resume", "progress", "threads", "checkpoint_every", "cache_dir",
                             "demo_cache", "workers", "smoke"})
"""Config fields that do not change what a run computes (where it writes, how fast, resuming;
``workers``: corpora and labels are seeded per job). ``expert_workers`` does (with a worker,
demonstrations join the buffer a cycle later), and so does ``device``."""


def _jsonish(value):
    return str(value) if isinstance(value, Path) else list(value) if isinstance(value, tuple) else value


def _same(value, default) -> bool:
    """Whether a recorded value is the default; a path default (the package's own weights) is
    matched by its last two parts, so a record from another checkout matches it too."""
    if isinstance(default, Path) and value is not None:
        return Path(value).parts[-2:] == default.parts[-2:]
    return _jsonish(value) == _jsonish(default)


def config_command(module: str, config, baseline, *, first: tuple[str, ...] = ()) -> str:
    """The command line of ``python -m module`` that makes ``config`` (a config dataclass, or
    its JSON record as runs store it): the ``first`` fields, then every other field whose value
    differs from ``baseline`` (the default config of the same kind, resolved alike), skipping
    :data:`_NOT_IN_COMMAND` (``--smoke`` when set). ``tyro`` reads it back into ``config``
    (tested)."""
    record = config if isinstance(config, dict) else {f.name: getattr(config, f.name)
                                                      for f in dataclasses.fields(config)}
    types = {f.name: f.type for f in dataclasses.fields(baseline)}
    args: list[str] = []
    for name in [*first, *(n for n in types if n not in first)]:
        if name in _NOT_IN_COMMAND or name not in record:
            continue
        value = record[name]
        if name not in first and _same(value, getattr(baseline, name)):
            continue
        flag = "--" + name.replace("_", "-")
        if types[name] in ("bool", bool):  # a flag (Optional bools take a value, as tyro reads them)
            args.append(flag if value else "--no-" + name.replace("_", "-"))
        elif isinstance(value, (list, tuple)):
            args += [flag, *map(str, value)]
        else:
            args += [flag, str(value)]
    if record.get("smoke"):
        args.append("--smoke")
    return shlex.join(["python", "-m", module, *args])


def refuse_other_config(path, recorded: dict, config, resumable) -> None:
    """Raise ValueError when a checkpoint's ``recorded`` config (its JSON record) differs from
    ``config`` (the run's, resolved) in a field outside ``resumable``: the message lists each
    difference and the flags (as :func:`config_command` writes them) that resume the checkpoint."""
    now = config.to_json()
    differ = {n: v for n, v in recorded.items() if n not in resumable and now.get(n) != v}
    if not differ:
        return
    flags = shlex.join(shlex.split(config_command("m", differ, config))[3:])
    raise ValueError(f"checkpoint {path} was made with another config: "
                     + "; ".join(f"{n}: checkpoint {v!r} vs now {now.get(n)!r}" for n, v in differ.items())
                     + (f" (to resume it, pass the checkpoint's settings: {flags})" if flags else ""))


def optional_bool_flags(config_cls, argv: list[str]) -> list[str]:
    """``argv`` with the flag forms of the config's ``bool | None`` fields spelled as ``tyro``
    reads them: ``--name`` (not followed by a value) as ``--name True``, ``--no-name`` as
    ``--name False`` (their default None means "the scenario's choice")."""
    import typing

    hints = typing.get_type_hints(config_cls)
    names = {"--" + n.replace("_", "-") for n, t in hints.items() if t == (bool | None)}
    out: list[str] = []
    for i, a in enumerate(argv):
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if a in names and (nxt is None or nxt.startswith("-")):
            out += [a, "True"]
        elif a.startswith("--no-") and "--" + a[5:] in names:
            out += ["--" + a[5:], "False"]
        else:
            out.append(a)
    return out


def cli_main(config_cls, trainer_cls, prog: str, description: str, argv: list[str] | None = None) -> dict:
    """A training entry point: the config from the command line (tyro), the run, its result
    printed as JSON; a run stopped by a signal exits with the shell's code for it."""
    import tyro

    args = optional_bool_flags(config_cls, sys.argv[1:] if argv is None else argv)
    config = tyro.cli(config_cls, args=args, prog=prog, description=description)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", datefmt="%H:%M:%S")
    result = trainer_cls(config).run()
    print(json.dumps(json_safe(result), indent=1))
    if result.get("interrupted"):
        raise SystemExit(128 + signal.Signals[result["interrupted"]].value)
    return result


def json_safe(value):
    """``value`` with every NaN or infinite float replaced by None (JSON has neither)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


class RunConfig(Protocol):
    """What :func:`check_run_dir` reads of a trainer's resolved config (DDPG-MP's or
    imitation's: ``run_dir`` set)."""

    @property
    def run_dir(self) -> Path | None: ...

    @property
    def resume(self) -> bool: ...

    @property
    def smoke(self) -> bool: ...


def check_run_dir(config: RunConfig) -> None:
    """Refuse, before any preparation, a run directory the run cannot use: the package's
    weights, a fresh run where a run already is, ``--resume`` without a checkpoint, and a smoke
    run in a real run's directory (or the reverse)."""
    run_dir = Path(config.run_dir)
    refuse_package_dir(run_dir)
    has_checkpoint = (run_dir / "checkpoint.pt").exists() or (run_dir / "compact.pt").exists()
    if config.resume and not has_checkpoint:
        raise FileNotFoundError(f"--resume: no checkpoint in {run_dir} (a run writes one at each test and every "
                                f"--checkpoint-every seconds)")
    if not config.resume and (run_dir / "checkpoint.pt").exists():
        raise FileExistsError(f"{run_dir} already holds a run: pass --resume to continue it, or choose another "
                              "--run-dir")
    saved = run_dir / "config.json"
    if saved.exists():
        try:
            was_smoke = bool(json.loads(saved.read_text())["config"].get("smoke", False))
        except (ValueError, KeyError, TypeError):
            was_smoke = None
        if was_smoke is not None and was_smoke != config.smoke:
            what = "a smoke run's" if was_smoke else "a real run's"
            raise FileExistsError(f"{run_dir} is {what} directory: a smoke run never shares a directory with a real "
                                  "run (choose another --run-dir)")


def refuse_package_dir(run_dir: Path) -> None:
    """Training never writes into the shipped weights."""
    r = run_dir.resolve()
    for d in (WEIGHTS_DIR, PACKAGE_WEIGHTS):
        if r == d.resolve() or d.resolve() in r.parents:
            raise ValueError(f"run directory {run_dir} is inside the shipped weights {d}: training never writes "
                             "there (copy a finished policy deliberately)")
