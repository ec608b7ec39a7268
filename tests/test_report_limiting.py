"""What limits the uncertainty (report/limiting.py)."""

from __future__ import annotations

import math

import pytest

from glassgauge.report.limiting import limiting_term


def test_largest_term_and_its_share_of_the_variance():
    budget = {"depth_noise": 0.03, "multipath": 0.04, "combined": 0.05, "index": float("nan"), "other": 9.0}
    term = limiting_term(budget)
    assert term is not None and term.name == "multipath"
    # u_i^2 / sum u_j^2 over the terms: 0.0016 / 0.0025; "combined" and unknown keys are not terms.
    assert term.share == pytest.approx(0.64)
    assert term.u_mm == pytest.approx(0.04)
    assert "retroreflective" in term.advice


def test_multipath_of_an_unfixed_position_names_the_cues():
    term = limiting_term({"multipath": 0.8, "depth_noise": 0.05}, position_determined=False)
    assert term is not None and "--front-distance-mm" in term.advice
    assert term.as_dict()["term"] == "multipath"
    assert math.isclose(float(term.as_dict()["share"]), 0.64 / (0.64 + 0.0025))  # type: ignore[arg-type]


def test_no_positive_term_gives_none():
    assert limiting_term({}) is None
    assert limiting_term({"depth_noise": 0.0, "drift": float("inf"), "stage": True}) is None


def test_solver_terms_of_an_unfixed_measured_exit_point_to_the_cues():
    term = limiting_term({"depth_noise": 0.9, "multipath": 0.1}, position_determined=False, position_in_solver=True)
    assert term is not None and term.name == "depth_noise" and "unfixed distance" in term.advice
    plain = limiting_term({"depth_noise": 0.9, "multipath": 0.1})
    assert plain is not None and "frames" in plain.advice
