site_name: jaxnav
site_description: A differentiable, batched JAX simulator of a neural-network navigation controller
docs_dir: docs
strict: true
exclude_docs: hooks.py
hooks:
  - docs/hooks.py

theme:
  name: readthedocs

nav:
  - Home: index.md
  - Design and conventions: design.md
  - Results: results.md
  - Evaluation and its files: evaluate.md
  - Deviations from the paper: deviations.md
  - Where the rules fail: navigation.md
  - Hard-world suites: suites.md
  - Sweeps and fine-tuning: research.md
  - Fine-tuning with walls: finetune_walls.md
  - Gymnax environment and PPO: rl.md
  - Performance: performance.md
  - Devices and clusters: devices.md
  - API reference:
      - jaxnav: api/jaxnav.md
      - jaxnav.sim: api/sim.md
      - jaxnav.runs: api/runs.md
      - jaxnav.learn: api/learn.md
      - jaxnav.env: api/env.md
      - jaxnav.viz: api/viz.md
      - jaxnav.paper: api/paper.md
      - jaxnav.bench: api/bench.md
      - jaxnav.cli: api/cli.md

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # Types live in the signatures (where there are any) and in the text (shapes, units).
              warn_missing_types: false
            # A facade's page renders the names of its `__all__`, wherever they are defined.
            show_submodules: false
            filters: ["!^_"]
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            members_order: __all__
            show_if_no_docstring: true
            heading_level: 2
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            docstring_section_style: table

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
