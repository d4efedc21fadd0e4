# The docs site: make docs (mkdocs build --strict, into site/); the API reference comes from the docstrings.
site_name: advirl
site_description: Poisoning attacks on Maximum Entropy inverse reinforcement learning, and defences against them
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, navigation.top, content.code.copy]
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            show_signature_annotations: true
            separate_signature: true
validation:
  omitted_files: info
  absolute_links: info
  unrecognized_links: warn
nav:
  - Home: index.md
  - User guide:
      - Running experiments: guide/running.md
      - Sweeps: guide/sweeps.md
      - What is tracked: guide/tracking.md
      - Errors and resuming: guide/errors.md
      - Reproducing the thesis: guide/thesis.md
      - Defences: guide/defences.md
      - Black-box adversary: guide/blackbox.md
      - Learners: guide/learners.md
      - Deploying on thin data: guide/deployment.md
      - Learner-aware attack: guide/learner_aware.md
      - Detection: guide/detection.md
      - Clusters: guide/clusters.md
      - Worlds at scale: guide/scale.md
  - Extending advirl: extending.md
  - Performance: performance.md
  - Design: design.md
  - Results:
      - The clean deployment: deployment/clean.md
      - Thesis claims: report/claims.md
      - How the verdicts depend on the settings: sensitivity/sensitivity.md
      - Defences: defences/defences.md
      - Black-box adversary, CliffWorld: blackbox/cliffworld/blackbox.md
      - Black-box adversary, Four Rooms: blackbox/fourrooms/blackbox.md
      - Transfer to other learners, CliffWorld: transfer/cliffworld/transfer.md
      - Transfer to other learners, Four Rooms: transfer/fourrooms/transfer.md
      - Learner-aware attack: learner_aware/learner_aware.md
      - Learner-aware attack against defences: learner_aware/defences/defences.md
      - Detection, CliffWorld: detect/auroc_cliffworld_qclp.md
      - Detection, Four Rooms: detect/auroc_fourrooms_qclp.md
      - Worlds at scale: scale/claims.md
  - API reference:
      - Worlds and planning: reference/worlds.md
      - Data and experiment: reference/experiment.md
      - Attackers: reference/attackers.md
      - Learners: reference/learners.md
      - Defences: reference/defences.md
      - The app, tracking and sweeps: reference/tracking.md
      - Reports: reference/reports.md
      - Adapters: reference/adapters.md
