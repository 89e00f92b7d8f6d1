"""The mode policy found from the reward alone: CMA-ES on the point mass (``a3cqp train --preset search``).

What is searched: the 15 parameters of a :class:`~services.agents.mode_policy.ModePolicy` on the
three inputs of eq. 26, s̃ = (s̃_e, s̃_env, s̃_ope), and the axis's kind (1 along the axis FC presses
along, 0 on the five where it holds zero force: :func:`services.agents.law.axis_kind`, which every
agent reads from the configuration) — the ``axis`` features, 3 × 4 scores and 3 biases, all zero
at the start (always IK).  Why these (docs/training.md): on the seven ``law`` features (s̃, the
weights and f_d) the search got Fig. 5's regions wrong where contact meets a large error or an
operator's pull (those states occur in the scenario in FC's law state only, and the regions are
checked at the uniform and the initial law state, where a policy that reads the law state is
unconstrained); on s̃ alone, what Fig. 5 plots, the regions held, but one policy for both axis
kinds took FC at 0.6-1.6 N of contact, right along the tool axis and wrong along the other five,
where the tool then floats (peg-in-hole 95/100 on the whole stack).  With the axis's kind it can
answer each kind on its own.

Each generation, CMA-ES (``cma``, Hansen's implementation) proposes ``popsize`` candidates; each one
acts, deterministically, over whole episodes of eq. 35's point mass on the same
``scenarios`` scenarios (common random numbers: the candidates differ by their policy only), all
in one batch (:class:`training.pointmass.PointMassBatch`); its fitness is its mean eq. 30 return.
Nothing of the Fig. 5 rule enters: the rule is only a baseline of the evaluation.

Why it learns where A2C does not (docs/training.md): a mode acts at full rate, so that a change of
the chosen mode moves the law's integrators across their clip (±σ_w/2) within a second, and the
return changes with it; the small rates that A2C explores around always-IK never cross it.

Lanes: ``lanes`` independent CMA-ES runs (their own seeds) take turns, one generation each, and
at ``keep_best_after`` of the time budget only the lane with the best validation snapshot goes
on.  One run from zero lands in a basin that presses in contact (FC) on most seeds and misses it on
some (1 of 5 measured, held-out -343.5 against -115 to -117 for the other four); the good ones
beat the rule within 7-22 s, so two lanes over the first half of 120 s keep that time well within
the budget and leave a seed stuck only when both of its lanes are.

Snapshots: every ``validate_every`` generations the distribution's mean and the generation's best
are scored on the validation scenarios (:func:`training.cli.validation_seeds`, never the held-out
ones), and the best so far is kept, as the trainer keeps its best on validation.  When CMA-ES stops
(its own criteria: a flat fitness, a collapsed step size) the lane restarts with twice the
population (IPOP), from zero, until the time budget is spent.  A checkpoint (the CMA-ES state, the best
snapshot, the log) is written after each validation, and ``resume`` goes on from it.
"""

from __future__ import annotations

import dataclasses
import json
import pickle
import time
from pathlib import Path

import numpy as np
import torch

from services.agents.mode_policy import MODE_ACTIONS, ModePolicy, batched_modes, n_parameters
from training.pointmass import DTYPE, PointMassBatch

TRAINING_SEEDS = (0, 400_000_000)   # the scenarios a search draws from: below the validation and
                                    # held-out seeds (training.evaluate.heldout_seeds)


@dataclasses.dataclass(frozen=True)
class SearchPreset:
    popsize: int = 24            # candidates per generation (CMA-ES's default for 15 parameters: 12)
    sigma0: float = 1.0          # initial step size, in score units per feature
    scenarios: int = 8           # common scenarios per generation
    seconds: float = 120.0       # wall-clock budget
    validate_every: int = 5      # generations between validation snapshots
    restarts: int = 6            # IPOP restarts at most (all lanes), each with twice the population
    lanes: int = 2               # independent runs taking turns ...
    keep_best_after: float = 0.5  # ... until this share of the budget; then the best one alone
    obs_mode: str = "axis"       # eq. 26's s̃ and the axis's kind: see the module docstring


@dataclasses.dataclass
class Snapshot:
    score: float = -float("inf")
    theta: np.ndarray | None = None
    generation: int = -1
    seconds: float = 0.0


