"""`a3cqp tune`: a GA run of a tiny budget completes, writes its table and resumes from its state
without scoring the saved population again; eq. 34's fitness comes from training episodes."""

import csv
import json
import re

import pytest

from services.cli import main as cli
from training.tune import GENES, decode


def _tune(tmp_path, config, generations, *extra):
    return cli(["--config", str(config), "--log-level", "WARNING", "tune", "--generations", str(generations),
                "--population", "4", "--parents", "2", "--steps", "1600", "--envs", "4",
                "--out", str(tmp_path / "tune"), "--no-progress", *extra])


@pytest.mark.timeout(120)
def test_ga_two_generations_and_resume(tmp_path, capsys):
    config = tmp_path / "short.yaml"            # 2 s episodes (200 agent steps): the budget ends 2
    config.write_text("training:\n  episode_s: 2.0\n  segments: 2\n")
    assert _tune(tmp_path, config, 1) == 0
    first = json.loads((tmp_path / "tune" / "state.json").read_text())
    assert first["generation"] == 1 and len(first["population"]) == 4
    n_first = len(first["evaluations"])
    assert n_first >= 5                          # the initial population and the first offspring
    assert all(e["source"] == "train" and e["episodes"] == 8 for e in first["evaluations"])
    capsys.readouterr()

    assert _tune(tmp_path, config, 2, "--resume") == 0
    out = capsys.readouterr().out
    second = json.loads((tmp_path / "tune" / "state.json").read_text())
    assert second["generation"] == 2
    assert second["evaluations"][:n_first] == first["evaluations"]       # kept, not re-run
    new = int(re.search(r"\((\d+) run now\)", out).group(1))
    assert new == len(second["evaluations"]) - n_first and new <= 4
    assert {e["generation"] for e in second["evaluations"][n_first:]} <= {2}

    assert _tune(tmp_path, config, 2, "--resume") == 0                   # nothing left to do
    assert "(0 run now)" in capsys.readouterr().out
    rows = list(csv.DictReader(open(tmp_path / "tune" / "results.csv")))
    assert len(rows) == len(second["evaluations"])
    fits = [float(r["fitness"]) for r in rows]
    assert fits == sorted(fits, reverse=True)
    assert "| rank |" in (tmp_path / "tune" / "results.md").read_text()


def test_genome_decoding():
    names = list(GENES)
    hyper = decode([-5.0, 0.99, -4.0, 1.0, -3.0, 0.5, 0.99, 20.2], names)
    assert hyper["lr"] == pytest.approx(1e-5) and hyper["rms_eps"] == pytest.approx(1e-4)
    assert hyper["n_steps"] == 20 and hyper["gamma"] == 0.99
