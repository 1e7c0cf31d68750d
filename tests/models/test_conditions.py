"""Table I by trip condition: bands, labels and the mean over seed runs."""

from __future__ import annotations

import numpy as np
import pytest

from models.conditions import (
    BANDS,
    format_by_condition,
    mean_over_runs,
    split_by_condition,
    trip_labels,
)


def test_band_edges_are_lower_inclusive() -> None:
    load = BANDS["load"]
    assert [load.label(m) for m in (15_000.0, 24_999.0, 25_000.0, 35_000.0, 49_000.0)] == [
        "< 25 t", "< 25 t", "25-35 t", ">= 35 t", ">= 35 t"]
    assert BANDS["temperature"].label(-20.0) == "< 5 C"


def test_unknown_conditions_stay_out_of_every_band() -> None:
    trips = [{"name": "a"}, {"name": "b"}]
    labels = trip_labels(trips, {"a": {"gross_mass_kg": 30_000.0, "ambient_c": None,
                                       "wind_mean_mps": 5.0, "style": "cc"}})
    assert labels["load"] == ["25-35 t", None] and labels["temperature"] == [None, None]
    truth = np.zeros((4, 2, 3))
    pred = {"nvformer": np.ones((4, 2, 3))}
    table = split_by_condition(pred, truth, np.array([0, 0, 1, 1]), labels)
    assert table["load"]["25-35 t"]["windows"] == 2 and table["temperature"] == {}
    assert table["load"]["25-35 t"]["nvformer"]["fuel_mae"] == pytest.approx(1.0)


def test_mean_over_runs_and_the_wins_line() -> None:
    def run(nv: float) -> dict:
        row = {"windows": 3, "trips": 1,
               "nvformer": {"torque_mae": nv, "speed_mae": nv, "fuel_mae": nv},
               "lstm": {"torque_mae": 2.0, "speed_mae": 2.0, "fuel_mae": 0.5},
               "transformer": {"torque_mae": 3.0, "speed_mae": 3.0, "fuel_mae": 3.0}}
        return {"load": {"< 25 t": row}}

    mean = mean_over_runs([run(1.0), run(2.0)])
    assert mean["load"]["< 25 t"]["nvformer"]["torque_mae"] == pytest.approx(1.5)
    text = format_by_condition(mean, "mean of 2 runs")
    assert "load: nvformer better than both baselines on 2 of 3 figures" in text
