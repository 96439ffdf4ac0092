"""Table 1 with the paper's v_k beside ours (Eqn 2.18, section 3): the flat two-tone plate
planned once with each ``loop.v_definition`` by :func:`core.cli.experiments.table1`, at 320 x 256
(the resolution of tests/test_loop.py; at 1280 x 1024 the shapes are the same,
benchmarks/RESULTS.md)."""

import dataclasses

import numpy as np
import pytest

from core.cli import experiments

from core import settings
from core.errors import InputError
from core.feedback.loop import FeedbackLoop
from core.feedback.records import LoopSettings
from core.model.samples import resolve_part
from core.settings import Settings

SMALL = settings.parse_assignments(["tc.resolution_px=320x256"])


@pytest.fixture(scope="module")
def table1():
    return experiments.table1(SMALL, seed=0)


def rows(result, suffix):
    """(k, σ mm, Q, v_k mm) of the iterations one run made."""
    t = result.table
    ran = np.isfinite(t["k" + suffix])
    return tuple(t[name + suffix][ran] for name in ("k", "sigma_mm", "Q", "v_mm"))


def test_paper_v_k_keeps_the_loop_going_while_sigma_falls_monotonically(table1):
    k, sigma, q, _ = rows(table1, "_paper_v")
    assert len(k) >= 5 and list(k) == list(range(len(k)))
    assert np.all(np.diff(sigma) <= 1e-9)  # redundant views only ever lower the fused σ
    assert sigma[-1] < 0.5 * sigma[0]


def test_paper_q_falls_with_sigma_to_the_set_point(table1):
    _, sigma, q, _ = rows(table1, "_paper_v")
    summary = table1.summary["ours, paper's v_k"]
    assert summary["stop"] == "converged" and q[-1] < LoopSettings().q_tol <= q[:-1].min()
    # Q tracks σ: the two fall together, iteration by iteration (Spearman's ρ of ranks)
    rank = [np.argsort(np.argsort(x)) for x in (sigma, q)]
    assert np.corrcoef(*rank)[0, 1] > 0.9
    # and Q falls faster than σ, as in the paper (0.172 -> 0.025 while σ 0.193 -> 0.092)
    assert q[0] / q[-1] > sigma[0] / sigma[-1]


def test_noise_aware_v_k_stops_once_the_holes_are_filled(table1):
    k, _, q, v = rows(table1, "")
    _, _, q_paper, v_paper = rows(table1, "_paper_v")
    assert table1.summary["ours"]["stop"] == "converged" and len(k) < len(q_paper)
    # at k = 1 both runs have scanned the same views: the scans agree within their noise
    # (noise-aware v_k near 0), while the cloud itself still moves by more than the set point
    assert v[1] < 0.01 < LoopSettings().q_tol < v_paper[1]
    assert q[0] == q_paper[0]  # at k = 0 both v_k are σ


def test_table1_draws_both_definitions_and_writes_their_columns(table1):
    assert {"k_paper_v", "sigma_mm_paper_v", "Q_paper_v", "v_mm_paper_v"} <= set(table1.table)
    assert len(experiments.experiment_png(table1)) > 10_000
    header = experiments.csv_text(table1).splitlines()[0].split(",")
    assert header[:5] == ["paper_k", "paper_sigma_mm", "paper_time_s", "paper_points", "paper_Q"]


def test_paper_g_k_averages_the_noisier_half_when_holes_and_ia_are_done():
    values = {**SMALL, "loop.v_definition": "paper"}
    part, world = resolve_part(experiments.PLATE, chosen=Settings.of(values))
    loop = FeedbackLoop(part, world, Settings.of(values), seed=0)
    loop.step()
    # as if the holes were filled and every sample met the accuracy target, Q still above
    done = dataclasses.replace(loop.evaluation, holes=[],
                               inaccurate=np.zeros_like(loop.evaluation.inaccurate))
    assert done.q > loop.settings.q_tol
    views = loop._feedback(done, 1)
    assert views and all(v.cause == "inaccuracy" and v.shots == 1 and v.k == 1 for v in views)
    # the first (g_k's largest cluster) aimed at the dark paint: x < 0 on the plate, its σ
    # several times the light paint's
    assert np.linalg.solve(part.placement, [*views[0].target, 1.0])[0] < 0
    loop.settings = dataclasses.replace(loop.settings, v_definition="noise_aware")
    assert loop._feedback(done, 1) == []  # the noise-aware g_k has nothing left to plan


@pytest.mark.parametrize("text", ["raw", "Paper", ""])
def test_v_definition_is_paper_or_noise_aware(text):
    assert LoopSettings().v_definition == "noise_aware"
    with pytest.raises(InputError, match="loop.v_definition must be one of noise_aware, paper"):
        settings.parse_assignments([f"loop.v_definition={text}"])
    with pytest.raises(InputError, match="loop.v_definition must be one of noise_aware, paper"):
        LoopSettings(v_definition=text)
