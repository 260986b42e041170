"""The landslide into water (``landslide_water.toml``): grain front, Froude number, wave.

Runs the case (or reads a finished run with --report) and measures, from its VTU/VTP output:

- the granular front at the still-water level, x_f(t) = the farthest grain edge among the
  grains that cut the line y = h0 (Leysens et al. 2025, section 5.2: "the furthest grain at
  a height y = h0"), its largest speed v_fm (slopes fitted over 40 ms, as the front moves by
  whole grains) and the Froude number Fr_f = v_fm / sqrt(g h0),
  with the regime it falls in by the bounds the paper quotes from its [35]: Fr_f < 0.35
  nonlinear transition wave, 0.35-0.87 solitary non-breaking wave, above 0.87 bore;
- the impulse wave: its crest (the highest free-surface node ahead of the grains), the
  crest's height A above h0 and its speed c, fitted while the crest runs freely (ahead of
  every grain by 2 h0, and more than 2 h0 short of the far wall), against the speed of a
  solitary wave of that amplitude, sqrt(g (h0 + A)) (Rayleigh), and the linear long-wave
  speed sqrt(g h0).

Writes ``landslide_study.csv`` (one row per output: t, x_f, crest x, crest height) and
``landslide_study.png`` into the run's directory, and prints the figures.

    python cases/landslide_study.py --out results/landslide           # ~2.5 min
    python cases/landslide_study.py --report --out results/landslide
    python cases/landslide_study.py --seeds 8 --jobs 2 --out results/landslide_seeds
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.analysis import waves
from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.io import free_surface, pvd_frames
from pfemdem_fenicsx.run.loop import run_case

HERE = Path(__file__).parent
CASE = HERE / "landslide_water.toml"
G = 9.81
WINDOW = 0.04  # s: the grain front's speed is fitted over this long (see ``measure``)


def measure(out: Path, h0: float, x_end: float) -> dict:
    """The grain front at y = h0, the wave crest, and the fits (see the module's text)."""
    import pyvista as pv

    rows = []
    for (t, ffile), (tg, gfile) in zip(pvd_frames(out, "fluid"), pvd_frames(out, "grains")):
        assert abs(t - tg) < 1e-12, "fluid and grain outputs out of step"
        g = pv.read(gfile)
        y, r = np.asarray(g.points[:, :2]), np.asarray(g.point_data["radius"])
        cut = np.abs(y[:, 1] - h0) < r
        x_f = float((y[cut, 0] + r[cut]).max()) if cut.any() else np.nan
        x_any = float((y[:, 0] + r).max())
        x, edges = free_surface(pv.read(ffile))
        p = x[np.unique(edges)]
        ahead = p[p[:, 0] > x_any]
        # a crest is a rise of at least 5% of h0 (before the wave forms, the highest node
        # ahead of the grains is anywhere on the flat surface)
        if len(ahead) and ahead[:, 1].max() > 1.05 * h0:
            k = int(np.argmax(ahead[:, 1]))
            crest_x, crest_y = float(ahead[k, 0]), float(ahead[k, 1])
        else:
            crest_x = crest_y = np.nan
        rows.append(dict(t=t, front_x=x_f, grains_x=x_any, crest_x=crest_x, crest_y=crest_y))
    t = np.array([r["t"] for r in rows])
    xf = np.array([r["front_x"] for r in rows])
    ok = np.isfinite(xf)
    # the front moves by whole grains (a grain entering or leaving the line y = h0 moves it
    # by up to a diameter between two outputs): its speed is the slope of a least-squares
    # line over a window of WINDOW seconds, and v_fm the largest of those
    v_fm = waves.largest_speed(t[ok], xf[ok], WINDOW)
    cx = np.array([r["crest_x"] for r in rows])
    cy = np.array([r["crest_y"] for r in rows])
    gx = np.array([r["grains_x"] for r in rows])
    free = np.isfinite(cx) & (cx > gx + 2 * h0) & (cx < x_end - 2 * h0)
    c = A = np.nan
    if free.sum() >= 3:
        c = float(np.polyfit(t[free], cx[free], 1)[0])
        A = float(np.mean(cy[free]) - h0)
    fr = v_fm / np.sqrt(G * h0)
    regime = (
        "nonlinear transition wave"
        if fr < 0.35
        else "solitary non-breaking wave"
        if fr < 0.87
        else "transient bore"
    )
    return dict(
        rows=rows,
        v_fm=v_fm,
        Fr_f=fr,
        regime=regime,
        wave_speed=c,
        amplitude=A,
        solitary_speed=float(np.sqrt(G * (h0 + A))) if np.isfinite(A) else np.nan,
        linear_speed=float(np.sqrt(G * h0)),
        fit_window=(float(t[free].min()), float(t[free].max())) if free.any() else (np.nan,) * 2,
        fit_points=int(free.sum()),
    )


def report(out: Path, h0: float, x_end: float) -> dict:
    res = measure(out, h0, x_end)
    with open(out / "landslide_study.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(res["rows"][0]))
        w.writeheader()
        w.writerows(res["rows"])
    print(f"grain front at y = h0: largest speed v_fm = {res['v_fm']:.3f} m/s, "
          f"Fr_f = v_fm / sqrt(g h0) = {res['Fr_f']:.2f} -> {res['regime']}")  # fmt: skip
    print(f"wave: amplitude A = {1e3 * res['amplitude']:.1f} mm (A / h0 = "
          f"{res['amplitude'] / h0:.2f}), crest speed {res['wave_speed']:.3f} m/s over "
          f"t = {res['fit_window'][0]:.3f}-{res['fit_window'][1]:.3f} s "
          f"({res['fit_points']} outputs)")  # fmt: skip
    print(f"      solitary-wave speed sqrt(g (h0 + A)) = {res['solitary_speed']:.3f} m/s "
          f"(ratio {res['wave_speed'] / res['solitary_speed']:.3f}); linear sqrt(g h0) = "
          f"{res['linear_speed']:.3f} m/s")  # fmt: skip
    plot(res, out, h0)
    return res


def plot(res: dict, out: Path, h0: float) -> None:
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    rows = res["rows"]
    t = np.array([r["t"] for r in rows])
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.plot(t, [r["front_x"] for r in rows], "o-", ms=3, label="grain front at y = h0")
    a1.plot(t, [r["crest_x"] for r in rows], "s-", ms=3, label="wave crest")
    if np.isfinite(res["wave_speed"]):
        t0, t1 = res["fit_window"]
        tt = np.linspace(t0, t1, 2)
        sel = (t >= t0) & (t <= t1)
        x0 = np.mean(np.array([r["crest_x"] for r in rows])[sel]) - res["solitary_speed"] * (
            np.mean(t[sel])
        )
        a1.plot(tt, x0 + res["solitary_speed"] * tt, "k--", label="sqrt(g (h0 + A)) t")
    a1.set_xlabel("t (s)")
    a1.set_ylabel("x (m)")
    a1.legend(fontsize=8)
    a1.set_title(f"Fr_f = {res['Fr_f']:.2f}: {res['regime']}")
    a2.plot(t, 1e3 * (np.array([r["crest_y"] for r in rows]) - h0), "s-", ms=3)
    a2.set_xlabel("t (s)")
    a2.set_ylabel("crest height above h0 (mm)")
    a2.set_title(
        f"wave speed {res['wave_speed']:.3f} m/s, sqrt(g(h0+A)) = {res['solitary_speed']:.3f}"
    )
    fig.tight_layout()
    fig.savefig(out / "landslide_study.png", dpi=110)
    plt.close(fig)
    print(f"wrote {out / 'landslide_study.png'}")


def snapshots(out: Path, times: list[float], xlim: tuple[float, float], ylim: tuple[float, float]):
    """The water (speed) and the grains at the outputs nearest to ``times``, stacked."""
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt
    import pyvista as pv
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    fluid, grains = pvd_frames(out, "fluid"), pvd_frames(out, "grains")
    ft = np.array([t for t, _ in fluid])
    fig, axes = plt.subplots(len(times), 1, figsize=(9, 1.9 * len(times)), sharex=True)
    for ax, want in zip(np.atleast_1d(axes), times):
        k = int(np.argmin(np.abs(ft - want)))
        f = pv.read(fluid[k][1])
        speed = np.linalg.norm(np.asarray(f.point_data["velocity"])[:, :2], axis=1)
        tpc = ax.tripcolor(
            f.points[:, 0], f.points[:, 1], f.cells_dict[5], speed, shading="gouraud",
            cmap="Blues", vmin=0, vmax=1.0,
        )  # fmt: skip
        g = pv.read(grains[k][1])
        discs = [Circle((x, y), r) for (x, y, _), r in zip(g.points, g.point_data["radius"])]
        ax.add_collection(PatchCollection(discs, fc="#c8742c", ec="k", lw=0.2))
        ax.set_aspect("equal")
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_ylabel("y (m)")
        ax.set_title(f"t = {ft[k]:.2f} s", fontsize=9, loc="left")
    ax.set_xlabel("x (m)")
    fig.colorbar(tpc, ax=axes, label="water speed (m/s)", shrink=0.8)
    fig.savefig(out / "landslide_snapshots.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    print(f"wrote {out / 'landslide_snapshots.png'}")


def ensemble(out: Path, seeds: int, jobs: int, sets: list[str], case) -> None:
    """Runs grains.seed = 1 .. ``seeds`` (each in its own process, continued from its
    checkpoint if stopped, skipped once finished) into ``out/seed<k>``, measures each, and
    writes ``landslide_ensemble.csv``: per seed its Fr_f, wave amplitude and speed, then the
    mean, the 95% interval of the mean and the regime of the mean Fr_f."""
    from concurrent.futures import ThreadPoolExecutor

    from pfemdem_fenicsx.analysis import study
    from pfemdem_fenicsx.analysis.ensemble import interval

    runs = [(k, out / f"seed{k}") for k in range(1, seeds + 1)]

    def one(run):
        k, d = run
        study.run_or_continue(CASE, ["output.every=5", *sets, f"grains.seed={k}"], d,
                              out / f"seed{k}.log", label=f"seed {k}")  # fmt: skip

    with ThreadPoolExecutor(max(1, jobs)) as pool:
        list(pool.map(one, runs))
    h0 = max(v[1] for v in case.pfem.region)
    x_end = max(p[0] for w in case.walls for p in w.points)
    rows = []
    for k, d in runs:
        res = measure(d, h0, x_end)
        rows.append({"seed": k, "Fr_f": round(res["Fr_f"], 4), "regime": res["regime"],
                     "A_over_h0": round(res["amplitude"] / h0, 4),
                     "crest_speed": round(res["wave_speed"], 4),
                     "speed_over_solitary": round(res["wave_speed"] / res["solitary_speed"], 4),
                     "wall_s": round(study.wall_time(d), 1)})  # fmt: skip
    stats = {key: interval([r[key] for r in rows])
             for key in ("Fr_f", "A_over_h0", "crest_speed", "speed_over_solitary")}  # fmt: skip
    fr = stats["Fr_f"]["mean"]
    regime = waves.regime(fr)
    for name in ("mean", "lo", "hi"):
        rows.append({"seed": name, **{key: round(st[name], 4) for key, st in stats.items()},
                     "regime": regime if name == "mean" else "", "wall_s": ""})  # fmt: skip
    with open(out / "landslide_ensemble.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    f = stats["Fr_f"]
    print(f"{seeds} seeds: Fr_f {f['mean']:.3f} (95% interval {f['lo']:.3f} to {f['hi']:.3f}, "
          f"packings {min(r['Fr_f'] for r in rows[:seeds]):.3f} to "
          f"{max(r['Fr_f'] for r in rows[:seeds]):.3f}) -> {regime} on the mean; A/h0 "
          f"{stats['A_over_h0']['mean']:.3f}, crest speed / sqrt(g (h0 + A)) "
          f"{stats['speed_over_solitary']['mean']:.3f}")  # fmt: skip
    print(f"wrote {out / 'landslide_ensemble.csv'}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="results/landslide")
    ap.add_argument("--report", action="store_true", help="only measure a finished run")
    ap.add_argument("--set", action="append", default=[], help="case overrides, section.key=value")
    ap.add_argument("--seeds", type=int, default=0,
                    help="an ensemble over grains.seed = 1 .. SEEDS, not one run")  # fmt: skip
    ap.add_argument("--jobs", type=int, default=1, help="ensemble members run at once")
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    out = Path(args.out)
    case = load_case(CASE, ["output.every=5", *args.set])
    if args.seeds:
        if args.seeds < 2:
            ap.error("--seeds: two at least")
        out.mkdir(parents=True, exist_ok=True)
        ensemble(out, args.seeds, args.jobs, args.set, case)
        return
    if not args.report:
        t0 = time.perf_counter()
        run_case(case, out, comm)
        if comm.rank == 0:
            print(f"run: {time.perf_counter() - t0:.1f} s")
    if comm.rank == 0:
        h0 = max(v[1] for v in case.pfem.region)  # the water bed's depth
        x_end = max(p[0] for w in case.walls for p in w.points)
        report(out, h0, x_end)
        snapshots(out, [0.1, 0.2, 0.4, 0.7], (0.0, 0.8), (0.0, 0.12))


if __name__ == "__main__":
    main()
