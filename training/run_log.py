"""What a DDPG-MP run shows and writes as it goes: the progress bar, metrics, the curve.

:class:`MetricsLog` appends scalars to ``metrics.csv`` (``episodes, wall_s, name, value``) and
TensorBoard (``tb/``, when installed) and draws ``curve.png`` (test success against episodes and
wall time); :func:`progress_bar` is the tqdm bar (None when disabled or not installed).
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from .ddpgmp_config import Config


def optional_bar(enabled: bool, *, total: int, initial: int, unit: str, desc: str):
    """A tqdm progress bar, or None when ``enabled`` is false or tqdm is not installed."""
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, initial=initial, unit=unit, desc=desc, dynamic_ncols=True)


def progress_bar(config: Config, start: int):
    return optional_bar(config.progress, total=config.episodes, initial=start, unit="ep",
                        desc=f"{config.scenario}/{config.variant}")


class MetricsLog:
    """Scalars to ``metrics.csv`` (episodes, wall, name, value) and TensorBoard; ``curve.png``."""

    def __init__(self, run_dir: Path, *, x: str = "episodes") -> None:
        self.run_dir = run_dir
        self.x = x
        """Name of the first column (what the run counts: ``episodes``, or ``epoch``)."""
        self.writer = None
        self._csv = None

    def _open(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        path = self.run_dir / "metrics.csv"
        new = not path.exists()
        self._csv = path.open("a", newline="")
        self._rows = csv.writer(self._csv)
        if new:
            self._rows.writerow([self.x, "wall_s", "name", "value"])
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(self.run_dir / "tb"))
        except ImportError:  # tensorboard is optional
            self.writer = None

    def scalars(self, episodes: int, wall: float, values: dict[str, float]) -> None:
        if self._csv is None:
            self._open()
        for name, v in values.items():
            self._rows.writerow([episodes, f"{wall:.1f}", name, f"{float(v):.6g}"])
            if self.writer is not None:
                self.writer.add_scalar(name, float(v), episodes)
        self._csv.flush()

    def curve(self, history: list[dict], config: Config | None = None, *, title: str | None = None,
              test_queries: int | None = None, x: str = "episodes") -> None:
        """``curve.png``: test success against ``x`` (history key: episodes, or epoch) and against
        wall time; the title and test-set size from ``config`` (a DDPG-MP run) or given."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        if not history:
            return
        ep = [h[x] for h in history]
        wall = [h["wall"] / 60 for h in history]
        s = [h["test_success"] for h in history]
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
        extra = [("test_success_average", "weight average", "-s"), ("test_success_slow_average", "slow average", "-^")]
        for ax, xs, label in ((axes[0], ep, "episodes" if x == "episodes" else x), (axes[1], wall, "wall time (min)")):
            ax.plot(xs, s, "-o", ms=3, label="actor")
            for key, name, style in extra:
                pts = [(xi, h[key]) for xi, h in zip(xs, history) if h.get(key) is not None]
                if pts:
                    ax.plot(*zip(*pts), style, ms=3, alpha=0.8, label=name)
                    ax.legend(loc="lower right", fontsize=8)
            ax.set_xlabel(label)
            ax.grid(alpha=0.3)
            ax.set_ylim(0, 1.02)
        n = test_queries if test_queries is not None else config.test_queries
        axes[0].set_ylabel(f"test success ({n} queries)")
        fig.suptitle(title or f"{config.scenario} / {config.variant} / seed {config.seed}")
        fig.tight_layout()
        tmp = self.run_dir / "curve.png.tmp.png"
        fig.savefig(tmp, dpi=90)
        plt.close(fig)
        os.replace(tmp, self.run_dir / "curve.png")

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        if self._csv is not None:
            self._csv.close()


__all__ = ["MetricsLog", "optional_bar", "progress_bar"]
