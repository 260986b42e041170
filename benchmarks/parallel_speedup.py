"""A case run on several rank counts, one after the other: wall time, speed-up, the largest
resident set of any rank and rank 0's per-stage times.

    python benchmarks/parallel_speedup.py --case cases/collapse_into_water_2.toml \\
        --set time.end=0.3 --ranks 1 2

Each rank count runs ``mpiexec -n N python -m pfemdem_fenicsx.cli run CASE`` into
``--out/ranksN`` (ParaView files and PNGs off), every rank under a small wrapper that writes
its peak resident set (``getrusage``) when it ends. Prints a table and writes
``benchmarks/results/parallel_speedup.csv``, one row per rank count:

- ``case``, ``ranks``, ``wall_s`` (the command's, start-up included) and ``speedup``
  (the first row's wall time over this one's);
- ``max_rss_mb``: the largest peak resident set of any rank;
- one column per stage of the run's ``timings.csv`` (rank 0's seconds: remesh, mesh, setup,
  assembly, solve, advection, dem, coupling, output, ...).

The machine's other load moves the wall times: run the rank counts in one sitting and read
the ratios, not the seconds. A shared machine can also give several busy processes less than
a core each while it shows its cores idle: before the first run and after the last, the same
single-threaded workload runs in one process and then in as many at once as the largest rank
count, and ``cores_before`` / ``cores_after`` (N t_1 / mean t_N) say how many cores the
processes had (a speed-up cannot exceed it). ``--cores-only`` measures that alone.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"

#: run as ``python -c WRAPPER RSS_DIR ARGS...``: the CLI in this process, then this rank's
#: peak resident set (kB on Linux) into RSS_DIR/rank<r>.txt
WRAPPER = """
import os, resource, runpy, sys
rss_dir = sys.argv[1]
sys.argv = ["pfemdem", *sys.argv[2:]]
rank = os.environ.get("PMI_RANK", os.environ.get("OMPI_COMM_WORLD_RANK", "0"))
try:
    runpy.run_module("pfemdem_fenicsx.cli", run_name="__main__")
finally:
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with open(os.path.join(rss_dir, f"rank{rank}.txt"), "w") as fh:
        fh.write(f"{kb}\\n")
"""


#: the capacity check's workload, one thread: interpreted loops and small numpy products
WORKLOAD = """
import time
import numpy as np
t0 = time.perf_counter()
a = np.random.default_rng(0).random((300, 300))
for _ in range(60):
    a = a @ a
    a /= np.abs(a).max()
s = 0
for i in range(2_000_000):
    s += i % 7
