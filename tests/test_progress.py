"""The progress line's cost per step and time left, from the start and after a restart."""

from mpi4py import MPI

from pfemdem_fenicsx.run import progress


def _line(monkeypatch, capsys, step0, t0, step, t):
    clock = iter([100.0, 112.0])  # 12 s of wall time between start and the line
    monkeypatch.setattr(progress.time, "perf_counter", lambda: next(clock))
    p = progress.Progress(MPI.COMM_SELF, every=1.0, t_end=10.0, step0=step0, t0=t0)
    p(step, t, 0.01, 3)
    return capsys.readouterr().out


def test_progress_counts_the_steps_this_process_took(monkeypatch, capsys):
    """From the start: 120 steps in 12 s is 100 ms/step, and 2 s of 10 done in 12 s leaves
    48 s. After a restart at step 1000, t = 5 s: 12 s for 120 steps and 2 s of simulated
    time is again 100 ms/step, with 18 s left for the last 3 s; not 12 s spread over all
    1120 steps and 7 s."""
    fresh = _line(monkeypatch, capsys, 0, 0.0, 120, 2.0)
    assert "100 ms/step  ETA 48 s" in fresh
    restarted = _line(monkeypatch, capsys, 1000, 5.0, 1120, 7.0)
    assert "step 1120" in restarted and "100 ms/step  ETA 18 s" in restarted
