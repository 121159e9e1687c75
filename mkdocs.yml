site_name: vertexflow
site_description: Vertex-model simulations of epithelial tissues that flow and yield.
repo_name: vertexflow
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - The model and the step: model.md
  - Conventions and initial tissues: conventions.md
  - Convergence in dt and l_T1: convergence.md
  - Sweeps: sweeps.md
  - Reproducing the study: study.md
  - The quasistatic limit: quasistatic.md
  - Uniform shear: shear.md
  - An example report: quick-report/index.md
  - Analysis: analysis.md
  - Pictures and movies: visualisation.md
  - Command line: cli.md
  - Python API: api.md
  - Architecture: architecture.md
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 3
            merge_init_into_class: true
            show_signature_annotations: false
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
