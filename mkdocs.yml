site_name: cbc_cli
site_description: Control-based continuation experiment runner — a simulated CBC rig, S-curves in HDF5, GP manifolds, FRCs, arclength CBC and phase-locked loops
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
hooks:
  - tools/mkdocs_hooks.py
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts:
      - CBC and the strategies: concepts/strategies.md
      - The simulated rig: concepts/rig.md
      - Response manifold and FRCs: concepts/manifold.md
      - Harmonic-balance reference: concepts/reference.md
  - Guides:
      - "Designing the test: cbc tune": tune.md
      - Running on a real rig: real-rig.md
      - Running on a helic-daq rig: helic.md
      - "The model from the data: cbc identify": identify.md
      - Stability from data: stability.md
      - Folds and the cusp: folds.md
      - Modal interactions and isolas: isolas.md
      - Secondary resonances: secondary.md
      - Watching a campaign: view.md
      - Batches, clusters, interruptions: batches.md
      - Reproducing the paper: paper.md
      - Gallery: gallery.md
  - Commands: []
  - Reference:
      - Config: reference/config.md
      - Results file: reference/results.md
      - JSON documents: reference/json.md
      - Python API: api.md
  - Speed: speed.md
  - Development: development.md
