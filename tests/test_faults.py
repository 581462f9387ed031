"""Faults from outside the run: a supervisor's SIGTERM, and a deployment that cannot write the package folder."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def test_sigterm_stops_the_run_writes_the_summary_and_leaves_no_temporary_files(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "infer_bt.cli", "run", "campus_300m", "--json", "out.json",
                             "--trace", "t.jsonl", "--rerun", "r.rrd", "--quiet"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:  # until the run is well under way (the trace is written
        growing = [p for p in tmp_path.iterdir() if p.name.startswith(".t.jsonl")]  # beside, renamed at the end)
        if growing and growing[0].stat().st_size > 20_000:
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    summary = json.loads((tmp_path / "out.json").read_text())
    assert summary["outcome"] == "aborted" and summary["reason"] == "terminated (SIGTERM)"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json", "r.rrd", "t.jsonl"]


def _as_nobody(code: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(["su", "nobody", "-s", "/bin/sh", "-c", f"HOME=/nonexistent {sys.executable} -c '{code}'"],
                          cwd=cwd, capture_output=True, text=True)


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0 or shutil.which("su") is None,
                    reason="needs root to run a check as an unprivileged user")
def test_the_compiled_kernels_load_for_a_user_who_cannot_write_the_package(tmp_path):
    tmp_path.chmod(0o777)
    if _as_nobody("import infer_bt", tmp_path).returncode != 0:
        pytest.skip("the package is not readable by an unprivileged user here")
    r = _as_nobody("import infer_bt.ood.patch, infer_bt.ood.proximity; print(\"ok\")", tmp_path)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
