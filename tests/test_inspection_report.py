"""The inspection report (core/cli/inspection_report.py): report.html made from a plan's folder
holds the folder's numbers, asks the network for nothing, and prints on A4 in Chromium."""

import html.parser
import json
import re
import shutil

import pytest

from core.cli import inspection_report
from core import settings
from core.errors import InputError
from core.cli.inspection_report import TABLE1, inspection_html, write_inspection_report
from core.cli.report import plan_report
from core.model.samples import resolve_part
from tests.browser import SHOTS, browser_page, image_spread
from core.settings import Settings

# small plans of the pillar, as `python -m core plan pillar --set ...` writes them: one setup
# to its stop (V0's scan and g_k's step), and two setups of V0's scans alone (the layout of
# setup-1/ and setup-2/ beside the whole part's files; 8 s rather than 21 s to their stop)
PLANS = {"one setup": ["tc.resolution_px=160x128"],
         "two setups": ["tc.resolution_px=160x128", "cell.setups=2", "loop.max_iter=0"]}
A4_PT = (595.3, 841.9)


@pytest.fixture(scope="module")
def plans(tmp_path_factory):
    """Each plan of PLANS written into a folder with its report.html: name -> (folder, page)."""
    out = {}
    for name, assignments in PLANS.items():
        folder = tmp_path_factory.mktemp("inspection") / "pillar"
        values = settings.parse_assignments(assignments)
        part, world = resolve_part("pillar", None, Settings.of(values))
        plan_report(part, world, values, seed=0, out=folder)
        path = write_inspection_report(folder)
        assert path == folder / "report.html"
        out[name] = folder, path.read_text(encoding="utf-8")
    return out


class Tables(html.parser.HTMLParser):
    """Every table with an id on a page: id -> rows of cell texts (the header row first)."""

    def __init__(self, page: str):
        super().__init__()
        self.tables, self.depth, self.current, self.cell = {}, 0, None, None
        self.feed(page)

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.depth += 1
            if self.depth == 1:
                self.current = dict(attrs).get("id")
                if self.current:
                    self.tables[self.current] = []
        elif self.depth == 1 and self.current and tag == "tr":
            self.tables[self.current].append([])
        elif self.depth == 1 and self.current and tag in ("td", "th"):
            self.cell = []

    def handle_endtag(self, tag):
        if tag == "table":
            self.depth -= 1
        elif self.depth == 1 and self.current and tag in ("td", "th") and self.cell is not None:
            self.tables[self.current][-1].append("".join(self.cell).strip())
            self.cell = None

    def handle_data(self, data):
        if self.cell is not None:
            self.cell.append(data)


def number(text: str) -> float | None:
    text = text.replace(",", "").replace("≈", "").replace("%", "").strip()
    return None if text in ("—", "") else float(text)


def csv_rows(path) -> list[dict]:
    lines = path.read_text().splitlines()
    return [dict(zip(lines[0].split(","), line.split(","))) for line in lines[1:]]


@pytest.mark.parametrize("name", list(PLANS))
def test_table1_in_the_report_is_table1_csv(plans, name):
    folder, page = plans[name]
    head, *rows = Tables(page).tables["table1"]
    labels = {label: column for column, label, _ in TABLE1}
    expected = csv_rows(folder / "table1.csv")
    assert len(rows) == len(expected) == 2  # k = 0 and g_k's step, or each setup's k = 0
    assert {"k", "σ model (mm)", "time (s)", "points", "Q"} <= set(head)  # the paper's columns
    for shown, row in zip(rows, expected):
        for label, text in zip(head, shown):
            value = row[labels[label]]
            assert number(text) == (None if value == "" else pytest.approx(float(value),
                                                                           rel=1e-9)), label
    if name == "two setups":  # both setups' rows, each with its setup
        assert [r[head.index("setup")] for r in rows] == ["1", "2"]
    else:
        assert [r[head.index("k")] for r in rows] == ["0", "1"]


