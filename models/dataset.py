"""Training windows from trip data, built with the gateway's own pipeline code.

Every trip goes through the same code the truck runs: decoded-signal series ->
``gateway.plan.accumulate.accumulate_arrays`` (the batch twin of ``DistanceAccumulator``) ->
50 m primitives; the sample primitives come from ``gateway.plan.sampling.sample_primitives``
at the online sampler's refresh points (``last_refresh_point``), exactly the set the
truck's ``PastSampler`` would hold at that distance. One window at trip distance
``s_now`` (the end of the latest data):

- samples: (p, l_h, 6), the trip's sample set at ``last_refresh_point(s_now)``;
- latest: (l_h, 6), the l_h points ending at ``s_now``;
- future: (l_f, 6), the next l_f points: (v, a, theta) are the decoder's input, (T, S, f)
  its target.

Latest and future must be valid and contiguous on the 50 m grid. Windows are taken
every ``stride`` points. Trips are split 7:1.5:1.5 by trip (never by window), and one
whole truck is held out as a generalisation test. Storage is compact (``WindowSet``):
the points once, windows as start indices, sample sets deduplicated; cached as .npz.

Inputs: the fleet fast path (``replay.truck.fleet``'s manifest + per-trip .npz, when that
module is present) or any recorded log (.mcap, candump, asc, blf, ...) through
``replay.mcap.replay.decode_recording`` + ``gateway.j1939.decode.FrameDecoder`` +
``DistanceAccumulator``, the gateway's own streaming path.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gateway.errors import InputFormatError
from gateway.features import DS, L_F, L_H, M, P
from gateway.plan.accumulate import PrimitiveArrays
from gateway.plan.sampling import InsufficientHistory, SamplerConfig, last_refresh_point
from gateway.plan.sampling import sample_primitives as gateway_sample_primitives
from gateway.plan.store import History

log = logging.getLogger(__name__)
SPLITS: tuple[str, ...] = ("train", "val", "test", "holdout")
CACHE_FORMAT = "npc-windows/1"


@dataclass(frozen=True)
class DatasetConfig:
    stride: int = 5  # points between window starts (250 m): ~80k windows per 20,000 km
    split: tuple[float, float, float] = (0.7, 0.15, 0.15)  # train:val:test by trip
    holdout_truck: str | None = "auto"  # whole truck held out; "auto" = last truck; None
    seed: int = 0  # trip shuffle for the split
    l_h: int = L_H
    l_f: int = L_F
    p: int = P


@dataclass
class Trip:
    """One trip's primitives and where it came from."""

    name: str
    truck: str
    prims: PrimitiveArrays
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class WindowSet:
    """All windows of a data set, compactly.

    points (N, 6) float32 (trips concatenated); window w uses latest =
    points[start[w] : start[w] + l_h], future = points[start[w] + l_h : start[w] + l_h + l_f]
    and samples = sample_sets[set_index[w]] (p, l_h, 6).
    """

    points: np.ndarray
    start: np.ndarray  # (W,) int64
    set_index: np.ndarray  # (W,) int64
    sample_sets: np.ndarray  # (K, p, l_h, 6) float32
    trip_index: np.ndarray  # (W,) int64
    trips: list[dict[str, Any]]  # name, truck, split, km, points, windows
    config: DatasetConfig

    def __len__(self) -> int:
        return int(self.start.shape[0])

    def split_mask(self, split: str) -> np.ndarray:
        names = np.array([t["split"] for t in self.trips] or [""], dtype=object)
        return names[self.trip_index] == split if len(self) else np.zeros(0, bool)

    def indices(self, split: str) -> np.ndarray:
        return np.flatnonzero(self.split_mask(split))

    def gather(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(samples (B, p, l_h, 6), latest (B, l_h, 6), future (B, l_f, 6)) for windows idx."""
        c = self.config
        s = self.start[idx]
        latest = self.points[s[:, None] + np.arange(c.l_h)]
        future = self.points[s[:, None] + c.l_h + np.arange(c.l_f)]
        return self.sample_sets[self.set_index[idx]], latest, future

    def train_points(self) -> np.ndarray:
        """Every point the training split's windows can show the model (for normalisation)."""
        idx = self.indices("train")
        if idx.size == 0:
            raise InputFormatError("the data set has no training windows")
        c = self.config
        used = np.zeros(self.points.shape[0], dtype=bool)
        s = self.start[idx]
        for off in range(c.l_h + c.l_f):  # cheap: one pass per window offset
            used[s + off] = True
        sets = self.sample_sets[np.unique(self.set_index[idx])].reshape(-1, M)
        return np.concatenate([self.points[used], sets])

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"config": _config_dict(self.config), "splits": {}}
        for split in SPLITS:
            trips = [t for t in self.trips if t["split"] == split]
            out["splits"][split] = {
                "trips": len(trips),
                "trucks": sorted({t["truck"] for t in trips}),
                "km": round(sum(t["km"] for t in trips), 1),
                "windows": int(np.count_nonzero(self.split_mask(split))),
            }
        out["trips"] = len(self.trips)
        out["km"] = round(sum(t["km"] for t in self.trips), 1)
        out["windows"] = len(self)
        out["sample_sets"] = int(self.sample_sets.shape[0])
        out["digest"] = self.digest()
        return out

    def digest(self) -> str:
        h = hashlib.blake2b(digest_size=8)
        for a in (self.points, self.start, self.set_index, self.trip_index):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(json.dumps(self.trips, sort_keys=True).encode())
        return h.hexdigest()

    # -- cache --------------------------------------------------------------------------
    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format": CACHE_FORMAT, "trips": self.trips, "config": _config_dict(self.config)}
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(
            tmp, points=self.points, start=self.start, set_index=self.set_index,
            sample_sets=self.sample_sets, trip_index=self.trip_index,
            meta=np.array(json.dumps(meta)),
        )
        tmp.replace(path)

    @staticmethod
    def load(path: Path) -> WindowSet:
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                if meta.get("format") != CACHE_FORMAT:
                    raise InputFormatError(f"{path}: not a window cache ({meta.get('format')})")
                cfg = meta["config"]
                cfg["split"] = tuple(cfg["split"])
                return WindowSet(
                    z["points"], z["start"], z["set_index"], z["sample_sets"],
                    z["trip_index"], meta["trips"], DatasetConfig(**cfg),
                )
        except (OSError, KeyError, ValueError) as exc:
            raise InputFormatError(f"{path}: unreadable window cache ({exc})") from exc


