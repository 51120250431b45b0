"""The manual builds with MkDocs with warnings as errors (mkdocs.yml: strict), offline."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_manual_builds_with_warnings_as_errors(tmp_path):
    out = tmp_path / "site"
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "WARNING" not in proc.stderr, proc.stderr
    for page in ("index", "getting-started", "concepts", "commands", "logics", "results", "architecture"):
        assert (out / page / "index.html").is_file() or (out / f"{page}.html").is_file(), page
    assert not list(out.rglob("*.jsonl"))  # the runs stay out of the site
    shutil.rmtree(out)
