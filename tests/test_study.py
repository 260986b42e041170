"""The study driver (``pfemdem_fenicsx.study``): a run killed part-way is continued from its
checkpoint by the next invocation, never started anew over its outputs."""

from __future__ import annotations

import json
import subprocess

import pytest

from pfemdem_fenicsx.analysis import study


class _Killed(BaseException):
    """Stands for the driver being killed while its run goes on."""


def test_a_run_killed_midway_is_continued_from_its_checkpoint(tmp_path, monkeypatch):
    out, log = tmp_path / "run", tmp_path / "run.log"
    calls = []

    class FakeRun:
        def __init__(self, cmd, **kwargs):
            calls.append(cmd)
            # While the run goes on, the book names it, unfinished.
            book = json.loads((out / study.BOOK).read_text())
            sets = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--set"]
            assert book["args"] == sets and book["done"] is False

        def wait(self, timeout=None):
            if len(calls) == 1:
                (out / "checkpoint.pkl").write_bytes(b"state")  # the run checkpointed
                raise _Killed  # ... and the driver is killed before it ends
            return 0

    monkeypatch.setattr(subprocess, "Popen", FakeRun)
    with pytest.raises(_Killed):
        study.run_or_continue("case.toml", ["a.b=1"], out, log)
    assert "--out" in calls[0] and "--overwrite" in calls[0]
    study.run_or_continue("case.toml", ["a.b=1"], out, log)
    assert calls[1][calls[1].index("--restart") + 1] == str(out)
    assert json.loads((out / study.BOOK).read_text())["done"] is True
    # Finished: a third invocation runs nothing.
    study.run_or_continue("case.toml", ["a.b=1"], out, log)
    assert len(calls) == 2
    # Other overrides start the run anew.
    study.run_or_continue("case.toml", ["a.b=2"], out, log)
    assert "--out" in calls[2]
