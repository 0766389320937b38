site_name: reachsafe
site_description: Safe environments and controllers for systems with unknown dynamics (SPEC on Hamilton-Jacobi reachability)
docs_dir: docs
strict: true

theme:
  name: material
  font: false            # no web fonts: the site works offline
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    primary: indigo

hooks:
  - docs/hooks.py

exclude_docs: |
  hooks.py
  render.py
  griffe_flax.py
  __pycache__/
  results/**/checkpoint/
  results/**/frames/
  results/**/*.npz
  results/**/*.jsonl
  results/**/report.html

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/griffe_flax.py:FlaxDataclasses
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 3
            members_order: source
            show_signature_annotations: false
            separate_signature: true
            merge_init_into_class: true
            filters: ["!^_"]

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Tutorials:
      - The quadrotor, step by step: tutorials/quadrotor.md
      - Your own system: tutorials/own-system.md
      - Identification from your own logs: tutorials/identification.md
      - Falsification: tutorials/falsification.md
      - Safe sets in 3-D by decomposition: tutorials/decomposition.md
      - Long runs on Dask: tutorials/long-runs.md
  - Case studies:
      - Quadrotor (Section 7.1): cases/quadrotor.md
      - Running example (Sections 4 and 6): cases/running-example.md
      - Lane keeping with a camera (Section 7.2): cases/lane-keeping.md
      - Flight logs and real flights: cases/flight-logs.md
      - Recording protocols nobody tuned on: cases/protocols.md
      - The whole loop against RotorPy: cases/rotorpy-loop.md
      - SPEC in 3-D, RotorPy in a room: cases/quadrotor-3d.md
      - A car of your own: cases/car-example.md
  - Identification: identification.md
  - Bad input: bad-input.md
  - Reference:
      - Command line: reference/cli.md
      - Python API: reference/api.md
  - Benchmarks: benchmarks.md
  - Changelog: changelog.md
