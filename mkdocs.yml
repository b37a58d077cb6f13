site_name: cei-sumo
site_description: The Communication-Enabled Interaction (CEI) model of human highway merging, driving vehicles in SUMO
docs_dir: docs
exclude_docs: |
  hooks/
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

hooks:
  - docs/hooks/cli_reference.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 3
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.details

nav:
  - Home: index.md
  - Getting started:
      - Install: getting-started/install.md
      - The first run: getting-started/first-run.md
      - Watching a run: getting-started/watching.md
  - Guides:
      - Your own SUMO scenario: guides/own-scenario.md
      - Networks and merge areas: guides/networks.md
      - The plugin in your own loop: guides/plugin.md
      - Traffic studies as batches: guides/traffic-studies.md
      - The paper's experiment and its report: guides/paper-experiment.md
      - Comparing with LC2013 and SL2015: guides/baselines.md
      - Dask clusters: guides/dask.md
      - Replays and recordings: guides/replays.md
  - The model: model.md
  - Reference:
      - Command line: reference/cli.md
      - Scenario files: reference/scenario-format.md
      - Outputs (summary, trace): reference/outputs.md
      - Python API: reference/api.md
  - Performance and validation: performance.md
  - Architecture: architecture.md
  - Contributing to the docs: contributing.md
