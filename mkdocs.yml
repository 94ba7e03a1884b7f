site_name: cpsmc
site_description: Predictive sliding-mode control of networked control systems with delay and packet dropout
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.tabs
    - navigation.indexes
    - content.code.copy
nav:
  - Home: README.md
  - Guide:
      - Model: model.md
      - Reproduction of the paper: reproduction.md
      - Constrained actuators: constrained.md
      - Nonlinear plants: nonlinear.md
      - References and setpoints: reference.md
      - Mean-square analysis: analysis.md
      - NCS baselines: baselines.md
      - The real loop: real-loop.md
      - Real networks (ns-3): network.md
      - Security: security.md
      - Generated C: codegen.md
      - Campaigns: campaigns.md
  - Reference:
      - Scenario files: scenario.md
      - Command line: cli.md
      - Output files: outputs.md
      - Architecture: architecture.md
      - API reference:
          - api/index.md
          - Model: api/model.md
          - Network: api/network.md
          - QP: api/qp.md
          - Control: api/control.md
          - Simulation: api/sim.md
          - Input and output: api/io.md
          - Analysis: api/analysis.md
          - Generated C: api/codegen.md
          - The real loop: api/realloop.md
          - Studies and campaigns: api/studies.md
          - Errors: api/errors.md
  - Studies:
      - Paper claims: studies/paper-claims.md
      - Delay bounds: studies/delay-bounds.md
      - Constrained actuators: studies/constrained-actuators.md
      - Robustness: studies/robustness.md
      - State bounds: studies/state-bounds.md
      - Mean-square stability map: studies/mean-square.md
      - Markov validity: studies/markov-validity.md
      - NCS baselines: studies/baselines.md
      - When does PSMC win?: studies/tuned-baselines.md
      - Input latency: studies/input-latency.md
  - Gallery: generated/gallery
  - Benchmarks: benchmarks.md
exclude_docs: |
  studies/*/README.md
plugins:
  - search
  - gallery:
      examples_dirs: docs/examples
      gallery_dirs: docs/generated/gallery
      filename_pattern: /plot_
      within_subsection_order: FileNameSortKey
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: numpy
            scoped_crossrefs: true
            extensions:
              - docs/hooks/sphinx_roles.py:SphinxRoles
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
validation:
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
