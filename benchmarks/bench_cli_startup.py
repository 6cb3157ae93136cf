"""Start-up benchmark: wall time of ``terrafollow --help`` and ``terrafollow COMMAND --help``.

Run: ``.venv/bin/python benchmarks/bench_cli_startup.py [--repeat 7]`` (a few seconds). Each line runs
in a fresh interpreter, as a user's shell would start it, ``--repeat`` times; it prints the median and
the fastest wall time next to ``python -c pass`` (the interpreter alone) and ``python -c "import
numpy"`` measured in the same run, and which heavy libraries the command imported. Goal (issue 14):
``terrafollow --help`` < 0.3 s.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

from terrafollow.cli.main import COMMANDS

GOAL_S = 0.3
HEAVY = ("numpy", "rasterio", "matplotlib", "pyproj", "scipy", "pymavlink", "dask", "numba")
_CLI = "import sys\nfrom terrafollow.cli.main import main\ntry:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"


def wall_s(code: str, args: list[str], repeat: int) -> tuple[float, float]:
    """(median, fastest) wall seconds of ``python -c code args`` in fresh interpreters."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times)


def heavy_imported(args: list[str]) -> list[str]:
    probe = _CLI + f"print(','.join(h for h in {HEAVY!r} if h in sys.modules), file=sys.stderr)\n"
    result = subprocess.run([sys.executable, "-c", probe, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    return [h for h in result.stderr.strip().splitlines()[-1].split(",") if h] if result.stderr.strip() else []


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7, help="runs per line (%(default)s)")
    repeat = parser.parse_args().repeat
    base, base_min = wall_s("pass", [], repeat)
    numpy_s, _ = wall_s("import numpy", [], repeat)
    print(f"{'command':<34} {'median_s':>8} {'min_s':>6} {'x_python':>8}  heavy libraries imported")
    print(f"{'python -c pass':<34} {base:8.3f} {base_min:6.3f} {1.0:8.1f}")
    label = 'python -c "import numpy"'
    print(f"{label:<34} {numpy_s:8.3f} {'':>6} {numpy_s / base:8.1f}  numpy")
    top, top_min = wall_s(_CLI, ["--help"], repeat)
    print(f"{'terrafollow --help':<34} {top:8.3f} {top_min:6.3f} {top / base:8.1f}  {', '.join(heavy_imported(['--help'])) or '-'}")
    for name in COMMANDS:
        med, fastest = wall_s(_CLI, [name, "--help"], repeat)
        print(f"{'terrafollow ' + name + ' --help':<34} {med:8.3f} {fastest:6.3f} {med / base:8.1f}  "
              f"{', '.join(heavy_imported([name, '--help'])) or '-'}")
    verdict = "PASS" if top < GOAL_S else "FAIL"
    print(f"\n{verdict}: terrafollow --help median {top:.3f} s (goal < {GOAL_S} s; the interpreter alone {base:.3f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
