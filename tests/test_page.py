"""The batch as a page (results/index.html): static, self-contained, every link resolves; opened
in a real headless browser where one is installed (Debian's chromium)."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest
from conftest import synthetic_runs

from dea_ic_cli.batch import Row
from dea_ic_cli.identity import content_sha256
from dea_ic_cli.io.figures import design_figures, simulation_figures
from dea_ic_cli.io.hdf5 import read_design, read_traces, write_design, write_traces
from dea_ic_cli.io.page import batch_page

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run")
BROWSER_TIMEOUT_S = 120


class _Links(HTMLParser):
    """Every href and src of a page, and whether it has a script or an external asset."""

    def __init__(self):
        super().__init__()
        self.links: list[str] = []
        self.tags: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        for k, v in attrs:
            if k in ("href", "src") and v is not None:
                self.links.append(v)


@pytest.fixture(scope="module")
def page(designed, tmp_path_factory):
    """results/ with one experiment (design, traces, figures, manifest) and one failed spec."""
    out = tmp_path_factory.mktemp("page") / "results"
    ls, d, ident = designed
    exp = out / "lin"
    dpath = write_design(exp / "design.h5", ls, ident, d)
    traces, metrics = synthetic_runs()
    tpath = write_traces(exp / "traces.h5", ls, ident, d, content_sha256(d), traces, metrics)
    df, tf = read_design(dpath), read_traces(tpath)
    design_figures(df.design, df.name, exp / "figures")
    simulation_figures(tf.design, tf.runs, tf.metrics, tf.name, exp / "figures")
    (exp / "manifest.json").write_text("{}\n")
    (out / "summary.md").write_text("| spec |\n")
    (out / "summary.csv").write_text("spec\n")
    rows = [Row(spec="lin", design="designed", gamma=6.0, worst_lmi_margin=0.014, rms_e_i_ideal_mm=0.012,
                rms_e_i_rig_mm=0.038, settling_rig_s=math.inf, unsettled_rig="1/3", rest_offset_rig_mm=0.0031,
                sensing_rms_mm=0.008,
                peak_v_kV=2.2, steps="design+simulate+report", wall_s=3.0,
                warnings="rig: 1/3 steps never settled; rig: saturated 20%"),
            Row(spec="broken", steps="up to date", error="[exit 2] specs/broken.yaml: profile.kind: 'spring' is not "
                                                          "one of linear, softening, stiffening, msd")]
    html = batch_page(rows, out, "test")
    (out / "index.html").write_text(html)
    return out, html


def test_the_page_is_static_and_every_link_resolves(page):
    out, html = page
    p = _Links()
    p.feed(html)
    assert "script" not in p.tags and "link" not in p.tags  # inline CSS only, no script
    files = [u for u in p.links if not u.startswith("#")]
    assert not [u for u in files if "://" in u or u.startswith("//")]  # no external asset
    assert {"lin/design.h5", "lin/traces.h5", "lin/manifest.json", "summary.md", "summary.csv",
            "lin/figures/run_lin.png", "lin/figures/frequency.png"} <= set(files)
    missing = [u for u in files if not (out / u).is_file()]
    assert missing == []
    anchors = {u[1:] for u in p.links if u.startswith("#")}
    assert all(f'id="{a}"' in html for a in anchors - {"broken"})  # a failed spec has its row only


def test_the_page_marks_status_never_settled_and_saturated_runs_and_shows_the_margins(page):
    _, html = page
    assert '<tr class="fail">' in html and '<tr class="ok">' in html
    assert '<span class="mark never">rig: 1/3 steps never settled</span>' in html
    assert '<span class="mark">rig: saturated 20%</span>' in html
    for heading in ("continuous: slowest decay (1/s)", "sampled-data: slowest decay (1/s)",
                    "rig: slowest decay (1/s)", "rig: noise RMS of u / range"):
        assert f"<th>{heading}</th>" in html
    assert 'class="bad"' not in html  # the test design passes every check
    assert "profile.kind: &#x27;spring&#x27; is not one of" in html  # escaped


@pytest.mark.slow
def test_the_page_in_a_headless_browser(page, tmp_path):
    """Chromium loads the page from disk: the DOM it builds holds the tables, and every image has
    loaded (a probe page reads naturalWidth of each image through an iframe; file URLs are one
    origin with --allow-file-access-from-files).  Without a browser the test skips, except where
    DEA_IC_REQUIRE_BROWSER is set (.ci/run sets it after installing chromium): there it fails."""
    if not Path(CHROMIUM).exists():
        reason = f"no headless browser at {CHROMIUM} (Debian: apt-get install chromium)"
        if os.environ.get("DEA_IC_REQUIRE_BROWSER"):
            pytest.fail(f"{reason}, and DEA_IC_REQUIRE_BROWSER is set")
        pytest.skip(reason)
    out, _ = page
    probe = tmp_path / "probe.html"
    probe.write_text(f"""<!DOCTYPE html><html><body><div id="result">pending</div>
<iframe id="f" src="{(out / 'index.html').as_uri()}"></iframe>
<script>
document.getElementById("f").onload = function () {{
  var doc = this.contentDocument, imgs = doc.images, bad = [];
  var wait = function () {{
    for (var i = 0; i < imgs.length; i++) {{ if (!imgs[i].complete) {{ setTimeout(wait, 50); return; }} }}
    for (var i = 0; i < imgs.length; i++) {{ if (!imgs[i].naturalWidth) bad.push(imgs[i].getAttribute("src")); }}
    document.getElementById("result").textContent = "images " + imgs.length + " broken " + bad.length +
      " rows " + doc.querySelectorAll("tr").length + " " + bad.join(" ");
  }};
  for (var i = 0; i < imgs.length; i++) imgs[i].loading = "eager";
  wait();
}};
</script></body></html>""")
    res = subprocess.run([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}",
                          "--allow-file-access-from-files", "--virtual-time-budget=20000", "--dump-dom",
                          probe.as_uri()], capture_output=True, text=True, timeout=BROWSER_TIMEOUT_S, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    assert '<div id="result">images 6 broken 0 rows' in res.stdout, res.stdout[-2000:]
    shutil.rmtree(tmp_path / "profile", ignore_errors=True)
