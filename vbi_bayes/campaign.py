"""Campaigns: several passes of vehicles over one bridge, each written as its own dataset.

A campaign is a list of passes over the bridge and road of one model file. Each pass may
have its own speed, its own vehicle (and engine, noise level) through ``SECTION.KEY=VALUE``
overrides, and has its own sensor-noise seed; the bridge, the road (its seed and start, so
the same profile at the same positions; a pass in another lane has that lane's own profile)
and the time step are shared. Every pass travels the same distance as the model (duration =
model duration x model speed / pass speed), so every pass covers the same stretch of road.
Noise seeds are spawned from one root seed by ``numpy.random.SeedSequence`` (distinct
streams), unless a pass gives its own; each file records its seed (``noise_seed``,
``[measurement] seed`` in ``model_toml``), the root seed, its place in the campaign and its
lane (``lane``).

Campaign files (TOML)::

    [campaign]
    seed = 11                      # root of the noise seeds (default: [measurement] seed)
    [[campaign.pass]]
    speed = 8.0                    # m/s (default: the model's speed)
    set = ["vehicle.m_s=9500.0"]   # this pass's overrides: vehicle.*, engine.*,
                                   # measurement.noise_percent, measurement.noise_kind
    seed = 3                       # this pass's noise seed (default: spawned from the root)
    lane = 1                       # its lane (default 1): each lane its own road profile,
                                   # the model's with road seed + lane - 1; the dataset's
                                   # `lane` attribute (the cross-pass term joins one lane)
    direction = -1                 # towards -x over the same stretch (default: the model's
                                   # direction): it starts where the model's travel ends
"""

from __future__ import annotations

import contextlib
import errno
import json
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from vbi_bayes.config import Model, model_to_dict, parse_with_overrides
from vbi_bayes.errors import ConfigError
from vbi_bayes.io import atomic_path, is_lane, write_dataset

__all__ = [
    "PASS_OVERRIDES",
    "CampaignPass",
    "PassSpec",
    "campaign_attrs",
    "output_paths",
    "parse_speeds",
    "plan_campaign",
    "read_campaign",
    "spawn_seeds",
    "uniform_passes",
    "write_all",
]

#: What a pass may change; the bridge, the road and the scenario's grid are the campaign's.
PASS_OVERRIDES: tuple[str, ...] = (
    "vehicle.",
    "engine.",
    "measurement.noise_percent",
    "measurement.noise_kind",
)


@dataclass(frozen=True)
class PassSpec:
    """One pass as asked for: its speed (None: the model's), overrides, noise seed (None:
    spawned from the campaign's root seed) and lane (each lane its own road)."""

    speed: float | None = None
    overrides: tuple[str, ...] = ()
    seed: int | None = None
    lane: int = 1
    direction: int | None = None  # 1 or -1; None: the model's


@dataclass(frozen=True)
class CampaignPass:
    """One pass as planned: its 1-based index, the validated model it is simulated with, its
    overrides (as given), the campaign's root seed and its lane."""

    index: int
    model: Model
    overrides: tuple[str, ...]
    root_seed: int
    lane: int = 1

    @property
    def noise_seed(self) -> int:
        return self.model.measurement.seed


def parse_speeds(
    text: str, n_passes: int, what: str = "--speeds", seed: int = 0
) -> tuple[float, ...]:
    """``V0:V1`` (n_passes speeds spread uniformly from V0 to V1, ends included),
    ``random:V0:V1`` (n_passes speeds drawn uniformly in [V0, V1) by a generator seeded with
    ``seed``, the campaign's root seed: the same campaign every time) or a list
    ``V1,V2,...`` of exactly n_passes speeds (m/s)."""
    drawn = text.startswith("random:")
    try:
        if ":" in text:
            lo, hi = (float(v) for v in text.removeprefix("random:").split(":"))
            if drawn:
                if not lo <= hi:
                    raise ValueError
                rng = np.random.default_rng(seed)
                speeds = tuple(float(v) for v in rng.uniform(lo, hi, n_passes))
            else:
                speeds = tuple(float(v) for v in np.linspace(lo, hi, n_passes))
        else:
            speeds = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(
            f"{what} {text}: expected V0:V1, random:V0:V1 (V0 <= V1) or a list V1,V2,... of "
            "speeds in m/s"
        ) from None
    if len(speeds) != n_passes:
        raise ConfigError(f"{what} {text}: {len(speeds)} speeds for {n_passes} passes")
    if not all(np.isfinite(v) and v > 0 for v in speeds):
        raise ConfigError(f"{what} {text}: every speed must be a finite number > 0 m/s")
    return speeds


