"""Command-line input handling: repeated path options, and --help without the heavy libraries."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest
from conftest import shared_file

from terrafollow.cli.main import build_parser, main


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
