"""Training curves: a run's CSV logs (written by :mod:`policies.train`) as one PNG
(``jlm-env train-curves``)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from jlm_env.io_utils import atomic_write


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """A run's train.csv / val.csv as columns of floats."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no rows")
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def plot_training_curves(runs: dict[str, str | Path], out: str | Path, smooth: int = 10) -> Path:
    """One PNG: train loss (moving average over ``smooth`` logged points, log scale) and validation MPJPE
    against step, one line per run (``label -> run folder``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_loss, ax_val) = plt.subplots(1, 2, figsize=(11, 4))
    for label, folder in runs.items():
        tr = read_csv(Path(folder) / "train.csv")
        k = max(1, min(smooth, len(tr["loss"])))
        avg = np.convolve(tr["loss"], np.ones(k) / k, mode="valid")
        ax_loss.plot(tr["step"][k - 1 :], avg, label=label)
        if (Path(folder) / "val.csv").exists():
            va = read_csv(Path(folder) / "val.csv")
            ax_val.plot(va["step"], va["MPJPE"], marker="o", label=label)
    ax_loss.set(
        xlabel="step",
        ylabel="train loss (own loss of each tracker)",
        yscale="log",
        title="training loss (moving average)",
    )
    ax_val.set(xlabel="step", ylabel="MPJPE (cm)", title="validation MPJPE (test-split subset, head-aligned)")
    for ax in (ax_loss, ax_val):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write(out, lambda f: f.write(buf.getvalue()))
