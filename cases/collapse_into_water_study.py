"""Impulse waves from a granular collapse: the paper's three regimes (Leysens et al. 2025,
section 5.2, Table 1; the experiments of Sarlin et al. 2021, its [35]).

Runs ``collapse_into_water_{1,2,3}.toml`` to 1 s (case 1's main run to 2.5 s, ``END``: its
grains go under later) and measures, from each run's outputs
(the definitions are in ``pfemdem_fenicsx.waves``):

- the granular front at the still-water level y = h0, its largest speed v_fm (slopes fitted
  over 80 ms, while the grains push the water: until the front first falls back by 4 d_max,
  as the mass goes under), Fr_f = v_fm / sqrt(g h0) and the regime by the bounds 0.35 and
  0.87;
- the runout of the contact network (the paper's more robust measure, its [9]);
- the wave, over its first pass (to ``WAVE_END`` = 1 s, before it comes back from the far
  wall): the free surface's height at the gauges (gauges.csv, every step) and the largest
  elevation A_m above h0 they record; the crest ahead of the grains (the highest point of the
  surface there, which also counts the jets of a breaking front), its speed while it runs
  freely against sqrt(g (h0 + A_m)); and when the surface first overturns ahead of the
  grains (a vertical line that crosses it more than once: a breaking crest or its spray);
- the fluid's volume, in the run with the volume correction and in one without it.

Writes into DIR: ``collapse_into_water.csv`` (one row per case, at the resolution the study
picks), the runs (``DIR/case<c>/<variant>/``), the charts and snapshots. Each run keeps
checkpoints: a study that is stopped continues its runs from them when started again, and
skips the runs that finished.

    python cases/collapse_into_water_study.py --out results/collapse   # the three cases
    python cases/collapse_into_water_study.py --out results/collapse --mesh-study
    python cases/collapse_into_water_study.py --out results/collapse --sensitivity
    python cases/collapse_into_water_study.py --out results/collapse --report   # measure only

``--jobs 2`` runs two at a time (each on one rank): the wall times are then those of a
machine shared by two runs.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent))

from pfemdem_fenicsx.analysis import study, waves  # noqa: E402
from pfemdem_fenicsx.analysis.ensemble import interval  # noqa: E402
from pfemdem_fenicsx.io import free_surface, pvd_frames, read_csv  # noqa: E402

G = 9.81
WINDOW = 0.08  # s: the front's speed is fitted over this long: at 0.6 m/s it runs 10 grain
# diameters, so that one grain entering or leaving the line y = h0 moves the slope by 10% at most
RETREAT = 4.0  # d_max: v_fm is measured until the front first falls back this far (push phase)
WAVE_END = 1.0  # s: the wave is measured to here, before it comes back from the far wall (a
# crest at 1.7 m/s reaches it at about 1.1 s), also in case 1's longer run
#: Table 1 of the paper: Fr_f of its simulation and of the experiment
PAPER = {1: 0.27, 2: 0.83, 3: 1.93}
EXPERIMENT = {1: 0.19, 2: 0.65, 3: 1.39}
PAPER_REGIME = {1: "transition", 2: "solitary", 3: "bore"}
#: the free-surface size the study picks for each case (see docs/collapse_into_water.md)
PICK = {1: 0.003, 2: 0.003, 3: 0.003}
#: the end time of each case's main run: case 1's grains go under after 1 s (the paper:
#: "grains fully submerged, the front going to zero"; an earlier run lost its front at
#: 1.94 s), so it runs to 2.5 s; its other runs, and the other cases, stop at 1 s
END = {1: 2.5, 2: 1.0, 3: 1.0}
#: the settings of the sensitivity study, one for all three cases
SENSITIVITY = {
    "wall-mu-0.45": ["contacts.wall_friction=0.45"],
    "volume-1.0": ["coupling.volume_factor=1.0"],
}
COMMON = ["output.every=5", "output.png=false", "output.checkpoint_minutes=5"]
CSV_COLUMNS = ["case", "h_min", "Fr_f", "regime", "A_max_over_h0", "volume_change", "wall_s"]


@dataclass
class Run:
    case: int
    variant: str
    h_min: float
    sets: list[str] = field(default_factory=list)
    end: float = 1.0

    def dir(self, root: Path) -> Path:
        return root / f"case{self.case}" / self.variant

    def args(self) -> list[str]:
        return [*COMMON, f"pfem.h_min={self.h_min}", f"time.end={self.end}", *self.sets]


def run(r: Run, root: Path) -> float:
    """Run (or continue from its checkpoint) one case; its wall time in seconds, summed over
    the invocations that made it. A finished run is not run again."""
    d = r.dir(root)
    case_file = HERE / f"collapse_into_water_{r.case}.toml"
    log = d.parent / f"{r.variant}.log"
    return study.run_or_continue(case_file, r.args(), d, log, f"case {r.case} {r.variant}")


def measure(d: Path, case: int) -> dict:
    """The figures of one finished run (see the module's text)."""
    import pyvista as pv

    info = json.loads((d / "case.json").read_text())
    h0 = max(p[1] for p in info["pfem"]["region"])
    x_end = max(p[0] for p in info["pfem"]["region"])
    r_min = info["grains"]["radius"] / info["grains"]["polydispersity"]
    rows = []
    for (t, ffile), (tg, gfile) in zip(pvd_frames(d, "fluid"), pvd_frames(d, "grains")):
        assert abs(t - tg) < 1e-12, "fluid and grain outputs out of step"
        g = pv.read(gfile)
        y, r = np.asarray(g.points[:, :2]), np.asarray(g.point_data["radius"])
        x_any = float((y[:, 0] + r).max())
        x, edges = free_surface(pv.read(ffile))
        cx, cy = waves.crest(x[np.unique(edges)], x_any, h0, 0.05 * h0)
        ahead = np.linspace(x_any + 0.5 * h0, x_end - 0.5 * h0, 200)
        crossings = waves.surface_crossings(x, edges, ahead) if len(ahead) else np.zeros(1)
        rows.append(dict(
            t=t, front_x=waves.granular_front(y, r, h0),
            runout=waves.network_runout(y, r, 0.05 * r_min), grains_x=x_any,
            crest_x=cx, crest_y=cy, overturned=int(crossings.max() > 1),
            above_h0=float(np.mean(y[:, 1] > h0)),
        ))  # fmt: skip
    col = {k: np.array([row[k] for row in rows]) for k in rows[0]}
    t = col["t"]
    d_max = 2 * info["grains"]["radius"] * info["grains"]["polydispersity"]
    push = waves.push_phase(col["front_x"], RETREAT * d_max)
    v_fm = waves.largest_speed(t[push], col["front_x"][push], WINDOW)
    fr = v_fm / np.sqrt(G * h0)
    first = t <= WAVE_END + 1e-9  # the wave's first pass (see WAVE_END)
    cy, cx, gx = col["crest_y"], col["crest_x"], col["grains_x"]
    cy = np.where(first, cy, np.nan)
    crest_top = float(np.nanmax(cy) - h0) if np.isfinite(cy).any() else np.nan
    free = first & np.isfinite(cx) & (cx > gx + 2 * h0) & (cx < x_end - 2 * h0)
    c = np.polyfit(t[free], cx[free], 1)[0] if free.sum() >= 3 else np.nan
    A_free = cy[free] - h0
    m = read_csv(d / "metrics.csv")
    dv = m["fluid_volume_change"]
    gauges = read_csv(d / "gauges.csv")
    names = [k for k in gauges if k not in ("t", "step")]
    g_first = gauges["t"] <= WAVE_END + 1e-9
    gauge_max = {k: float(np.nanmax(gauges[k][g_first]) - h0) for k in names}
    # A_m: the largest elevation the gauges record, as the experiments' gauges do; the crest
    # tracked over the whole surface also counts the jets and spray of a breaking front
    A_m = max(gauge_max.values())
    return dict(
        case=case, h0=h0, rows=rows, gauges=gauges, gauge_names=names,
        v_fm=v_fm, Fr_f=float(fr), regime=waves.regime(fr) if np.isfinite(fr) else "no front",
        A_m=A_m, A_max_over_h0=A_m / h0, crest_top_over_h0=crest_top / h0,
        crest_speed=float(c), solitary_speed=float(np.sqrt(G * (h0 + A_m))),
        crest_spread=float(np.ptp(A_free) / A_free.mean()) if free.sum() >= 3 else np.nan,
        gauge_max=gauge_max,
        runout_max=float(np.nanmax(col["runout"])),
        overturned=bool(col["overturned"][first].any()),
        t_overturn=float(t[np.argmax(col["overturned"] & first)])
        if (col["overturned"] & first).any() else np.nan,
        above_h0_end=float(col["above_h0"][-1]),
        front_end=float(col["front_x"][-1]),
        volume_change=float(dv[np.argmax(np.abs(dv))]),
        third_law_error=float(np.nanmax(m["third_law_error"])),
        t_end=float(t[-1]), n_steps=int(m["step"][-1]),
        push_end=float(t[push][-1]) if push.any() else np.nan,
        front_gone=_front_gone(t, col["front_x"]),
    )  # fmt: skip


def _front_gone(t: np.ndarray, front: np.ndarray) -> float:
    """The time from which no grain cuts y = h0 to the end of the run (the front "goes to
    zero"); NaN if some grain still cuts it at the end."""
    there = np.isfinite(front)
    if there[-1]:
        return np.nan
    return float(t[np.flatnonzero(there)[-1] + 1]) if there.any() else float(t[0])


def _row(res: dict, r: Run, wall: float) -> dict:
    return {"case": r.case, "h_min": r.h_min, "Fr_f": round(res["Fr_f"], 4),
            "regime": res["regime"], "A_max_over_h0": round(res["A_max_over_h0"], 4),
            "volume_change": f"{res['volume_change']:.3e}", "wall_s": round(wall, 1),
            "t_end": round(res["t_end"], 4),
            "front_gone_s": round(res["front_gone"], 4)}  # fmt: skip


def _write_csv(path: Path, rows: list[dict]) -> None:
    cols = list(rows[0])
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {path}")


def print_case(res: dict, r: Run, wall: float, d: Path) -> None:
    c = r.case
    print(f"\ncase {c} ({r.variant}, h_min {1e3 * r.h_min:g} mm, {res['n_steps']} steps to "
          f"t = {res['t_end']:.2f} s, wall {wall:.0f} s)")  # fmt: skip
    print(f"  front at y = h0: v_fm = {res['v_fm']:.3f} m/s, Fr_f = {res['Fr_f']:.3f} -> "
          f"{res['regime']} (paper: {PAPER_REGIME[c]}); paper's simulation {PAPER[c]}, "
          f"experiment {EXPERIMENT[c]}: ours {100 * (res['Fr_f'] / EXPERIMENT[c] - 1):+.0f}% "
          f"from the experiment, the paper's "
          f"{100 * (PAPER[c] / EXPERIMENT[c] - 1):+.0f}%")  # fmt: skip
    gone = (f"gone from t = {res['front_gone']:.2f} s" if np.isfinite(res["front_gone"])
            else "still there at the end")  # fmt: skip
    print(f"  push phase until t = {res['push_end']:.3f} s; runout of the contact network: "
          f"{res['runout_max']:.3f} m; grains above h0 at the "
          f"end: {100 * res['above_h0_end']:.1f}%; the front at y = h0 {gone}")  # fmt: skip
    print(f"  wave: A_m / h0 = {res['A_max_over_h0']:.3f} (highest crest anywhere ahead of "
          f"the grains: {res['crest_top_over_h0']:.3f}); at the gauges "
          + ", ".join(f"{k} {v / res['h0']:.3f}" for k, v in res["gauge_max"].items())
          + f"; crest speed {res['crest_speed']:.3f} m/s vs sqrt(g (h0 + A_m)) = "
          f"{res['solitary_speed']:.3f}; crest height spread while free "
          f"{100 * res['crest_spread']:.0f}%; "
          f"surface first overturned ahead of the grains at t = {res['t_overturn']:.3f} s "
          f"(nan: never)")  # fmt: skip
    print(f"  fluid volume: {100 * res['volume_change']:+.3f}% (largest change); third law "
          f"{res['third_law_error']:.1e}")  # fmt: skip
    print(study.stage_table(d))


# -- pictures ------------------------------------------------------------------------------------
def _mpl():
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_histories(results: dict[int, dict], out: Path) -> None:
    """x_f(t), the runout and A(t) at the gauges, for each case."""
    plt = _mpl()
    fig, axes = plt.subplots(2, len(results), figsize=(4.2 * len(results), 6.5), squeeze=False)
    for k, (c, res) in enumerate(sorted(results.items())):
        t = np.array([row["t"] for row in res["rows"]])
        a = axes[0, k]
        a.plot(t, [row["front_x"] for row in res["rows"]], "o-", ms=2, label="front at y = h0")
        a.plot(t, [row["runout"] for row in res["rows"]], "-", label="contact-network runout")
        a.set_title(f"case {c}: Fr_f = {res['Fr_f']:.2f} ({res['regime']})", fontsize=10)
        a.set_xlabel("t (s)")
        a.set_ylabel("x (m)")
        a.legend(fontsize=8)
        a = axes[1, k]
        gt = res["gauges"]["t"]
        for name in res["gauge_names"]:
            a.plot(gt, (res["gauges"][name] - res["h0"]) / res["h0"], lw=1, label=name)
        a.set_xlabel("t (s)")
        a.set_ylabel("A / h0 at the gauges")
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "collapse_into_water_histories.png", dpi=110)
    plt.close(fig)
    print(f"wrote {out / 'collapse_into_water_histories.png'}")