@pytest.mark.parametrize("name, tag", [("one setup", "map"), ("two setups", "map"),
                                       ("two setups", "setup-1"), ("two setups", "setup-2")])
def test_decision_shares_and_map_statistics_are_report_json_s(plans, name, tag):
    folder, page = plans[name]
    report = json.loads((folder / ("" if tag == "map" else tag) / "report.json").read_text())
    decision = report["error_map"]["decision"]
    (table,) = re.findall(rf'<table id="{tag}-decision">.*?</table>', page, re.S)
    shares = dict(zip(["conforming", "not_proven", "nonconforming"],
                      map(float, re.findall(r'data-share="([^"]+)"', table))))
    assert shares == {k: decision[k] for k in shares} and len(shares) == 3
    rows = Tables(page).tables[f"{tag}-decision"][1:]
    for row, key in zip(rows, shares):  # shown as percentages of the same numbers
        assert number(row[2]) == pytest.approx(100 * decision[key], abs=0.005)
        assert number(row[3]) == round(decision[key] * report["error_map"]["points"])
    facts = dict(Tables(page).tables[f"{tag}-statistics"])
    assert number(facts["points"]) == report["error_map"]["points"]
    assert facts["RMS"] == f"{report['error_map']['rms_mm']:.4f} mm"


@pytest.mark.parametrize("name", list(PLANS))
def test_the_views_program_patches_budget_and_unmeasured_are_the_folder_s(plans, name):
    folder, page = plans[name]
    report = json.loads((folder / "report.json").read_text())
    tables = Tables(page).tables
    assert len(tables["viewpoints"]) - 1 == len(csv_rows(folder / "viewpoints.csv")) == len(
        report["viewpoints"])
    program = {row[0]: row[1:] for row in tables["program"]}
    setups = ["setup-1", "setup-2"] if name == "two setups" else [""]
    # a column per setup, each that setup's own program
    assert program[""] == ([s.replace("-", " ") for s in setups] if setups[0] else ["program"])
    for n, setup in enumerate(setups):
        block = json.loads((folder / setup / "report.json").read_text())["program"]
        assert number(program["moves free"][n]) == block["moves_free"]
        assert number(program["joint travel (°)"][n]) == pytest.approx(
            block["joint_travel_deg"], abs=0.05)
        assert number(program["targets"][n]) == len(csv_rows(folder / setup / "program.csv"))
    tag = setups[-1] or "map"  # the per-patch statistics and the budget: each setup's own
    e = json.loads((folder / setups[-1] / "report.json").read_text())["error_map"]
    assert [number(r[1]) for r in tables[f"{tag}-regions"][1:]] == [
        r["points"] for r in e["regions"]]
    assert [r[-1] for r in tables[f"{tag}-regions"][1:]] == [r["verdict"] for r in e["regions"]]
    budget = {row[0]: number(row[2]) for row in tables[f"{tag}-budget"][1:]}
    parts = e["uncertainty"]
    assert budget == pytest.approx({**parts["parts_rms_mm"], "u": parts["rms_u_mm"]}, abs=5e-5)
    unmeasured = {row[0]: number(row[1]) for row in tables["unmeasured"][1:]}
    for why, reason in report["unmeasured"]["reasons"].items():
        assert unmeasured[why.replace("_", " ")] == pytest.approx(reason["area_mm2"], abs=0.05)


def test_the_page_says_its_units_sign_convention_version_and_every_setting(plans):
    folder, page = plans["two setups"]
    assert "positive where the measured surface lies outside the nominal along its outward " \
           "normal" in page
    assert "Lengths in mm, angles in degrees, times in s" in page
    assert re.search(r"software (git \S+|code fingerprint \w+)", page)
    settings_shown = {row[0] for row in Tables(page).tables["all-settings"][1:]}
    assert settings_shown == set(settings.declarations())
    given = {row[0]: row[1] for row in Tables(page).tables["settings"][1:]}
    assert given == json.loads((folder / "report.json").read_text())["settings"]
    assert page.count('<svg class="chart"') == 4  # Fig 11 and the three maps' histograms
    assert page.count('src="data:image/png;base64,') == 3  # the fused map and each setup's


