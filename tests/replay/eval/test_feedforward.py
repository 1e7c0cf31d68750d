"""``npc diagnose feedforward``: the model's torque against the physics' on NPC's picks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from replay.eval import feedforward as ffw


def test_compare_counts_the_coasting_segments_the_model_misses():
    physics = np.array([-5.0, -5.0, 0.0, 0.4, 20.0, 40.0, np.nan])
    model = np.array([-3.0, 2.0, 0.1, 5.0, 22.0, 36.0, 50.0])
    f = ffw.compare(model, physics, plans=1)
    assert f.segments == 6  # the segment the physics cannot drive is left out
    assert f.physics_coast_share == pytest.approx(4 / 6)
    assert f.model_coast_share == pytest.approx(2 / 6)
    assert f.missed_coast_share == pytest.approx(2 / 4)
    assert f.model_on_coast_median_pct == pytest.approx(1.05)
    assert f.bias_elsewhere_pct == pytest.approx(-1.0)
    assert f.mae_elsewhere_pct == pytest.approx(3.0)
    with pytest.raises(ValueError, match="nothing to compare"):
        ffw.compare(model, np.full(7, np.nan), plans=1)


def test_the_command_drives_the_demo_route_and_prints_its_figures(capsys):
    from gateway.cli import main

    assert main(["diagnose", "feedforward", "--distance", "1500", "--predictor",
                 "test-double", "--json"]) == 0
    out = capsys.readouterr().out
    figures = json.loads(out.strip().splitlines()[-1])
    assert figures["plans"] >= 10 and figures["segments"] > 500
    assert 0.0 <= figures["missed_coast_share"] <= 1.0
    assert "where the physics coasts" in out
