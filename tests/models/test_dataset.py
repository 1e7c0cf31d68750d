"""Training windows: the gateway's own accumulator and sampler, split by trip, cached."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gateway.errors import InputFormatError
from gateway.features import DS, L_F, L_H, P
from gateway.plan.sampling import SamplerConfig, last_refresh_point, sample_primitives
from gateway.plan.store import History
from models.dataset import (
    DatasetConfig,
    WindowSet,
    assign_splits,
    build_windows,
    fit_normalization_arrays,
    load_windows,
    trip_windows,
)
from tests.model_fixtures import window_file, windows  # noqa: F401
from tests.synthetic_trips import synthetic_prims, synthetic_trips


def test_shapes_and_summary(windows: WindowSet) -> None:  # noqa: F811
    samples, latest, future = windows.gather(np.arange(5))
    assert samples.shape == (5, P, L_H, 6)
    assert latest.shape == (5, L_H, 6)
    assert future.shape == (5, L_F, 6)
    s = windows.summary()
    assert s["windows"] == len(windows) > 0
    assert sum(v["windows"] for v in s["splits"].values()) == len(windows)


def test_split_by_trip_with_held_out_truck(windows: WindowSet) -> None:  # noqa: F811
    by_split: dict[str, set[str]] = {}
    for t in windows.trips:
        by_split.setdefault(t["split"], set()).add(t["truck"])
    assert by_split["holdout"] == {"truck2"}
    assert "truck2" not in by_split["train"] | by_split["val"] | by_split["test"]
    # every window belongs to exactly its trip's split
    for split in ("train", "val", "test", "holdout"):
        trips = {windows.trip_index[i] for i in windows.indices(split)}
        assert all(windows.trips[k]["split"] == split for k in trips)


def test_assign_splits_ratio_and_determinism() -> None:
    trips = [(f"t{i}", f"truck{i % 4}") for i in range(26)]
    cfg = DatasetConfig(seed=3)
    a = assign_splits(trips, cfg)
    assert a == assign_splits(trips, cfg)
    counts = {s: sum(1 for v in a.values() if v == s) for s in ("train", "val", "test", "holdout")}
    assert counts["holdout"] == 6  # truck3's trips
    assert counts["val"] == counts["test"] == 3 and counts["train"] == 14
    with pytest.raises(InputFormatError):
        assign_splits(trips, DatasetConfig(holdout_truck="nope"))
    none = assign_splits(trips, DatasetConfig(holdout_truck=None))
    assert "holdout" not in none.values()


def test_windows_are_valid_contiguous_and_use_the_online_sampler() -> None:
    prims = synthetic_prims(5, 16.0, 25.0)
    # knock out a few points: no window may contain them
    prims.valid[100:103] = False
    cfg = DatasetConfig(stride=2)
    starts, set_index, sets = trip_windows(prims, cfg)
    assert starts.size > 0
    g = np.rint(prims.s_end / DS).astype(int)
    for i in starts:
        assert prims.valid[i : i + L_H + L_F].all()
        assert g[i + L_H + L_F - 1] - g[i] == L_H + L_F - 1
        assert not (i <= 100 < i + L_H + L_F)
        assert g[i] % 2 == 0
    # each window's samples are exactly what the online sampler holds at that distance
    hist = History(prims.matrix(), prims.s_end, prims.valid)
    for w in (0, len(starts) // 2, len(starts) - 1):
        s_now = float(prims.s_end[starts[w] + L_H - 1])
        ref = sample_primitives(hist, last_refresh_point(s_now, SamplerConfig()))
        np.testing.assert_array_equal(sets[set_index[w]], ref.samples)
        # and never overlap the window's own latest/future data
        assert np.all(ref.s_end <= prims.s_end[starts[w]] + 1e-6) or ref.tier >= 2


def test_cache_roundtrip(windows: WindowSet, tmp_path: Path) -> None:  # noqa: F811
    path = tmp_path / "w.npz"
    windows.save(path)
    back = WindowSet.load(path)
    assert back.digest() == windows.digest()
    assert back.config == windows.config
    np.testing.assert_array_equal(back.gather(np.arange(3))[0], windows.gather(np.arange(3))[0])
    assert load_windows(path).digest() == windows.digest()


def test_bad_cache_and_missing_data(tmp_path: Path) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputFormatError):
        WindowSet.load(bad)
    with pytest.raises(InputFormatError):
        load_windows(tmp_path / "missing")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputFormatError):
        load_windows(empty)


def test_normalisation_from_training_split_only(windows: WindowSet) -> None:  # noqa: F811
    lo, hi = fit_normalization_arrays(windows.train_points())
    train_trips = {k for k, t in enumerate(windows.trips) if t["split"] == "train"}
    mask = np.zeros(windows.points.shape[0], bool)
    offset = 0
    for k, t in enumerate(windows.trips):
        if k in train_trips:
            mask[offset : offset + t["points"]] = True
        offset += t["points"]
    # bounds come from training trips' points only (a subset of them)
    assert np.all(lo >= windows.points[mask].min(axis=0) - 1e-6)
    assert np.all(hi <= windows.points[mask].max(axis=0) + 1e-6)
    with pytest.raises(InputFormatError):
        fit_normalization_arrays(np.full((3, 6), np.nan))


def test_cold_start_windows_exist() -> None:
    """Windows from the first kilometres use the sampler's cold-start sample sets."""
    ws = build_windows(synthetic_trips(1, 1, 6.0, seed=4), DatasetConfig(holdout_truck=None))
    assert len(ws) > 0
    first = ws.sample_sets[ws.set_index[0]]
    assert np.isfinite(first).all()


@pytest.mark.parametrize("bad", [-30_000, 0, "30000", True, float("nan"), 3e7])
def test_a_bad_gross_mass_in_trips_json_is_a_clear_error(tmp_path: Path, bad: object) -> None:
    """Checked before the log is decoded; absent is fine (the trip has no mass target)."""
    from models.dataset import trips_from_logs

    log = tmp_path / "a.log"
    log.write_text("")  # never read: the metadata is checked first
    with pytest.raises(InputFormatError, match=r"a\.log: gross_mass_kg must be a mass"):
        trips_from_logs([log], meta={"a.log": {"gross_mass_kg": bad}})


def test_trip_masses_of_a_window_set(windows: WindowSet) -> None:  # noqa: F811
    """Per trip in kg; a trip without a mass is NaN; a corrupt one (e.g. an edited window
    cache) is the same clear error as in a manifest or trips.json."""
    from dataclasses import replace

    from models.dataset import trip_masses

    masses = trip_masses(windows)
    assert masses.shape == (len(windows.trips),)
    assert masses[0] == np.float32(windows.trips[0]["gross_mass_kg"])
    trips = [dict(t) for t in windows.trips]
    del trips[0]["gross_mass_kg"]
    assert np.isnan(trip_masses(replace(windows, trips=trips))[0])
    trips[1]["gross_mass_kg"] = -1.0
    with pytest.raises(InputFormatError, match=rf"trip {trips[1]['name']}: gross_mass_kg"):
        trip_masses(replace(windows, trips=trips))