def test_the_page_asks_the_network_for_nothing_and_is_small(plans):
    for _, page in plans.values():
        assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", page, re.I)
        assert not re.search(r"""url\(\s*["']?\s*(https?:)?//|@import""", page, re.I)
        assert not re.search(r"<(script|link|iframe|object|embed)\b", page, re.I)
        assert "plotly" not in page.lower()
        assert len(page.encode()) < 5_000_000


def test_cycle_time_is_shown_when_the_report_has_one_and_left_out_when_not(plans, tmp_path):
    folder, _ = plans["one setup"]
    for name in ("report.json", "table1.csv", "viewpoints.csv", "program.csv"):
        shutil.copy(folder / name, tmp_path / name)
    report = json.loads((tmp_path / "report.json").read_text())
    report["cycle_time_s"] = report["program"]["cycle_time_s"] = 123.456
    (tmp_path / "report.json").write_text(json.dumps(report))
    program = dict((row[0], row[1:]) for row in Tables(inspection_html(tmp_path)).tables[
        "program"])
    assert program["cycle time (s)"] == ["123.5"]
    del report["cycle_time_s"], report["program"]["cycle_time_s"]
    (tmp_path / "report.json").write_text(json.dumps(report))
    page = inspection_html(tmp_path)  # no PNG, no cycle time: still a report
    assert "cycle time (s)" not in dict(Tables(page).tables["program"])
    assert "cycle time</div>" not in page and "error_map.png" not in page.split("<footer>")[0]


def test_a_folder_without_report_json_is_refused_with_what_to_do(tmp_path):
    with pytest.raises(InputError, match=r"holds no report\.json.*python -m core plan"):
        inspection_html(tmp_path)
    (tmp_path / "report.json").write_text("{not json")
    with pytest.raises(InputError, match="not JSON"):
        write_inspection_report(tmp_path)
    assert not (tmp_path / "report.html").exists()
    with pytest.raises(InputError, match="not a folder"):
        inspection_html(tmp_path / "nowhere")


def test_the_version_outside_git_is_the_code_fingerprint(monkeypatch, tmp_path):
    monkeypatch.setattr(inspection_report, "ROOT", tmp_path)  # a checkout with no .git
    assert inspection_report.software_version().startswith("code fingerprint ")


def test_chromium_shows_it_and_prints_it_on_a4(plans):
    folder, _ = plans["one setup"]
    SHOTS.mkdir(parents=True, exist_ok=True)
    with browser_page(width=1280, height=1024, webgl=False) as page:
        asked = []
        page.on("request", lambda request: asked.append(request.url))
        page.goto((folder / "report.html").as_uri())
        shot = page.screenshot(path=str(SHOTS / "inspection-report.png"), full_page=True)
        pdf = page.pdf(format="A4", print_background=True)
    assert asked == [(folder / "report.html").as_uri()]  # nothing else, from anywhere
    assert image_spread(shot) > 20.0  # text, tables and figures, not a blank page
    (SHOTS / "inspection-report.pdf").write_bytes(pdf)
    pages = re.findall(rb"/Type\s*/Page\b", pdf)
    assert 5 <= len(pages) <= 20, len(pages)
    boxes = {tuple(float(v) for v in box) for box in
             re.findall(rb"/MediaBox\s*\[\s*0\s+0\s+([\d.]+)\s+([\d.]+)\s*\]", pdf)}
    assert boxes and all(abs(w - A4_PT[0]) < 2 and abs(h - A4_PT[1]) < 2 for w, h in boxes)
