"""Run a benchmark on an earlier commit and on the working tree, taking turns, in one run.

    python benchmarks/versus.py REV benchmarks/views_app.py [--rounds 2] -- --steps 20

On a shared machine the load changes from minute to minute, so numbers from two runs an hour apart
compare badly; here the working tree's script measures both trees in turns (REV first), each in its own
process with that tree's cellkit first on ``PYTHONPATH`` (apps it starts inherit it). REV's tree is
taken with ``git archive`` into a temporary folder.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def run(tree: Path, script: str, args: list[str]) -> str:
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, str(REPO / script), *args], cwd=tree, env=env, capture_output=True,
                         text=True)
    if out.returncode:
        raise SystemExit(f"{script} in {tree} failed:\n{out.stdout}\n{out.stderr}")
    return out.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("rev", help="the earlier commit (e.g. a branch's base)")
    parser.add_argument("script", help="the benchmark, relative to the repository root")
    parser.add_argument("--rounds", type=int, default=1, help="turns each tree takes")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="-- then the benchmark's own arguments")
    a = parser.parse_args()
    args = a.args[1:] if a.args[:1] == ["--"] else a.args
    with tempfile.TemporaryDirectory(prefix="cellkit-versus-") as tmp:
        base = Path(tmp)
        archive = subprocess.run(["git", "-C", str(REPO), "archive", a.rev], capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        for r in range(a.rounds):
            for name, tree in ((a.rev, base), ("working tree", REPO)):
                print(f"==== {name} (round {r + 1} of {a.rounds}; load {os.getloadavg()[0]:.1f})", flush=True)
                print(run(tree, a.script, args), flush=True)


if __name__ == "__main__":
    main()