class ModeSearch:
    """CMA-ES over the mode policy; see the module docstring."""

    def __init__(self, cfg, preset: SearchPreset, seed: int, validation: list[int],
                 out_dir: Path | None = None, progress: bool = True):
        import cma

        self.cma, self.cfg, self.preset, self.seed = cma, cfg, preset, int(seed)
        self.validation = list(validation)
        self.out_dir = Path(out_dir) if out_dir else None
        self.progress = progress
        self.rng = np.random.default_rng(self.seed)
        self.n_params = n_parameters(preset.obs_mode)
        self.best = Snapshot()
        self.history: list[dict] = []
        self.generation, self.restart = 0, 0
        self.elapsed, self.budget = 0.0, preset.seconds
        self.popsizes = [preset.popsize] * preset.lanes
        self.lanes = [self._new_es(k) for k in range(preset.lanes)]
        self.lane_best = [-float("inf")] * preset.lanes
        self.active = list(range(preset.lanes))
        self._batches: dict[int, PointMassBatch] = {}

    def _new_es(self, lane: int):
        seed = (self.seed * 1000 + self.restart) * 16 + lane + 1
        opts = {"popsize": self.popsizes[lane], "seed": seed, "verbose": -9}
        return self.cma.CMAEvolutionStrategy(np.zeros(self.n_params), self.preset.sigma0, opts)

    # -- evaluation -------------------------------------------------------------------------------
    def _batch(self, n: int) -> PointMassBatch:
        if n not in self._batches:
            self._batches[n] = PointMassBatch(self.cfg, n, self.preset.obs_mode)
        return self._batches[n]

    @torch.no_grad()
    def returns(self, thetas: np.ndarray, seeds: list[int]) -> np.ndarray:
        """Each candidate's mean episode return over ``seeds`` (every candidate on every seed)."""
        thetas = np.asarray(thetas, dtype=np.float64)
        k, m = len(thetas), len(seeds)
        core = self._batch(k * m)
        core.reset([s for _ in range(k) for s in seeds])
        per_env = np.repeat(thetas, m, axis=0)
        total = np.zeros(k * m)
        done = False
        while not done:
            modes = batched_modes(per_env, core.actor_obs().numpy(), self.preset.obs_mode)
            r, done = core.step(torch.from_numpy(MODE_ACTIONS[modes]).to(DTYPE))
            total += r.numpy()
        return total.reshape(k, m).mean(axis=1)

    def validate(self, theta: np.ndarray) -> float:
        return float(self.returns(theta[None], self.validation)[0])

    # -- the search -------------------------------------------------------------------------------
    def step(self) -> dict:
        """One generation (and a restart when CMA-ES stops)."""
        t0 = time.perf_counter()
        if len(self.active) > 1 and self.elapsed >= self.preset.keep_best_after * self.budget:
            self.active = [max(self.active, key=lambda k: self.lane_best[k])]
        lane = self.active[self.generation % len(self.active)]
        es = self.lanes[lane]
        seeds = self.rng.integers(*TRAINING_SEEDS, size=self.preset.scenarios).tolist()
        xs = np.asarray(es.ask())
        fitness = self.returns(xs, seeds)
        es.tell(list(xs), (-fitness).tolist())
        row = {"generation": self.generation, "lane": lane, "restart": self.restart,
               "popsize": self.popsizes[lane], "train_mean": float(fitness.mean()),
               "train_best": float(fitness.max()), "sigma": float(es.sigma)}
        if (self.generation // len(self.active)) % self.preset.validate_every == 0:
            for theta in (np.asarray(es.mean), xs[int(np.argmax(fitness))]):
                score = self.validate(theta)
                row["val_return"] = max(row.get("val_return", -float("inf")), score)
                self.lane_best[lane] = max(self.lane_best[lane], score)
                if score > self.best.score:
                    self.best = Snapshot(score, theta.copy(), self.generation,
                                         self.elapsed + time.perf_counter() - t0)
        stop = es.stop()
        if stop and self.restart < self.preset.restarts:
            self.restart += 1
            self.popsizes[lane] *= 2
            self.lanes[lane] = self._new_es(lane)
            row["restarted"] = ", ".join(sorted(stop))
        self.generation += 1
        self.elapsed += time.perf_counter() - t0
        row["seconds"] = round(self.elapsed, 2)
        row["best_val"] = self.best.score
        self.history.append(row)
        return row

    def run(self, seconds: float | None = None, on_row=None) -> Snapshot:
        """Generations until ``seconds`` (default: the preset's) of search are spent."""
        budget = self.budget = self.preset.seconds if seconds is None else seconds
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=round(budget), unit="s", desc=f"search seed {self.seed}", leave=False)
        while self.elapsed < budget:
            row = self.step()
            if on_row is not None:
                on_row(self, row)
            if bar is not None:
                bar.n = min(round(self.elapsed), round(budget))
                bar.set_postfix(gen=row["generation"], best_val=f"{self.best.score:.1f}")
                bar.refresh()
            if "val_return" in row and self.out_dir is not None:
                self.save_state(self.state_path())
        if bar is not None:
            bar.close()
        if self.best.theta is None or not self.history or "val_return" not in self.history[-1]:
            theta = np.asarray(self.lanes[self.active[0]].mean)
            score = self.validate(theta)
            if score > self.best.score:
                self.best = Snapshot(score, theta, self.generation, self.elapsed)
        if self.out_dir is not None:
            self.save_state(self.state_path())
        return self.best

    def policy(self, version: int = 1) -> ModePolicy:
        """The best snapshot as a mode policy (all zeros, always IK, before any)."""
        theta = self.best.theta if self.best.theta is not None else np.zeros(self.n_params)
        return ModePolicy.from_vector(theta, self.preset.obs_mode, version)

    # -- checkpoint -------------------------------------------------------------------------------
    def state_path(self) -> Path:
        return self.out_dir / f"search_seed{self.seed}.pkl"

    def save_state(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        state = {"lanes": self.lanes, "rng": self.rng.bit_generator.state, "best": self.best,
                 "np_random": np.random.get_state(),  # CMA-ES samples from numpy's global generator
                 "history": self.history, "generation": self.generation, "restart": self.restart,
                 "popsizes": self.popsizes, "lane_best": self.lane_best, "active": self.active,
                 "elapsed": self.elapsed, "budget": self.budget, "preset": dataclasses.asdict(self.preset)}
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(pickle.dumps(state))
        tmp.replace(path)

    def load_state(self, path: Path) -> None:
        state = pickle.loads(Path(path).read_bytes())  # noqa: S301 - our own checkpoint file
        if state["preset"] != dataclasses.asdict(self.preset):
            raise ValueError(f"{path}: written by another search preset ({state['preset']})")
        self.lanes, self.best, self.history = state["lanes"], state["best"], state["history"]
        self.rng.bit_generator.state = state["rng"]
        np.random.set_state(state["np_random"])
        self.generation, self.restart = state["generation"], state["restart"]
        self.popsizes, self.lane_best, self.active = state["popsizes"], state["lane_best"], state["active"]
        self.elapsed, self.budget = state["elapsed"], state["budget"]

    def write_log(self, path: Path) -> None:
        path.write_text("\n".join(json.dumps(row) for row in self.history) + "\n")