def uniform_passes(n_passes: int, speeds: Sequence[float] | None = None) -> list[PassSpec]:
    """n_passes passes of the model's vehicle, at the given speeds (default: the model's)."""
    if isinstance(n_passes, bool) or not isinstance(n_passes, int) or n_passes < 1:
        raise ConfigError(f"--passes {n_passes}: must be an integer >= 1")
    speeds = [None] * n_passes if speeds is None else list(speeds)
    return [PassSpec(speed=v) for v in speeds]


def read_campaign(path: str | PathLike[str]) -> tuple[int | None, list[PassSpec]]:
    """The root seed (None if not given) and the passes of a campaign file."""
    source = str(path)
    try:
        raw = tomllib.loads(Path(path).read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{source}: campaign file not found") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise ConfigError(f"{source}: campaign file is a loop of symbolic links") from None
        raise ConfigError(f"{source}: cannot read the campaign file: {exc.strerror}") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{source}: cannot read the campaign file: {exc}") from None
    extra = set(raw) - {"campaign"}
    if extra or "campaign" not in raw or not isinstance(raw["campaign"], dict):
        raise ConfigError(f"{source}: expected one table [campaign] with [[campaign.pass]]")
    table = raw["campaign"]
    unknown = set(table) - {"seed", "pass"}
    if unknown:
        raise ConfigError(
            f"{source}: [campaign] unknown key {sorted(unknown)[0]!r}; valid keys: seed, pass"
        )
    seed = table.get("seed")
    if seed is not None and not _is_seed(seed):
        raise ConfigError(f"{source}: [campaign] seed: must be an integer >= 0, got {seed!r}")
    passes = table.get("pass")
    if not isinstance(passes, list) or not passes:
        raise ConfigError(f"{source}: [campaign] needs at least one [[campaign.pass]]")
    specs = []
    for i, item in enumerate(passes, start=1):  # 1-based, as every message and file counts
        where = f"{source}: [campaign] pass {i}"
        if not isinstance(item, dict):
            raise ConfigError(f"{where}: must be a table")
        unknown = set(item) - {"speed", "set", "seed", "lane", "direction"}
        if unknown:
            raise ConfigError(
                f"{where}: unknown key {sorted(unknown)[0]!r}; valid keys: speed, set, seed, "
                "lane, direction"
            )
        speed = item.get("speed")
        if speed is not None and (
            isinstance(speed, bool)
            or not isinstance(speed, int | float)
            or not (np.isfinite(speed) and speed > 0)
        ):
            raise ConfigError(f"{where}: speed: must be a number > 0 (m/s), got {speed!r}")
        overrides = item.get("set", [])
        if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
            raise ConfigError(
                f'{where}: set: must be a list of "SECTION.KEY=VALUE" strings, got {overrides!r}'
            )
        pass_seed = item.get("seed")
        if pass_seed is not None and not _is_seed(pass_seed):
            raise ConfigError(f"{where}: seed: must be an integer >= 0, got {pass_seed!r}")
        lane = item.get("lane", 1)
        if not is_lane(lane):
            raise ConfigError(f"{where}: lane: must be an integer >= 1, got {lane!r}")
        direction = item.get("direction")
        if direction is not None and (isinstance(direction, bool) or direction not in (1, -1)):
            raise ConfigError(f"{where}: direction: 1 or -1, got {direction!r}")
        specs.append(PassSpec(None if speed is None else float(speed), tuple(overrides),
                              pass_seed, lane, direction))  # fmt: skip
    return seed, specs


def _is_seed(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def spawn_seeds(root: int, n_passes: int) -> list[int]:
    """n_passes independent noise seeds from one root (numpy SeedSequence children)."""
    children = np.random.SeedSequence(root).spawn(n_passes)
    return [int(c.generate_state(1, dtype=np.uint32)[0]) for c in children]


def plan_campaign(
    model: Model, specs: Sequence[PassSpec], seed: int | None = None, dx: float | None = None
) -> list[CampaignPass]:
    """Validate every pass and build its model; nothing is simulated.

    seed: the root of the spawned noise seeds (default: the model's [measurement] seed).
    dx: sample every pass every dx metres (its dt = dx / speed), so that all passes sample
    the road at the same positions (as distance-triggered logging does); default: every
    pass at the model's dt. A pass's lane (`PassSpec.lane`) picks its road.
    A pass that overrides anything but its vehicle, engine or noise level, or two passes with
    the same noise seed, are ConfigErrors naming the pass.
    """
    if dx is not None and not (np.isfinite(dx) and dx > 0):
        raise ConfigError(f"--dx {dx}: must be a finite number > 0 m")
    root = model.measurement.seed if seed is None else seed
    spawned = spawn_seeds(root, len(specs))
    raw = model_to_dict(model)
    sc = model.scenario
    distance = sc.speed * sc.duration
    plan, seen = [], {}
    for i, (spec, spawned_seed) in enumerate(zip(specs, spawned, strict=True)):
        name = f"pass {i + 1}"
        for item in spec.overrides:
            key = item.partition("=")[0].strip()
            if not any(key.startswith(p) if p.endswith(".") else key == p for p in PASS_OVERRIDES):
                raise ConfigError(
                    f"{name}: override {item!r}: a pass may change only "
                    f"{', '.join(p + '*' if p.endswith('.') else p for p in PASS_OVERRIDES)} "
                    f"(the bridge, its road and the time grid are shared by every pass)"
                )
        speed = sc.speed if spec.speed is None else spec.speed
        noise_seed = spawned_seed if spec.seed is None else spec.seed
        if noise_seed in seen:
            raise ConfigError(
                f"{name}: noise seed {noise_seed} is also the seed of pass {seen[noise_seed]} "
                f"(every pass needs its own noise)"
            )
        seen[noise_seed] = i + 1
        fixed = [
            f"scenario.speed={speed!r}",
            f"scenario.duration={distance / speed!r}",  # the same stretch of road
            f"measurement.seed={noise_seed}",
            *([] if dx is None else [f"scenario.dt={dx / speed!r}"]),
            *([] if spec.lane == 1 else [f"road.seed={model.road.seed + spec.lane - 1}"]),
            # the other way over the same stretch: from where the model's travel ends
            *(
                []
                if spec.direction in (None, sc.direction)
                else [
                    f"scenario.direction={spec.direction}",
                    f"scenario.x0={sc.x0 + sc.direction * distance!r}",
                ]
            ),
        ]
        try:
            pass_model = parse_with_overrides(raw, [*spec.overrides, *fixed], model.source)
        except ConfigError as exc:
            raise ConfigError(f"{name}: {exc}") from None
        plan.append(CampaignPass(i + 1, pass_model, tuple(spec.overrides), root, spec.lane))
    return plan


def output_paths(target: str | PathLike[str], n_passes: int) -> list[Path]:
    """The dataset of each pass: ``DIR/pass_01.nc`` .. in an existing folder, else
    ``PREFIX_01.nc`` .. (a ``.nc`` suffix of the prefix is dropped first)."""
    target = Path(target)
    width = max(2, len(str(n_passes)))
    if target.is_dir():
        folder, stem = target, "pass"
    else:
        folder = target.parent
        stem = target.name[: -len(".nc")] if target.name.endswith(".nc") else target.name
    return [folder / f"{stem}_{k:0{width}d}.nc" for k in range(1, n_passes + 1)]


def campaign_attrs(p: CampaignPass, n_passes: int) -> dict[str, object]:
    """The attributes that place a dataset in its campaign."""
    return {
        "campaign_pass": p.index,
        "campaign_passes": n_passes,
        "campaign_seed": p.root_seed,
        "campaign_overrides": json.dumps(list(p.overrides)),
        "lane": p.lane,
    }


def write_all(datasets: Sequence, paths: Sequence[Path]) -> None:
    """Write every dataset, all or none: each goes to a temporary file first, and they are
    renamed into place only once all of them are written."""
    with contextlib.ExitStack() as stack:
        temporaries = [stack.enter_context(atomic_path(path)) for path in paths]
        for ds, tmp in zip(datasets, temporaries, strict=True):
            # write_dataset is itself atomic (its own temporary beside tmp), so a failure here
            # leaves only the ExitStack's temporaries, which it removes.
            write_dataset(ds, tmp)