def plot_froude(results: dict[int, dict], out: Path, scatter: dict | None = None) -> None:
    """Fr_f case by case: the experiment, the paper's simulation and ours (the seeds' mean and
    its 95% interval, if they were run)."""
    plt = _mpl()
    cases = sorted(results)
    x = np.arange(len(cases))
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.bar(x - 0.27, [EXPERIMENT[c] for c in cases], 0.27, label="experiment (Sarlin et al.)")
    ax.bar(x, [PAPER[c] for c in cases], 0.27, label="paper's PFEM-DEM")
    ours = np.array([results[c]["Fr_f"] for c in cases])
    err, label = None, "ours (seed 1)"
    if scatter:  # the ensemble's mean and its 95% interval
        lo = np.array([scatter.get(c, (f, f))[0] for c, f in zip(cases, ours)])
        hi = np.array([scatter.get(c, (f, f))[1] for c, f in zip(cases, ours)])
        ours = 0.5 * (lo + hi)
        err = np.vstack([ours - lo, hi - ours])
        label = "ours: mean over the seeds, bar its 95% interval"
    ax.bar(x + 0.27, ours, 0.27, yerr=err, capsize=3, label=label)
    for b in waves.REGIME_BOUNDS:
        ax.axhline(b, color="k", ls=":", lw=1)
    ax.set_xticks(x, [f"case {c}" for c in cases])
    ax.set_ylabel("Fr_f = v_fm / sqrt(g h0)")
    ax.set_title("front Froude number; dotted: the regime bounds 0.35, 0.87", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "collapse_into_water_froude.png", dpi=110)
    plt.close(fig)
    print(f"wrote {out / 'collapse_into_water_froude.png'}")


