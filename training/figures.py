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


def _band(ax, x, y, label: str) -> None:
    """Mean of the runs ``y [runs, points]`` and their 25-75 % band."""
    q25, q75 = np.percentile(y, [25, 75], axis=0)
    ax.plot(x, y.mean(0), label=f"{label} (mean of {len(y)} runs)")
    ax.fill_between(x, q25, q75, alpha=0.3, label="IQR")


def fig4(histories: list[list[dict]], path, phase: str = "a2c", baselines: dict | None = None) -> None:
    """Policy loss (31b) and value loss (31c) against env steps, and the learning curve (the
    validation return of the rows that have one, ``val_return``, against ``baselines``
    ``{name: return}`` drawn as lines): each the mean and 25-75 % band over runs."""
    runs = [[r for r in h if r.get("phase") == phase] for h in histories]
    runs = [r for r in runs if r]
    if not runs:
        raise ValueError(f"no {phase!r} rows to plot")
    n = min(len(r) for r in runs)
    steps = np.array([row["steps"] for row in runs[0][:n]], dtype=float)
    curves = [[r for r in h if "val_return" in r] for h in histories]
    m = min((len(c) for c in curves), default=0)
    fig, axes = plt.subplots(1, 3 if m else 2, figsize=(15 if m else 10, 3.6))
    for ax, key, title in ((axes[0], "loss_objective", "policy loss $L_1$ (31b)"),
                           (axes[1], "loss_critic", "value loss $L_2$ (31c)")):
        y = np.array([[row[key] for row in r[:n]] for r in runs])
        k = max(1, n // 50)                      # light smoothing
        if k > 1:
            ker = np.ones(k) / k
            y = np.stack([np.convolve(v, ker, mode="same") for v in y])
        _band(ax, steps, y, "loss")
        ax.set_xlabel("environment steps")
        ax.set_title(title)
        ax.legend()
    if m:
        ax = axes[2]
        x = np.array([row["steps"] for row in curves[0][:m]], dtype=float)
        _band(ax, x, np.array([[row["val_return"] for row in c[:m]] for c in curves]), "policy")
        for (name, value), style in zip((baselines or {}).items(), ("--", ":", "-."), strict=False):
            ax.axhline(value, color="k", linestyle=style, linewidth=1, label=name)
        ax.set_xlabel("environment steps")
        ax.set_title("learning curve: validation return (eq. 30 per episode)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


FIG5_PANELS = (("a", "w1", "$\\dot w_1$ (IK)"), ("b", "w2", "$\\dot w_2$ (AC)"),
               ("c", "w3", "$\\dot w_3$ (FC)"), ("d", "fd", "$\\dot f_d$"))


@torch.no_grad()
def fig5(actor, cfg, out_dir, n: int = 9, w_breve=(0.0, 0.0, 0.0), fd: float = 0.0,
         kind: float = 1.0) -> list:
    """Each action component at a grid of ``(s_e, s_env, s_ope)`` (the actor's mean, law state
    ``w_breve``, ``fd``, the pressing axis's ``kind`` for "axis" features), one 3-D scatter per
    component as the paper's Fig. 5 (a)-(d):
    ``fig5a_w1.png`` … ``fig5d_fd.png`` in ``out_dir``, and all four side by side in ``fig5.png``.
    Returns the paths written."""
    from pathlib import Path

    out_dir = Path(out_dir)
    p = law.law_params(cfg, "x")
    g = torch.linspace(0.0, 1.0, n, dtype=DTYPE)
    e, fe, fo = torch.meshgrid(g, g, g, indexing="ij")
    s = torch.stack([e.flatten(), fe.flatten(), fo.flatten()], dim=-1)
    feats = law.actor_features(s, torch.tensor(w_breve, dtype=DTYPE).expand(len(s), 3),
                               torch.full((len(s),), fd, dtype=DTYPE), p, actor.obs_mode, kind=kind)
    a = np.asarray(actor.act(feats))
    paths = []

    def panel(fig, where, i, title):
        ax = fig.add_subplot(*where, projection="3d")
        sc = ax.scatter(s[:, 0], s[:, 1], s[:, 2], c=a[:, i], cmap="coolwarm", vmin=-1, vmax=1, s=12)
        ax.set_xlabel("$|e_x|/\\bar e_x$")
        ax.set_ylabel("$|f_{env}|/\\bar f_{env}$")
        ax.set_zlabel("$|f_{ope}|/\\bar f_{ope}$")
        ax.set_title(title)
        return sc

    for i, (letter, key, title) in enumerate(FIG5_PANELS):
        fig = plt.figure(figsize=(5.8, 4.6))
        sc = panel(fig, (1, 1, 1), i, f"Fig. 5{letter}: {title}")
        fig.colorbar(sc, ax=fig.axes, shrink=0.7, pad=0.16, label="action")
        paths.append(out_dir / f"fig5{letter}_{key}.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    fig = plt.figure(figsize=(16, 4.2))
    for i, (_letter, _key, title) in enumerate(FIG5_PANELS):
        sc = panel(fig, (1, 4, i + 1), i, title)
    fig.colorbar(sc, ax=fig.axes, shrink=0.7, label="action")
    paths.append(out_dir / "fig5.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths
