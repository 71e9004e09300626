"""``platoonmpc report --quick`` end to end (subprocess): index.html and claims.json, every
figure the page references present, nothing external, the exit code; ``--from`` reuses
the runs; a non-empty ``--out`` is refused before any work."""

import json
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

from .conftest import campaign_table, write_campaign

FIELDS = {"id", "figure", "claim", "paper", "measured", "unit", "threshold", "passed"}
TIMING = ("realtime-step", "qp-time-mean", "qp-time-critical")


def report(*args, cwd):
    return subprocess.run([sys.executable, "-m", "platoonmpc", "report", *args],
                          capture_output=True, text=True, cwd=cwd, timeout=600)


class Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs, self.tags = [], set()

    def handle_starttag(self, tag, attrs):
        self.tags.add(tag)
        self.refs += [v for k, v in attrs if k in ("src", "href") and v]


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    base = tmp_path_factory.mktemp("report")
    camp = write_campaign(base / "campaign", campaign_table())
    proc = report("--quick", "--out", "rep", "--campaign", str(camp), "--json", "--quiet",
                  cwd=base)
    return base, proc


def test_quick_report_writes_page_and_claims(quick):
    base, proc = quick
    assert proc.returncode in (0, 1), proc.stderr
    doc = json.loads(proc.stdout)
    assert doc == json.loads((base / "rep" / "claims.json").read_text())
    assert proc.returncode == (0 if doc["all_passed"] else 1)
    assert doc["all_passed"] == all(c["passed"] for c in doc["claims"])
    assert doc["meta"]["quick"] is True
    for c in doc["claims"]:
        assert FIELDS <= set(c), c["id"]
        assert isinstance(c["passed"], bool) and c["paper"] and c["threshold"]
    ids = {c["id"] for c in doc["claims"]}
    assert {"fig2-spacing-decays", "fig2-string-stable", "fig3-lane-change-onset",
            "fig3-transient-bounded",
            "fig3-transient-decays", "fig4-gaps-above-safety", "fig5-collision-free",
            "fig5-overshoot-grows-to-rear", "acc-vs-plf-overshoot", *TIMING} <= ids
    for run in doc["meta"]["runs"].values():
        assert run["source"] == "run" and len(run["config_sha256"]) == 64
    assert {t["id"] for t in doc["ablations"]} == {"gp", "nmpc", "topology", "acc"}
    assert doc["campaign"]["ok"] == 24 and len(doc["campaign"]["figures"]) == 2


def test_every_referenced_file_exists_and_nothing_is_external(quick):
    base, _ = quick
    page = base / "rep" / "index.html"
    html = page.read_text()
    parser = Refs()
    parser.feed(html)
    files = [r for r in parser.refs if not r.startswith("#")]
    assert len(files) >= 20
    for ref in files:
        assert "://" not in ref and not ref.startswith("/"), ref
        assert (page.parent / ref).is_file(), ref
    assert "script" not in parser.tags and "link" not in parser.tags
    anchors = [r[1:] for r in parser.refs if r.startswith("#")]
    for a in anchors:
        assert f"id='{a}'" in html, a
    assert "QUICK REPORT" in html
    for name in ("campaign_min_gap.png", "campaign_regimes.png"):
        assert f"figures/{name}" in files
    assert (base / "rep" / "runs" / "plf-speed-change" / "config.json").is_file()


def test_from_reads_the_runs_and_measures_the_same(quick):
    base, proc = quick
    first = json.loads(proc.stdout)
    again = report("--quick", "--out", "rep2", "--from", "rep/runs", "--json", "--quiet",
                   cwd=base)
    assert again.returncode in (0, 1), again.stderr
    doc = json.loads(again.stdout)
    for run in doc["meta"]["runs"].values():
        assert run["source"] != "run"
    for key in doc["meta"]["runs"]:   # copied: the report keeps the runs it shows
        assert (base / "rep2" / "runs" / key / "timeseries.csv").is_file()
    measured = {c["id"]: c["measured"] for c in first["claims"]}
    for c in doc["claims"]:   # the run folders hold the series at full precision
        assert c["measured"] == pytest.approx(measured[c["id"]], rel=1e-9), c["id"]
    assert doc["campaign"] is None and "No campaign in this report" in \
        (base / "rep2" / "index.html").read_text()


def test_non_empty_out_is_refused_before_any_work(quick, tmp_path):
    base, _ = quick
    proc = report("--out", "rep", cwd=base)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--out rep" in lines[0] and "--force" in lines[0]
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.txt").write_text("keep")
    proc = report("--out", "other", "--force", cwd=tmp_path)
    assert proc.returncode == 2 and "not a report folder" in proc.stderr
    assert (tmp_path / "other" / "x.txt").read_text() == "keep"
    proc = report("--out", "new", "--from", "missing", cwd=tmp_path)
    assert proc.returncode == 2 and "--from missing" in proc.stderr
    assert not (tmp_path / "new").exists()
