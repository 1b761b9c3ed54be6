"""The HTML robustness report (tlw.report.html, tlw.report.plots).

The study is a small synthetic one built here (first-order step responses, hand-set metrics),
so that these tests check the rendering, not the simulation; when ``tlw.report.study`` is
importable its real ``StudyResult`` holds the data, and the spec result comes from the real
``Specification.check`` when ``tlw.report.spec`` is importable (else a stand-in with the
attributes the report reads: ``passed``, ``table``, ``by_controller``).

The browser test renders the page in headless Chromium twice: once ``--screenshot`` (kept as
a test artifact in ``tmp_path`` and in ``$TLW_TEST_ARTIFACTS`` if set), once ``--dump-dom``
on a test copy of the page with a small inline script appended that, on the window's load
event, writes into the DOM how many images there are, how many decoded (``complete`` and
``naturalWidth > 0``), how many tables have rendered rows, and how many resources were
fetched over the network (the Resource Timing API; data: URIs are not listed). The report's
own Content-Security-Policy forbids scripts, so the test copy relaxes ``script-src`` only.
"""

from __future__ import annotations

import base64
import os
import re
import shutil
import subprocess
import types
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from tlw.plant.atomic import OutputExistsError
from tlw.plant.params import load_params, params_to_dict
from tlw.report import plots
from tlw.report.html import CSP, rank_controllers, render_report, write_report

try:                                   # prefer the real container when it exists
    from tlw.report.study import StudyResult as _Study
except ImportError:                    # report/study.py not written yet
    _Study = types.SimpleNamespace

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
EVIL = "<script>alert(1)</script>"
VOID = {"meta", "img", "br", "hr", "input", "link", "col", "wbr", "source", "area", "base"}
SCENARIOS = [("nominal", "nominal", 1.0), ("c0", "corner", 0.5), ("c1", "corner", 1.5),
             ("g0", "grid", 0.75), ("g1", "grid", 1.25), ("mc0", "montecarlo", 1.1)]


def _runs(names):
    rows = []
    for i, name in enumerate(names):
        for j, (sid, kind, mf) in enumerate(SCENARIOS):
            rows.append(dict(
                controller=name, scenario_id=sid, kind=kind, payload_kg=100.0 * (mf - 1.0),
                mass_factor=mf, external_force_N=0.0, supply_pressure_Pa=2.0e7,
                coulomb_friction_N=920.0, viscous_friction_N_s_per_m=1000.0, noise_scale=1.0,
                seed=j, abs_offset_m=1e-4 * (i + 1) * mf, overshoot_percent=2.0 * (i + 1) * mf,
                rise_time_s=0.1 * mf, settling_time_s=(np.nan if (i == 1 and sid == "c1")
                                                       else 0.3 * mf + 0.1 * i),
                iae_m_s=1e-3 * (1 + i) * mf, itae_m_s2=1e-4 * mf, control_energy_V2_s=5.0 * mf,
                saturation_time_s=0.0, diverged=(i == 2 and sid == "c1")))
    return pd.DataFrame(rows)


def _traces(names):
    t = np.linspace(0.0, 1.5, 301)
    r = np.where(t >= 0.2, 1.01, 1.0)
    out = {}
    for i, name in enumerate(names):
        out[name] = [(sid, t, 1.0 + 0.01 * (1 - np.exp(-np.clip(t - 0.2, 0, None) * 8 / mf))
                      * (t >= 0.2), r) for sid, kind, mf in SCENARIOS if kind != "grid"]
    return out


def make_study(names=("pi", "lqr", EVIL)):
    margins = {n: {"phase_margin_deg": 60.0 - 10 * i, "gain_margin_dB": 12.0 - i,
                   "crossover_frequency_rad_per_s": 8.0, "gain_margin_frequency_rad_per_s": 30.0,
                   "delay_margin_s": 0.1, "peak_sensitivity": 1.3 + 0.1 * i,
                   "bandwidth_rad_per_s": 12.0, "closed_loop_stable": True}
               for i, n in enumerate(names[:-1])}
    margins[names[-1]] = None
    settings = {"assumptions": f"Step of 10 mm at 0.2 s; {EVIL} survives escaping.",
                "seed": 1234, "n_montecarlo": 1, "controllers": list(names),
                "parameters": params_to_dict(load_params()),
                "versions": {"python": "3.11", "numpy": np.__version__, "tlw": "0.1.0"}}
    return _Study(runs=_runs(names), traces=_traces(names), margins=margins, settings=settings)


def make_spec(study, limit_iae=2.5e-3):
    """The real check when tlw.report.spec exists, else a stand-in with the same table."""
    try:
        from tlw.report.spec import Specification
    except ImportError:
        pass
    else:
        return Specification.from_toml({"limits": {"max_iae_m_s": limit_iae}}).check(study)
    runs = study.runs
    ok = (runs["iae_m_s"] <= limit_iae) & ~runs["diverged"]
    fails = [[] if o else (["max_iae_m_s"] + (["diverged"] if d else [])) for o, d in
             zip(ok, runs["diverged"])]
    table = pd.DataFrame({"controller": runs["controller"], "scenario_id": runs["scenario_id"],
                          "passed": ok, "failed_limits": [", ".join(f) for f in fails]})
    by = table.groupby("controller", sort=False)["passed"].all().reset_index()
    return types.SimpleNamespace(passed=bool(ok.all()), table=table, by_controller=by,
                                 limits={"max_iae_m_s": limit_iae})


