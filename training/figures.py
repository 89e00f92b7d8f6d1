"""The paper's Fig. 4 (policy and value loss over training, mean and IQR over runs) and Fig. 5 (each
action component over the 3-D normalized state space), as PNG files."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from services.agents import law  # noqa: E402
from training.pointmass import DTYPE  # noqa: E402


def fig4(histories: list[list[dict]], path, phase: str = "a2c") -> None:
    """Policy loss (31b) and value loss (31c) against env steps: mean and 25-75 % band over runs."""
    runs = [[r for r in h if r.get("phase") == phase] for h in histories]
    runs = [r for r in runs if r]
    if not runs:
        raise ValueError(f"no {phase!r} rows to plot")
    n = min(len(r) for r in runs)
    steps = np.array([row["steps"] for row in runs[0][:n]], dtype=float)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, key, title in ((axes[0], "loss_objective", "policy loss $L_1$ (31b)"),
                           (axes[1], "loss_critic", "value loss $L_2$ (31c)")):
        y = np.array([[row[key] for row in r[:n]] for r in runs])
        k = max(1, n // 50)                      # light smoothing
        if k > 1:
            ker = np.ones(k) / k
            y = np.stack([np.convolve(v, ker, mode="same") for v in y])
        q25, q75 = np.percentile(y, [25, 75], axis=0)
        ax.plot(steps, y.mean(0), label=f"mean of {len(runs)} runs")
        ax.fill_between(steps, q25, q75, alpha=0.3, label="IQR")
        ax.set_xlabel("environment steps")
        ax.set_title(title)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


@torch.no_grad()
def fig5(actor, cfg, path, n: int = 9, w_breve=(0.0, 0.0, 0.0), fd: float = 0.0) -> None:
    """Each action component at a grid of ``(s_e, s_env, s_ope)``, one 3-D scatter per component."""
    p = law.law_params(cfg, "x")
    g = torch.linspace(0.0, 1.0, n, dtype=DTYPE)
    e, fe, fo = torch.meshgrid(g, g, g, indexing="ij")
    s = torch.stack([e.flatten(), fe.flatten(), fo.flatten()], dim=-1)
    feats = law.actor_features(s, torch.tensor(w_breve, dtype=DTYPE).expand(len(s), 3),
                               torch.full((len(s),), fd, dtype=DTYPE), p, actor.obs_mode)
    a = actor.act(feats).numpy()
    fig = plt.figure(figsize=(16, 4.2))
    names = ["$\\dot w_1$ (IK)", "$\\dot w_2$ (AC)", "$\\dot w_3$ (FC)", "$\\dot f_d$"]
    for i in range(4):
        ax = fig.add_subplot(1, 4, i + 1, projection="3d")
        sc = ax.scatter(s[:, 0], s[:, 1], s[:, 2], c=a[:, i], cmap="coolwarm", vmin=-1, vmax=1, s=12)
        ax.set_xlabel("$|e_x|/\\bar e_x$")
        ax.set_ylabel("$|f_{env}|/\\bar f_{env}$")
        ax.set_zlabel("$|f_{ope}|/\\bar f_{ope}$")
        ax.set_title(names[i])
    fig.colorbar(sc, ax=fig.axes, shrink=0.7, label="action")
    fig.savefig(path, dpi=110)
    plt.close(fig)
