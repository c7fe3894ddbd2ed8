site_name: satmpc-bench
site_description: Reproducible Monte-Carlo benchmark of saturation-reuse NMPC
repo_url: https://github.com/satmpc-bench/satmpc-bench
strict: true
exclude_docs: |
  hooks.py
  facts.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Configuration: configuration.md
  - Systems: systems.md
  - Policies: policies.md
  - Sweeps: sweeps.md
  - Results format: results.md
  - Running on a cluster: cluster.md
  - Performance: performance.md
  - Performance log: performance-log.md
  - Use in CI: ci.md
  - Reliability: reliability.md
  - Findings: findings.md
  - Architecture: architecture.md
  - API reference: api.md
  - Development: development.md
  - Changelog: changelog.md
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            show_source: false
            show_root_heading: true
            docstring_style: sphinx
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
