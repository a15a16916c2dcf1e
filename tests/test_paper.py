"""The paper's study end to end (slow: run by `pytest -m slow`, not by make test; make paper runs the same)."""

import re
import subprocess
import time

import pytest

from .helpers import ROOT


@pytest.mark.slow
def test_make_paper_reproduces_the_study(tmp_path):
    start = time.time()
    out = subprocess.run(["make", "paper"], cwd=ROOT, capture_output=True, text=True)
    elapsed = time.time() - start
    assert out.returncode == 0, out.stderr[-2000:]
    assert elapsed < 600  # the 10 minutes on this 2-core machine
    report = (ROOT / "results" / "paper" / "REPORT.md").read_text()
    assert "offline within 2 %: yes; stepped within 2 %: yes; swept within 5 %: yes" in report
    assert "Offline is the slowest strategy for all five systems, as in Table 5" in report
    assert "use 0.1 s, 2.8 um (the same)." in report  # the configs hold this run's calibration
    for fig in ("fig11", "fig12", "fig13", "fig14", "fig15", "fig16", "fig17", "fig18"):
        assert re.search(rf"!\[Fig\. \d+\]\({fig}[-a-z]*\.png\)", report), fig
        assert list((ROOT / "results" / "paper").glob(f"{fig}*.png"))
