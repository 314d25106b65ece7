site_name: shev-dash
site_description: Real-time testing of series-hybrid (SHEV) energy-management strategies
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  font: false          # no Google Fonts: the site builds and reads offline
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
nav:
  - Home: index.md
  - Install: install.md
  - Tutorial: tutorial.md
  - User guide:
      - The dashboard and the API: use.md
      - The instrument panel: instruments.md
      - Batch runs and comparisons: batch.md
      - Sweeps and calibrations: studies.md
      - Reports: reports.md
      - Logs: logs.md
      - Access and tokens: access.md
      - The board and real-time priority: board.md
      - Hardware in the loop: hil.md
      - The optimum: optimum.md
  - The model: model.md
  - Cycles: cycles.md
  - Measured figures: figures.md
  - Layout: layout.md
