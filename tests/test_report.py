"""Published figures are generated from the result files (daa/report.py): the committed pages agree
with the committed files, and the check fails when they do not."""
from __future__ import annotations

import json
import shutil

import pytest

from daa import report as rp


def test_the_committed_pages_agree_with_the_committed_result_files():
    assert rp.report(check=True) == [], "run `daa report` and commit the pages it rewrites"
    text = rp.PAGES[0].read_text()
    assert rp.BEGIN.format(name="baselines") in text  # the README's headline table is generated


def test_the_check_fails_when_a_result_file_and_its_page_disagree(tmp_path):
    folder = tmp_path / "table"
    shutil.copytree(rp.RESULTS / "table-baselines", folder, ignore=shutil.ignore_patterns("runs.jsonl"))
    gens = {"baselines": rp.Generator(folder, rp.render_baselines)}
    page = tmp_path / "page.md"
    page.write_text("# a page\n\n" + rp.BEGIN.format(name="baselines") + "\nold\n" + rp.END.format(name="baselines")
                    + "\n\nafter\n")
    assert rp.report([page], check=True, generators=gens) == ["page.md: baselines"]  # stale: "old"
    assert rp.report([page], generators=gens) == ["page.md: baselines"]  # rewritten
    assert rp.report([page], check=True, generators=gens) == []
    assert page.read_text().startswith("# a page\n") and page.read_text().endswith("\n\nafter\n")
    # one run's AFD changed in the file: the page no longer agrees
    data = json.loads((folder / "table.json").read_text())
    data["runs"][0]["afd_m"] += 1.0e6
    (folder / "table.json").write_text(json.dumps(data))
    assert rp.report([page], check=True, generators=gens) == ["page.md: baselines"]


def test_a_missing_or_unknown_source_is_named(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(rp.BEGIN.format(name="nothing") + "\nx\n" + rp.END.format(name="nothing") + "\n")
    with pytest.raises(rp.ReportError, match="'nothing'"):
        rp.report([page], check=True)
    gens = {"baselines": rp.Generator(tmp_path / "absent", rp.render_baselines)}
    page.write_text(rp.BEGIN.format(name="baselines") + "\nx\n" + rp.END.format(name="baselines") + "\n")
    with pytest.raises(rp.ReportError, match="absent/table.json: no such file"):
        rp.report([page], check=True, generators=gens)
