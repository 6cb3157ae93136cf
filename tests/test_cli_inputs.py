"""Command-line input handling: repeated path options, and --help without the heavy libraries."""

from __future__ import annotations

import argparse
import ast
import subprocess
import sys

import pytest
from conftest import shared_file

from terrafollow.cli.main import COMMANDS, build_parser, main


def _parsers(parser: argparse.ArgumentParser, name: str = "terrafollow"):
    """(command name, parser) for the top-level parser and every sub-command, depth first."""
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {sub_name}")


def _multi_value_options():
    return [(name, action) for name, parser in _parsers(build_parser())
            for action in parser._actions if action.option_strings and action.nargs == "+"]


def test_every_multi_value_option_accumulates_when_repeated():
    """`--dem A B` and `--dem A --dem B` mean the same, for every option taking several values."""
    options = _multi_value_options()
    assert {"--dem", "--mission", "--train", "--held-out", "--fit"} <= {a.option_strings[0] for _, a in options}
    for name, action in options:
        parser = dict(_parsers(build_parser()))[name]
        flag = action.option_strings[0]
        values = list(action.choices)[:2] if action.choices else ["a.tif", "b.tif"]
        ns = argparse.Namespace(**{action.dest: action.default})
        for value in values:  # what argparse does for `FLAG v1 FLAG v2`
            action(parser, ns, [value], flag)
        assert getattr(ns, action.dest) == values, f"{name} {flag} repeated gives {getattr(ns, action.dest)!r}"
    args = build_parser().parse_args(["check", "--dem", "a.hgt", "b.hgt", "--dem", "c.hgt"])
    assert args.dem == ["a.hgt", "b.hgt", "c.hgt"]


@pytest.mark.shared_data
def test_repeated_dem_option_opens_every_tile(tmp_path, capsys):
    """A route across the 37 N seam needs both SRTM tiles; `--dem A --dem B` used to keep only B."""
    north, south = shared_file("dem", "N37W004.hgt"), shared_file("dem", "N36W004.hgt")
    mission = tmp_path / "seam.kml"
    mission.write_text('<?xml version="1.0"?><kml><Placemark><LineString><altitudeMode>relativeToGround</altitudeMode>'
                       "<coordinates>-3.35,36.995,40 -3.35,37.005,40</coordinates></LineString></Placemark></kml>")
    code = main(["profile", "--dem", str(north), "--dem", str(south), "--mission", str(mission), "--out", str(tmp_path / "p")])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "without valid DEM data" not in out.out


# -- start-up: --help imports no heavy library (issue 14) --------------------------------------------

HEAVY = ("rasterio", "matplotlib", "pyproj", "scipy", "pymavlink", "dask", "distributed", "numba")


def _modules_after(code: str) -> dict[str, bool]:
    probe = f"import sys\n{code}\nprint(repr({{h: h in sys.modules for h in {HEAVY!r} + ('numpy',)}}))"
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return ast.literal_eval(result.stdout.strip().splitlines()[-1])


def test_top_level_help_imports_no_command_module_and_no_numerics():
    loaded = _modules_after("from terrafollow.cli.main import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass")
    assert not any(loaded.values()), loaded        # not even numpy


@pytest.mark.parametrize("command", list(COMMANDS))
def test_command_help_imports_no_heavy_library(command):
    loaded = _modules_after(f"from terrafollow.cli.main import main\ntry:\n    main([{command!r}, '--help'])\n"
                            "except SystemExit:\n    pass")
    assert not any(loaded[h] for h in HEAVY), {h: v for h, v in loaded.items() if v}


def test_command_table_matches_the_command_modules():
    """cli/main.py's static table lists every command module, with the help the module registers."""
    import pkgutil

    import terrafollow.cli

    modules = {m.name for m in pkgutil.iter_modules(terrafollow.cli.__path__)
               if not m.name.startswith("_") and m.name not in ("main", "common")}
    assert {c.replace("-", "_") for c in COMMANDS} == modules, "add the new command module to COMMANDS in cli/main.py"
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    registered = {a.dest: a.help for a in sub._choices_actions}
    assert registered == COMMANDS
