"""`vbi-bayes compare BASELINE.nc CURRENT.nc -o DIR`: the change between two campaigns.

Both posteriors must have per-element EI multipliers EI_1..EI_n free (the same elements) over
bridges of the same mesh. Each draw is turned into physical EI (multiplier x its own nominal
value, so two campaigns sampled against different nominal models compare correctly), and
`priors.damage.change_between` pairs the current draws with randomly drawn baseline ones
(independent campaigns: the product of their posteriors is the joint): per element the
reduction 1 - EI_now / EI_then, P(reduction > d), its median and 90 % interval. Written into
DIR: ``change.csv``, ``change.md`` and the figure ``change.png`` (the damage-map figure of the
report); where both campaigns are simulated, the true change is marked.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vbi_bayes.config import parse_model
from vbi_bayes.errors import DataError, OutputError, VBIError
from vbi_bayes.posterior.damage_map import change_between
from vbi_bayes.posterior.diagnostics import RunInfo
from vbi_bayes.priors.damage import DEFAULT_THRESHOLD
from vbi_bayes.reporting import damage_report
from vbi_bayes.reporting.posterior_report import DPI, FORMATS, load_posterior, markdown_table

OWN_FILES = ("change.csv", "change.md", *(f"change.{fmt}" for fmt in FORMATS))


def _campaign(path: Path):
    """(element names, bridge, draws (n, n_el) of EI_j / EI_j,intact, true ones or None)."""
    tree = load_posterior(path)
    info = RunInfo.from_tree(tree)
    names = damage_report.element_names(info.free_parameters)
    if not names:
        raise DataError(
            f"{path}: no per-element EI free (free: {', '.join(info.free_parameters)}); "
            "compare needs EI_1..EI_n, e.g. sample --free EI_1,EI_2,..."
        )
    from vbi_bayes.identify.parameters import ei_zones

    try:
        model = parse_model(info.model_toml or "", f"{path} [model_toml]")
        zones = ei_zones(model)
    except VBIError as exc:
        raise DataError(f"{path}: no usable model in the posterior ({exc})") from None
    if zones is not None:
        raise DataError(f"{path}: its EI_j are zone multipliers ([inference] EI_zones); "
                        "compare needs per-element EI_1..EI_n")  # fmt: skip
    bridge = model.bridge
    factor = np.asarray(bridge.EI) / np.asarray(bridge.EI_intact)
    index = [int(n.split("_")[1]) - 1 for n in names]
    post = tree["posterior"]
    draws = np.column_stack([np.ravel(post[n].values) for n in names]) * factor[index]
    truth = None
    if info.truths and all(n in info.truths for n in names):
        truth = np.array([info.truths[n] for n in names]) * factor[index]
    return names, bridge, draws, truth


def compare_campaigns(
    baseline: str | Path,
    current: str | Path,
    out_dir: str | Path,
    *,
    d: float = DEFAULT_THRESHOLD,
    fmt: str = "png",
    seed: int = 0,
) -> damage_report.DamageMap:
    """Write the change from ``baseline`` to ``current`` into ``out_dir`` (created if
    missing; only OWN_FILES are replaced); return it. Bad input raises a VBIError naming
    the file, before anything is written."""
    from vbi_bayes.io import atomic_path

    if fmt not in FORMATS:
        raise OutputError(f"format {fmt!r}: choose one of {', '.join(FORMATS)}")
    if not 0 < d < 1:
        raise OutputError(f"damage threshold: a fraction in (0, 1), got {d!r}")
    baseline, current, out_dir = Path(baseline), Path(current), Path(out_dir)
    names_b, bridge_b, draws_b, truth_b = _campaign(baseline)
    names_c, bridge_c, draws_c, truth_c = _campaign(current)
    if names_b != names_c:
        raise DataError(
            f"{current}: free elements ({', '.join(names_c)}) differ from {baseline}'s "
            f"({', '.join(names_b)})"
        )
    mesh_b, mesh_c = (bridge_b.length, bridge_b.n_elements), (bridge_c.length, bridge_c.n_elements)
    if mesh_b != mesh_c:
        raise DataError(
            f"{current}: bridge of {mesh_c[0]:g} m in {mesh_c[1]} elements, {baseline}'s is "
            f"{mesh_b[0]:g} m in {mesh_b[1]}: not the same elements"
        )
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(f"{out_dir}: exists and is not a folder")
    if not out_dir.parent.is_dir():
        raise OutputError(f"{out_dir}: its parent folder does not exist")
    # Both in units of the baseline's intact EI, so the ratio is EI_now / EI_then.
    scale = np.asarray(bridge_c.EI_intact) / np.asarray(bridge_b.EI_intact)
    index = [int(n.split("_")[1]) - 1 for n in names_c]
    summary = change_between(draws_b, draws_c * scale[index], d, np.random.default_rng(seed))
    truth = None
    if truth_b is not None and truth_c is not None:
        truth = 1.0 - truth_c * scale[index] / truth_b
    m = damage_report.make_map(names_c, bridge_c, summary, truth)
    table = damage_report.damage_table(m, "change")
    title = f"Change {baseline.name} -> {current.name}: P(EI_now < (1 - {d:g}) EI_then)"
    fig = damage_report.damage_figure(m, title, "change")
    out_dir.mkdir(exist_ok=True)
    with atomic_path(out_dir / "change.csv") as tmp:
        table.to_csv(tmp)
    with atomic_path(out_dir / "change.md") as tmp:
        text = markdown_table(table.map(lambda v: f"{v:.4g}"))
        tmp.write_text(f"# {title}\n\n{text}", encoding="utf-8")
    with atomic_path(out_dir / f"change.{fmt}") as tmp:
        fig.savefig(tmp, dpi=DPI)
    return m