class _Collector(HTMLParser):
    """Tags, attributes and text of a page, checking that every element is closed in order."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack, self.errors, self.tags, self.text = [], [], [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1:] or 'nothing'}")
        else:
            self.stack.pop()

    def handle_data(self, data):
        self.text.append(data)


def parse(text):
    p = _Collector()
    p.feed(text)
    p.close()
    return p


@pytest.fixture(scope="module")
def study():
    return make_study()


@pytest.fixture(scope="module")
def page(study):
    return render_report(study, make_spec(study))


def test_page_parses_with_every_element_closed_and_all_sections(page):
    p = parse(page)
    assert p.errors == [] and p.stack == []
    ids = {a.get("id") for _, a in p.tags}
    assert {"ranking", "plots", "specification", "margins", "appendix", "ranking-table",
            "spec-table", "margins-table", "verdict"} <= ids
    assert sum(t == "table" for t, _ in p.tags) >= 4       # ranking, spec, margins, settings
    text = " ".join(p.text)
    assert "FAIL against the specification" in text and "max_iae_m_s" in text
    assert "l_ac_m" in text and "1234" in text and np.__version__ in text   # the appendix


def test_images_are_decodable_png_data_uris(page):
    imgs = [a for t, a in parse(page).tags if t == "img"]
    assert len(imgs) == 4                                   # ranking, steps, vs mass, margins
    for a in imgs:
        src = a["src"]
        assert src.startswith("data:image/png;base64,"), src[:40]
        data = base64.b64decode(src.split(",", 1)[1], validate=True)
        assert data[:8] == PNG_SIGNATURE and len(data) > 5000   # a drawn figure, not a stub
        assert a.get("alt")


def test_no_external_references(page):
    text = re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", page)   # base64 holds "//"
    assert not re.search(r"https?:|//[a-z0-9]|ftp:|file:", text, re.IGNORECASE)
    assert "url(" not in text and "@import" not in text
    tags = parse(page).tags
    assert not any(t in ("script", "link", "iframe", "object", "embed") for t, _ in tags)
    for _, a in tags:
        for key in ("src", "href"):
            assert key not in a or a[key].startswith(("data:image/png", "#")), a[key][:40]
    assert CSP in page


def test_strings_are_escaped(page, study):
    assert "<script>" not in page and "<script" not in page.lower()
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    assert EVIL in " ".join(parse(page).text)               # shown as text, not markup
    titled = render_report(study, None, title='A & B <"x">')
    assert "<title>A &amp; B &lt;&quot;x&quot;&gt;</title>" in titled


def test_ranking_score_diverged_last_then_worst_iae(study):
    spec = make_spec(study)
    rk = rank_controllers(study.runs, spec)
    # EVIL has a diverged run: last despite its IAE; pi (1 mm s per unit mass) beats lqr (2).
    assert list(rk["controller"]) == ["pi", "lqr", EVIL]
    assert list(rk["rank"]) == [1, 2, 3]
    assert rk.loc[0, "worst_iae_m_s"] == pytest.approx(1.5e-3, rel=1e-12)   # mass factor 1.5
    assert rk.loc[0, "nominal_iae_m_s"] == pytest.approx(1e-3, rel=1e-12)
    assert rk.loc[1, "worst_settling_time_s"] == np.inf      # lqr never settles in c1
    assert rk.loc[2, "n_diverged"] == 1
    assert list(rk["spec_passed"]) == [True, False, False]  # limit 2.5 mm s


@pytest.mark.parametrize("limit, word, css", [(1.0, "PASS", "pass"), (1e-4, "FAIL", "fail")])
def test_verdict_colour(study, limit, word, css):
    names = ("pi", "lqr")
    small = make_study(names)
    small.runs["diverged"] = False
    text = render_report(small, make_spec(small, limit))
    assert f'class="verdict {css}"' in text and f"{word} against" in text
    assert 'class="verdict none"' in render_report(small, None)


def test_write_report_is_atomic_and_refuses_overwrite(tmp_path, study):
    spec = make_spec(study)
    path = write_report(tmp_path / "r.html", study, spec)
    first = path.read_text("utf-8")
    with pytest.raises(OutputExistsError, match="exists; pass --force"):
        write_report(path, study, spec)
    write_report(path, study, None, force=True)
    assert path.read_text("utf-8") != first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.html"]   # no temporaries left


def test_plots_tolerate_empty_inputs(study):
    empty = study.runs.iloc[:0]
    for fig in (plots.plot_step_responses({}), plots.plot_metric_vs_mass(empty),
                plots.plot_margins({}), plots.plot_ranking(rank_controllers(empty)),
                plots.plot_margins({"mpc": None, "pi": {"phase_margin_deg": np.inf}})):
        assert isinstance(fig, Figure)
    fig = plots.plot_metric_vs_mass(study.runs)
    assert len([a for a in fig.axes if a.axison]) == len(plots.METRICS_VS_MASS)


# -- the real browser -----------------------------------------------------------------------

_PROBE = """<script>window.addEventListener("load", function () {
  var imgs = Array.from(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; });
  var tables = Array.from(document.querySelectorAll("table")).filter(function (t) {
    return t.rows.length > 1 && t.getBoundingClientRect().height > 0; });
  var net = performance.getEntriesByType("resource").filter(function (e) {
    return !e.name.startsWith("data:"); });
  var d = document.createElement("div");
  d.id = "probe";
  d.setAttribute("data-images", imgs.length);
  d.setAttribute("data-loaded", ok.length);
  d.setAttribute("data-widths", ok.map(function (i) { return i.naturalWidth; }).join(","));
  d.setAttribute("data-tables", tables.length);
  d.setAttribute("data-network", net.length);
  document.body.appendChild(d);
});</script>"""


def _chromium():
    for name in ("chromium", "chromium-browser"):
        if path := shutil.which(name):
            return path
    return "/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None


def _run_chromium(exe, tmp, url, *extra):
    args = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
            "--no-first-run", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--disable-dev-shm-usage", "--disable-breakpad",
            f"--user-data-dir={tmp / 'profile'}", "--window-size=1280,2000", *extra, url]
    env = dict(os.environ, HOME=str(tmp))
    # 120 s: a cold Chromium start on a busy 2-core CI machine takes several seconds.
    return subprocess.run(args, capture_output=True, text=True, timeout=120, env=env)


def test_report_renders_in_headless_chromium(tmp_path, page):
    exe = _chromium()
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("no chromium binary on CI: .ci/run must install Debian's 'chromium'")
        pytest.skip("no chromium binary (install Debian's 'chromium' package to run this)")
    report = tmp_path / "report.html"
    report.write_text(page, "utf-8")
    shot = tmp_path / "report.png"
    res = _run_chromium(exe, tmp_path, report.as_uri(), f"--screenshot={shot}")
    assert shot.exists(), f"no screenshot; chromium said: {res.stderr[-2000:]}"
    data = shot.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    if target := os.environ.get("TLW_TEST_ARTIFACTS"):
        Path(target).mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shot, Path(target) / "report_screenshot.png")
    from matplotlib.image import imread
    pixels = (imread(shot)[..., :3] * 255).round()
    assert pixels.shape[:2] == (2000, 1280)
    red = np.all(np.abs(pixels - [192, 57, 43]) <= 2, axis=-1)   # the FAIL banner #c0392b
    assert red.sum() > 5000, "the red FAIL banner is not visible in the screenshot"

    probe_page = page.replace("script-src 'none'", "script-src 'unsafe-inline'")
    probe_page = probe_page.replace("</body>", _PROBE + "</body>")
    probed = tmp_path / "probe.html"
    probed.write_text(probe_page, "utf-8")
    res = _run_chromium(exe, tmp_path, probed.as_uri(), "--dump-dom")
    m = re.search(r'<div id="probe"([^>]*)>', res.stdout)
    assert m, f"probe missing from the dumped DOM; chromium said: {res.stderr[-2000:]}"
    attrs = dict(re.findall(r'data-(\w+)="([^"]*)"', m.group(1)))
    assert attrs["images"] == "4" and attrs["loaded"] == "4", attrs          # none broken
    assert all(int(w) > 300 for w in attrs["widths"].split(",")), attrs
    assert int(attrs["tables"]) >= 4, attrs
    assert attrs["network"] == "0", attrs
    assert "FAIL against the specification" in res.stdout


def test_report_of_a_real_short_study(tmp_path):
    study_mod = pytest.importorskip("tlw.report.study")
    from tlw.design.runner import Scenario
    from tlw.report.scenarios import StudyDefinition
    definition = StudyDefinition(
        controllers=("pi", "lqr"), ranges={"mass_factor": (0.5, 2.0)},
        grid={"mass_factor": 3}, n_montecarlo=1, seed=3,
        scenario=Scenario(duration_s=1.5, step_m=0.01, step_time_s=0.2, noise=True, seed=0))
    study = study_mod.run_study(definition, n_workers=1, progress=False)
    text = render_report(study)
    p = parse(text)
    assert p.errors == [] and p.stack == []
    imgs = [a["src"] for t, a in p.tags if t == "img"]
    # The four study plots, then the loop views of each controller on the plant.
    assert len(imgs) == 4 + 2
    assert "pi on the plant" in text and "lqr on the plant" in text
    assert all(base64.b64decode(s.split(",", 1)[1])[:8] == PNG_SIGNATURE for s in imgs)
    rk = rank_controllers(study.runs)
    assert sorted(rk["controller"]) == ["lqr", "pi"]
    assert (rk["n_runs"] == len(study.runs) // 2).all()
