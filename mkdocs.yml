# The documentation site: `pip install '.[docs]' && mkdocs build --strict` (CI runs it; a broken
# link or anchor fails the build). Pages live in docs/; generated figures in docs/results/ and
# docs/generated/ are included, never retyped.
site_name: mfrl-falsify
site_description: Find the failure scenarios of an autonomous system with few high-fidelity simulations
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      # includes (`--8<-- "docs/results/budget.md"`) are read from the repository's root;
      # a missing file fails the build
      base_path: ["."]
      check_paths: true
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
exclude_docs: |
  regenerate-results.sh
  *.json
  results/**/*.jsonl
nav:
  - Home: index.md
  - Guide:
      - Your simulator in 10 minutes: your-simulator.md
      - Running a campaign: campaigns.md
  - Simulators:
      - Plugging in a simulator: plugin.md
      - Zenoh services: services.md
      - Gymnasium: gymnasium.md
      - Discretisation: discretisation.md
      - highway-env: highway.md
      - When a simulator misbehaves: misbehaving.md
  - Protocol: protocol.md
  - Algorithm and decisions: algorithm.md
  - Results:
      - The paper's study: study.md
      - Budgeted benchmark: budgeted-benchmark.md
      - Product defaults: defaults.md
      - Benchmarks: benchmarks.md
  - Operations:
      - Daemons: daemons.md
      - Checkpoints: checkpoints.md
      - Docker: docker.md
      - Security: security.md
      - TLS and access lists: security-tls.md
      - Exit codes: exit-codes.md
  - Development: development.md
