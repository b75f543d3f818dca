"""Damage found on records of an independent simulator: VBI-2D's case3 (20 % EI lost over
6.5-8.5 m, 10 % over 14.5-15.5 m of the 30 m beam, 10 m/s; /work/shared/data/vbi2d, its
README), identified per element on a 60-element mesh with the damage prior.

Why 60 elements: the record's beam is 60 elements of 0.5 m, so every damage edge is a node and
each element is either intact or lost exactly 20 % / 10 % (a 30 x 1 m mesh would cut the zones
at 6.5, 8.5, 14.5 and 15.5 m and smear their losses over half-damaged elements). The fast
solver's banded path runs it (docs/benchmarks.md).

Per seed: add_noise.py's uniform noise (A = ``--noise`` % of the largest unsprung acceleration)
on each pass (the record's one clean 10 m/s pass, and any ``--extra``), the whitened likelihood
with each pass's sigma marginalised (`MultiPassLikelihood`), free EI_1..EI_60 as multipliers of
the intact EI (rhoA, damping and the vehicle held at VBI-2D's values, the engine force 0),
prior of every EI_j `MostlyIntact` ``--prior`` (weight:sigma:max_reduction:upper; default
0.1:0.01:0.5:1.2). The posterior: `benchmarks/verify_damage.py`'s surrogate (a quadratic model
of log L at the posterior mode, found by trust-region Newton, times the exact prior, sampled by
a griddy Gibbs sampler, importance-corrected with the exact likelihood on ``--weighted``
draws, whose effective sample size is printed), here in the flexibility coordinates
v_j = 1 - 1/h_j (``--coords``; the residual is nearly linear in them, so the correction keeps
most of its draws: ESS 1200-2000 of 2000, against 3-38 in u = log h) and with a Gauss-Newton
model of log L (``--model``, `gauss_newton_model`: 121 bridge solves a model instead of 1891).
The Gibbs sampler (``--sampler``, `verify_damage.gibbs`): by default coordinate and
neighbour-pair line moves ("lines", which mix; "swaps": the first runs' coordinate draws and
neighbour swaps), 48 chains from prior draws. Their mixing (before the correction) is printed:
the plain and the rank-normalised split R-hat of each element's reduction, the indicator's, the
bulk ESS. "Damaged" = P(EI_j < 0.95
EI_j,intact); a zone as a whole: P(its flexibility-weighted reduction > 5 %).

Must hold (issue 19 item 5): the 90 % intervals of the reduction cover the truth in >= 90 % of
the elements, both zones found (P > 0.9 on every element of each zone) and no false alarm
(P > 0.5 on an intact element). Prints a table per seed and, as the last line, one JSON object
(``--json FILE`` also writes it); ``--plot PNG`` draws the damage maps of the seeds.

    python benchmarks/verify_vbi2d_damage.py --seeds 1,2,3 --noise 0.001 \
        --json docs/damage/vbi2d_case3_0.001pct.json --plot docs/figures/vbi2d_damage_0.001pct.png
    python benchmarks/verify_vbi2d_damage.py --seeds 1 --noise 0.01 \
        --extra 8:docs/damage/vbi2d/case3_damage_v8.csv.gz \
        --extra 12:docs/damage/vbi2d/case3_damage_v12.csv.gz --json seed1.json   # (and 2, 3)
    python benchmarks/verify_vbi2d_damage.py --merge seed1.json seed2.json seed3.json \
        --json docs/damage/vbi2d_case3_0.01pct_3passes.json --plot docs/figures/...png

(those with the first sampler, now ``--sampler swaps --chains 48 --sweeps 200 --burn 60 --thin 1
--start mode``); with the mixing sampler and with the contiguous-zone prior (``--prior
damage_chain:0.1:0.01:0.5:1.2:0.75``, `priors.damage_chain`), seeds one after the other:

    python benchmarks/verify_vbi2d_damage.py --seeds 1,2,3 --noise 0.01 --sweeps 3000 \
        --burn 600 --thin 4 --extra 8:docs/damage/vbi2d/case3_damage_v8.csv.gz \
        --extra 12:docs/damage/vbi2d/case3_damage_v12.csv.gz [--prior damage_chain:...] \
        --json docs/damage/vbi2d_case3_0.01pct_3passes_lines.json (_chain.json) \
        --plot docs/figures/vbi2d_damage_0.01pct_3passes_lines.png (_chain.png)

and on the intact beam (no false alarm; ``--intact``: VBI-2D's case1 road and beam, no damage,
56 m travelled like case3, at 10, 8 and 12 m/s: ``docs/damage/vbi2d/case1_intact_v*.csv.gz``):
the same with ``--intact --record docs/damage/vbi2d/case1_intact_v10.csv.gz --extra
8:docs/damage/vbi2d/case1_intact_v8.csv.gz --extra 12:docs/damage/vbi2d/case1_intact_v12.csv.gz``.

More passes: ``--extra SPEED:FILE`` (VBI-2D records of the same case at other speeds, made
with the README's Octave driver: ``DAMAGE=1 NELE=60 DISTANCE=56 ROAD=A ROAD_SEED=2021 CU=0
SPEED=8`` (and 12); the driver's 10 m/s run reproduces case3_damage_v10 bit for bit; the
intact ones: ``DAMAGE=0``, the same otherwise, and SPEED=10 too; that one agrees with VBI-2D's
case1_cu0 over their common 56 m to 2.2e-8 m/s^2). Pass k (0-based, the 10 m/s record first)
gets the noise seed 1000 k + seed.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path

import numpy as np

from vbi_bayes.config import load_model
from vbi_bayes.likelihood.multipass import MultiPassLikelihood, problems_from_datasets

HERE = Path(__file__).resolve().parent
RECORD = Path("/work/shared/data/vbi2d/case3_damage_v10.csv.gz")
N_ELEMENTS, LENGTH = 60, 30.0
ZONES = ((6.5, 8.5, 0.2), (14.5, 15.5, 0.1))  # VBI-2D's damage, per its README


def _benchmark(name: str):
    """A sibling benchmark script as a module (its functions are reused, not copied)."""
    spec = importlib.util.spec_from_file_location(name, HERE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


damage = _benchmark("verify_damage")
tyre = _benchmark("verify_tyre_damping")


def true_reduction() -> np.ndarray:
    """Per element, the reduction of VBI-2D's case (the zones' edges are nodes; `ZONES`,
    none for ``--intact``)."""
    x = (np.arange(N_ELEMENTS) + 0.5) * LENGTH / N_ELEMENTS
    out = np.zeros(N_ELEMENTS)
    for a, b, r in ZONES:
        out[(x > a) & (x < b)] = r
    return out


def gauss_newton_model(loglike, u0: np.ndarray, step: float):
    """`verify_damage.quadratic_model`'s (f0, g, P, evaluations) from 2 n + 1 bridge solves
    instead of its 1 + 2 n + n(n-1)/2 (1891 at n = 60), exact but for the bridge map's own
    curvature (which the importance correction with the exact likelihood then takes out).

    Each pass's sigma-marginalised whitened log L is -(n_obs/2) log Q - logdet/2, Q(e) a
    quadratic function of the residual on the conditioned stretch (the noise filter's
    `stretch_mahalanobis`; logdet does not depend on EI). With e linear in u about u0,
    e = e0 + J d (J by central differences, step ``step``), Q(d) = Q0 + 2 b.d + d'A d exactly,
    its coefficients read off Q at e0, e0 +- s J_i and e0 + s (J_i + J_j) (polarisation: only
    noise filter runs, no bridge solve); then g = -n_obs b / Q0 and
    P = n_obs A / Q0 - 2 n_obs b b' / Q0^2, summed over the passes and clipped positive
    definite as `quadratic_model`. (Reads the whitened likelihood's stretch residual and noise
    filter, private parts of `likelihood.whitened`: a verification script's shortcut.)
    """
    n = u0.size
    E = step * np.eye(n)
    U = np.vstack([u0, u0 + E, u0 - E])
    to_h = damage.COORDS.to_h
    g, P = np.zeros(n), np.zeros((n, n))
    for lik in loglike.passes:  # log L is the passes' sum (no cross-pass term here)
        b, A, Q0, n_obs = _pass_quadratic(lik, to_h(U), step)
        g -= n_obs * b / Q0
        P += n_obs * A / Q0 - 2 * n_obs * np.outer(b, b) / Q0**2
    f0 = float(loglike(to_h(u0)[None])[0])
    w, Vv = np.linalg.eigh(0.5 * (P + P.T))
    w = np.maximum(w, 1e-6 * w.max())
    return f0, g, (Vv * w) @ Vv.T, len(U) * len(loglike.passes) + 1


def _pass_quadratic(lik, H: np.ndarray, step: float):
    """(b, A, Q0, n_obs) of one pass: Q(d) = Q0 + 2 b.d + d'A d about H[0] (the rows of H:
    the centre, then +step and -step along each coordinate), see `gauss_newton_model`."""
    n = (len(H) - 1) // 2
    stretch = np.vstack([lik._stretch(H[i : i + 64]) for i in range(0, len(H), 64)])
    e0 = stretch[0]
    J = (stretch[1 : n + 1] - stretch[n + 1 :]) / (2 * step)  # (n, n_stretch): rows d e / d u_j
    s = 0.01  # a 1 % change of EI: well above round-off, inside the linear range
    V = s * J
    i, j = np.triu_indices(n, 1)
    rows = np.vstack([e0, e0 + V, e0 - V, e0 + V[i] + V[j]])
    Q = np.concatenate([lik._nominal.stretch_mahalanobis(rows[k : k + 256])
                        for k in range(0, len(rows), 256)])  # fmt: skip
    Q0, Qp, Qm = Q[0], Q[1 : n + 1], Q[n + 1 : 2 * n + 1]
    b = (Qp - Qm) / 4 / s
    A = np.diag((Qp + Qm - 2 * Q0) / 2) / s**2
    A[i, j] = A[j, i] = (Q[2 * n + 1 :] - Qp[i] - Qp[j] + Q0) / 2 / s**2
    return b, A, Q0, lik._nominal.n


def identification_model():
    """paper2021 (VBI-2D's Vehicle_2 and beam) on the record's 60 elements, intact, no engine."""
    return load_model("paper2021", ["engine.amplitude=0", f"bridge.n_elements={N_ELEMENTS}"])


def one_seed(records: list, seed: int, args, prior) -> dict:
    """The posterior of one noise seed over the passes ``records`` (clean datasets; pass k's
    noise drawn with seed 1000 k + seed)."""
    data = [tyre.with_noise(r, 1000 * k + seed, args.noise) for k, r in enumerate(records)]
    free = [f"EI_{j}" for j in range(1, N_ELEMENTS + 1)]
    problems = problems_from_datasets(data, free, model=identification_model())
    loglike = MultiPassLikelihood.from_problems(problems)
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    damage.COORDS = damage.FLEXIBILITY if args.coords == "flexibility" else damage.LOG
    quadratic = gauss_newton_model if args.model == "gauss-newton" else damage.quadratic_model
    mode, cache = None, None
    if args.mode_cache:  # the mode and its model of log L: the costly part, kept per case
        name = f"{args.record.name.split('.')[0]}_seed{seed}_{args.noise:g}pct_{len(records)}"
        cache = args.mode_cache / f"mode_{name}passes_{args.prior.replace(':', '_')}.npz"
        if cache.exists():
            with np.load(cache) as z:
                mode = (z["u0"], float(z["f0"]), z["g"], z["P"], int(z["evaluations"]),
                        int(z["moves"]))  # fmt: skip
    if mode is None:
        mode = damage.posterior_mode(loglike, prior, N_ELEMENTS, 5e-4, quadratic=quadratic)
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            np.savez(cache, u0=mode[0], f0=mode[1], g=mode[2], P=mode[3],
                     evaluations=mode[4], moves=mode[5])  # fmt: skip
    run = (args.chains, args.sweeps, args.burn, damage.HEADLINE_GIBBS[3])
    sur = damage.surrogate_posterior(loglike, prior, N_ELEMENTS, rng, n_weighted=args.weighted,
                                     run=run, quadratic=quadratic, mode=mode,
                                     swaps=args.sampler == "swaps", lines=args.sampler == "lines",
                                     thin=args.thin, start=args.start)  # fmt: skip
    wall = time.perf_counter() - t0
    truth = true_reduction()
    fig = damage.damage_figures(sur.draws, truth)
    P = np.asarray(fig["probability"])
    zones = [bool(np.all(P[truth == r] > 0.9)) for _, _, r in ZONES]
    # A zone as a whole: per draw its flexibility-weighted reduction 1 - k / sum_j 1 / h_j over
    # its k elements (the EI of one beam of the zone's length), P(> 5 %).
    zone_P = [float(np.mean(1 - np.sum(truth == r) / np.sum(1 / sur.draws[:, truth == r], axis=1)
                            > 0.05)) for _, _, r in ZONES]  # fmt: skip
    fig.update(
        seed=seed, noise_percent=args.noise, wall_s=round(wall, 1),
        evaluations=sur.evaluations, newton_iterations=sur.moves,
        ess=round(sur.ess, 1), n_weighted=sur.n_weighted,
        coverage=float(np.mean(fig["covers"])), zones_found=zones, zone_P=zone_P,
        max_P_intact=float(P[truth == 0].max()),
        min_P_damaged=float(P[truth > 0].min()) if np.any(truth > 0) else None,
    )  # fmt: skip
    # Mixing of the Gibbs chains (before the importance correction), per element's reduction.
    fig.update(damage.chain_diagnostics(sur.raw, args.chains), sampler=args.sampler,
               gibbs={"chains": args.chains, "sweeps": args.sweeps, "burn": args.burn,
                      "thin": args.thin, "start": args.start})  # fmt: skip
    fig["passes"] = bool(fig["coverage"] >= 0.9 and all(zones) and fig["max_P_intact"] <= 0.5)
    fig["passes_by_zone"] = bool(fig["coverage"] >= 0.9 and all(p > 0.9 for p in zone_P)
                                 and fig["max_P_intact"] <= 0.5)  # fmt: skip
    return fig


def _num(x: float | None) -> float:
    """A figure that may be absent (no damaged element; no chain flagging one) to print."""
    return float("nan") if x is None else x


def plot(results: list[dict], path: Path) -> None:
    from matplotlib.figure import Figure

    truth = true_reduction()
    h = LENGTH / N_ELEMENTS
    x = (np.arange(N_ELEMENTS) + 0.5) * h
    fig = Figure(figsize=(10, 2.6 * len(results) + 0.6), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(results), 2, sharex=True, squeeze=False))
    for (top, bottom), r in zip(axes, results, strict=True):
        P = np.asarray(r["probability"])
        colours = np.where(P > 0.9, "tab:red", np.where(P >= 0.2, "tab:orange", "tab:green"))
        top.bar(x - h / 2, P, width=h, align="edge", color=colours, edgecolor="black", lw=0.3)
        top.axhline(0.9, color="grey", ls="--", lw=1)
        top.axhline(0.5, color="grey", ls=":", lw=1)
        top.set_ylim(0, 1.05)
        top.set_ylabel("P(reduction > 5 %)")
        top.set_title(f"seed {r['seed']}, {r['noise_percent']:g} % noise", fontsize=9)
        med, lo, hi = (np.asarray(r[k]) for k in ("median", "lower", "upper"))
        bottom.errorbar(x, med, yerr=[med - lo, hi - med], fmt="o", ms=3, capsize=2,
                        label="posterior median, 90 % interval")  # fmt: skip
        bottom.stairs(truth, np.arange(N_ELEMENTS + 1) * h, color="tab:red", lw=1.5,
                      label="VBI-2D's reduction")  # fmt: skip
        bottom.set_ylabel("reduction of EI")
        bottom.legend(fontsize=7, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("position along the span (m)")
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="1,2,3")
    parser.add_argument("--noise", type=float, default=0.01, help="noise, percent")
    parser.add_argument("--prior", default="0.1:0.01:0.5:1.2")
    parser.add_argument("--weighted", type=int, default=2000, help="importance-corrected draws")
    parser.add_argument("--model", choices=("gauss-newton", "finite-differences"),
                        default="gauss-newton", help="the local model of log L")  # fmt: skip
    parser.add_argument("--coords", choices=("flexibility", "log"), default="flexibility",
                        help="the surrogate's coordinates (verify_damage.Coordinates)")  # fmt: skip
    parser.add_argument("--extra", action="append", default=[], metavar="SPEED:FILE",
                        help="another pass: a VBI-2D record (csv.gz) at SPEED m/s")  # fmt: skip
    parser.add_argument("--sampler", choices=("lines", "swaps", "coordinates"), default="lines",
                        help="verify_damage.gibbs's moves: coordinates and neighbour-pair "
                        "lines (mixes), coordinates and swaps (the first runs), coordinates "
                        "alone")  # fmt: skip
    parser.add_argument("--chains", type=int, default=48)
    parser.add_argument("--sweeps", type=int, default=1200)
    parser.add_argument("--burn", type=int, default=400)
    parser.add_argument("--thin", type=int, default=2)
    parser.add_argument("--start", choices=("prior", "mode"), default="prior",
                        help="the chains' start: prior draws (overdispersed) or the "
                        "mode")  # fmt: skip
    parser.add_argument("--record", type=Path, default=RECORD,
                        help="the first pass (10 m/s), a VBI-2D record (csv.gz)")  # fmt: skip
    parser.add_argument("--intact", action="store_true",
                        help="the records are of the intact beam (no damage zone)")  # fmt: skip
    parser.add_argument("--mode-cache", type=Path, metavar="DIR",
                        help="keep (and reuse) each case's posterior mode and its model of "
                        "log L here")  # fmt: skip
    parser.add_argument("--json", type=Path)
    parser.add_argument("--plot", type=Path)
    parser.add_argument("--merge", nargs="+", type=Path, metavar="JSON",
                        help="only join these runs' JSON (one seed each, run side by side) "
                        "into --json and --plot")  # fmt: skip
    args = parser.parse_args()
    if args.merge:
        runs = [json.loads(f.read_text()) for f in args.merge]
        out = {**runs[0], "seeds": [s for r in runs for s in r["seeds"]]}
        for r in out["seeds"]:
            print(f"seed {r['seed']}: coverage {r['coverage']:.3f}, zone P {r['zone_P']}, "
                  f"min P damaged {_num(r['min_P_damaged']):.3f}, max P intact "
                  f"{r['max_P_intact']:.3f}, ESS {r['ess']:.0f}: per element "
                  f"{'PASS' if r['passes'] else 'FAIL'}")  # fmt: skip
        if args.json:
            args.json.write_text(json.dumps(out, indent=1) + "\n")
        if args.plot:
            plot(out["seeds"], args.plot)
        return
    prior = damage.parse_prior(args.prior)
    global ZONES
    if args.intact:
        ZONES = ()
    records = [tyre.read_record(args.record)]
    for extra in args.extra:  # more passes: SPEED:FILE, VBI-2D records made as its README says
        speed, _, path = extra.partition(":")
        records.append(tyre.read_record(Path(path), float(speed)))
    truth = true_reduction()
    results = []
    for seed in map(int, args.seeds.split(",")):
        r = one_seed(records, seed, args, prior)
        results.append(r)
        damage.print_map(f"seed {seed}, {args.noise:g} % noise", r, truth, LENGTH / N_ELEMENTS)
        print(f"seed {seed}: coverage {r['coverage']:.3f}, zones found {r['zones_found']} "
              f"(every element P > 0.9; the zone as a whole: P "
              f"{', '.join(f'{p:.3f}' for p in r['zone_P'])}), "
              f"min P damaged {_num(r['min_P_damaged']):.3f}, max P intact "
              f"{r['max_P_intact']:.3f}, "
              f"ESS {r['ess']:.0f} of {r['n_weighted']}, Gibbs R-hat <= {r['max_rhat']:.3f} "
              f"(rank-normalised split {r['max_rhat_rank']:.3f}, element "
              f"{r['argmax_rhat_rank']}; indicator {_num(r['max_rhat_indicator']):.3f}), "
              f"bulk ESS >= "
              f"{r['min_ess_bulk']:.0f}, "
              f"{r['evaluations']} evaluations, "
              f"{r['wall_s']:.0f} s: per element {'PASS' if r['passes'] else 'FAIL'}, by zone "
              f"{'PASS' if r['passes_by_zone'] else 'FAIL'}", flush=True)  # fmt: skip
        out = {"record": args.record.name, "extra_passes": args.extra, "elements": N_ELEMENTS,
               "prior": args.prior,
               "noise_percent": args.noise, "seeds": results}  # fmt: skip
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(out, indent=1) + "\n")
    if args.plot:
        plot(results, args.plot)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
