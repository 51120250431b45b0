# The manual: `mkdocs build --strict` (tests/test_docs.py, CI) or `mkdocs serve`. Offline: no CDN, no
# web fonts (theme.font false), the search index built locally, pages readable from file:// (offline).
site_name: daa-mpc
site_description: Detect-and-avoid logics for unmanned aircraft, judged on the same encounters
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  font: false
  features:
    - navigation.sections
plugins:
  - search
  - offline
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
# The result folders' data (runs, tables as JSON/CSV/LaTeX) stay out of the site; their READMEs and
# Markdown tables are pages of it, outside the navigation.
exclude_docs: |
  results/**/*.jsonl
  results/**/*.json
  results/**/*.csv
  results/**/*.tex
  results/**/*.npz
not_in_nav: |
  results/**
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Commands: commands.md
  - Scenario files: scenarios.md
  - Logics: logics.md
  - The MPC: mpc.md
  - Traffic experiments: traffic.md
  - Distributed runs: distributed.md
  - Security: security.md
  - Flying an autopilot: autopilot.md
  - Recording and review: recording.md
  - Results: results.md
  - Benchmarks: benchmarks.md
  - Architecture: architecture.md
  - Contributing: contributing.md
