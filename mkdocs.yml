# The documentation site: `mkdocs build --strict` (tests/test_docs.py) or `mkdocs serve`.
# Needs the `docs` extra (pip install -e ".[docs]"). docs/cli.md is generated:
# `python docs/cli_reference.py` after changing a command.
site_name: fbtrack
site_description: >-
  3D trajectories, velocities, terminal velocity and combustion phases of burning firebrands in a
  vertical wind tunnel, from three synchronised videos, with honest uncertainty.
docs_dir: docs
theme:
  name: mkdocs
  navigation_depth: 3
nav:
  - Home: index.md
  - Walk-through (notebook): walkthrough.md
  - Conventions: conventions.md
  - The experiment file: experiment-file.md
  - File formats: formats.md
  - Calibration: calibration.md
  - Synchronisation and phases: sync-and-phase.md
  - "Detection: the body, not its plume": detection.md
  - The twin's appearance models: twin.md
  - Estimation: estimation.md
  - Your own tunnel: own-tunnel.md
  - Campaigns: campaigns.md
  - Transport models and spotting: transport.md
  - Command line: cli.md
  - Python API: api.md
# Broken links and anchors are warnings, which --strict turns into a failed build. A page missing
# from nav is still built (reported at INFO level): add it above.
validation:
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
exclude_docs: |
  *.py
hooks:
  - docs/mkdocs_hooks.py
markdown_extensions:
  - toc:
      permalink: true
  - admonition
  - tables
  - fenced_code
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            members_order: source
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            heading_level: 3