def plot_cost(rows: list[dict], out: Path) -> None:
    """Fr_f and A_m / h0 against wall time per simulated second, one line per case."""
    plt = _mpl()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for c in sorted({r["case"] for r in rows}):
        sel = sorted((r for r in rows if r["case"] == c), key=lambda r: r["wall_per_s"])
        w = [r["wall_per_s"] for r in sel]
        a1.plot(w, [r["Fr_f"] for r in sel], "o-", label=f"case {c}")
        a2.plot(w, [r["A_max_over_h0"] for r in sel], "o-", label=f"case {c}")
        for r in sel:
            a1.annotate(f"{1e3 * r['h_min']:g} mm", (r["wall_per_s"], r["Fr_f"]), fontsize=7)
        a1.axhline(EXPERIMENT[c], color=a1.lines[-1].get_color(), ls=":", lw=1)
    for a, lab in ((a1, "Fr_f (dotted: experiment)"), (a2, "A_m / h0")):
        a.set_xscale("log")
        a.set_xlabel("wall time per simulated second (s), one rank")
        a.set_ylabel(lab)
        a.legend(fontsize=8)
    fig.suptitle("speed against accuracy: h_min at the free surface", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "collapse_into_water_cost.png", dpi=110)
    plt.close(fig)
    print(f"wrote {out / 'collapse_into_water_cost.png'}")


