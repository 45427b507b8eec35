# The documentation site: `mkdocs build --strict` (CI runs it after the tests; the output,
# site/, is not committed). Pages are docs/*.md as the repository shows them; links to files
# outside docs/ (../README.md, ../src/...) stay relative, and mkdocs_hooks.py keeps them from
# failing the strict build while a link to a missing page inside docs/ still fails it.
site_name: v2xplatoon
site_description: >-
  Deep-reinforcement-learning platoon control with V2X information: simulator, SSDPs,
  FH-DDPG, optimal-control references
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

hooks:
  - mkdocs_hooks.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
  - admonition

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2

nav:
  - Home: README.md
  - Getting started:
      - Quick start (Python): quickstart.md
      - Python API: python-api.md
      - Train-config reference: config.md
  - Model and methods:
      - The longitudinal model: model.md
      - State spaces (SSDPs): ssdps.md
      - FH-DDPG: fhddpg.md
      - Optimal-control references: references.md
      - Real driving: driving.md
      - The V2X channel: channel.md
      - Leader models with memory: leaders.md
      - The safety filter: safety.md
  - Experiments:
      - Experiments: experiments.md
      - Presets: presets.md
      - The platoon learner: platoon-learner.md
      - The paper's learner: paper-learner.md
      - Emergency braking: emergency-braking.md
      - Validation and test seeds: seeds.md
      - Reproducibility: reproducibility.md
      - Performance: performance.md
      - Development: development.md
  - Published results:
      - Index: results/README.md
      - Findings: findings.md
      - Table 3 (two-vehicle): results/two-vehicle/table3.md
      - Table 6 (platoon): results/platoon/table6.md
      - Platoon followers: results/platoon/followers.md
      - Linear platoon: results/platoon/linear.md
      - Fig 7 readings: results/platoon/fig7_readings.md
      - Best linear feedback behind trained predecessors: results/platoon/voi_trained.md
      - The paper's learner (Table 6 contrast): results/paper-learner/table.md
      - Ablation: results/ablation/ablation.md
      - Channel: results/channel/channel.md
      - String stability: results/channel/string_stability.md
      - Drive cycles: results/drive-cycles/drive_cycles.md
      - Drive cycles, segment-trained: results/drive-cycles-segments/drive_cycles.md
      - Emergency braking: results/emergency-braking/emergency_braking.md
      - Leader with memory: results/leader-memory/leader_memory.md
      - Leader with memory, trained predecessors: results/leader-memory-trained/leader_memory_trained.md
  - API reference:
      - sim: api/sim.md
      - fhddpg: api/fhddpg.md
      - control: api/control.md
      - runs: api/runs.md
      - experiments: api/experiments.md
      - envs: api/envs.md
      - cli: api/cli.md
