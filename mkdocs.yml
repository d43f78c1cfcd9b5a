# The documentation site: `mkdocs build --strict` (CI), `mkdocs serve` to read it locally.
# Requirements: the `docs` extra of pyproject.toml.
site_name: workbench
site_description: A CasADi design-and-tuning workbench for the NTSM-DSC quadrotor controller of Niu et al. 2021
docs_dir: docs
site_dir: site
exclude_docs: |
  hooks/

nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - Reference:
      - Study files: study-files.md
      - Commands: cli.md
      - Output files: outputs.md
      - Python API: api.md
      - Controller plug-ins: plugins.md
      - Requirements: requirements.md
      - Flight conditions: flight-conditions.md
      - Sensitivities: sensitivities.md
      - Tuning: tuning.md
      - Certification: certification.md
      - C export: export.md
  - Background:
      - Numerics: numerics.md
      - Performance: performance.md
      - Paper readings: paper-readings.md
      - Core design: core.md
  - Development: development.md

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow

hooks:
  - docs/hooks/cli.py

extra_css:
  - stylesheets/extra.css

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_root_heading: false
            show_root_toc_entry: false
            show_source: false
            members_order: source
            filters: ["!^_"]
            separate_signature: true
            show_signature_annotations: true
            merge_init_into_class: true
            heading_level: 2