def snapshots(d: Path, case: int, times: list[float], out: Path) -> None:
    """Grains, free surface and water speed at the outputs nearest ``times``, stacked, in the
    manner of the paper's Figures 16-18."""
    plt = _mpl()
    import pyvista as pv
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    fluid, grains = pvd_frames(d, "fluid"), pvd_frames(d, "grains")
    ft = np.array([t for t, _ in fluid])
    fig, axes = plt.subplots(len(times), 1, figsize=(9, 2.0 * len(times)), sharex=True)
    for ax, want in zip(np.atleast_1d(axes), times):
        k = int(np.argmin(np.abs(ft - want)))
        f = pv.read(fluid[k][1])
        speed = np.linalg.norm(np.asarray(f.point_data["velocity"])[:, :2], axis=1)
        tpc = ax.tripcolor(f.points[:, 0], f.points[:, 1], f.cells_dict[5], speed,
                           shading="gouraud", cmap="Blues", vmin=0, vmax=1.5)  # fmt: skip
        g = pv.read(grains[k][1])
        discs = [Circle((x, y), r) for (x, y, _), r in zip(g.points, g.point_data["radius"])]
        ax.add_collection(PatchCollection(discs, fc="#c8742c", ec="k", lw=0.1))
        ax.set_aspect("equal")
        ax.set_xlim(0.0, 1.2)
        ax.set_ylim(0.0, 0.45)
        ax.set_ylabel("y (m)")
        ax.set_title(f"case {case}, t = {ft[k]:.2f} s", fontsize=9, loc="left")
    ax.set_xlabel("x (m)")
    fig.colorbar(tpc, ax=axes, label="water speed (m/s)", shrink=0.8)
    path = out / f"collapse_into_water_{case}_snapshots.png"
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    print(f"wrote {path}")