def _config_dict(cfg: DatasetConfig) -> dict[str, Any]:
    d = asdict(cfg)
    d["split"] = list(cfg.split)
    return d


# -- windows of one trip ----------------------------------------------------------------
def trip_windows(
    prims: PrimitiveArrays, cfg: DatasetConfig
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Windows of one trip: (local starts, local set index, sample sets (p, l_h, 6)).

    A window starts at point i: latest = [i, i + l_h), future = [i + l_h, i + l_h + l_f),
    all valid and contiguous on the grid; s_now = s_end[i + l_h - 1].
    """
    data = prims.matrix()
    n = data.shape[0]
    w = cfg.l_h + cfg.l_f
    if n < w:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), []
    g = np.rint(np.asarray(prims.s_end) / DS).astype(np.int64)
    bad = np.concatenate(([0], np.cumsum(~np.asarray(prims.valid, bool))))
    i = np.arange(0, n - w + 1)
    ok = (bad[i + w] - bad[i] == 0) & (g[i + w - 1] - g[i] == w - 1)
    i = i[ok]
    i = i[(g[i] % cfg.stride) == 0]  # stride on the distance grid: stable across edits
    if i.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), []
    history = History(data, np.asarray(prims.s_end, np.float64), np.asarray(prims.valid, bool))
    sampler_cfg = SamplerConfig(p=cfg.p, l_h=cfg.l_h)
    s_now = np.asarray(prims.s_end)[i + cfg.l_h - 1]
    refresh = np.array([last_refresh_point(float(s), sampler_cfg) for s in s_now])
    keys, set_index = np.unique(refresh, return_inverse=True)
    sets: list[np.ndarray] = []
    keep = np.ones(i.size, dtype=bool)
    for k, r in enumerate(keys):
        try:
            sset = gateway_sample_primitives(history, float(r), None, sampler_cfg)
        except InsufficientHistory:
            keep &= set_index != k  # no valid point yet at that refresh: no window
            sets.append(np.zeros((cfg.p, cfg.l_h, M), np.float32))
            continue
        sets.append(np.asarray(sset.samples, dtype=np.float32))
    return i[keep], set_index[keep].astype(np.int64), sets


def build_windows(trips: Sequence[Trip], cfg: DatasetConfig | None = None) -> WindowSet:
    """Windows of all trips, split by trip with one truck held out."""
    cfg = cfg or DatasetConfig()
    splits = assign_splits([(t.name, t.truck) for t in trips], cfg)
    points, starts, set_idx, sets, trip_idx, infos = [], [], [], [], [], []
    offset = n_sets = 0
    for k, trip in enumerate(trips):
        local, lset, tsets = trip_windows(trip.prims, cfg)
        data = trip.prims.matrix().astype(np.float32)
        points.append(data)
        starts.append(local + offset)
        set_idx.append(lset + n_sets)
        sets.extend(tsets)
        trip_idx.append(np.full(local.size, k, np.int64))
        km = float(np.count_nonzero(trip.prims.valid)) * DS / 1000.0
        infos.append({
            "name": trip.name, "truck": trip.truck, "split": splits[trip.name],
            "km": round(km, 3), "points": int(data.shape[0]), "windows": int(local.size),
            **{k2: v for k2, v in trip.info.items() if isinstance(v, int | float | str)},
        })
        offset += data.shape[0]
        n_sets += len(tsets)
        log.info("trip %s (%s, %s): %d points, %d windows", trip.name, trip.truck,
                 splits[trip.name], data.shape[0], local.size)
    empty = np.zeros((0, cfg.p, cfg.l_h, M), np.float32)
    return WindowSet(
        points=np.concatenate(points) if points else np.zeros((0, M), np.float32),
        start=np.concatenate(starts) if starts else np.zeros(0, np.int64),
        set_index=np.concatenate(set_idx) if set_idx else np.zeros(0, np.int64),
        sample_sets=np.stack(sets) if sets else empty,
        trip_index=np.concatenate(trip_idx) if trip_idx else np.zeros(0, np.int64),
        trips=infos,
        config=cfg,
    )


def assign_splits(trips: Sequence[tuple[str, str]], cfg: DatasetConfig) -> dict[str, str]:
    """Trip name -> split. The held-out truck's trips are 'holdout'; the rest by trip."""
    trucks = sorted({truck for _, truck in trips})
    holdout = cfg.holdout_truck
    if holdout == "auto":
        holdout = trucks[-1] if len(trucks) >= 2 else None
    elif holdout is not None and holdout not in trucks:
        raise InputFormatError(f"holdout truck {holdout!r} not among the trucks {trucks}")
    out: dict[str, str] = {}
    rest = sorted(name for name, truck in trips if truck != holdout)
    for name, truck in trips:
        if truck == holdout:
            out[name] = "holdout"
    rng = np.random.default_rng(cfg.seed)
    order = [rest[i] for i in rng.permutation(len(rest))]
    n = len(order)
    n_val = max(1, round(n * cfg.split[1])) if n >= 3 else 0
    n_test = max(1, round(n * cfg.split[2])) if n >= 3 else 0
    n_train = n - n_val - n_test
    for j, name in enumerate(order):
        out[name] = "train" if j < n_train else "val" if j < n_train + n_val else "test"
    return out


# -- trip sources -----------------------------------------------------------------------
def trips_from_fleet(fleet_dir: Path) -> list[Trip]:
    """The fleet fast path (``replay.truck.fleet``): decoded-signal series per trip."""
    return list(fleet_trips(fleet_dir))


def fleet_trips(fleet_dir: Path) -> Iterable[Trip]:
    """Each trip's bus-rate series -> accumulator rows -> ``accumulate_arrays`` (with the
    trip's road slope), i.e. what the streaming accumulator gives on the decoded bus."""
    from gateway.plan.accumulate import accumulate_arrays
    from replay.truck import fleet

    for entry, arrays in fleet.iter_trips(fleet_dir):
        prims = accumulate_arrays(**fleet.accumulator_rows(arrays),
                                  road=fleet.road_slope_fn(arrays))
        name = str(entry["name"])
        info = {"gross_mass_kg": gross_mass(f"{fleet_dir}: manifest: {name}", entry),
                "route": entry.get("route"), "source": "fleet"}
        yield Trip(name, f"truck{entry['truck_id']}", prims, info)


def gross_mass(where: str, info: dict[str, Any]) -> float | None:
    """``info["gross_mass_kg"]`` (a fleet manifest entry, a trips.json entry, a window
    set's trip): None if absent, else a mass > 0 [kg]; anything else is an error."""
    m = info.get("gross_mass_kg")
    if m is None:
        return None
    if isinstance(m, bool) or not isinstance(m, int | float) or not 0 < m < 1e6:
        raise InputFormatError(f"{where}: gross_mass_kg must be a mass in kg "
                               f"(a number > 0), got {m!r}")
    return float(m)


def trip_masses(ws: WindowSet) -> np.ndarray:
    """Gross mass [kg] per trip of ``ws`` (float32, NaN where the trip metadata has none)."""
    masses = [gross_mass(f"trip {t.get('name', k)}", t) for k, t in enumerate(ws.trips)]
    return np.array([np.nan if m is None else m for m in masses], np.float32)


def mass_stats(ws: WindowSet, train_idx: np.ndarray) -> tuple[float, float]:
    """Mean and std [kg] of the training windows' gross mass (the scale of NVFormer's
    auxiliary mass target, ``mass_aux``)."""
    m = trip_masses(ws)[ws.trip_index[train_idx]]
    m = m[np.isfinite(m)]
    if m.size == 0:
        raise InputFormatError("mass_aux > 0 needs the trips' gross mass (gross_mass_kg in the "
                               "fleet manifest or trips.json); no training trip has one")
    return float(m.mean()), float(max(m.std(), 1.0))


def trips_from_logs(paths: Sequence[Path], meta: dict[str, dict[str, Any]] | None = None,
                    roads: dict[str, Any] | None = None) -> list[Trip]:
    """Recorded logs through the gateway's streaming decode + accumulator path.

    ``meta[log name]`` may give ``truck``, ``route`` (a CSV altitude profile, see
    ``gateway.plan.road.Route.from_csv``, starting at the trip start) and ``gross_mass_kg``
    (the target of NVFormer's auxiliary mass loss, ``mass_aux``); ``roads[log name]`` a
    slope function of trip distance instead of the route. Without either, theta is 0.
    """
    from gateway.j1939.decode import FrameDecoder
    from gateway.plan.accumulate import DistanceAccumulator
    from gateway.plan.road import Route
    from replay.mcap.replay import decode_recording

    trips = []
    meta = meta or {}
    for path in paths:
        info = meta.get(path.name, {})
        mass = gross_mass(f"trips.json: {path.name}", info)  # before the (long) decode
        road = (roads or {}).get(path.name)
        if road is not None:
            pass
        elif info.get("route"):
            road = _route_slope(Route.from_csv(path.parent / info["route"]))
        else:
            log.warning("%s: no route profile given: theta = 0 for every point", path.name)
        decoder = FrameDecoder()
        acc = DistanceAccumulator(road=road)
        prims = []
        for msg in decode_recording(path, decoder):
            prims.extend(acc.update(msg.t, decoder.state))
        arrays = PrimitiveArrays.from_primitives(prims)
        extra: dict[str, Any] = {"source": "log"}
        if mass is not None:
            extra["gross_mass_kg"] = mass
        trips.append(Trip(path.stem, str(info.get("truck", path.stem)), arrays, extra))
    return trips


def _route_slope(route: Any) -> Any:
    """Slope at trip distance s for a route whose first node is the trip start."""
    start = route.start

    def slope(s: Any) -> Any:
        return route.slope(np.asarray(s, dtype=np.float64) + start)

    return slope


LOG_SUFFIXES = (".mcap", ".log", ".asc", ".blf", ".trc", ".csv", ".candump")


def load_windows(data: Path, cfg: DatasetConfig | None = None, *, cache: bool = True
                 ) -> WindowSet:
    """Windows from a window cache (.npz), a fleet directory or a directory of logs.

    Directories get a cache file ``.npc-windows-<key>.npz`` inside them, keyed by the
    data set config and the input files' names, sizes and times.
    """
    cfg = cfg or DatasetConfig()
    if data.is_file() and data.suffix == ".npz":
        return WindowSet.load(data)
    if not data.is_dir():
        raise InputFormatError(f"training data not found: {data}")
    files = sorted(p for p in data.rglob("*") if p.is_file() and not p.name.startswith("."))
    key = hashlib.blake2b(digest_size=8)
    key.update(json.dumps(_config_dict(cfg), sort_keys=True).encode())
    for p in files:
        st = p.stat()
        key.update(f"{p.relative_to(data)}:{st.st_size}:{st.st_mtime_ns}".encode())
    cache_path = data / f".npc-windows-{key.hexdigest()}.npz"
    if cache and cache_path.is_file():
        log.info("window cache %s", cache_path)
        return WindowSet.load(cache_path)
    if (data / "manifest.json").is_file():
        trips = trips_from_fleet(data)
    else:
        logs = [p for p in files if p.suffix.lower() in LOG_SUFFIXES]
        if not logs:
            raise InputFormatError(f"{data}: no manifest.json (fleet) and no recorded logs")
        meta_path = data / "trips.json"
        meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
        trips = trips_from_logs(logs, meta)
    ws = build_windows(trips, cfg)
    if cache:
        ws.save(cache_path)
    return ws


def fit_normalization_arrays(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature min/max over finite training points (FEATURES order)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, M)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts.shape[0] == 0:
        raise InputFormatError("no finite training points to normalise with")
    return pts.min(axis=0), pts.max(axis=0)

