"""Counterfactual candidates: what the fleet's own trucks would have burnt on the profiles
the planner asks about.

The fleet shows each truck on the one speed profile its driver chose. The planner asks
another question at every 50 m: *of these candidate profiles, which is cheapest for this
truck here?* A model can fit the driven profiles well (Table I) and still rank the
candidates badly, for instance by pricing speed too cheaply (``npc diagnose planner``'s
speed price). This module builds the data for that question. For states sampled from
the training windows, each fleet truck (rebuilt from the manifest: its varied series
truck, load and trip conditions, ``replay.truck.fleet.trip_params``) answers a set of
candidates from the same state with its true quasi-static physics
(``replay.eval.truth.TruthPredictor``, what ``npc_truth`` plans with). The set holds the
profile that was driven, two-anchor lines of the paper's future sampler and profiles of
the physics seeds' DP (the candidates the planner ranks).

``models.train`` uses them with ``--counterfactual FILE``. The term added to the loss is
on differences only: each candidate's mean normalised fuel minus the state's mean over
its feasible candidates, predicted against true. It teaches the optimizer's question,
which is how much more one profile burns than another from the same state, and leaves
the level to the driven data. A candidate that needs more than the engine's full load is
not feasible and is left out.

``python -m models.counterfactual --data data/fleet --out data/counterfactual.npz``
(git-ignored; the windows are ``models.dataset.load_windows``'s, same stride and
split). ``python -m models.cf_score`` says how well trained models tell a set's
candidates apart.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gateway.errors import InputFormatError
from gateway.features import DS, I_A, I_THETA, I_V, L_F

log = logging.getLogger(__name__)

FORMAT = "npc-counterfactual/1"


@dataclass(frozen=True, slots=True)
class CfConfig:
    # one state per this many windows of a trip (windows are already `stride` points
    # apart): the states stay spread over the whole fleet
    every: int = 4
    # two-anchor lines of the paper's sampler per state, drawn at random from its x^2
    lines: int = 12
    # the sampler's x for those lines (x^2 drawn from)
    x: int = 10
    # physics-seed profiles per state at most (the spec-sheet DP's members at the ECU's
    # mass: the shapes the planner's best candidates have)
    seeds: int = 8
    # which windows' states: training for the loss, validation to report it
    splits: tuple[str, ...] = ("train", "val")
    seed: int = 0  # which lines and seeds are drawn

    @property
    def k(self) -> int:
        """Candidates per state: the driven profile, the lines, the seeds."""
        return 1 + self.lines + self.seeds


@dataclass
class CfSet:
    """Counterfactual candidates of N states, K candidates each."""

    window: np.ndarray  # (N,) int64: the window (models.dataset.WindowSet) of the state
    futures: np.ndarray  # (N, K, l_f, 3) float32: v, a, theta of each candidate
    target: np.ndarray  # (N, K, l_f, 3) float32: true T [%], S [rpm], f [L] per segment
    valid: np.ndarray  # (N, K) bool: a real, feasible candidate (padding and over full load
    # are False)
    meta: dict[str, Any]

    def __len__(self) -> int:
        return int(self.window.shape[0])

    def save(self, path: Path | str) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, window=self.window, futures=self.futures,
                            target=self.target, valid=self.valid,
                            meta=np.array(json.dumps(self.meta)))

    @staticmethod
    def load(path: Path | str) -> CfSet:
        try:
            with np.load(Path(path), allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                out = CfSet(z["window"].astype(np.int64), z["futures"], z["target"],
                            z["valid"].astype(bool), meta)
        except (OSError, KeyError, ValueError) as exc:
            raise InputFormatError(f"{path}: not a counterfactual set: {exc}") from exc
        if meta.get("format") != FORMAT:
            raise InputFormatError(f"{path}: format {meta.get('format')!r}, expected {FORMAT}")
        n, k = out.valid.shape
        if out.futures.shape[:2] != (n, k) or out.target.shape != out.futures.shape:
            raise InputFormatError(f"{path}: inconsistent shapes {out.futures.shape}, "
                                   f"{out.target.shape}, {out.valid.shape}")
        return out

    def check_windows(self, ws: Any) -> None:
        """The set was built from these windows (same count, stride and trips)."""
        want = self.meta.get("windows_hash")
        if want != ws.digest():
            raise InputFormatError("counterfactual set was built from other windows "
                                   f"(hash {want}, these are {ws.digest()}): rebuild "
                                   "it with the same --data and --stride")


def lookahead_z(theta: np.ndarray, ds: float = DS) -> np.ndarray:
    """(l_f + 1,) altitudes [m] from 0 over the segment slopes ``theta`` [rad]."""
    return np.concatenate([[0.0], np.cumsum(ds * np.tan(np.asarray(theta, np.float64)))])


def state_candidates(v0: float, driven: np.ndarray, sampler: Any, seeds: Any,
                     cfg: CfConfig, rng: np.random.Generator) -> np.ndarray:
    """(K', l_f, 3) float32 candidates from one state, K' <= K: the driven profile
    (``driven`` (l_f, 3) v, a, theta), random lines of the sampler and seed profiles
    around the speed the driver held."""
    theta = driven[:, 2].astype(np.float64)
    v_target = float(np.clip(driven[:, 0].mean(), sampler.config.v_min, sampler.config.v_max))
    lines = sampler.sample_arrays(v0, v_target, lookahead_z(theta), theta).futures
    pick = rng.choice(lines.shape[0], size=min(cfg.lines, lines.shape[0]), replace=False)
    parts = [driven[None].astype(np.float32), lines[np.sort(pick)]]
    if cfg.seeds > 0 and seeds is not None:
        prof = seeds.futures(v0, v_target, theta)
        if prof.shape[0]:
            keep = rng.choice(prof.shape[0], size=min(cfg.seeds, prof.shape[0]), replace=False)
            parts.append(prof[np.sort(keep)])
    return np.concatenate(parts).astype(np.float32)


def _fleet_trips(data_dir: Path
                 ) -> tuple[Any, dict[str, Any], dict[str, tuple[float, float]]]:
    """(fleet spec, trip name -> TripSpec, trip name -> (the ECU's mass estimate, the
    scale of its fuel report on the true fuel))."""
    from replay.truck import fleet

    manifest = fleet.load_manifest(data_dir)
    if "spec" not in manifest:
        raise InputFormatError(f"{data_dir}: the manifest carries no fleet spec: the "
                               "counterfactuals need each trip's truck")
    spec = fleet.spec_from_dict(manifest["spec"])
    by_name = {fleet.trip_name(t): t for t in spec.trips}
    ecu = {}
    for entry in manifest.get("trips", []):
        w = entry.get("world") or {}
        m = w.get("ecu_mass_kg")
        ecu[str(entry["name"])] = (float(m) if m is not None else float(entry["gross_mass_kg"]),
                                   1.0 + float(w.get("ecu_fuel_bias", 0.0)))
    return spec, by_name, ecu


def build(ws: Any, data_dir: Path | str, cfg: CfConfig | None = None,
          progress: bool = False) -> CfSet:
    """The counterfactual set of the windows ``ws`` (built from the fleet ``data_dir``)."""
    from gateway.plan.futures import FutureConfig, FutureSampler
    from gateway.plan.pcc import PccVehicleModel
    from gateway.plan.seeds import PhysicsSeeds
    from replay.eval.truth import TruthPredictor
    from replay.truck import fleet

    cfg = cfg or CfConfig()
    t0 = time.perf_counter()
    spec, by_name, ecu = _fleet_trips(Path(data_dir))
    sampler = FutureSampler(FutureConfig(x=cfg.x))
    rng = np.random.default_rng(cfg.seed)
    k, l_f = cfg.k, ws.config.l_f
    if l_f != L_F:
        raise InputFormatError(f"windows of l_f {l_f}, the planner's is {L_F}")
    windows, futs, targs, valid = [], [], [], []
    skipped: dict[str, int] = {}
    outside = 0  # states outside the planner's speed window
    for ti, info in enumerate(ws.trips):
        if info["split"] not in cfg.splits:
            continue
        trip = by_name.get(str(info["name"]))
        if trip is None:
            skipped[str(info["name"])] = int(info.get("windows", 0))
            continue
        idx = np.flatnonzero(ws.trip_index == ti)[:: cfg.every]
        # states the planner plans from: its speed window (a truck pulling away from a
        # stop is not asked which 3 km profile to drive)
        v_last = ws.points[ws.start[idx] + ws.config.l_h - 1, I_V]
        inside = (v_last >= sampler.config.v_min) & (v_last <= sampler.config.v_max)
        outside += int(np.count_nonzero(~inside))
        idx = idx[inside]
        if idx.size == 0:
            continue
        truth = TruthPredictor(fleet.trip_params(spec, trip))
        ecu_mass, fuel_scale = ecu.get(str(info["name"]), (trip.gross_mass_kg, 1.0))
        seeds = PhysicsSeeds(PccVehicleModel(mass_kg=ecu_mass))
        _, latest, future = ws.gather(idx)
        f = np.zeros((idx.size, k, l_f, 3), np.float32)
        ok = np.zeros((idx.size, k), bool)
        for j in range(idx.size):
            v0 = float(latest[j, -1, I_V])
            c = state_candidates(v0, future[j][:, [I_V, I_A, I_THETA]], sampler, seeds, cfg,
                                 rng)
            f[j, : c.shape[0]] = c
            ok[j, : c.shape[0]] = True
            f[j, c.shape[0]:] = c[0]  # padding (not valid): a copy of the driven profile
        ans = truth.answer(f.reshape(-1, l_f, 3))
        ok &= (ans.over_full_load == 0).reshape(idx.size, k)
        ok &= np.all(np.isfinite(ans.predictions), axis=(1, 2)).reshape(idx.size, k)
        pred = np.nan_to_num(ans.predictions)
        pred[..., 2] *= fuel_scale  # the fuel as the ECU reports it (LFE1): the data's unit
        windows.append(idx)
        futs.append(f)
        targs.append(pred.astype(np.float32).reshape(f.shape))
        valid.append(ok)
        if progress:
            log.info("%s: %d states", info["name"], idx.size)
    if not windows:
        raise InputFormatError("no counterfactual states: no window of the splits "
                               f"{cfg.splits} belongs to a trip of the fleet manifest")
    w = np.concatenate(windows)
    meta = {"format": FORMAT, "config": asdict(cfg), "states": int(w.size), "k": k,
            "valid_share": float(np.concatenate(valid).mean()),
            "by_split": {s: int(ws.split_mask(s)[w].sum()) for s in cfg.splits},
            "skipped_trips": skipped, "outside_speed_window": outside,
            "windows_hash": ws.digest(),
            "data": str(data_dir), "time_s": round(time.perf_counter() - t0, 1)}
    meta = json.loads(json.dumps(meta))  # as saved (tuples become lists)
    return CfSet(w, np.concatenate(futs), np.concatenate(targs), np.concatenate(valid), meta)


def main(argv: list[str] | None = None) -> int:
    """``python -m models.counterfactual --data DIR --out FILE``."""
    from models.dataset import SPLITS, DatasetConfig, load_windows

    p = argparse.ArgumentParser(prog="models.counterfactual", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=Path("data/fleet"), help="fleet directory")
    p.add_argument("--out", type=Path, default=Path("data/counterfactual.npz"))
    p.add_argument("--stride", type=int, default=10, help="window stride, as for training")
    p.add_argument("--holdout-truck", default="auto")
    p.add_argument("--every", type=int, default=CfConfig().every)
    p.add_argument("--lines", type=int, default=CfConfig().lines)
    p.add_argument("--seeds", type=int, default=CfConfig().seeds)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--splits", nargs="+", default=list(CfConfig().splits), choices=SPLITS,
                   help="the splits whose windows give states (train val: for training; "
                        "test holdout: to score ranking on data no model trained on)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    holdout = None if args.holdout_truck == "none" else args.holdout_truck
    ws = load_windows(args.data, DatasetConfig(stride=args.stride, holdout_truck=holdout))
    cf = build(ws, args.data, CfConfig(every=args.every, lines=args.lines, seeds=args.seeds,
                                       seed=args.seed, splits=tuple(args.splits)))
    cf.save(args.out)
    print(json.dumps({k: v for k, v in cf.meta.items() if k != "skipped_trips"}
                     | {"skipped_trips": len(cf.meta["skipped_trips"]), "out": str(args.out)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