print(time.perf_counter() - t0)
"""


def cores(n: int) -> float:
    """How many cores ``n`` busy single-threaded processes get here: n t_1 / mean t_n, with
    t_1 the workload's mean time alone just before and just after t_n, its times in n
    processes at once (the machine's other load moves it by some tenths)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}  # fmt: skip

    def times(k: int) -> list[float]:
        procs = [subprocess.Popen([sys.executable, "-c", WORKLOAD], stdout=subprocess.PIPE,
                                  env=env, text=True) for _ in range(k)]  # fmt: skip
        return [float(p.communicate()[0]) for p in procs]

    before = times(1)[0]
    together = sum(times(n)) / n
    alone = 0.5 * (before + times(1)[0])  # alone on both sides of the n at once
    return round(n * alone / together, 2)


def find_mpiexec() -> str:
    here = shutil.which("mpiexec", path=str(Path(sys.executable).parent))
    found = here or shutil.which("mpiexec")
    if found is None:
        raise SystemExit("no mpiexec found (beside this Python or on the PATH)")
    return found


def run_one(case: Path, sets: list[str], ranks: int, out: Path, mpiexec: str) -> dict:
    """Run the case on ``ranks`` ranks into ``out``: its row of the table."""
    if out.exists():
        shutil.rmtree(out)
    rss = out / "rss"
    rss.mkdir(parents=True)
    args = ["run", str(case), "--out", str(out / "run")]
    for s in ["output.vtk=false", "output.png=false", *sets]:
        args += ["--set", s]
    cmd = [mpiexec, "-n", str(ranks), sys.executable, "-c", WRAPPER, str(rss), *args]
    t0 = time.perf_counter()
    with open(out / "run.log", "w") as log:
        code = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT).returncode
    wall = time.perf_counter() - t0
    if code != 0:
        raise SystemExit(f"{ranks} rank(s) failed (exit {code}): see {out / 'run.log'}")
    peaks = [int(p.read_text()) for p in rss.glob("rank*.txt")]
    if len(peaks) != ranks:
        raise SystemExit(f"{ranks} rank(s): {len(peaks)} resident sets written, in {rss}")
    row = {"case": case.stem, "ranks": ranks, "wall_s": round(wall, 2),
           "max_rss_mb": round(max(peaks) / 1024, 1)}  # fmt: skip
    with open(out / "run" / "metrics.csv", newline="") as fh:
        row["steps"] = int(float(list(csv.DictReader(fh))[-1]["step"]))
    with open(out / "run" / "timings.csv", newline="") as fh:
        for r in csv.DictReader(fh):
            row[r["stage"]] = round(float(r["total_s"]), 3)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", required=True, type=Path)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="case overrides for every rank count")  # fmt: skip
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", type=Path, default=RESULTS / "parallel_speedup",
                    help="the runs' directories (ranksN)")  # fmt: skip
    ap.add_argument("--csv", type=Path, default=RESULTS / "parallel_speedup.csv")
    ap.add_argument("--cores-only", action="store_true",
                    help="only measure the cores that N busy processes get (N: the largest "
                         "rank count)")  # fmt: skip
    args = ap.parse_args()
    if args.cores_only:
        n = max(args.ranks)
        print(f"{n} busy processes get {cores(n):.2f} cores ({os.cpu_count()} listed)")
        return
    if not args.case.exists():
        ap.error(f"no case file {args.case}")
    if any(n < 1 for n in args.ranks):
        ap.error("rank counts must be >= 1")
    mpiexec = find_mpiexec()
    busy = max(args.ranks)
    before = cores(busy)
    print(f"[parallel_speedup] {busy} busy processes get {before:.2f} cores", flush=True)
    rows = []
    for n in args.ranks:
        print(f"[parallel_speedup] {args.case.name} on {n} rank(s) ...", flush=True)
        rows.append(run_one(args.case, args.set, n, args.out / f"ranks{n}", mpiexec))
    after = cores(busy)
    stages = [k for k in rows[0] if k not in ("case", "ranks", "steps", "wall_s", "max_rss_mb")]
    for r in rows:
        r["speedup"] = round(rows[0]["wall_s"] / r["wall_s"], 3)
        r["cores_before"], r["cores_after"] = before, after
    columns = ["case", "ranks", "steps", "wall_s", "speedup", "max_rss_mb", "cores_before",
               "cores_after", *stages]  # fmt: skip
    args.csv.parent.mkdir(parents=True, exist_ok=True)
    with open(args.csv, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, restval="")
        w.writeheader()
        w.writerows(rows)
    print(f"{'ranks':>5} {'wall s':>8} {'speed-up':>8} {'RSS MB':>8}  "
          + " ".join(f"{s:>9}" for s in stages))  # fmt: skip
    for r in rows:
        print(f"{r['ranks']:>5} {r['wall_s']:>8.1f} {r['speedup']:>8.2f} {r['max_rss_mb']:>8.0f}  "
              + " ".join(f"{r.get(s, float('nan')):>9.2f}" for s in stages))  # fmt: skip
    print(f"{busy} busy processes got {before:.2f} cores before the runs, {after:.2f} after")
    if min(before, after) < 0.9 * min(busy, os.cpu_count() or busy):
        print("warning: the machine gave the processes less than the cores it lists: the "
              "speed-ups are bounded by the cores above")  # fmt: skip
    print(f"wrote {args.csv}")


if __name__ == "__main__":
    main()
