"""A short profile of fuzz/fuzz_inputs.py: every mission reader and DEM opening on hypothesis-made inputs.

The full run (>= 10 000 inputs per format, each bounded in time and memory in a worker process) is
``.venv/bin/python fuzz/fuzz_inputs.py``; here each format gets a few dozen inputs in-process, seeded
so the suite is deterministic. The property: a mission / usable terrain, or a TerrafollowError
naming the file on one line; never another exception.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, given, settings

SCRIPT = Path(__file__).resolve().parents[1] / "fuzz" / "fuzz_inputs.py"
_spec = importlib.util.spec_from_file_location("fuzz_inputs", SCRIPT)
fuzz = importlib.util.module_from_spec(_spec)
sys.modules["fuzz_inputs"] = fuzz
_spec.loader.exec_module(fuzz)

# inputs per format: enough to meet every strategy branch, small enough for the file to run in < 60 s
EXAMPLES = {"plan": 150, "wpl": 150, "kml": 150, "kmz": 80, "gpx": 150, "csv": 150, "tif": 60, "hgt": 25, "asc": 80}


@pytest.fixture(scope="module")
def corpus():
    return fuzz.build_corpus(bomb_bytes=(64 << 20) + (1 << 20))   # just over the 64 MiB mission limit


@pytest.mark.parametrize("fmt", fuzz.FORMATS)
def test_fuzzed_inputs_parse_or_fail_with_an_error_naming_the_file(fmt, corpus, tmp_path_factory):
    path = tmp_path_factory.mktemp(fmt) / fuzz.FILE_NAME.get(fmt, f"input{fuzz.SUFFIX[fmt]}")
    outcomes = {"parsed": 0, "refused": 0}

    @settings(max_examples=EXAMPLES[fmt], derandomize=True, database=None, deadline=None,
              phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck))
    @given(fuzz.strategy(fmt, corpus))
    def check(data: bytes) -> None:
        path.write_bytes(data)
        kind, problem = fuzz.check_file(path, fmt)
        assert kind != "failed", f"{fmt} input of {len(data)} bytes: {problem}"
        outcomes[kind] += 1

    check()
    assert outcomes["refused"] > 0          # the strategies do reach the error paths


def test_seed_files_themselves_parse(corpus, tmp_path):
    """The unmutated seeds are valid files: mutations start from something a reader accepts."""
    for fmt in fuzz.FORMATS:
        for k, data in enumerate(corpus.seeds[fmt]):
            folder = tmp_path / f"{fmt}{k}"
            folder.mkdir()
            path = folder / fuzz.FILE_NAME.get(fmt, f"seed{fuzz.SUFFIX[fmt]}")
            path.write_bytes(data)
            assert fuzz.check_file(path, fmt) == ("parsed", None), f"{fmt} seed {k}"


def test_fuzz_script_runs_workers_and_reports_counts(tmp_path):
    result = subprocess.run([sys.executable, str(SCRIPT), "--count", "30", "--formats", "wpl,asc",
                             "--failures-dir", str(tmp_path / "failures")], capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stdout + result.stderr
    rows = {line.split()[0]: line.split() for line in result.stdout.splitlines() if line.split()[:1] in (["wpl"], ["asc"])}
    assert rows["wpl"][1] == rows["asc"][1] == "30" and rows["wpl"][4] == rows["asc"][4] == "0"   # inputs, failures
    assert "total: 60 inputs, 0 failures" in result.stdout


def test_replay_reports_a_saved_input(tmp_path):
    bad = tmp_path / "bad.kml"
    bad.write_bytes(b'<?xml version="1.0" encoding="UTF-Z"?><kml/>')
    result = subprocess.run([sys.executable, str(SCRIPT), "--replay", str(bad)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and "refused" in result.stdout