# -- the study -----------------------------------------------------------------------------------
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--cases", type=int, nargs="+", default=[1, 2, 3], choices=[1, 2, 3])
    ap.add_argument("--h-min", type=float, help="one free-surface size for every case (m)")
    ap.add_argument(
        "--end",
        type=float,
        default=None,
        help="end time of every run (default: END for the main runs, else 1)",
    )
    ap.add_argument("--mesh-study", action="store_true", help="also h_min x2 and / 2")
    ap.add_argument("--sensitivity", action="store_true", help=f"also {', '.join(SENSITIVITY)}")
    ap.add_argument("--seeds", type=int, default=1,
                    help="also grains.seed = 2 .. SEEDS: the scatter of the front")  # fmt: skip
    ap.add_argument(
        "--no-uncorrected", action="store_true", help="skip the runs without the volume correction"
    )
    ap.add_argument("--jobs", type=int, default=1, help="runs at a time (one rank each)")
    ap.add_argument("--report", action="store_true", help="measure the finished runs only")
    args = ap.parse_args()
    if (
        args.jobs < 1
        or (args.end is not None and args.end <= 0)
        or (args.h_min is not None and args.h_min <= 0)
    ):
        ap.error("--jobs, --end and --h-min must be positive")
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)

    def pick(c: int) -> float:
        return args.h_min if args.h_min is not None else PICK[c]

    runs: list[Run] = []
    end = args.end or 1.0
    for c in args.cases:
        h = pick(c)
        runs.append(Run(c, "main", h, end=args.end or END[c]))
        if not args.no_uncorrected:
            runs.append(Run(c, "uncorrected", h, ["pfem.volume_correction=false"], end))
        if args.mesh_study:
            runs += [Run(c, f"h{1e3 * f * h:g}mm", f * h, end=end) for f in (2.0, 0.5)]
        if args.sensitivity:
            runs += [Run(c, name, h, sets, end) for name, sets in SENSITIVITY.items()]
        # the seeds run as long as the main run: they are members of its ensemble
        runs += [Run(c, f"seed{k}", h, [f"grains.seed={k}"], args.end or END[c])
                 for k in range(2, args.seeds + 1)]  # fmt: skip
    if not args.report:
        # the finest meshes first (the longest), then the main figures, the mesh study, the
        # model choices and the seeds (the last can be left for another day)
        rank = {"main": 1, "uncorrected": 2}
        order = sorted(runs, key=lambda r: (0 if r.h_min < PICK[r.case] else
                                            rank.get(r.variant, 3 if r.variant[0] == "h" else
                                                     5 if r.variant.startswith("seed") else 4),
                                            -r.case))  # fmt: skip
        with ThreadPoolExecutor(args.jobs) as pool:
            list(pool.map(lambda r: run(r, out), order))

    results: dict[int, dict] = {}
    main_rows, mesh_rows, sens_rows, seed_rows = [], [], [], []
    for r in runs:
        d = r.dir(out)
        if not (d / study.BOOK).exists() or not (d / "metrics.csv").exists():
            print(f"case {r.case} {r.variant}: not run (in {d})")
            continue
        res, wall = measure(d, r.case), study.wall_time(d)
        row = _row(res, r, wall)
        if r.variant == "main":
            results[r.case] = res
            print_case(res, r, wall, d)
            main_rows.append(row)
            if args.mesh_study:
                mesh_rows.append({**row, "wall_per_s": wall / res["t_end"]})
        elif r.variant == "uncorrected":
            print(f"\ncase {r.case} without the volume correction: fluid volume "
                  f"{100 * res['volume_change']:+.2f}% (largest change), "
                  f"Fr_f {res['Fr_f']:.3f}")  # fmt: skip
            results[r.case]["volume_change_uncorrected"] = res["volume_change"]
        elif r.variant.startswith("seed"):
            seed_rows.append({"seed": int(r.variant[4:]), **row})
        elif r.variant.startswith("h"):
            print_case(res, r, wall, d)
            mesh_rows.append({**row, "wall_per_s": wall / res["t_end"]})
        else:
            sens_rows.append(
                {"setting": r.variant, **row, "above_h0_end": round(res["above_h0_end"], 3)}
            )
    for row in main_rows:
        extra = results[row["case"]].get("volume_change_uncorrected")
        row["volume_change_uncorrected"] = f"{extra:.3e}" if extra is not None else ""
    scatter = {}
    if seed_rows:  # the ensemble over the seeds: its mean, its 95% interval, its regime
        members = [{"seed": 1, **row} for row in main_rows] + seed_rows
        _write_csv(out / "collapse_into_water_seeds.csv", members)
        for row in main_rows:
            mine = [m for m in members if m["case"] == row["case"]]
            fr = interval([m["Fr_f"] for m in mine])
            am = interval([m["A_max_over_h0"] for m in mine])
            scatter[row["case"]] = (fr["lo"], fr["hi"])
            off = fr["mean"] / EXPERIMENT[row["case"]] - 1
            paper = PAPER[row["case"]] / EXPERIMENT[row["case"]] - 1
            row.update(seeds=fr["n"], Fr_f_mean=round(fr["mean"], 4), Fr_f_lo=round(fr["lo"], 4),
                       Fr_f_hi=round(fr["hi"], 4), regime=waves.regime(fr["mean"]),
                       A_max_over_h0_mean=round(am["mean"], 4),
                       mean_vs_experiment=f"{100 * off:+.0f}%",
                       paper_vs_experiment=f"{100 * paper:+.0f}%")  # fmt: skip
            print(f"case {row['case']}, {fr['n']} seeds: Fr_f {fr['mean']:.3f} (95% interval "
                  f"{fr['lo']:.3f} to {fr['hi']:.3f}), regime of the mean {row['regime']}, "
                  f"{100 * off:+.0f}% against the experiment (the paper: "
                  f"{row['paper_vs_experiment']}); A_m/h0 {am['mean']:.3f}")  # fmt: skip
    _write_csv(out / "collapse_into_water.csv", main_rows)
    if mesh_rows:
        _write_csv(out / "collapse_into_water_mesh.csv", mesh_rows)
        plot_cost(mesh_rows, out)
        for c in args.cases:
            sel = sorted((m for m in mesh_rows if m["case"] == c), key=lambda m: -m["h_min"])
            for a, b in itertools.pairwise(sel):
                print(f"case {c}: h_min {1e3 * a['h_min']:g} -> {1e3 * b['h_min']:g} mm moves Fr_f "
                      f"{100 * (b['Fr_f'] / a['Fr_f'] - 1):+.1f}%, A_m/h0 "
                      f"{100 * (b['A_max_over_h0'] / a['A_max_over_h0'] - 1):+.1f}%")  # fmt: skip
    if sens_rows:
        base = [{"setting": "default", **row,
                 "above_h0_end": round(results[row["case"]]["above_h0_end"], 3)}
                for row in main_rows]  # fmt: skip
        _write_csv(out / "collapse_into_water_sensitivity.csv", base + sens_rows)
        for name in SENSITIVITY:
            err = [
                abs(s["Fr_f"] / EXPERIMENT[s["case"]] - 1)
                for s in sens_rows
                if s["setting"] == name
            ]
            print(
                f"setting {name}: |Fr_f / experiment - 1| = "
                + ", ".join(f"{100 * e:.0f}%" for e in err)
            )
    plot_histories(results, out)
    plot_froude(results, out, scatter)
    for c in results:
        snapshots(runs[[r.case for r in runs].index(c)].dir(out), c, [0.1, 0.25, 0.5, 1.0], out)


if __name__ == "__main__":
    main()
