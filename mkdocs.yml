# The documentation site: `make docs` (or `mkdocs build --strict`); tests/test_docs.py builds it too.
site_name: demogen-gym
site_description: DemoGen (Xue et al., 2025) as Gymnasium environments plus a data-generation layer
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy

exclude_docs: |
  _gen/

hooks:
  - docs/_gen/repo_pages.py

plugins:
  - search
  - gen-files:
      scripts:
        - docs/_gen/api_pages.py
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            extensions:
              - docs/_gen/griffe_sphinx_roles.py:SphinxRoles
            show_source: false
            show_root_heading: false
            show_root_toc_entry: false
            show_submodules: false
            members_order: source
            heading_level: 2
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

validation:
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting_started.md
  - Environments: environments.md
  - Recording source demos: recording.md
  - Generation:
      - Generating and validating: generation.md
      - Config reference: generation_config.md
      - Design notes: design_notes.md
  - Extensions:
      - extensions/index.md
      - Orientation: extensions/orientation.md
      - Disturbance resistance (ADR): extensions/adr.md
      - Obstacles: extensions/obstacles.md
      - Bimanual: extensions/bimanual.md
      - Dexterous hand: extensions/dexterous.md
  - Training and evaluation: training.md
  - Interop: interop.md
  - Real robot: real_robot.md
  - Scale-out: scale_out.md
  - Benchmarks:
      - benchmarks.md
      - Results: repo/benchmarks/RESULTS.md
      - Validity notes: repo/benchmarks/validity_notes.md
  - Code layout: project_layout.md
  - API reference: api/index.md
