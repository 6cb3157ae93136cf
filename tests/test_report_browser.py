"""The Mulhacén report in a real browser (headless Chromium): every figure drew, nothing was fetched,
and the AGL plot's hover shows the log's own values.

The report is the one ``simulate`` writes for the shared Mulhacén scenario (two SRTM tiles,
``mulhacen_mountain.kml``). A screenshot is judged region by region: a figure drew when its plot
area has the spread of pixel values of drawn lines and relief, against the empty page margin.
"""

from __future__ import annotations

import io
import re
from html.parser import HTMLParser

import numpy as np
import pytest
from PIL import Image

from terrafollow.cli.main import main
from terrafollow.report.browser import render
from terrafollow.sim.log import FlightLog

from conftest import shared_file

pytestmark = [pytest.mark.shared_data, pytest.mark.slow]

FIGURES = ("fig-map", "fig-profile", "fig-agl-error", "fig-speed")

# where each figure's plot area is, and three hover labels of the AGL-error plot (10 %, 50 %, 90 % along it)
PROBE = """(async function () {
  var main = document.querySelector('main section').getBoundingClientRect();
  var out = {figures: {}, hovers: [], page_left: main.left, body_top: document.querySelector('header').getBoundingClientRect().bottom + window.scrollY};
  document.querySelectorAll('div.figure').forEach(function (div) {
    var areas = Array.from(div.querySelectorAll('.nsewdrag')).map(function (e) {
      var r = e.getBoundingClientRect();
      return [r.left + window.scrollX, r.top + window.scrollY, r.width, r.height];
    });
    out.figures[div.id] = {areas: areas, traces: div.querySelectorAll('.trace').length,
                           images: div.querySelectorAll('.imagelayer image').length};
  });
  var gd = document.getElementById('fig-agl-error');
  var n = gd._fullData[0].x.length;
  for (const f of [0.1, 0.5, 0.9]) {
    var k = Math.floor(f * (n - 1));
    await new Promise(function (done) { setTimeout(done, 150); });  // plotly ignores hovers in quick succession
    Plotly.Fx.hover(gd, [{curveNumber: 0, pointNumber: k}]);
    var label = Array.from(gd.querySelectorAll('.hoverlayer .hovertext')).map(function (e) { return e.textContent; });
    out.hovers.push({point: k, label: label.join(' | ')});
  }
  Plotly.Fx.unhover(gd);
  return out;
})()"""


@pytest.fixture(scope="module")
def mulhacen_report(tmp_path_factory):
    dem = [str(shared_file("dem", "N37W004.hgt")), str(shared_file("dem", "N36W004.hgt"))]
    mission = str(shared_file("missions", "mulhacen_mountain.kml"))
    out = tmp_path_factory.mktemp("mulhacen")
    assert main(["simulate", "--dem", *dem, "--mission", mission, "--agl", "40", "--no-figures", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def rendered(mulhacen_report, chromium):
    return render(mulhacen_report / "report.html", width=1400, expression=PROBE, chromium=chromium)


def _grey(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)


def test_the_map_and_every_plot_drew(rendered):
    grey = _grey(rendered.png)
    s = rendered.scale
    info = rendered.value["figures"]
    assert set(info) == set(FIGURES)
    margin = grey[int((rendered.value["body_top"] + 2) * s):, :int((rendered.value["page_left"] - 2) * s)]
    assert margin.size > 10_000 and margin.std() < 1.0  # the page margin, beside every section, is blank
    for fig_id in FIGURES:
        assert info[fig_id]["areas"], f"{fig_id}: no plot area drawn"
        assert info[fig_id]["traces"] >= 3, f"{fig_id}: {info[fig_id]['traces']} traces"
        for left, top, width, height in info[fig_id]["areas"]:
            region = grey[int(top * s):int((top + height) * s), int(left * s):int((left + width) * s)]
            assert region.size > 10_000, f"{fig_id}: plot area {width}x{height} px"
            inked = np.mean(region < 235)  # share of pixels darker than the white plot background
            assert region.std() > 8.0 and inked > 0.01, f"{fig_id}: plot area blank (std {region.std():.1f}, {inked:.3f} inked)"
    assert info["fig-map"]["images"] == 1  # the hillshade
    left, top, width, height = info["fig-map"]["areas"][0]
    relief = grey[int(top * s):int((top + height) * s), int(left * s):int((left + width) * s)]
    assert np.mean(relief < 235) > 0.5  # shaded relief fills the map, not just the track


def test_the_page_requests_nothing_but_itself(rendered, mulhacen_report):
    page = (mulhacen_report / "report.html").resolve().as_uri()
    assert rendered.requests[0] == page
    others = [u for u in rendered.requests[1:] if not u.startswith("data:")]
    assert others == []


def test_the_html_references_no_external_resource(mulhacen_report):
    class Refs(HTMLParser):
        def __init__(self) -> None:
            super().__init__()
            self.refs: list[tuple[str, str, str]] = []

        def handle_starttag(self, tag, attrs):
            for name, value in attrs:
                if name in ("src", "href", "srcset", "data", "poster", "action") and value is not None:
                    self.refs.append((tag, name, value))

    text = (mulhacen_report / "report.html").read_text()
    parser = Refs()
    parser.feed(text)
    assert [r for r in parser.refs if not (r[2].startswith("#") or r[2].startswith("data:"))] == []
    assert text.count("<script") == text.count("</script>")
    assert len(re.findall(r"plotly\.js v\d+\.\d+\.\d+", text)) == 1  # plotly.js inlined once, not per figure
    assert not re.search(r"url\(\s*['\"]?https?:", text.split("<script>")[0])  # the stylesheet loads no font or image


def test_hover_on_the_agl_plot_shows_the_logs_values(rendered, mulhacen_report):
    log = FlightLog.read_csv(mulhacen_report / "log.csv")
    hovers = rendered.value["hovers"]
    assert len(hovers) == 3 and len({h["point"] for h in hovers}) == 3
    pattern = re.compile(r"AGL (-?\d+\.\d\d) m \(error ([+-]\d+\.\d\d) m\).*ground (-?\d+\.\d) m, altitude (-?\d+\.\d) m"
                         r".*row (\d+), t (\d+\.\d) s")
    rows = set()
    for h in hovers:
        m = pattern.search(h["label"])
        assert m, h["label"]
        agl, err, ground, alt, row, t = m.groups()
        k = int(row)
        rows.add(k)
        assert agl == f"{log.agl_m[k]:.2f}"
        assert err == f"{log.agl_m[k] - 40.0:+.2f}"
        assert ground == f"{log.ground_m[k]:.1f}"
        assert alt == f"{log.alt_m[k]:.1f}"
        assert t == f"{log.t_s[k]:.1f}"
    assert len(rows) == 3

