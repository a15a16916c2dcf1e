"""The figures of the documentation's gallery, each made by the command the gallery page gives.

    python tools/gallery.py          (make gallery)

Runs the shipped configs into a scratch folder and draws into docs/gallery/; about two minutes.
"""

import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "gallery"
CBC = [sys.executable, "-m", "cbc_cli.cli"]


def cbc(*args):
    print("cbc", " ".join(str(a) for a in args), flush=True)
    subprocess.run([*CBC, *map(str, args)], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cbc("run", "configs/beam-cubic-stepped.yaml", "-o", tmp / "stepped.h5", "--quiet")
        cbc("plot", tmp / "stepped.h5", "-o", OUT / "scurve-stepped.png")
        cbc("run", "configs/beam-cubic-stability.yaml", "-o", tmp / "stability.h5", "--quiet")
        cbc("plot", tmp / "stability.h5", "-o", OUT / "stability.png")
        man = tmp / "manifold.h5"
        cbc("run", "configs/beam-cubic-manifold.yaml", "-o", man, "--quiet")
        cbc("sweep", "configs/beam-cubic-manifold.yaml", "--force", "1.0", "-o", man)
        cbc("manifold", man, "--force", "1.0", "--force", "0.5", "--reference", "--plot", OUT / "manifold-frc.png")
        cbc("plot", man, "-o", OUT / "manifold-scurves.png")
        cbc("identify", man, "--plot", OUT / "identified.png")
        for name in ("arclength", "pll", "backbone"):
            out = tmp / f"{name}.h5"
            cbc("run", f"configs/beam-cubic-{name}.yaml", "-o", out, "--quiet")
            cbc("plot", out, "-o", OUT / f"{name}.png")
            if name == "backbone":
                cbc("identify", out, "--mass", "1.0", "--plot", OUT / "backbone-identified.png")
        cbc("run", "configs/two-mode-isola-arclength.yaml", "-o", tmp / "isola.h5", "--quiet")
        cbc("plot", tmp / "isola.h5", "-o", OUT / "isola-arclength.png")
        cbc("run", "configs/two-mode-wide-isola-manifold.yaml", "-o", tmp / "wide.h5", "--quiet")
        cbc("manifold", tmp / "wide.h5", "--force", "0.47", "--local", "--reference", "--plot", OUT / "isola-manifold.png")
        for name, figure in (("duffing-superharmonic", "superharmonic-frc"),
                             ("duffing-superharmonic-backbone", "superharmonic-backbone"),
                             ("duffing-subharmonic", "subharmonic")):
            cbc("run", f"configs/{name}.yaml", "-o", tmp / f"{name}.h5", "--quiet")
            cbc("plot", tmp / f"{name}.h5", "-o", OUT / f"{figure}.png")
        cbc("tune", "configs/beam-cubic-stepped.yaml", "--plot", OUT / "tune-plane.png")
        cbc("reference", "configs/beam-six-modes-stepped.yaml", "-o", tmp / "six.h5", "--frf", OUT / "six-mode-frf.png")
        cbc("reference", "configs/beam-cubic-manifold.yaml", "--folds", "--points", "20", "-o", tmp / "folds.h5")
        cbc("plot", tmp / "folds.h5", "-o", OUT / "folds-reference.png")


if __name__ == "__main__":
    main()
