"""``make bench``: speed of cbc_cli measured in one run, written to benchmarks/RESULTS.md.

Every timing is the best of several repeats on one core unless said otherwise; ratios are
formed from timings taken in this same run, side by side.

    python benchmarks/run.py                 every topic, RESULTS.md written anew
    python benchmarks/run.py TOPIC [TOPIC]   those topics measured again, their sections replaced

Topics (one module each, the shared harness in harness.py): kernel, startup, manifold, campaigns,
curves (speed.py), seam (speed.py), targets, helic (targets.py), folds, isolas, secondary, view.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import folds  # noqa: E402
import isolas  # noqa: E402
import secondary  # noqa: E402
import manifold  # noqa: E402
import speed  # noqa: E402
import targets  # noqa: E402
import view  # noqa: E402
from harness import ROOT, machine_line  # noqa: E402

RESULTS = ROOT / "benchmarks" / "RESULTS.md"
TAIL = "## Accuracy is not traded for speed"


def _with_tmp(fn):
    def run(add):
        with tempfile.TemporaryDirectory() as tmp:
            fn(add, Path(tmp))
    return run


# in RESULTS.md's order
TOPICS = {
    "kernel": speed.kernel_figures,
    "startup": _with_tmp(speed.startup_figures),
    "manifold": _with_tmp(lambda add, tmp: (manifold.manifold_figures(add, tmp),
                                            manifold.identify_stability_figures(add, tmp))),
    "campaigns": _with_tmp(speed.campaign_figures),
    "curves": speed.curve_figures,
    "seam": speed.seam_speed,
    "targets": targets.target_figures,
    "helic": targets.helic_figures,
    "folds": folds.folds_figures,
    "isolas": _with_tmp(isolas.isola_figures),
    "secondary": _with_tmp(secondary.secondary_figures),
    "view": lambda add: view.view_figures(add, shot=ROOT / "docs" / "gallery" / "view-live.png"),
}


def tail(add) -> None:
    add(TAIL)
    add("")
    add("The plant integrator is classical RK4 at <= 0.1 rad per step (one step per sample for the beam preset). "
        "Against the exact discretisation of the linear plant its error falls as h^4; halving the step changes "
        "the identified forces by < 1e-4 (tests/test_kernels.py), and the accuracy tests run unchanged.")


def main() -> None:
    lines = ["# Benchmarks", "", machine_line(), ""]
    for name, topic in TOPICS.items():
        print(f"bench: {name} ...", file=sys.stderr, flush=True)
        topic(lines.append)
    tail(lines.append)
    text = "\n".join(lines) + "\n"
    RESULTS.write_text(text)
    print(text)


def only(names) -> None:
    """Measure the topics ``names`` again and replace each one's sections in RESULTS.md (the rest
    of the file as the last make bench left it)."""
    unknown = [n for n in names if n not in TOPICS]
    if unknown:
        sys.exit(f"unknown topic {', '.join(unknown)} (topics: {', '.join(TOPICS)})")
    text = RESULTS.read_text()
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    for name in names:
        lines: list = []
        TOPICS[name](lines.append)
        new = "\n".join(lines).rstrip() + "\n\n"
        heads = [line for line in lines if line.startswith("## ")]
        for head in heads:            # the topic's old sections go ...
            start = text.find(head)
            if start >= 0:
                end = text.find("\n## ", start + len(head))
                text = text[:start] + (text[end + 1:] if end >= 0 else "")
        cut = text.find(TAIL)         # ... and its new ones go before the closing section
        new += f"(Measured again alone by `python benchmarks/run.py {name}`, {stamp}.)\n\n"
        text = text[:cut] + new + text[cut:] if cut >= 0 else text + new
        print(new)
    RESULTS.write_text(text)


if __name__ == "__main__":
    if len(sys.argv) > 1:
        only([a for a in sys.argv[1:] if a != "--only"])
    else:
        main()
